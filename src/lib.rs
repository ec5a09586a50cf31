//! Text2Graph VPR: explainable visual place recognition over text scene graphs.

pub mod caption;
pub mod cli;
pub mod config;
pub mod encode;
pub mod eval;
pub mod fetch;
pub mod geo;
pub mod graph;
pub mod http;
pub mod kernel;
pub mod parse;
pub mod place;
pub mod search;
pub mod service;
pub mod simd;
pub mod store;
pub mod train;
pub mod traversal;
