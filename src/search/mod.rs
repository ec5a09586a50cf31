//! Retrieval over scene graphs.
//!
//! - [`engine`]: the ranking engine (exact and fast modes) over embeddings, node-phrase terms
//!   and shortest-path feature maps;
//! - [`alpha`]: how α is chosen per query;
//! - [`explain`](mod@explain): why a place matched (node correspondences, agreeing relations, shared
//!   shortest-path features and the fused score breakdown);
//! - [`geo`]: the optional geographic prior.

pub mod alpha;
pub mod confidence;
pub mod config;
pub mod dense;
pub mod engine;
pub mod explain;
pub mod geo;
pub mod groups;
pub mod lexical;
pub mod model_file;
pub mod neighbours;
pub mod rerank;
pub mod sketch;
pub mod structural;
pub mod views;

pub use config::{Ranking, RerankConfig, SearchConfig, SearchMode};
pub use engine::{Engine, EngineError, EngineQuery, Hit, IndexedPlace, PlaceMeta, SearchFilter};
pub use explain::{
    Correspondence, EdgeMatch, EdgeRef, ExplainError, ExplainOptions, Explanation, NodeRef,
    ScoreBreakdown, explain, lexical_similarity,
};
pub use geo::{GeoEvidence, GeoMode, GeoPrior};
pub use views::ViewEvidence;
