//! The search's learned models as JSON files (the re-ranker, the confidence): read, parse
//! and check in one place, each failure naming the file.

use std::path::Path;

use serde::de::DeserializeOwned;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum ModelFileError {
    #[error("cannot read the {what} {path}: {detail}")]
    Read {
        what: &'static str,
        path: String,
        detail: String,
    },
    #[error("the {what} {path} is invalid: {detail}")]
    Invalid {
        what: &'static str,
        path: String,
        detail: String,
    },
}

/// Reads `path` as a `T` (`what` names it in errors) and checks it with `validate`.
pub fn load<T: DeserializeOwned>(
    path: &Path,
    what: &'static str,
    validate: impl FnOnce(&T) -> Result<(), String>,
) -> Result<T, ModelFileError> {
    let shown = || path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| ModelFileError::Read {
        what,
        path: shown(),
        detail: e.to_string(),
    })?;
    let model: T = serde_json::from_str(&text).map_err(|e| ModelFileError::Invalid {
        what,
        path: shown(),
        detail: e.to_string(),
    })?;
    validate(&model).map_err(|detail| ModelFileError::Invalid {
        what,
        path: shown(),
        detail,
    })?;
    Ok(model)
}
