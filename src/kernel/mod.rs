//! Shortest-path graph kernel (Borgwardt & Kriegel 2005), GraKeL-compatible.
//!
//! The feature map of a graph counts, for every **ordered** pair of distinct nodes `(u, v)`
//! with a finite hop distance `d`, the feature `(label(u), label(v), d)` (labelled) or `d`
//! (unlabelled). The kernel is the dot product of two such count maps; the normalised kernel
//! is their cosine. A graph without any such pair has an empty map and similarity 0 (GraKeL
//! returns NaN there). This is exactly GraKeL's `ShortestPath` with unweighted edges (see
//! `REFERENCE.md` §1 and `tests/kernel_parity.rs`).
//!
//! Scene graphs are taken as undirected ([`KernelGraph::from_scene_graph`]); the core works
//! on any directed adjacency ([`KernelGraph::directed`]).
//!
//! - [`graph`]: the adjacency the kernel runs on.
//! - [`paths`]: BFS hop counts.
//! - [`key`]: stable 64-bit feature keys (FNV-1a, specified byte layout).
//! - [`feature_map`]: the sparse, sorted, L2-normalised feature map.
//! - [`similarity`]: pairwise and batch kernels.
//! - [`table`]: a query's weights as a probe table, for scoring many candidates.
//! - [`explain`]: human-readable shared features.

pub mod explain;
pub mod feature_map;
pub mod graph;
pub mod key;
pub mod paths;
pub mod similarity;
pub mod table;

pub use explain::{SharedFeature, shared_features};
pub use feature_map::SpFeatureMap;
pub use graph::KernelGraph;
pub use key::{labelled_key, unlabelled_key};
pub use similarity::{SpQuery, sp_kernel, sp_kernel_batch, sp_kernel_batch_into, sp_kernel_raw};
