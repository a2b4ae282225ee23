-- Counters kept with each session, so that answers and `GET /v1/sessions/{id}`
-- need not read the samples back: batch and sample counts, and the pairs
-- (points usable by the session's method, the rule of
-- SessionSpec::count_pairs) from the per-point state in session_points,
-- which also points at each point's latest sample per frame (what the
-- estimators use), so an estimate reads one sample per point and frame.
-- The writer updates both in the transaction that stores a batch.

CREATE TABLE session_counters (
    session_id  TEXT PRIMARY KEY REFERENCES sessions(id),
    batches     INTEGER NOT NULL DEFAULT 0,
    original    INTEGER NOT NULL DEFAULT 0,  -- samples in frame 'original'
    current     INTEGER NOT NULL DEFAULT 0,  -- samples in frame 'current'
    pairs       INTEGER NOT NULL DEFAULT 0
) WITHOUT ROWID;

CREATE TABLE session_points (
    session_id     TEXT NOT NULL REFERENCES sessions(id),
    point          INTEGER NOT NULL,
    original       INTEGER NOT NULL DEFAULT 0,  -- 1: an original sample exists
    current        INTEGER NOT NULL DEFAULT 0,  -- 1: a current sample exists
    current_image  INTEGER NOT NULL DEFAULT 0,  -- 1: the latest current sample has an image point
    original_seq   INTEGER,                     -- latest original sample: samples(batch_seq, idx)
    original_idx   INTEGER,
    current_seq    INTEGER,                     -- latest current sample
    current_idx    INTEGER,
    PRIMARY KEY (session_id, point)
) WITHOUT ROWID;

-- Backfill from the rows stored before this migration.
INSERT INTO session_points (session_id, point, original, current, current_image,
                            original_seq, original_idx, current_seq, current_idx)
SELECT k.session_id, k.point,
       lo.batch_seq IS NOT NULL,
       lc.batch_seq IS NOT NULL,
       COALESCE(lc.image IS NOT NULL, 0),
       lo.batch_seq, lo.idx, lc.batch_seq, lc.idx
FROM (SELECT DISTINCT session_id, point FROM samples) k
LEFT JOIN samples lo ON (lo.batch_seq, lo.idx) =
    (SELECT l.batch_seq, l.idx FROM samples l
     WHERE l.session_id = k.session_id AND l.point = k.point AND l.frame = 'original'
     ORDER BY l.batch_seq DESC, l.idx DESC LIMIT 1)
LEFT JOIN samples lc ON (lc.batch_seq, lc.idx) =
    (SELECT l.batch_seq, l.idx FROM samples l
     WHERE l.session_id = k.session_id AND l.point = k.point AND l.frame = 'current'
     ORDER BY l.batch_seq DESC, l.idx DESC LIMIT 1);

INSERT INTO session_counters (session_id, batches, original, current, pairs)
SELECT ses.id,
       (SELECT COUNT(*) FROM batches b WHERE b.session_id = ses.id),
       (SELECT COUNT(*) FROM samples s WHERE s.session_id = ses.id AND s.frame = 'original'),
       (SELECT COUNT(*) FROM samples s WHERE s.session_id = ses.id AND s.frame = 'current'),
       (SELECT COUNT(*) FROM session_points p
        WHERE p.session_id = ses.id AND p.current = 1
          AND CASE WHEN ses.method = 'camera' THEN p.current_image = 1
                   ELSE p.original = 1
                        OR (ses.grid IS NOT NULL AND p.point >= 0
                            AND p.point < json_array_length(ses.grid))
              END)
FROM sessions ses;
