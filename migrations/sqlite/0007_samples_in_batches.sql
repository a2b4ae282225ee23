-- A batch's samples are stored in its own row.
--
-- Until now every sample was a row of `samples` (WITHOUT ROWID, keyed by
-- session, batch and index): an 18-sample upload was 18 rows inserted into
-- one B-tree, 115-170 us of the single writer's 410-560 us per batch at 64
-- clients, and the writer's thread was on the CPU 99 % of the time, so it
-- was what bounded the upload rate. Readers never want one sample alone: an
-- estimate reads the latest sample of every point (a few whole batches, by
-- the pointers of session_points), the points and advice read all of a
-- session's samples in the order they were stored. So the samples of a
-- batch are now one JSON text in `batches.samples`, in their order in the
-- batch:
--
--     [[frame, point, joints, position, image, depth], ...]
--
-- frame "original" or "current", point an integer, joints [q1, ..., qn]
-- (rad / mm), position [x, y, z] (mm), image [u, v] (px), depth (mm), each
-- null when the sample has none. The numbers are the JSON texts the
-- columns held, and depth (a REAL) is written with 17 significant digits,
-- so every value is read back exactly. session_points keeps its pointers:
-- (original_seq, original_idx) and (current_seq, current_idx) are the
-- batch and the index in its array of a point's latest sample.

ALTER TABLE batches ADD COLUMN samples TEXT;

UPDATE batches SET samples = '[' || coalesce((
    SELECT group_concat(
        '["' || s.frame || '",' || s.point || ',' || coalesce(s.joints, 'null') || ','
            || coalesce(s.position, 'null') || ',' || coalesce(s.image, 'null') || ','
            || CASE WHEN s.depth IS NULL THEN 'null' ELSE printf('%!.17g', s.depth) END
            || ']',
        ',' ORDER BY s.idx)
    FROM samples s
    WHERE s.session_id = batches.session_id AND s.batch_seq = batches.seq), '') || ']';

DROP TABLE samples;

-- A session's batches in the order they were stored (its samples, read in
-- that order).
CREATE INDEX batches_by_session ON batches (session_id, seq);
