-- recal on PostgreSQL: the schema of SQLite's migrations 0001-0007 as it
-- stands after them, for databases that several recal instances share.
-- Migrations are append-only: never edit a released file.
--
-- Times are Unix milliseconds (UTC). Vectors, matrices and the models are
-- JSON as written by serde_json (f64 round-trips exactly), kept as TEXT
-- (not jsonb, which would reorder members and reformat numbers): what is
-- written is read back byte for byte, and answers stored for replay are
-- served as they were answered. Lengths mm, angles rad, image points px.
--
-- What must hold across instances holds here: an idempotency key is unique
-- per session (batches_session_key), a batch and the session's counters
-- and points change in one statement, guarded by the counters it was
-- computed from (see db/postgres/ingest.rs), and a token's revocation is
-- read by every instance on every request.

CREATE TABLE cells (
    id          TEXT PRIMARY KEY,
    -- Order of creation (SQLite lists cells by rowid).
    seq         BIGINT GENERATED ALWAYS AS IDENTITY UNIQUE,
    name        TEXT NOT NULL,
    created_at  BIGINT NOT NULL,
    created_by  TEXT
);

CREATE TABLE tokens (
    id          TEXT PRIMARY KEY,
    cell_id     TEXT NOT NULL REFERENCES cells(id),
    scope       TEXT NOT NULL CHECK (scope IN ('read', 'write')),
    label       TEXT,
    hash        TEXT NOT NULL UNIQUE,   -- hex SHA-256 of the secret token
    created_at  BIGINT NOT NULL,
    created_by  TEXT,
    revoked_at  BIGINT                  -- set once; refused from then on
);
CREATE INDEX tokens_by_cell ON tokens (cell_id, created_at);

CREATE TABLE robots (
    id          TEXT PRIMARY KEY,
    name        TEXT NOT NULL,
    model       TEXT NOT NULL,          -- JSON: the model as given (db::records)
    created_at  BIGINT NOT NULL,
    cell_id     TEXT REFERENCES cells(id),
    created_by  TEXT
);
CREATE INDEX robots_by_cell ON robots (cell_id, created_at);

