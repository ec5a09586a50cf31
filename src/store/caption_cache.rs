//! Cached image captions: a vision-model call is the slowest and costliest step of an image
//! query, and the same image (by content) with the same model and prompt gives the same text.

use super::{Store, StoreError, dispatch};

/// The captioner's key type: (image sha256, model, prompt hash).
pub use crate::caption::CaptionKey;

impl Store {
    pub async fn get_caption(&self, key: &CaptionKey) -> Result<Option<String>, StoreError> {
        dispatch!(self, get_caption(key))
    }

    /// Stores a caption, replacing an older one for the same key (the latest answer wins).
    pub async fn put_caption(&self, key: &CaptionKey, caption: &str) -> Result<(), StoreError> {
        dispatch!(self, put_caption(key, caption))
    }
}
