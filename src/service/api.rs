//! Request and response bodies of the REST API (their field names are a fixed interface).

use serde::{Deserialize, Serialize};
use serde_json::Value;
use utoipa::{IntoParams, ToSchema};

use crate::geo::Location;
use crate::graph::SceneGraph;
use crate::graph::stats::GraphStats;
use crate::search::alpha::AlphaChoice;
use crate::search::confidence::AnswerConfidence;
use crate::search::rerank::RankBreakdown;
use crate::search::{
    Explanation, GeoEvidence, GeoPrior, PlaceMeta, Ranking, ScoreBreakdown, SearchMode,
};

/// One frame: exactly one of `image` (base64 or a `data:` URI), `image_url`, `description`
/// or `graph`.
#[derive(Debug, Clone, Default, Deserialize, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct FrameIn {
    /// Optional client frame id, kept as provenance in the merged graph.
    #[serde(default)]
    pub id: Option<String>,
    #[serde(default)]
    pub image: Option<String>,
    #[serde(default)]
    pub image_url: Option<String>,
    #[serde(default)]
    pub description: Option<String>,
    /// A scene graph `{nodes, edges}` (see openapi/scene-graph.schema.json).
    #[serde(default)]
    #[schema(value_type = Object)]
    pub graph: Option<Value>,
}

#[derive(Debug, Clone, Deserialize, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PlaceIn {
    pub frames: Vec<FrameIn>,
    #[schema(value_type = LocationSchema)]
    pub location: Location,
    /// Defaults to `"default"`.
    #[serde(default)]
    pub traversal: Option<String>,
    /// The client's key of the place, unique within its traversal.
    pub key: String,
}

/// `{lat, lon}` in degrees (WGS84).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct LocationSchema {
    pub lat: f64,
    pub lon: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct FrameOut {
    pub index: usize,
    /// `image`, `description` or `graph`.
    pub kind: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub image_sha256: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub description: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub captioner: Option<String>,
    pub parser: String,
    #[schema(value_type = Object)]
    pub graph: Value,
}

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct PlaceOut {
    pub id: i64,
    pub traversal: String,
    pub key: String,
    #[schema(value_type = LocationSchema)]
    pub location: Location,
    #[schema(value_type = Object)]
    pub graph: SceneGraph,
    #[schema(value_type = Object)]
    pub stats: GraphStats,
    pub frames: Vec<FrameOut>,
    pub created_at: i64,
    pub updated_at: i64,
    /// On upsert: `inserted`, `updated` or `unchanged`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub outcome: Option<String>,
}

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct PlaceSummaryOut {
    pub id: i64,
    pub traversal: String,
    pub key: String,
    #[schema(value_type = LocationSchema)]
    pub location: Location,
    pub nodes: i64,
    pub edges: i64,
    pub updated_at: i64,
}

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct PlacePageOut {
    pub places: Vec<PlaceSummaryOut>,
    /// Pass as `cursor` for the next page; absent on the last page.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub next_cursor: Option<i64>,
}

#[derive(Debug, Clone, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct PlaceListParams {
    pub traversal: Option<String>,
    /// `lat,lon`
    pub near: Option<String>,
    pub radius_m: Option<f64>,
    pub limit: Option<u32>,
    pub cursor: Option<i64>,
}

/// A query: `frames` (fleet) or `text` (operator), not both.
#[derive(Debug, Clone, Default, Deserialize, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct QueryIn {
    /// A vehicle's frames in capture order (its rig's positions), compared view by view with
    /// the places' frames; a single frame is taken as the first position's.
    #[serde(default)]
    pub frames: Option<Vec<FrameIn>>,
    /// An operator's description: no position, so no view-by-view evidence.
    #[serde(default)]
    pub text: Option<String>,
    /// Number of candidates (default 10, at most `search.max_k`).
    #[serde(default)]
    pub k: Option<usize>,
    /// `constant`, `threshold` or `logistic`; default from `search.alpha.strategy`.
    #[serde(default)]
    pub alpha_strategy: Option<String>,
    /// With the constant strategy: this α instead of `search.alpha.constant`.
    #[serde(default)]
    pub alpha: Option<f64>,
    /// `fast` or `exact`; default from `search.mode`.
    #[serde(default)]
    #[schema(value_type = Option<String>)]
    pub mode: Option<SearchMode>,
    /// `learned` (the first stage's candidates re-scored by the trained linear model over
    /// named evidence, its 10 best again with their node correspondences), `fusion` (the
    /// first stage alone) or `paper` (`α·cosine + (1−α)·kernel`, with `alpha_strategy` and
    /// `alpha`); default from `search.rerank.ranking`.
    #[serde(default)]
    pub ranking: Option<Ranking>,
    #[serde(default)]
    pub geo: Option<GeoPrior>,
    #[serde(default)]
    pub traversal: Option<String>,
    /// Below this confidence the answer says `"in_map": false` (candidates still listed);
    /// default `search.min_confidence`, 0 = never.
    #[serde(default)]
    pub min_confidence: Option<f64>,
}

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct MatchedNode {
    pub query_node: String,
    pub place_node: String,
    pub similarity: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct CandidateOut {
    pub place_id: i64,
    pub key: String,
    pub traversal: String,
    #[schema(value_type = LocationSchema)]
    pub location: Location,
    /// The ranking score: `ranking.final` (learned ranking) or `breakdown.final` (fusions),
    /// plus the geographic part, if any.
    pub score: f64,
    /// The calibrated probability that this candidate lies within
    /// `search.confidence_radius_m` of where the query was taken: the answer's `confidence`
    /// for the first, a model of its own for ranks 2 to 10, none past 10 or without a
    /// confidence model. Several candidates may be right at once (neighbouring places).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub confidence: Option<f64>,
    /// Cosine of the learned graph embeddings.
    pub semantic: f64,
    /// TF-IDF cosine of node phrases.
    pub lexical: f64,
    /// Normalised shortest-path kernel.
    pub structural: f64,
    pub alpha: f64,
    /// `GET /explain/{match_id}` explains this candidate.
    pub match_id: String,
    /// The first stage's fused score and its parts.
    #[schema(value_type = Object)]
    pub breakdown: ScoreBreakdown,
    /// The learned ranking's score as named parts (`weight · value` each), adding up to
    /// its `final`.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Object>)]
    pub ranking: Option<RankBreakdown>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub geo: Option<GeoEvidence>,
    /// The strongest node correspondences (query phrase ↔ place phrase).
    pub matched_nodes: Vec<MatchedNode>,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize, ToSchema)]
