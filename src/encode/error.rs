//! Errors of the phrase encoders.

use std::path::PathBuf;

/// What went wrong loading or running a phrase encoder.
///
/// Every file problem is reported at load time ([`crate::encode::OnnxPhraseEncoder::load`]),
/// never as a panic in the middle of a request.
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    /// A required file (model, tokenizer, ONNX Runtime library) is not there.
    #[error("{what} not found at {}: run scripts/setup-models.sh to install the encoder", path.display())]
    MissingFile { what: &'static str, path: PathBuf },

    /// The ONNX Runtime shared library could not be loaded or initialised.
    #[error("cannot load the ONNX Runtime library {}: {reason} (run scripts/setup-models.sh, or set ORT_DYLIB_PATH to a libonnxruntime.so of version >= 1.22)", path.display())]
    Runtime { path: PathBuf, reason: String },

    /// The model file exists but ONNX Runtime cannot build a session from it.
    #[error("cannot load the ONNX model {}: {reason} (corrupt or not a sentence-encoder model? re-run scripts/setup-models.sh --force)", path.display())]
    Model { path: PathBuf, reason: String },

    /// The tokenizer file exists but cannot be parsed or configured.
    #[error("cannot load the tokenizer {}: {reason} (re-run scripts/setup-models.sh --force)", path.display())]
    Tokenizer { path: PathBuf, reason: String },

    /// `manifest.json` exists but cannot be read.
    #[error("invalid encoder manifest {}: {reason}", path.display())]
    Manifest { path: PathBuf, reason: String },

    /// The model's output does not have the expected embedding dimension.
    #[error("encoder {model} produces {actual}-d vectors, expected {expected}-d")]
    DimensionMismatch {
        model: PathBuf,
        expected: usize,
        actual: usize,
    },

    /// Tokenising a phrase failed.
    #[error("tokenisation failed: {0}")]
    Tokenize(String),

    /// ONNX Runtime failed while running the model.
    #[error("inference failed: {0}")]
    Inference(String),

    /// The model's output was not what a sentence encoder returns.
    #[error("unexpected model output: {0}")]
    Output(String),
}