CREATE TABLE sessions (
    id          TEXT PRIMARY KEY,
    -- Order of creation, to break ties of created_at (SQLite's rowid).
    seq         BIGINT GENERATED ALWAYS AS IDENTITY UNIQUE,
    method      TEXT NOT NULL CONSTRAINT sessions_method CHECK (method IN ('internal', 'camera', 'velocity')),
    label       TEXT,
    robot_id    TEXT,                   -- the id it was created with, if any
    robot       TEXT NOT NULL,          -- JSON snapshot of the model
    grid        TEXT,                   -- JSON [[x, y, z], ...] in E_b (mm)
    camera      TEXT,                   -- JSON camera
    created_at  BIGINT NOT NULL,
    cell_id     TEXT REFERENCES cells(id),
    created_by  TEXT,
    acceptance  TEXT                    -- JSON criteria (SQLite 0004); NULL: none
);
CREATE INDEX sessions_by_time ON sessions (created_at DESC, seq DESC);
CREATE INDEX sessions_by_cell ON sessions (cell_id, created_at DESC, seq DESC);

-- A session's counts and its points' state (SQLite 0003), changed with
-- every batch in the statement that stores it.
CREATE TABLE session_counters (
    session_id  TEXT PRIMARY KEY REFERENCES sessions(id),
    batches     BIGINT NOT NULL DEFAULT 0,
    original    BIGINT NOT NULL DEFAULT 0,  -- samples in frame 'original'
    current     BIGINT NOT NULL DEFAULT 0,  -- samples in frame 'current'
    pairs       BIGINT NOT NULL DEFAULT 0
);

CREATE TABLE batches (
    seq              BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    id               TEXT NOT NULL UNIQUE,
    session_id       TEXT NOT NULL REFERENCES sessions(id),
    frame            TEXT NOT NULL CHECK (frame IN ('original', 'current')),
    idempotency_key  TEXT,
    fingerprint      TEXT NOT NULL,     -- SHA-256 of the canonical request body
    response         TEXT NOT NULL,     -- JSON answer, replayed for a retried key
    created_at       BIGINT NOT NULL,
    created_by       TEXT,
    -- [[frame, point, joints, position, image, depth], ...] (SQLite 0007)
    samples          TEXT NOT NULL,
    CONSTRAINT batches_session_key UNIQUE (session_id, idempotency_key)
);
-- A session's batches in the order they were stored.
CREATE INDEX batches_by_session ON batches (session_id, seq);

CREATE TABLE session_points (
    session_id     TEXT NOT NULL REFERENCES sessions(id),
    point          BIGINT NOT NULL,
    original       BOOLEAN NOT NULL DEFAULT false,  -- an original sample exists
    current        BOOLEAN NOT NULL DEFAULT false,  -- a current sample exists
    current_image  BOOLEAN NOT NULL DEFAULT false,  -- the latest current sample has an image point
    original_seq   BIGINT,                          -- latest original sample: batch and index
    original_idx   BIGINT,
    current_seq    BIGINT,                          -- latest current sample
    current_idx    BIGINT,
    PRIMARY KEY (session_id, point)
);

CREATE TABLE estimates (
    seq               BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    id                TEXT NOT NULL UNIQUE,
    session_id        TEXT NOT NULL REFERENCES sessions(id),
    request           TEXT NOT NULL,    -- JSON options as given
    answer            TEXT NOT NULL,    -- JSON as answered, served byte for byte
    created_at        BIGINT NOT NULL,
    created_by        TEXT,
    method            TEXT NOT NULL,
    solver            TEXT NOT NULL,
    parameterization  TEXT NOT NULL,
    estimator         TEXT NOT NULL,
    base_from_current TEXT NOT NULL,    -- T_bb1: 4x4 homogeneous, rows (mm)
    points            TEXT NOT NULL,    -- labels of the points fitted
    iterations        BIGINT NOT NULL,
    converged         BOOLEAN NOT NULL,
    residual_rms      DOUBLE PRECISION, -- mm (px for camera); NULL: none
    residuals         TEXT NOT NULL,
    covariance        TEXT,             -- 6x6 rows over [position mm; rotation rad]
    std_position      TEXT,             -- [3] mm
    std_rotation      TEXT,             -- [3] rad
    condition_number  DOUBLE PRECISION,
    accepted          BOOLEAN,
    rejections        TEXT NOT NULL,    -- [{"criterion", "limit", "value"}]
    velocity_dt       DOUBLE PRECISION, -- velocity estimates: profile step (s)
    velocity_linear   TEXT,             -- [[vx, vy, vz], ...] mm/s
    velocity_angular  TEXT,             -- [[wx, wy, wz], ...] rad/s
    underdetermined   BOOLEAN NOT NULL DEFAULT false
);
CREATE INDEX estimates_by_session ON estimates (session_id, seq);

CREATE TABLE replans (
    seq                    BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    id                     TEXT NOT NULL UNIQUE,
    session_id             TEXT NOT NULL REFERENCES sessions(id),
    estimate_id            TEXT NOT NULL REFERENCES estimates(id),
    created_at             BIGINT NOT NULL,
    created_by             TEXT,
    dt                     DOUBLE PRECISION NOT NULL,  -- s
    samples                BIGINT NOT NULL,
    joints                 TEXT NOT NULL,              -- [[q1, ..., qn], ...] rad / mm
    max_position_error     DOUBLE PRECISION NOT NULL,  -- mm
    max_orientation_error  DOUBLE PRECISION NOT NULL,  -- rad
    position_sigma         TEXT NOT NULL,              -- [per sample] mm; [] without a covariance
    max_position_sigma     DOUBLE PRECISION            -- mm; NULL without a covariance
);
CREATE INDEX replans_by_session ON replans (session_id, seq);
