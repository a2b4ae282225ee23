-- A batch names its points, and the session's points keep only their
-- state (db/postgres/group.rs).
--
-- Until now every batch moved, for each of its points, the pointer to the
-- point's latest sample (session_points.original_seq/_idx and
-- current_seq/_idx): one row written per point, with every batch, even when
-- the point's state did not change. A batch's samples are all of its frame,
-- so the batch holding the latest sample of a point in a frame is the
-- session's last batch of that frame naming the point; kept in the batch's
-- index entry (below), it is found without reading a sample, and a batch
-- writes a session_points row only when a point's state changes (its first
-- sample in a frame, or the image of its latest current sample appearing or
-- going).
--
-- Instances of a recal before this migration read those pointers: stop them
-- all before upgrading across it (the dropped columns make an old instance's
-- statements fail instead of answering from stale pointers).

ALTER TABLE batches ADD COLUMN points BIGINT[];
-- Labels of the batch's samples, distinct and ascending (each sample is
-- [frame, point, ...]).
UPDATE batches SET points = coalesce(
    (SELECT array_agg(DISTINCT (e ->> 1)::bigint ORDER BY (e ->> 1)::bigint)
     FROM json_array_elements(samples::json) AS e),
    '{}');
ALTER TABLE batches ALTER COLUMN points SET NOT NULL;

ALTER TABLE session_points
    DROP COLUMN original_seq,
    DROP COLUMN original_idx,
    DROP COLUMN current_seq,
    DROP COLUMN current_idx;
