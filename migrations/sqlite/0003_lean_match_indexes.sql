-- Matches are written at the rate of queries, ten per query, and every index on them is one
-- more B-tree insert per match. `matches_graph_hash` took its entries in content-hash order,
-- i.e. at random: each match dirtied a random page of it, which was most of the writer's
-- I/O under load. `matches_created_at` was never searched (pruning goes by the queries'
-- time and cascades).
--
-- A kept place graph now records when a match last used it (`used_at`, refreshed by the
-- writer at most every minute or so), and pruning deletes the graphs unused since before
-- the cutoff, with a margin for that refresh (`store::matches::MATCH_GRAPH_SLACK_MS`).
ALTER TABLE match_graphs ADD COLUMN used_at INTEGER NOT NULL DEFAULT 0;
UPDATE match_graphs SET used_at = COALESCE(
    (SELECT MAX(m.created_at) FROM matches m WHERE m.graph_hash = match_graphs.content_hash),
    created_at
);
CREATE INDEX match_graphs_used_at ON match_graphs (used_at);
DROP INDEX IF EXISTS matches_graph_hash;
DROP INDEX IF EXISTS matches_created_at;
