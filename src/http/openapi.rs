//! The OpenAPI document (committed as `openapi/openapi.json`; a test fails when it is stale).

use utoipa::OpenApi;

use super::error::Problem;
use super::routes;
use crate::search::{GeoEvidence, GeoMode, GeoPrior};
use crate::service::api::MatchExplanation;
use crate::service::api::*;

#[derive(OpenApi)]
#[openapi(
    info(
        title = "Text2Graph VPR",
        description = "Explainable visual place recognition over text scene graphs. Errors are \
            problem JSON {type, title, status, detail}. With API keys configured, send \
            `Authorization: Bearer <key>` or `X-API-Key: <key>`: the read key for queries, \
            explanations and GETs, the admin key for writes."
    ),
    paths(
        routes::places::upsert, routes::places::get, routes::places::delete, routes::places::list,
        routes::queries::query, routes::queries::explain,
        routes::imports::create, routes::imports::status, routes::imports::cancel,
        routes::health::healthz, routes::health::readyz, routes::health::metrics,
    ),
    components(schemas(
        Problem, FrameIn, PlaceIn, LocationSchema, FrameOut, PlaceOut, PlaceSummaryOut,
        PlacePageOut, QueryIn, MatchedNode, CandidateOut, Timings, QueryOut, ImportAccepted,
        ImportLineError, ImportStatus, Health, Readiness, FollowOut, MatchExplanation, GeoPrior, GeoMode,
        GeoEvidence,
    )),
    tags(
        (name = "places", description = "The database of places"),
        (name = "queries", description = "Where is this? And why?"),
        (name = "imports", description = "Batch imports of traversals"),
        (name = "health", description = "Liveness, readiness, metrics"),
    )
)]
pub struct ApiDoc;

/// The spec as pretty JSON with a trailing newline (the committed file's form).
pub fn spec_json() -> String {
    ApiDoc::openapi()
        .to_pretty_json()
        .map(|s| s + "\n")
        .unwrap_or_default()
}
