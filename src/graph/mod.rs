//! Scene graphs: the model, validation, normalisation, merging and statistics.

mod error;
pub mod merge;
mod model;
pub mod normalize;
pub mod stats;
pub mod tfidf;
mod validate;
pub mod vocabulary;

pub use error::GraphError;
pub use model::{Edge, Node, SceneGraph};
pub use normalize::{NormalizeOptions, normalize};
pub use validate::{GraphLimits, validate};
pub use vocabulary::Vocabulary;
