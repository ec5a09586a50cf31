-- Imports that survive their server: the upload is kept in the database in chunks of whole
-- lines (not in a spool file on one machine's disk), and a job is worked on by whoever holds
-- its lease. A worker renews the lease with every batch and a heartbeat; when it stops
-- renewing (killed, cut off), another takes the job over from its `next_line`.
ALTER TABLE import_jobs ADD COLUMN lease_owner TEXT;
ALTER TABLE import_jobs ADD COLUMN lease_until INTEGER;

-- `first_line` is the 0-based number of the chunk's first line in the upload. No foreign
-- key: the chunks are written while the upload streams in, before its job exists; chunks
-- with no job are an upload cut off by a dying server, swept by age.
CREATE TABLE import_chunks (
    job_id     TEXT NOT NULL,
    seq        INTEGER NOT NULL,
    first_line INTEGER NOT NULL,
    lines      INTEGER NOT NULL,
    data       BLOB NOT NULL,
    created_at INTEGER NOT NULL,
    PRIMARY KEY (job_id, seq)
) STRICT;
