-- The change log of places: one row per place a committed transaction inserted, changed or
-- deleted, numbered in commit order (SQLite has one writer at a time). Replicas of a shared
-- database follow it to keep their in-memory index in step; the service prunes old rows.
CREATE TABLE place_changes (
    seq      INTEGER PRIMARY KEY AUTOINCREMENT,
    place_id INTEGER NOT NULL,
    at       INTEGER NOT NULL
) STRICT;
CREATE INDEX place_changes_at ON place_changes (at);
