-- Imports that survive their replica: the upload is kept in the database in chunks of whole
-- lines (a spool file would die with its replica's disk), and a job is worked on by the
-- replica holding its lease. The worker renews the lease with every batch and a heartbeat;
-- when it stops renewing (killed, cut off), another replica takes the job over from its
-- `next_line`, claiming it with `FOR UPDATE SKIP LOCKED`.
ALTER TABLE import_jobs ADD COLUMN lease_owner TEXT;
ALTER TABLE import_jobs ADD COLUMN lease_until BIGINT;

-- `first_line` is the 0-based number of the chunk's first line in the upload. No foreign
-- key: the chunks are written while the upload streams in, before its job exists; chunks
-- with no job are an upload cut off by a dying replica, swept by age.
CREATE TABLE import_chunks (
    job_id     TEXT NOT NULL,
    seq        BIGINT NOT NULL,
    first_line BIGINT NOT NULL,
    lines      BIGINT NOT NULL,
    data       BYTEA NOT NULL,
    created_at BIGINT NOT NULL,
    PRIMARY KEY (job_id, seq)
);
