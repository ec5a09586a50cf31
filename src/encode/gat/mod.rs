//! Graph Attention Network (GAT) encoder with edge features: scene graph → 1024-d place embedding.
//!
//! One model definition serves training and inference (candle, CPU). The layer is PyTorch
//! Geometric's `GATConv` with `edge_dim` set (see `/work/shared/REFERENCE.md` §2):
//!
//! * `x' = lin(x)` (no bias), per head `e_ij = LeakyReLU(a_src·x'_j + a_dst·x'_i + a_edge·lin_edge(e_ji))`,
//!   softmax over the incoming edges of `i` (max subtracted, `+1e-16` in the denominator),
//!   `out_i = Σ_j α_ij x'_j`, heads concatenated (hidden layers) or averaged (last layer, by
//!   default), plus bias.
//! * Self-loops are added inside every layer; a self-loop's edge attribute is the mean of the
//!   node's incoming edge attributes (0 if none). Self-loops present in the input are dropped first
//!   (as PyG's `remove_self_loops` + `add_self_loops`).
//! * Scene-graph edges are directed; with [`GatConfig::bidirectional`] (default) every edge is
//!   also used in the reverse direction with the same relation feature, so information flows both
//!   ways in small scene graphs.
//!
//! Model: `layers` GAT layers (ELU between them), global mean pool, `Linear → out_dim`, L2
//! normalisation. A graph without nodes embeds to the zero vector.
//!
//! Training: in-batch InfoNCE ([`info_nce`], paper eqs. 1–3), AdamW with a per-step cosine
//! schedule ([`Trainer`]), deterministic from a seed.
//!
//! Default size ([`GatConfig::default`]): 384 → 4×256 (concat, ELU) → 4×256 (mean) → 1024,
//! 2,498,816 parameters. Weight matrices are stored input-major (`[in, out]`, transposed with
//! respect to PyTorch) under PyG-like names (`conv0.lin.weight`, `conv0.att_src`, …, `proj.weight`).
//! Attention vectors are folded into the projections as block-diagonal matmuls; values and
//! gradients are those of PyG's formulation (checked against finite differences and a
//! hand-computed layer in `tests/gat.rs`).
//!
//! Speed: [`GatEncoder::inference`] snapshots the weights into [`GatInference`], an inference
//! path with the same math (tested equal to [`GatEncoder::forward`] within 1e-5) and 30% of the
//! multiply-adds (8 M instead of 27 M for a 16-node graph with 48 message edges), in a handful
//! of operations. `cargo bench --bench gat` (one core, shipped checkpoint, 2 shared cores)
//! measured per 16-node/24-edge graph, phrase vectors given: ≈0.55–0.95 ms from scene graph to
//! embedding (0.66–0.97 ms of CPU time), ≈0.4–0.6 ms each in a batch of 32; the training forward
//! ≈2.3–4.4 ms alone, ≈1.9–2.4 ms each batched (≈4× slower back to back). What remains is
//! mostly the first layer's node projection (`N × 384 × 1032` multiply-adds), which a
//! service keeps by phrase ([`FirstLayerCache`]), and streaming the last layer's 4 MB of
//! weights once per batch, which the service shares between queries waiting together.

mod batch;
mod config;
mod conv;
mod error;
mod features;
mod inference;
mod loss;
mod model;
mod packed;
pub mod pairs;
mod row_cache;
mod train;

pub use batch::GraphTensors;
pub use config::GatConfig;
pub use conv::{Adjacency, GatConv};
pub use error::GatError;
pub use features::{EncoderFeatures, FnFeatures, HashedBagOfWords, PhraseFeatures};
pub use inference::GatInference;
pub use loss::info_nce;
pub use model::{CheckpointConfig, GatEncoder, TrainingMeta};
pub use row_cache::FirstLayerCache;
pub use train::{TrainConfig, Trainer, cosine_lr};

/// Result type of the GAT encoder.
pub type Result<T, E = GatError> = std::result::Result<T, E>;
