-- Acceptance criteria of a session (API.md "Estimates (added)"), set at
-- creation: JSON {"max_residual_rms": mm, "max_position_std": mm,
-- "max_rotation_std": rad, "max_condition_number": c, "min_points": n},
-- each member optional; NULL for a session without criteria (every estimate
-- of it is accepted).
ALTER TABLE sessions ADD COLUMN acceptance TEXT;
