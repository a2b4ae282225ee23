-- recal schema v2: cells, their tokens, and who made each stored write.
-- Tokens are stored only as SHA-256 hashes (hex) of the secret; the secret
-- itself is shown once, when the token is made. `created_by` holds the id
-- of the token that made the write (`admin` for the admin token, NULL when
-- the service runs open on loopback). `cell_id` NULL: made by the admin or
-- in open mode, seen by the admin only (and by everyone in open mode).

CREATE TABLE cells (
    id          TEXT PRIMARY KEY,
    name        TEXT NOT NULL,
    created_at  INTEGER NOT NULL,
    created_by  TEXT
);

CREATE TABLE tokens (
    id          TEXT PRIMARY KEY,
    cell_id     TEXT NOT NULL REFERENCES cells(id),
    scope       TEXT NOT NULL CHECK (scope IN ('read', 'write')),
    label       TEXT,
    hash        TEXT NOT NULL UNIQUE,   -- hex SHA-256 of the secret token
    created_at  INTEGER NOT NULL,
    created_by  TEXT,
    revoked_at  INTEGER                 -- set once; refused from then on
);
CREATE INDEX tokens_by_cell ON tokens (cell_id, created_at);

ALTER TABLE sessions ADD COLUMN cell_id TEXT REFERENCES cells(id);
ALTER TABLE sessions ADD COLUMN created_by TEXT;
ALTER TABLE robots ADD COLUMN cell_id TEXT REFERENCES cells(id);
ALTER TABLE robots ADD COLUMN created_by TEXT;
ALTER TABLE batches ADD COLUMN created_by TEXT;
ALTER TABLE estimates ADD COLUMN created_by TEXT;
ALTER TABLE replans ADD COLUMN created_by TEXT;
CREATE INDEX sessions_by_cell ON sessions (cell_id, created_at);
CREATE INDEX robots_by_cell ON robots (cell_id, created_at);
