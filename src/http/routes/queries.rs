//! `POST /queries` and `GET /explain/{match_id}`.

use std::sync::Arc;

use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};

use crate::http::error::Problem;
use crate::http::extract::{Json, Path, Query};
use crate::service::api::MatchExplanation;
use crate::service::api::{ExplainParams, QueryIn, QueryOut, QueryParams};
use crate::service::{Service, ServiceError};

/// How long `consistent=true` waits for the index to catch up with the database.
const CONSISTENT_WAIT: std::time::Duration = std::time::Duration::from_secs(5);

/// Where is this? Frames (fleet) or free text (operator) → ranked places.
#[utoipa::path(post, path = "/queries", tag = "queries", request_body = QueryIn,
    params(QueryParams),
    responses((status = 200, body = QueryOut), (status = 400, body = Problem),
        (status = 413, body = Problem), (status = 415, body = Problem),
        (status = 422, body = Problem), (status = 503, body = Problem)))]
pub async fn query(
    State(service): State<Arc<Service>>,
    Query(params): Query<QueryParams>,
    Json(input): Json<QueryIn>,
) -> Result<axum::Json<QueryOut>, ServiceError> {
    if params.consistent == Some(true) {
        service.wait_consistent(CONSISTENT_WAIT).await?;
    }
    Ok(axum::Json(service.query(input).await?))
}

/// Why a place matched: correspondences, agreeing relations, unmatched objects, shared
/// shortest-path features and the score decomposition; `?format=dot` for Graphviz,
/// `?format=svg` for a drawing laid out by the server.
#[utoipa::path(get, path = "/explain/{match_id}", tag = "queries",
    params(("match_id" = String, Path, description = "From a query candidate"), ExplainParams),
    responses((status = 200, body = MatchExplanation),
        (status = 200, description = "Graphviz DOT", content_type = "text/vnd.graphviz", body = String),
        (status = 200, description = "SVG drawing", content_type = "image/svg+xml", body = String),
        (status = 404, body = Problem), (status = 422, body = Problem)))]
pub async fn explain(
    State(service): State<Arc<Service>>,
    Path(match_id): Path<String>,
    Query(params): Query<ExplainParams>,
) -> Result<Response, ServiceError> {
    if params.format.as_deref() == Some("svg") {
        let svg = service.explanation_svg(&match_id).await?;
        return Ok((
            [(header::CONTENT_TYPE, "image/svg+xml; charset=utf-8")],
            svg,
        )
            .into_response());
    }
    let stored = service.explanation(&match_id).await?;
    match params.format.as_deref() {
        None | Some("json") => Ok(axum::Json(stored).into_response()),
        Some("dot") => {
            let dot = stored
                .explanation
                .to_dot(&stored.query_graph, &stored.place_graph);
            Ok((
                [(header::CONTENT_TYPE, "text/vnd.graphviz; charset=utf-8")],
                dot,
            )
                .into_response())
        }
        Some(other) => Err(ServiceError::Invalid(format!(
            "format: expected json, dot or svg, got {other:?}"
        ))),
    }
}
