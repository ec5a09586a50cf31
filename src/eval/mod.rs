//! Recall@K evaluation of retrieval methods on a database/query split.
//!
//! - [`output`]: what an evaluation produces (rows, checks, timings, graph statistics);
//! - [`report`] and [`plots`]: the Markdown report and its figures, written from an output;
//! - [`timing`]: per-query latency of building, encoding and searching;
//! - [`served`]: rankings through the service's ranking engine and shipped configuration.

pub mod confidence;
pub mod coverage;
pub mod dataset;
pub mod manifest;
pub mod methods;
pub mod output;
pub mod plots;
pub mod recall;
pub mod report;
pub mod served;
pub mod timing;
