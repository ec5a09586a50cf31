//! Configuration sections of the service: `[server]`, `[limits]`, `[models]`, `[auth]`,
//! `[parse]`, `[retention]` and `[ui]`.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServerConfig {
    /// Listen address (overridden by `t2g serve --addr`).
    pub addr: String,
    /// Directory of the SQLite database (`--data-dir`).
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
    /// Queries waiting for a CPU worker at most; past it, a query is answered 503
    /// `/problems/overloaded` with `Retry-After` at once. Writes and imports are never
    /// refused: they wait.
    pub max_queued: usize,
    /// A query that waited longer than this for a CPU worker is answered 503
    /// `/problems/overloaded` when its turn comes, instead of being run late; 0 = no bound.
    pub max_queue_wait_ms: u64,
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
            max_queued: 256,
            max_queue_wait_ms: 500,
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
    /// An import upload may take as long as it needs (it is outside
    /// `server.request_timeout_ms`), but is discarded (408) after this long without data.
    pub import_idle_timeout_ms: u64,
    /// Largest page of `GET /places`.
    pub max_page: u32,
    /// Fetching `image_url` frames: allowed at all, and how long to wait.
    pub allow_image_urls: bool,
    pub image_url_timeout_ms: u64,
    /// Internal hosts and ranges `image_url` frames may reach, which are refused otherwise
    /// (loopback, private, link-local, metadata…): `host`, `host:port`, `10.1.0.0/16`,
    /// `10.1.2.3:8080`, `[fd12::/16]:443` (see `src/fetch/allowlist.rs`).
    pub image_url_allowlist: Vec<String>,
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
            import_idle_timeout_ms: 30_000,
            max_page: 1000,
            allow_image_urls: true,
            image_url_timeout_ms: 10_000,
            image_url_allowlist: Vec::new(),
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
    /// The calibrated confidence (`confidence.json`, from `t2g train-confidence`); answers
    /// carry no `confidence` when it holds none.
    pub confidence_dir: PathBuf,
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
            confidence_dir: PathBuf::from("models/confidence"),
            phrase_cache_capacity: 200_000,
            gat_row_cache_capacity: 20_000,
        }
    }
}

/// API keys; with none set the API is open. Prefer the environment
/// (`T2G_AUTH__READ_KEY`, `T2G_AUTH__ADMIN_KEY`) to files.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AuthConfig {
    /// Needed for queries, explanations and every GET (the admin key works too); unset =
    /// reads are open.
    pub read_key: Option<ApiKey>,
    /// Needed for writes: places, imports. Once any key is set, writes need this one: with
    /// a read key alone the API is read-only.
    pub admin_key: Option<ApiKey>,
}

impl AuthConfig {
    /// The read key, if one is configured (an empty or blank one, as `T2G_AUTH__READ_KEY=`
    /// in a compose file gives, is none).
    pub fn read(&self) -> Option<&ApiKey> {
        self.read_key.as_ref().filter(|k| !k.expose().is_empty())
    }

    /// The admin key, if one is configured.
    pub fn admin(&self) -> Option<&ApiKey> {
        self.admin_key.as_ref().filter(|k| !k.expose().is_empty())
    }
}

/// An API key: compared in constant time, with surrounding white space ignored, and
/// redacted in `Debug` (so in logs and panics). It serialises as itself, since the
/// configuration layers merge through serde.
#[derive(Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct ApiKey(String);

impl ApiKey {
    pub fn new(key: impl Into<String>) -> Self {
        Self(key.into())
    }

    /// The key as compared: trimmed.
    pub fn expose(&self) -> &str {
        self.0.trim()
    }

    /// Whether `presented` is this key, in time independent of where they differ.
    pub fn matches(&self, presented: &str) -> bool {
        use subtle::ConstantTimeEq as _;
        self.expose()
            .as_bytes()
            .ct_eq(presented.trim().as_bytes())
            .into()
    }
}

impl std::fmt::Debug for ApiKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ApiKey(<redacted>)")
    }
}

impl From<&str> for ApiKey {
    fn from(key: &str) -> Self {
        Self::new(key)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_trimmed_compared_whole_and_never_printed() {
        let key = ApiKey::new("  s3cret\n");
        assert!(key.matches("s3cret"));
        assert!(key.matches(" s3cret "));
        assert!(!key.matches("s3cre"));
        assert!(!key.matches("s3cret2"));
        assert!(!key.matches(""));
        let auth = AuthConfig {
            read_key: Some(key),
            admin_key: Some(ApiKey::new("   ")),
        };
        let shown = format!("{auth:?} {:#?}", auth);
        assert!(!shown.contains("s3cret"), "{shown}");
        assert!(auth.read().is_some());
        assert!(auth.admin().is_none(), "a blank key is no key");
    }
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

/// The browser page served at `/`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UiConfig {
    /// Serve the page at `/` and its assets under `/ui/`.
    pub enabled: bool,
    /// Map tiles for online deployments, as `https://host/{z}/{x}/{y}.png` (Web Mercator).
    /// Unset = the map draws no tiles, only the places to scale. The tile server's origin
    /// is the one foreign origin the page's Content-Security-Policy then allows.
    pub tile_url: Option<String>,
    /// Credit shown under the map when tiles are drawn (most tile servers require one).
    pub tile_attribution: Option<String>,
}

impl Default for UiConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            tile_url: None,
            tile_attribution: None,
        }
    }
}

impl UiConfig {
    /// The tile server's origin (`https://host[:port]`), once `tile_url` is checked.
    pub fn tile_origin(&self) -> Result<Option<String>, String> {
        let Some(url) = self.tile_url.as_deref().filter(|u| !u.trim().is_empty()) else {
            return Ok(None);
        };
        let parsed = reqwest::Url::parse(url)
            .map_err(|e| format!("ui.tile_url: not a URL ({e}): {url:?}"))?;
        if !matches!(parsed.scheme(), "https" | "http") {
            return Err(format!("ui.tile_url: must be http(s), got {url:?}"));
        }
        for part in ["{z}", "{x}", "{y}"] {
            if !url.contains(part) {
                return Err(format!("ui.tile_url: needs {part}, got {url:?}"));
            }
        }
        let host = parsed
            .host_str()
            .ok_or_else(|| format!("ui.tile_url: no host in {url:?}"))?;
        Ok(Some(match parsed.port() {
            Some(port) => format!("{}://{host}:{port}", parsed.scheme()),
            None => format!("{}://{host}", parsed.scheme()),
        }))
    }
}
