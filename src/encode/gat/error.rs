//! Errors of the GAT encoder.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum GatError {
    #[error("invalid GAT configuration: {0}")]
    InvalidConfig(String),
    #[error(
        "phrase-encoder mismatch: the GAT model expects phrase features from `{expected}` but got `{found}`; \
         node/edge features must come from the encoder the model was trained with"
    )]
    EncoderMismatch { expected: String, found: String },
    #[error("dimension mismatch for {what}: expected {expected}, got {found}")]
    DimMismatch {
        what: String,
        expected: usize,
        found: usize,
    },
    #[error("invalid input: {0}")]
    InvalidInput(String),
    #[error("checkpoint {}: {message}", path.display())]
    Checkpoint { path: PathBuf, message: String },
    #[error("phrase features failed: {0:#}")]
    Features(anyhow::Error),
    #[error("tensor error: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("I/O error: {0}")]
    Io(#[from] std::io::Error),
    #[error("JSON error: {0}")]
    Json(#[from] serde_json::Error),
}
