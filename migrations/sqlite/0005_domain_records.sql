-- Estimates and replans are stored as domain records (db::EstimateRecord,
-- db::ReplanRecord), not as the API's answers: every value the service
-- reads back has its own column, in the units of SPEC (mm, rad; px for
-- camera residuals). Vectors and matrices are JSON arrays of numbers as
-- written by serde_json (f64 round-trips exactly); matrices are arrays of
-- rows.
--
-- estimates.answer (was `result`) keeps the rendered answer of
-- `POST .../estimate`, served byte for byte by `GET .../estimates/{id}` and
-- as the session's `latest_estimate` (API.md: "exactly as it was
-- answered"). It is a cache of the rendering: the service never parses it;
-- everything it computes with (replans, exports, the estimate list) comes
-- from the columns below. estimates.request keeps the options as given,
-- for the record; nothing reads it.
--
-- The backfill takes the values out of the stored answers with json_extract:
-- arrays keep the number text written by serde_json; scalars become REAL.

ALTER TABLE estimates RENAME COLUMN result TO answer;
ALTER TABLE estimates ADD COLUMN method TEXT;             -- internal | camera | velocity
ALTER TABLE estimates ADD COLUMN solver TEXT;             -- the solver that ran
ALTER TABLE estimates ADD COLUMN parameterization TEXT;   -- the rotation parameterisation that ran
ALTER TABLE estimates ADD COLUMN estimator TEXT;          -- least-squares | weighted | robust
ALTER TABLE estimates ADD COLUMN base_from_current TEXT;  -- T_bb1: 4x4 homogeneous, rows (mm)
ALTER TABLE estimates ADD COLUMN points TEXT;             -- labels of the points fitted
ALTER TABLE estimates ADD COLUMN iterations INTEGER;
ALTER TABLE estimates ADD COLUMN converged INTEGER;       -- 0 / 1
ALTER TABLE estimates ADD COLUMN residual_rms REAL;       -- mm (px for camera); NULL: none
ALTER TABLE estimates ADD COLUMN residuals TEXT;          -- per point, as `points`
ALTER TABLE estimates ADD COLUMN covariance TEXT;         -- 6x6 rows over [position mm; rotation rad]; NULL: none
ALTER TABLE estimates ADD COLUMN std_position TEXT;       -- [3] mm; NULL: none
ALTER TABLE estimates ADD COLUMN std_rotation TEXT;       -- [3] rad; NULL: none
ALTER TABLE estimates ADD COLUMN condition_number REAL;   -- NULL: none
ALTER TABLE estimates ADD COLUMN accepted INTEGER;        -- 0 / 1; NULL: made before acceptance existed
ALTER TABLE estimates ADD COLUMN rejections TEXT;         -- [{"criterion", "limit", "value"}]
ALTER TABLE estimates ADD COLUMN velocity_dt REAL;        -- velocity estimates: profile step (s)
ALTER TABLE estimates ADD COLUMN velocity_linear TEXT;    -- [[vx, vy, vz], ...] mm/s
ALTER TABLE estimates ADD COLUMN velocity_angular TEXT;   -- [[wx, wy, wz], ...] rad/s
ALTER TABLE estimates ADD COLUMN underdetermined INTEGER; -- 0 / 1 (velocity estimates)

UPDATE estimates SET
    method = json_extract(answer, '$.method'),
    solver = json_extract(answer, '$.solver'),
    parameterization = json_extract(answer, '$.parameterization'),
    estimator = json_extract(answer, '$.estimator'),
    base_from_current = json_extract(answer, '$.transform.matrix'),
    points = COALESCE(json_extract(answer, '$.points'), '[]'),
    iterations = json_extract(answer, '$.iterations'),
    converged = json_extract(answer, '$.converged'),
    residual_rms = json_extract(answer, '$.residual_rms'),
    residuals = COALESCE(json_extract(answer, '$.residuals'), '[]'),
    covariance = json_extract(answer, '$.covariance'),
    std_position = json_extract(answer, '$.std.position'),
    std_rotation = json_extract(answer, '$.std.rotation'),
    condition_number = json_extract(answer, '$.condition_number'),
    accepted = json_extract(answer, '$.accepted'),
    rejections = COALESCE(json_extract(answer, '$.rejections'), '[]'),
    velocity_dt = json_extract(answer, '$.velocity.dt'),
    velocity_linear = json_extract(answer, '$.velocity.linear'),
    velocity_angular = json_extract(answer, '$.velocity.angular'),
    underdetermined = COALESCE(json_extract(answer, '$.velocity.underdetermined'), 0);

-- Replans: the trajectory and its errors as columns; the answer is rendered
-- from them (the summary and the answer JSON are dropped).
ALTER TABLE replans ADD COLUMN dt REAL;                   -- s
ALTER TABLE replans ADD COLUMN samples INTEGER;
ALTER TABLE replans ADD COLUMN joints TEXT;               -- [[q1, ..., qn], ...] rad / mm
ALTER TABLE replans ADD COLUMN max_position_error REAL;   -- mm
ALTER TABLE replans ADD COLUMN max_orientation_error REAL; -- rad
ALTER TABLE replans ADD COLUMN position_sigma TEXT;       -- [per sample] mm; [] without a covariance
ALTER TABLE replans ADD COLUMN max_position_sigma REAL;   -- mm; NULL without a covariance

UPDATE replans SET
    dt = json_extract(result, '$.dt'),
    samples = json_array_length(result, '$.joints'),
    joints = json_extract(result, '$.joints'),
    max_position_error = json_extract(result, '$.max_position_error'),
    max_orientation_error = json_extract(result, '$.max_orientation_error'),
    position_sigma = COALESCE(json_extract(result, '$.position_sigma'), '[]'),
    max_position_sigma = json_extract(result, '$.max_position_sigma');

ALTER TABLE replans DROP COLUMN summary;
ALTER TABLE replans DROP COLUMN result;
