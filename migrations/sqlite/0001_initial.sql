-- Initial schema of the Text2Graph VPR store. Applied migrations must never be edited:
-- add a new numbered file instead (sqlx checks the checksum of every applied migration).
-- Timestamps are unix milliseconds. Tables are STRICT so a wrong type is an error, not a
-- silently coerced value.

-- A traversal is a named collection of places (one drive, one survey, one import).
CREATE TABLE traversals (
    name       TEXT PRIMARY KEY NOT NULL,
    created_at INTEGER NOT NULL
) STRICT;

-- One merged place graph per (traversal, key). `content_hash` makes re-imports idempotent.
-- `node_count`/`edge_count` are denormalised so listings need not parse `graph_json`.
CREATE TABLE places (
    id           INTEGER PRIMARY KEY AUTOINCREMENT,
    traversal    TEXT NOT NULL REFERENCES traversals (name),
    key          TEXT NOT NULL,
    lat          REAL NOT NULL CHECK (lat BETWEEN -90.0 AND 90.0),
    lon          REAL NOT NULL CHECK (lon BETWEEN -180.0 AND 180.0),
    graph_json   TEXT NOT NULL,
    stats_json   TEXT NOT NULL,
    node_count   INTEGER NOT NULL,
    edge_count   INTEGER NOT NULL,
    content_hash TEXT NOT NULL,
    created_at   INTEGER NOT NULL,
    updated_at   INTEGER NOT NULL,
    UNIQUE (traversal, key)
) STRICT;
CREATE INDEX places_lat_lon ON places (lat, lon);
-- (traversal, rowid): a traversal's places in id order, for cursor pagination.
CREATE INDEX places_traversal ON places (traversal);

-- The frames a place was merged from, in order; `graph_json` is the frame's own graph.
CREATE TABLE frames (
    place_id     INTEGER NOT NULL REFERENCES places (id) ON DELETE CASCADE,
    idx          INTEGER NOT NULL,
    kind         TEXT NOT NULL CHECK (kind IN ('image', 'description', 'graph')),
    image_sha256 TEXT,
    description  TEXT,
    graph_json   TEXT NOT NULL,
    captioner    TEXT,
    parser       TEXT NOT NULL,
    PRIMARY KEY (place_id, idx)
) STRICT;

-- Place embeddings per model; `vector` is little-endian f32.
CREATE TABLE embeddings (
    place_id INTEGER NOT NULL REFERENCES places (id) ON DELETE CASCADE,
    model_id TEXT NOT NULL,
    vector   BLOB NOT NULL,
    PRIMARY KEY (place_id, model_id)
) STRICT;

-- Phrase encoder outputs: encoding is the slow step of graph embedding, phrases repeat a lot.
CREATE TABLE phrase_cache (
    encoder_id TEXT NOT NULL,
    phrase     TEXT NOT NULL,
    vector     BLOB NOT NULL,
    PRIMARY KEY (encoder_id, phrase)
) STRICT;

-- Captions from a vision model, keyed by image content, model and prompt.
CREATE TABLE caption_cache (
    image_sha256 TEXT NOT NULL,
    model        TEXT NOT NULL,
    prompt_hash  TEXT NOT NULL,
    caption      TEXT NOT NULL,
    created_at   INTEGER NOT NULL,
    PRIMARY KEY (image_sha256, model, prompt_hash)
) STRICT;

-- Background imports of traversal JSONL. `next_line` (0-based count of lines fully
-- processed) is committed with each batch of places, so a resumed job neither skips nor
-- repeats a line.
CREATE TABLE import_jobs (
    id          TEXT PRIMARY KEY NOT NULL,
    status      TEXT NOT NULL
                CHECK (status IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    traversal   TEXT,
    source_path TEXT NOT NULL,
    total       INTEGER,
    done        INTEGER NOT NULL DEFAULT 0,
    failed      INTEGER NOT NULL DEFAULT 0,
    next_line   INTEGER NOT NULL DEFAULT 0,
    created_at  INTEGER NOT NULL,
    started_at  INTEGER,
    finished_at INTEGER,
    error       TEXT
) STRICT;
CREATE INDEX import_jobs_status ON import_jobs (status, created_at);

-- Per-line failures of an import (`line` is 1-based, as an editor shows it).
CREATE TABLE import_errors (
    job_id  TEXT NOT NULL REFERENCES import_jobs (id) ON DELETE CASCADE,
    line    INTEGER NOT NULL,
    message TEXT NOT NULL,
    PRIMARY KEY (job_id, line)
) STRICT;

-- Answered queries and their ranked matches, kept so a match can be explained later.
CREATE TABLE queries (
    id               TEXT PRIMARY KEY NOT NULL,
    created_at       INTEGER NOT NULL,
    request_json     TEXT NOT NULL,
    query_graph_json TEXT NOT NULL
) STRICT;
CREATE INDEX queries_created_at ON queries (created_at);

-- `place_id` has no foreign key on purpose: an explanation outlives a deleted place.
CREATE TABLE matches (
    id               TEXT PRIMARY KEY NOT NULL,
    query_id         TEXT NOT NULL REFERENCES queries (id) ON DELETE CASCADE,
    place_id         INTEGER NOT NULL,
    rank             INTEGER NOT NULL,
    explanation_json TEXT NOT NULL,
    created_at       INTEGER NOT NULL
) STRICT;
CREATE INDEX matches_created_at ON matches (created_at);
-- Without it every cascaded delete of a query scans all matches.
CREATE INDEX matches_query_id ON matches (query_id);
