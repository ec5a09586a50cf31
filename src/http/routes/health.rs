//! Liveness, readiness and Prometheus metrics.

use std::sync::Arc;

use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::IntoResponse;

use crate::service::Service;
use crate::service::api::{Health, Readiness};

#[utoipa::path(get, path = "/healthz", tag = "health",
    responses((status = 200, body = Health)))]
pub async fn healthz() -> axum::Json<Health> {
    axum::Json(Health {
        status: "ok".into(),
    })
}

/// 200 once the models are loaded and the index is rebuilt; 503 before.
#[utoipa::path(get, path = "/readyz", tag = "health",
    responses((status = 200, body = Readiness), (status = 503, body = Readiness)))]
pub async fn readyz(State(service): State<Arc<Service>>) -> impl IntoResponse {
    let places = service.loaded().map_or(0, |l| l.index_len());
    let ready = service.is_ready();
    let status = if ready {
        StatusCode::OK
    } else {
        StatusCode::SERVICE_UNAVAILABLE
    };
    let detail = match (ready, service.load_error()) {
        (true, _) => None,
        (false, Some(e)) => Some(format!("start-up failed: {e}")),
        (false, None) => Some("loading models and index".into()),
    };
    (
        status,
        axum::Json(Readiness {
            ready,
            places,
            store: service.store.backend_name().to_owned(),
            replica: service.imports.replica().to_owned(),
            follow: service.store.is_shared().then(|| {
                use std::sync::atomic::Ordering::Relaxed;
                crate::service::api::FollowOut {
                    applied: service.follow.applied.load(Relaxed),
                    latest: service.follow.latest.load(Relaxed),
                    behind: service.follow.behind(),
                }
            }),
            detail,
        }),
    )
}

#[utoipa::path(get, path = "/metrics", tag = "health",
    responses((status = 200, description = "Prometheus text format", body = String)))]
pub async fn metrics(State(service): State<Arc<Service>>) -> impl IntoResponse {
    crate::http::metrics::refresh_gauges(&service);
    (
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        crate::http::metrics::render(),
    )
}
