-- Robot and tool calibration (API v1.2 methods `kinematic` and `tcp`).
--
-- sessions.method loses its CHECK (method IN ('internal', 'camera',
-- 'velocity')) of 0001: the methods are the registry's
-- (src/session/methods), and a stored method is read back through it (an
-- unknown name is an error on read), so a new method needs no rebuild of
-- this table. SQLite cannot drop a CHECK in place: the table is rebuilt
-- (same columns, rowids kept, so the list's order by rowid holds; its
-- index made again). The children's foreign keys name the table, not its
-- storage: with the checks deferred to the commit, the rows dropped and
-- copied back leave every reference resolved.
--
-- sessions.setup: the members of the creation request that only some
-- methods take, as a JSON object (db::records::StoredSetup): `refine` as
-- given (`["joints", "base", "tool"]`, single names like
-- `"joints[1].beta"`); NULL when none was given.
--
-- estimates.calibration: what a calibration of the robot or its tool
-- found, as a JSON object (db::records::StoredCalibration, tagged by
-- `kind`: `kinematic` with the calibrated robot model, σ and the fits'
-- RMS / max in mm; `tcp` with the tool point and the touched point in
-- mm); NULL for an estimate of T_bb1. Such an estimate has no T_bb1: its
-- base_from_current (and covariance, std_position, std_rotation) is NULL,
-- and replans and exports refuse it.
PRAGMA defer_foreign_keys = ON;

CREATE TABLE sessions_0008 AS
    SELECT rowid AS rid, id, method, label, robot_id, robot, grid, camera, created_at,
           cell_id, created_by, acceptance
    FROM sessions;
DROP INDEX sessions_by_cell;
DROP TABLE sessions;
CREATE TABLE sessions (
    id          TEXT PRIMARY KEY,
    method      TEXT NOT NULL,          -- a registered method's wire name
    label       TEXT,
    robot_id    TEXT,                   -- the id it was created with, if any
    robot       TEXT NOT NULL,          -- JSON snapshot of the model
    grid        TEXT,                   -- JSON [[x, y, z], ...] in E_b (mm)
    camera      TEXT,                   -- JSON camera (API.md § sessions)
    created_at  INTEGER NOT NULL,
    cell_id     TEXT REFERENCES cells(id),
    created_by  TEXT,
    acceptance  TEXT,                   -- JSON criteria (0004)
    setup       TEXT                    -- JSON db::records::StoredSetup; NULL: none
);
INSERT INTO sessions (rowid, id, method, label, robot_id, robot, grid, camera, created_at,
                      cell_id, created_by, acceptance)
    SELECT rid, id, method, label, robot_id, robot, grid, camera, created_at,
           cell_id, created_by, acceptance
    FROM sessions_0008 ORDER BY rid;
DROP TABLE sessions_0008;
CREATE INDEX sessions_by_cell ON sessions (cell_id, created_at);

ALTER TABLE estimates ADD COLUMN calibration TEXT;
