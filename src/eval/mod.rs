//! Recall@K evaluation of retrieval methods on a database/query split.

pub mod dataset;
pub mod geo;
pub mod methods;
pub mod recall;
pub mod served;
