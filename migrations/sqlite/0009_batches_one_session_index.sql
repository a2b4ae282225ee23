-- One index keyed by session on batches instead of two.
--
-- Every batch row was entered in two indexes that begin with its session:
-- the idempotency keys' (session_id, idempotency_key), which holds every
-- batch (SQLite indexes a NULL key too), and 0007's batches_by_session
-- (session_id, seq). With many sessions uploading at once each of them is
-- a page of its own to write per batch. A session's batches are found
-- through the first, and put in order by seq (the rowid) afterwards.
DROP INDEX batches_by_session;
