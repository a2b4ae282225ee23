-- Samples clustered by session: one B-tree instead of three.
--
-- Until now a sample was a rowid row with a separate unique index on
-- (batch_seq, idx) and the index samples_by_session on
-- (session_id, batch_seq, idx): every sample stored cost three B-tree
-- inserts and two foreign-key checks, most of the single writer's work per
-- measurement batch. The table is now WITHOUT ROWID with the primary key
-- (session_id, batch_seq, idx): a session's samples in the order they were
-- stored are one range of it (what samples_by_session gave), and a sample is
-- found by its session, batch and index (what the latest-sample pointers of
-- session_points hold, with their session). The session of a sample is the
-- session of its batch, so the batch is the one foreign key checked.

CREATE TABLE samples_v6 (
    session_id  TEXT NOT NULL,
    batch_seq   INTEGER NOT NULL REFERENCES batches(seq),
    idx         INTEGER NOT NULL,
    frame       TEXT NOT NULL CHECK (frame IN ('original', 'current')),
    point       INTEGER NOT NULL,
    joints      TEXT,                   -- JSON [q1, ..., qn] (rad / mm)
    position    TEXT,                   -- JSON [x, y, z] (mm)
    image       TEXT,                   -- JSON [u, v] (px)
    depth       REAL,                   -- mm
    PRIMARY KEY (session_id, batch_seq, idx)
) WITHOUT ROWID;

INSERT INTO samples_v6 (session_id, batch_seq, idx, frame, point, joints, position, image, depth)
SELECT session_id, batch_seq, idx, frame, point, joints, position, image, depth FROM samples;

DROP TABLE samples;
ALTER TABLE samples_v6 RENAME TO samples;
