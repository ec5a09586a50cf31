-- The change log of places: one row per place a committed transaction inserted, changed or
-- deleted. Writers take a transaction-level advisory lock before adding rows (held until
-- they commit), so that sequence numbers are handed out in commit order and a follower that
-- has read up to `seq` never later finds a smaller one committed. A NOTIFY on
-- `t2g_place_changes` at commit wakes the followers; polling is the safety net.
CREATE TABLE place_changes (
    seq      BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    place_id BIGINT NOT NULL,
    at       BIGINT NOT NULL
);
CREATE INDEX place_changes_at ON place_changes (at);
