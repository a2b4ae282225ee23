-- Robot and tool calibration (API v1.2 methods `kinematic` and `tcp`):
-- what SQLite's migration 0008 does, on PostgreSQL.
--
-- sessions.method loses its CHECK: the methods are the registry's
-- (src/session/methods), and a stored method is read back through it (an
-- unknown name is an error on read), so a new method needs no change of
-- this table. PostgreSQL drops a constraint in place.
--
-- sessions.setup: the members of the creation request that only some
-- methods take, as a JSON object (db::records::StoredSetup): `refine` as
-- given; NULL when none was given.
--
-- estimates.calibration: what a calibration of the robot or its tool
-- found, as a JSON object (db::records::StoredCalibration, tagged by
-- `kind`); NULL for an estimate of T_bb1. Such an estimate has no T_bb1:
-- its base_from_current (and covariance, std_position, std_rotation) is
-- NULL, and replans and exports refuse it.
ALTER TABLE sessions DROP CONSTRAINT sessions_method;
ALTER TABLE sessions ADD COLUMN setup TEXT;  -- JSON db::records::StoredSetup; NULL: none

ALTER TABLE estimates ALTER COLUMN base_from_current DROP NOT NULL;
ALTER TABLE estimates ADD COLUMN calibration TEXT;  -- JSON db::records::StoredCalibration
