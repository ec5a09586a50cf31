use thiserror::Error;

/// Everything that can be wrong with a scene graph or the data that shapes one.
/// Each variant names the offending element so a client can fix its input.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum GraphError {
    #[error("edge {index} ({source_id} -> {target_id}) refers to unknown node id {missing:?}")]
    DanglingEdge {
        index: usize,
        source_id: String,
        target_id: String,
        missing: String,
    },
    #[error("node id {id:?} is used by more than one node (nodes {first} and {second})")]
    DuplicateNodeId {
        id: String,
        first: usize,
        second: usize,
    },
    #[error("node {index} (id {id:?}) has an empty label")]
    EmptyLabel { index: usize, id: String },
    #[error("node {index} has an empty id")]
    EmptyId { index: usize },
    #[error("edge {index} has an empty relation")]
    EmptyRelation { index: usize },
    #[error("edge {index} is a self-loop on node {id:?}")]
    SelfLoop { index: usize, id: String },
    #[error("graph has {actual} nodes, more than the limit of {limit}")]
    TooManyNodes { actual: usize, limit: usize },
    #[error("graph has {actual} edges, more than the limit of {limit}")]
    TooManyEdges { actual: usize, limit: usize },
    #[error(
        "node {index} (id {id:?}) has a {actual}-character {field}, longer than the limit of {limit}"
    )]
    TooLong {
        index: usize,
        id: String,
        field: &'static str,
        actual: usize,
        limit: usize,
    },
    #[error("node {index} (id {id:?}) has {actual} attributes, more than the limit of {limit}")]
    TooManyAttributes {
        index: usize,
        id: String,
        actual: usize,
        limit: usize,
    },
    #[error("invalid vocabulary: {0}")]
    Vocabulary(String),
}
