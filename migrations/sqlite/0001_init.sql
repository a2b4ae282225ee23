-- recal schema v1. Migrations are append-only: never edit a released file.
-- Times are Unix milliseconds (UTC). Vectors are JSON arrays of numbers
-- (mm, rad, px) as written by serde_json, which round-trips f64 exactly.

CREATE TABLE robots (
    id          TEXT PRIMARY KEY,
    name        TEXT NOT NULL,
    model       TEXT NOT NULL,          -- JSON: the model as given (API.md § Robots)
    created_at  INTEGER NOT NULL
);

CREATE TABLE sessions (
    id          TEXT PRIMARY KEY,
    method      TEXT NOT NULL CHECK (method IN ('internal', 'camera', 'velocity')),
    label       TEXT,
    robot_id    TEXT,                   -- the id it was created with, if any
    robot       TEXT NOT NULL,          -- JSON snapshot of the model
    grid        TEXT,                   -- JSON [[x, y, z], ...] in E_b (mm)
    camera      TEXT,                   -- JSON camera (API.md § sessions)
    created_at  INTEGER NOT NULL
);

CREATE TABLE batches (
    seq              INTEGER PRIMARY KEY AUTOINCREMENT,
    id               TEXT NOT NULL UNIQUE,
    session_id       TEXT NOT NULL REFERENCES sessions(id),
    frame            TEXT NOT NULL CHECK (frame IN ('original', 'current')),
    idempotency_key  TEXT,
    fingerprint      TEXT NOT NULL,     -- SHA-256 of the canonical request body
    response         TEXT NOT NULL,     -- JSON answer, replayed for a retried key
    created_at       INTEGER NOT NULL,
    UNIQUE (session_id, idempotency_key)
);

CREATE TABLE samples (
    batch_seq   INTEGER NOT NULL REFERENCES batches(seq),
    idx         INTEGER NOT NULL,
    session_id  TEXT NOT NULL REFERENCES sessions(id),
    frame       TEXT NOT NULL CHECK (frame IN ('original', 'current')),
    point       INTEGER NOT NULL,
    joints      TEXT,                   -- JSON [q1, ..., qn] (rad / mm)
    position    TEXT,                   -- JSON [x, y, z] (mm)
    image       TEXT,                   -- JSON [u, v] (px)
    depth       REAL,                   -- mm
    PRIMARY KEY (batch_seq, idx)
);
CREATE INDEX samples_by_session ON samples (session_id, batch_seq, idx);

CREATE TABLE estimates (
    seq         INTEGER PRIMARY KEY AUTOINCREMENT,
    id          TEXT NOT NULL UNIQUE,
    session_id  TEXT NOT NULL REFERENCES sessions(id),
    request     TEXT NOT NULL,          -- JSON options as given
    result      TEXT NOT NULL,          -- JSON estimate as answered
    created_at  INTEGER NOT NULL
);
CREATE INDEX estimates_by_session ON estimates (session_id, seq);

CREATE TABLE replans (
    seq          INTEGER PRIMARY KEY AUTOINCREMENT,
    id           TEXT NOT NULL UNIQUE,
    session_id   TEXT NOT NULL REFERENCES sessions(id),
    estimate_id  TEXT NOT NULL REFERENCES estimates(id),
    summary      TEXT NOT NULL,         -- JSON summary (sizes, errors)
    result       TEXT NOT NULL,         -- JSON replanned trajectory
    created_at   INTEGER NOT NULL
);
CREATE INDEX replans_by_session ON replans (session_id, seq);
