//! The browser page: `GET /` and its assets under `/ui/`, embedded in the binary so that it
//! works offline. Open without a key, as `/docs` is: the page asks for one and sends it with
//! each API call. A Content-Security-Policy forbids every foreign origin (the configured
//! tile server aside), inline scripts and inline styles.

use std::sync::Arc;

use axum::Router;
use axum::extract::State;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use serde::Serialize;

use crate::service::Service;

struct Asset {
    body: &'static [u8],
    content_type: &'static str,
    /// Its ETag, hashed once, on first use.
    etag: std::sync::OnceLock<String>,
}

impl Asset {
    fn etag(&self) -> &str {
        self.etag.get_or_init(|| etag(self.body))
    }
}

static INDEX: Asset = Asset {
    body: include_bytes!("ui/index.html"),
    content_type: "text/html; charset=utf-8",
    etag: std::sync::OnceLock::new(),
};
static SCRIPT: Asset = Asset {
    body: include_bytes!("ui/app.js"),
    content_type: "text/javascript; charset=utf-8",
    etag: std::sync::OnceLock::new(),
};
static STYLE: Asset = Asset {
    body: include_bytes!("ui/app.css"),
    content_type: "text/css; charset=utf-8",
    etag: std::sync::OnceLock::new(),
};
static ICON: Asset = Asset {
    body: include_bytes!("ui/favicon.svg"),
    content_type: "image/svg+xml",
    etag: std::sync::OnceLock::new(),
};

/// What the page needs to know about this server (`GET /ui/config.json`).
#[derive(Debug, Serialize)]
struct PageConfig {
    version: &'static str,
    keys: KeysOn,
    /// Whether image frames can be captioned (a VLM is configured).
    vlm: bool,
    tile_url: Option<String>,
    tile_attribution: Option<String>,
    max_k: usize,
    default_k: usize,
    max_frames: usize,
    max_query_text_bytes: usize,
    max_import_bytes: u64,
    alpha_strategies: [&'static str; 3],
    rankings: [&'static str; 3],
}

#[derive(Debug, Serialize)]
struct KeysOn {
    read: bool,
    admin: bool,
}

/// Headers of every page response: the CSP (which also bars framing), no sniffing, no
/// referrer, and revalidation with the build's ETag.
struct PageHeaders {
    csp: HeaderValue,
}

impl PageHeaders {
    fn new(tile_origin: Option<&str>) -> Self {
        let img = match tile_origin {
            Some(origin) => format!("'self' data: blob: {origin}"),
            None => "'self' data: blob:".to_owned(),
        };
        let csp = format!(
            "default-src 'none'; script-src 'self'; style-src 'self'; img-src {img}; \
             connect-src 'self'; font-src 'self'; manifest-src 'self'; \
             frame-ancestors 'none'; base-uri 'none'; form-action 'self'"
        );
        Self {
            // The origin comes from a URL the config check parsed; a header-unsafe one
            // falls back to no tiles rather than failing start-up.
            csp: HeaderValue::from_str(&csp).unwrap_or_else(|_| {
                HeaderValue::from_static(
                    "default-src 'none'; script-src 'self'; style-src 'self'; \
                     img-src 'self' data: blob:; connect-src 'self'; frame-ancestors 'none'; \
                     base-uri 'none'; form-action 'self'",
                )
            }),
        }
    }

    fn apply(&self, headers: &mut HeaderMap) {
        headers.insert(header::CONTENT_SECURITY_POLICY, self.csp.clone());
        headers.insert(
            header::X_CONTENT_TYPE_OPTIONS,
            HeaderValue::from_static("nosniff"),
        );
        headers.insert(
            header::REFERRER_POLICY,
            HeaderValue::from_static("no-referrer"),
        );
        headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    }
}

struct PageState {
    headers: PageHeaders,
    config: PageConfig,
}

/// The page's routes; empty when `ui.enabled` is off.
pub fn routes(service: &Arc<Service>) -> Router {
    let config = &service.config;
    if !config.ui.enabled {
        return Router::new();
    }
    let tile_origin = config.ui.tile_origin().ok().flatten();
    let state = Arc::new(PageState {
        headers: PageHeaders::new(tile_origin.as_deref()),
        config: PageConfig {
            version: env!("CARGO_PKG_VERSION"),
            keys: KeysOn {
                read: config.auth.read().is_some(),
                admin: config.auth.admin().is_some(),
            },
            vlm: service.captioner.is_some(),
            tile_url: tile_origin.and(config.ui.tile_url.clone()),
            tile_attribution: config.ui.tile_attribution.clone(),
            max_k: config.search.max_k,
            default_k: crate::service::query::DEFAULT_K.min(config.search.max_k),
            max_frames: config.limits.max_frames,
            max_query_text_bytes: config.limits.max_query_text_bytes,
            max_import_bytes: config.limits.max_import_bytes,
            alpha_strategies: ["constant", "threshold", "logistic"],
            rankings: ["learned", "fusion", "paper"],
        },
    });
    Router::new()
        .route("/", get(index))
        .route("/ui/app.js", get(script))
        .route("/ui/app.css", get(style))
        .route("/ui/favicon.svg", get(icon))
        .route("/favicon.ico", get(icon))
        .route("/ui/config.json", get(page_config))
        .with_state(state)
}

/// A weak validator of an embedded asset: it changes with each build that changes it.
fn etag(body: &[u8]) -> String {
    use std::hash::{Hash as _, Hasher as _};
    let mut hasher = std::collections::hash_map::DefaultHasher::new();
    body.hash(&mut hasher);
    format!("W/\"{:016x}\"", hasher.finish())
}

async fn index(State(state): State<Arc<PageState>>, headers: HeaderMap) -> Response {
    asset(&state, &headers, &INDEX)
}

async fn script(State(state): State<Arc<PageState>>, headers: HeaderMap) -> Response {
    asset(&state, &headers, &SCRIPT)
}

async fn style(State(state): State<Arc<PageState>>, headers: HeaderMap) -> Response {
    asset(&state, &headers, &STYLE)
}

async fn icon(State(state): State<Arc<PageState>>, headers: HeaderMap) -> Response {
    asset(&state, &headers, &ICON)
}

fn asset(state: &PageState, request_headers: &HeaderMap, asset: &Asset) -> Response {
    let tag = asset.etag();
    let fresh = request_headers
        .get(header::IF_NONE_MATCH)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.split(',').any(|t| t.trim() == tag));
    let mut response = if fresh {
        StatusCode::NOT_MODIFIED.into_response()
    } else {
        ([(header::CONTENT_TYPE, asset.content_type)], asset.body).into_response()
    };
    let headers = response.headers_mut();
    state.headers.apply(headers);
    if let Ok(tag) = HeaderValue::from_str(tag) {
        headers.insert(header::ETAG, tag);
    }
    response
}

async fn page_config(State(state): State<Arc<PageState>>) -> Response {
    let mut response = axum::Json(&state.config).into_response();
    state.headers.apply(response.headers_mut());
    response
}
