//! The REST API: axum routes over [`Service`], with request ids, tracing, metrics, optional
//! API keys, body limits, a timeout and a panic guard.

pub mod auth;
pub mod error;
pub mod extract;
pub mod metrics;
pub mod openapi;
pub mod page;
pub mod routes;

use std::any::Any;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::extract::State;
use axum::http::{HeaderName, Request};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::TraceLayer;
use utoipa::OpenApi as _;
use utoipa_swagger_ui::SwaggerUi;

use crate::service::{Service, ServiceError};

const REQUEST_ID: HeaderName = HeaderName::from_static("x-request-id");

pub fn router(service: Arc<Service>) -> Router {
    metrics::install();
    let limits = &service.config.limits;
    let api = Router::new()
        .route(
            "/places",
            post(routes::places::upsert).get(routes::places::list),
        )
        .route(
            "/places/{id}",
            get(routes::places::get).delete(routes::places::delete),
        )
        .route("/queries", post(routes::queries::query))
        .route("/explain/{match_id}", get(routes::queries::explain))
        .route(
            "/imports",
            // Streamed to disk under limits.max_import_bytes, not buffered.
            post(routes::imports::create).layer(DefaultBodyLimit::disable()),
        )
        .route(
            "/imports/{id}",
            get(routes::imports::status).delete(routes::imports::cancel),
        )
        .route("/healthz", get(routes::health::healthz))
        .route("/readyz", get(routes::health::readyz))
        .route("/metrics", get(routes::health::metrics))
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(limits.max_body_bytes))
        .layer(axum::middleware::from_fn_with_state(
            service.clone(),
            auth::require_key,
        ))
        .layer(axum::middleware::from_fn(metrics::track))
        .with_state(service.clone());
    let timeout = Duration::from_millis(service.config.server.request_timeout_ms);
    Router::new()
        .merge(SwaggerUi::new("/docs").url("/openapi.json", openapi::ApiDoc::openapi()))
        .merge(page::routes(&service))
        .merge(api)
        .layer(CatchPanicLayer::custom(panic_response))
        .layer(axum::middleware::from_fn_with_state(timeout, time_limit))
        .layer(PropagateRequestIdLayer::new(REQUEST_ID))
        .layer(
            // 5xx are logged where they are made (`http::error`), with their cause; the trace
            // layer's own line for each is a warning, not a second error.
            TraceLayer::new_for_http()
                .on_failure(
                    tower_http::trace::DefaultOnFailure::new().level(tracing::Level::WARN),
                )
                .make_span_with(|request: &Request<_>| {
                let id = request
                    .headers()
                    .get(REQUEST_ID)
                    .and_then(|v| v.to_str().ok())
                    .unwrap_or("-");
                tracing::info_span!("request", method = %request.method(), path = %request.uri().path(), request_id = %id)
            }),
        )
        .layer(SetRequestIdLayer::new(REQUEST_ID, MakeRequestUuid))
}

async fn not_found() -> ServiceError {
    ServiceError::NotFound("no such route".into())
}

async fn method_not_allowed() -> ServiceError {
    ServiceError::MethodNotAllowed
}

/// Answers `server.request_timeout_ms` after a request started with problem JSON (503,
/// `/problems/timeout`, `Retry-After`), dropping the handler: work it queued on the CPU pool
/// is skipped if it has not started. Import uploads are exempt: they go at the client's
/// pace, under `limits.import_idle_timeout_ms` instead.
async fn time_limit(
    State(limit): State<Duration>,
    request: axum::extract::Request,
    next: Next,
) -> Response {
    if request.method() == axum::http::Method::POST && request.uri().path() == "/imports" {
        return next.run(request).await;
    }
    match tokio::time::timeout(limit, next.run(request)).await {
        Ok(response) => response,
        Err(_) => {
            tracing::warn!(timeout_ms = limit.as_millis() as u64, "request timed out");
            ServiceError::Timeout(limit).into_response()
        }
    }
}

fn panic_response(_: Box<dyn Any + Send + 'static>) -> Response {
    ServiceError::Internal("the request handler panicked; the service is still running".into())
        .into_response()
}

/// Serves until `shutdown` resolves, then stops accepting, lets in-flight requests finish
/// and parks running imports where they can resume.
pub async fn serve(
    service: Arc<Service>,
    listener: tokio::net::TcpListener,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let app = router(service.clone());
    let grace = Duration::from_millis(service.config.server.shutdown_grace_ms);
    let result = axum::serve(listener, app)
        .with_graceful_shutdown(shutdown)
        .await;
    let _ = tokio::time::timeout(grace, service.imports.shutdown()).await;
    let _ = tokio::time::timeout(grace, service.matches.flush()).await;
    service.store.close().await;
    result
}
