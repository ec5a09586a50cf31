//! Phrase encoder: scene-graph node phrases ("red metal mailbox") and edge phrases ("left of")
//! → vectors, with the sentence encoder all-MiniLM-L6-v2 (384-d, mean pooled, L2-normalised as
//! sentence-transformers does).
//!
//! - [`PhraseEncoder`]: the trait every encoder implements.
//! - [`OnnxPhraseEncoder`]: the model through ONNX Runtime; files from `scripts/setup-models.sh`.
//! - [`CachedEncoder`]: an LRU cache in front of any encoder, with hit/miss counters.

mod cache;
mod error;
pub mod gat;
mod onnx;
mod phrase;

pub use cache::{CacheStats, CachedEncoder};
pub use error::EncodeError;
pub use onnx::{
    DEFAULT_DISABLED_OPTIMIZERS, DEFAULT_ENCODER_ID, DEFAULT_MODELS_DIR, DEFAULT_ORT_LIBRARY,
    MINILM_DIM, ORT_DYLIB_ENV, OnnxOptions, OnnxPhraseEncoder, REFERENCE_ENCODER_ID,
};
pub use phrase::PhraseEncoder;

/// Cosine similarity of two vectors (0 when either is all zeros).
pub fn cosine(a: &[f32], b: &[f32]) -> f32 {
    let (mut dot, mut na, mut nb) = (0f32, 0f32, 0f32);
    for (x, y) in a.iter().zip(b) {
        dot += x * y;
        na += x * x;
        nb += y * y;
    }
    if na == 0.0 || nb == 0.0 {
        0.0
    } else {
        dot / (na.sqrt() * nb.sqrt())
    }
}
