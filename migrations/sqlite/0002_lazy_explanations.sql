-- Explanations are computed when they are asked for (GET /explain), not with every query.
-- A match keeps its score parts (explanation_json) and the content hash of its place at
-- query time (graph_hash); the place graph of that content is kept once in match_graphs,
-- shared by every match of it, so a match is still explained as it was when the place has
-- since changed or been deleted. Matches written before this migration keep their full
-- explanation in explanation_json and no graph_hash.
ALTER TABLE matches ADD COLUMN graph_hash TEXT;
CREATE INDEX matches_graph_hash ON matches (graph_hash);

CREATE TABLE match_graphs (
    content_hash TEXT PRIMARY KEY NOT NULL,
    graph_json   TEXT NOT NULL,
    created_at   INTEGER NOT NULL
) STRICT;