pub struct Timings {
    pub caption_ms: f64,
    pub parse_ms: f64,
    pub encode_ms: f64,
    pub search_ms: f64,
    pub explain_ms: f64,
    pub total_ms: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct QueryOut {
    pub query_id: String,
    /// The calibrated probability that the first candidate lies within
    /// `search.confidence_radius_m` of where the query was taken (absent without a
    /// confidence model).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub confidence: Option<f64>,
    /// `false` when `confidence` is below `min_confidence`: the place is likely not in the
    /// map (the candidates are still listed, for inspection).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub in_map: Option<bool>,
    /// The threshold applied.
    pub min_confidence: f64,
    /// Why the confidence is low, when `in_map` is false.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub abstention: Option<Vec<String>>,
    pub candidates: Vec<CandidateOut>,
    #[schema(value_type = Object)]
    pub query_graph: SceneGraph,
    #[schema(value_type = Object)]
    pub alpha: AlphaChoice,
    /// `exact` or `fast` (what the first stage actually did).
    pub mode: String,
    /// `learned`, `fusion` or `paper`.
    pub ranking: String,
    /// Places scored exactly by the first stage.
    pub scored: usize,
    pub timings: Timings,
}

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct ImportAccepted {
    pub job_id: String,
    pub status: String,
    /// Lines received.
    pub total: i64,
}

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct ImportLineError {
    pub line: i64,
    pub message: String,
}

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct ImportStatus {
    pub job_id: String,
    /// queued, running, succeeded, failed or cancelled.
    pub status: String,
    pub total: Option<i64>,
    pub done: i64,
    pub failed: i64,
    /// Lines per second since the job started.
    pub rate: Option<f64>,
    pub eta_s: Option<f64>,
    pub created_at: i64,
    pub started_at: Option<i64>,
    pub finished_at: Option<i64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// The server working on the job (`host:pid:random#claim`), or the last one that did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub worker: Option<String>,
    /// While the job is unfinished: when (unix ms) another server takes it over unless its
    /// worker renews its lease first.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lease_until: Option<i64>,
    /// The first per-line errors (see `errors_truncated`).
    pub errors: Vec<ImportLineError>,
    pub errors_truncated: bool,
}

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct Health {
    pub status: String,
}

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct FollowOut {
    /// The last change applied to the index.
    pub applied: i64,
    /// The newest change seen in the log.
    pub latest: i64,
    /// `latest − applied`: changes committed by any replica this one has not indexed yet.
    pub behind: i64,
}

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct Readiness {
    pub ready: bool,
    pub places: usize,
    /// The database: `sqlite` or `postgres`.
    pub store: String,
    /// This server's name (`host:pid:random`), as import jobs show their `worker`.
    pub replica: String,
    /// On PostgreSQL: how far this replica's index has followed the database's change log.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub follow: Option<FollowOut>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
}

#[derive(Debug, Clone, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct QueryParams {
    /// Wait (up to 5 s, then 503) until this replica's index holds every write committed to
    /// the database before the query, through any replica. Writes through the same server
    /// are queryable once acknowledged either way; on SQLite this never waits.
    pub consistent: Option<bool>,
}

#[derive(Debug, Clone, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ExplainParams {
    /// `json` (default), `dot` (Graphviz) or `svg` (a drawing laid out by the server).
    pub format: Option<String>,
}

/// What `GET /explain/{match_id}` returns; stored with the match.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct MatchExplanation {
    pub match_id: String,
    pub query_id: String,
    pub rank: usize,
    #[schema(value_type = Object)]
    pub place: PlaceMeta,
    #[schema(value_type = Object)]
    pub alpha: AlphaChoice,
    #[schema(value_type = Object)]
    pub explanation: Explanation,
    /// The learned ranking's score parts, when it ranked this match (its summary says so).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Object>)]
    pub ranking: Option<RankBreakdown>,
    /// The confidence of the answer this match was part of: the probability that its
    /// *first* candidate is right, whether it was in the map, and why not (absent without a
    /// confidence model, and for matches stored before there was one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Object>)]
    pub answer: Option<AnswerConfidence>,
    #[schema(value_type = Object)]
    pub query_graph: SceneGraph,
    #[schema(value_type = Object)]
    pub place_graph: SceneGraph,
}
