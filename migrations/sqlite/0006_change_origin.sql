-- Who wrote each change: a replica following the log skips its own writes, which are in its
-- index already (indexing them again only left tombstones behind). NULL: not named.
ALTER TABLE place_changes ADD COLUMN origin TEXT;
