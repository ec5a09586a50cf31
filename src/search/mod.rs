//! Retrieval-side utilities over scene graphs.
//!
//! - [`explain`]: why a place matched a query (node correspondences, agreeing relations,
//!   shared shortest-path features and the fused score breakdown).

pub mod alpha;
pub mod explain;

pub use explain::{
    Correspondence, EdgeMatch, EdgeRef, ExplainError, ExplainOptions, Explanation, NodeRef,
    ScoreBreakdown, explain, lexical_similarity,
};
