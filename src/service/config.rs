//! Configuration sections of the service: `[server]`, `[limits]`, `[models]`, `[auth]`,
//! `[parse]` and `[retention]`.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServerConfig {
    /// Listen address (overridden by `t2g serve --addr`).
    pub addr: String,
    /// Directory of the SQLite database and spooled imports (`--data-dir`).
    pub data_dir: PathBuf,
    /// Requests running longer than this are answered 503.
    pub request_timeout_ms: u64,
    /// Log as JSON lines instead of human-readable text.
    pub json_logs: bool,
    /// Time given to in-flight requests after SIGTERM/SIGINT.
    pub shutdown_grace_ms: u64,
    /// Threads of the CPU pool (GAT forwards, search, matched nodes, explanations); 0 =
    /// number of cores.
    pub cpu_workers: usize,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            addr: "127.0.0.1:8080".into(),
            data_dir: PathBuf::from("data"),
            request_timeout_ms: 30_000,
            json_logs: false,
            shutdown_grace_ms: 10_000,
            cpu_workers: 0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LimitsConfig {
    /// Largest request body, except imports.
    pub max_body_bytes: usize,
    /// Most frames in one place or query.
    pub max_frames: usize,
    /// Largest decoded image.
    pub max_image_bytes: usize,
    /// Longest operator text query (descriptions are limited by `graph.max_text_bytes`).
    pub max_query_text_bytes: usize,
    /// Largest import upload.
    pub max_import_bytes: u64,
    /// Longest line of an import.
    pub max_import_line_bytes: usize,
    /// Largest page of `GET /places`.
    pub max_page: u32,
    /// Fetching `image_url` frames: allowed at all, and how long to wait.
    pub allow_image_urls: bool,
    pub image_url_timeout_ms: u64,
}

impl Default for LimitsConfig {
    fn default() -> Self {
        Self {
            max_body_bytes: 32 * 1024 * 1024,
            max_frames: 64,
            max_image_bytes: 8 * 1024 * 1024,
            max_query_text_bytes: 8 * 1024,
            max_import_bytes: 4 * 1024 * 1024 * 1024,
            max_import_line_bytes: 4 * 1024 * 1024,
            max_page: 1000,
            allow_image_urls: true,
            image_url_timeout_ms: 10_000,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelsConfig {
    /// Phrase encoder: model.onnx, tokenizer.json (scripts/setup-models.sh).
    pub encoder_dir: PathBuf,
    /// ONNX Runtime shared library; unset = `$ORT_DYLIB_PATH`, else inside `encoder_dir`.
    pub ort_dylib: Option<PathBuf>,
    /// Intra-op threads of the phrase encoder (1: requests already run in parallel).
    pub encoder_threads: usize,
    /// Sessions of the phrase encoder, so that requests encoding new phrases at once do not
    /// queue for one (each holds ~90 MB of weights); 0 = one per core.
    pub encoder_sessions: usize,
    /// The trained GAT checkpoint.
    pub gat_dir: PathBuf,
    /// The learned re-ranker (`ranker.json`, from `t2g train-ranker`).
    pub ranker_dir: PathBuf,
    /// Phrases kept in memory (each 384 floats); all are also kept in SQLite.
    pub phrase_cache_capacity: usize,
    /// Phrases whose GAT first-layer row is kept in memory (each 1032 floats, ~4 KB): most of
    /// a query's GAT work otherwise; 0 computes every row.
    pub gat_row_cache_capacity: usize,
}

impl Default for ModelsConfig {
    fn default() -> Self {
        Self {
            encoder_dir: PathBuf::from(crate::encode::DEFAULT_MODELS_DIR),
            ort_dylib: None,
            encoder_threads: 1,
            encoder_sessions: 0,
            gat_dir: PathBuf::from("models/gat"),
            ranker_dir: PathBuf::from("models/ranker"),
            phrase_cache_capacity: 200_000,
            gat_row_cache_capacity: 20_000,
        }
    }
}

/// API keys; unset keys disable that check. Prefer the environment
/// (`T2G_AUTH__READ_KEY`, `T2G_AUTH__ADMIN_KEY`) to files.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AuthConfig {
    /// Needed for queries, explanations and every GET (the admin key works too).
    pub read_key: Option<String>,
    /// Needed for writes: places, imports.
    pub admin_key: Option<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ParserBackend {
    /// The offline rule-based parser.
    #[default]
    Rules,
    /// The OpenAI-compatible LLM of `[llm]`, with the rule parser as fallback when it fails.
    Llm,
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ParseConfig {
    pub backend: ParserBackend,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RetentionConfig {
    /// Queries and their matches (explanations) are kept this long.
    pub matches_hours: f64,
    /// How often expired matches are deleted.
    pub prune_interval_s: u64,
}

impl Default for RetentionConfig {
    fn default() -> Self {
        Self {
            matches_hours: 24.0,
            prune_interval_s: 300,
        }
    }
}
