//! `/imports`: batch upload of a traversal JSONL as a background job.

use std::sync::Arc;

use axum::body::Body;
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode, header};
use serde::Deserialize;
use utoipa::IntoParams;

use crate::http::error::Problem;
use crate::http::extract::{Path, Query};
use crate::service::api::{ImportAccepted, ImportStatus};
use crate::service::{Service, ServiceError};

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ImportParams {
    /// Traversal of lines that name none (default `"default"`).
    pub traversal: Option<String>,
}

const NDJSON: [&str; 3] = [
    "application/x-ndjson",
    "application/jsonl",
    "application/x-jsonlines",
];

/// Upload a traversal (one place per line, streamed); returns the job to poll.
#[utoipa::path(post, path = "/imports", tag = "imports", params(ImportParams),
    request_body(content = String, content_type = "application/x-ndjson",
        description = "Traversal JSONL: {place, traversal?, location: {lat, lon}, frames: [...]} per line"),
    responses((status = 202, body = ImportAccepted), (status = 413, body = Problem),
        (status = 415, body = Problem), (status = 422, body = Problem)))]
pub async fn create(
    State(service): State<Arc<Service>>,
    Query(params): Query<ImportParams>,
    headers: HeaderMap,
    body: Body,
) -> Result<(StatusCode, axum::Json<ImportAccepted>), ServiceError> {
    let content_type = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .map(|v| {
            v.split(';')
                .next()
                .unwrap_or("")
                .trim()
                .to_ascii_lowercase()
        });
    match content_type.as_deref() {
        Some(t) if NDJSON.contains(&t) => {}
        other => {
            return Err(ServiceError::UnsupportedMediaType(format!(
                "imports take Content-Type: application/x-ndjson, not {}",
                other.unwrap_or("none")
            )));
        }
    }
    let accepted = service
        .start_import(params.traversal, body.into_data_stream())
        .await?;
    Ok((StatusCode::ACCEPTED, axum::Json(accepted)))
}

#[utoipa::path(get, path = "/imports/{id}", tag = "imports",
    params(("id" = String, Path, description = "Job id")),
    responses((status = 200, body = ImportStatus), (status = 404, body = Problem)))]
pub async fn status(
    State(service): State<Arc<Service>>,
    Path(id): Path<String>,
) -> Result<axum::Json<ImportStatus>, ServiceError> {
    Ok(axum::Json(service.import_status(&id).await?))
}

/// Cancel a queued or running import (places already imported stay).
#[utoipa::path(delete, path = "/imports/{id}", tag = "imports",
    params(("id" = String, Path, description = "Job id")),
    responses((status = 200, body = ImportStatus), (status = 404, body = Problem),
        (status = 409, body = Problem)))]
pub async fn cancel(
    State(service): State<Arc<Service>>,
    Path(id): Path<String>,
) -> Result<axum::Json<ImportStatus>, ServiceError> {
    Ok(axum::Json(service.cancel_import(&id).await?))
}
