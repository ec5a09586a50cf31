//! Cached image captions: a vision-model call is the slowest and costliest step of an image
//! query, and the same image (by content) with the same model and prompt gives the same text.

use super::{Store, StoreError, now_ms};

/// The captioner's key type: (image sha256, model, prompt hash).
pub use crate::caption::CaptionKey;

impl Store {
    pub async fn get_caption(&self, key: &CaptionKey) -> Result<Option<String>, StoreError> {
        let row: Option<(String,)> = sqlx::query_as(
            "SELECT caption FROM caption_cache \
             WHERE image_sha256 = ? AND model = ? AND prompt_hash = ?",
        )
        .bind(&key.image_sha256)
        .bind(&key.model)
        .bind(&key.prompt_hash)
        .fetch_optional(&self.reader)
        .await?;
        Ok(row.map(|(caption,)| caption))
    }

    /// Stores a caption, replacing an older one for the same key (the latest answer wins).
    pub async fn put_caption(&self, key: &CaptionKey, caption: &str) -> Result<(), StoreError> {
        sqlx::query(
            "INSERT OR REPLACE INTO caption_cache \
             (image_sha256, model, prompt_hash, caption, created_at) VALUES (?, ?, ?, ?, ?)",
        )
        .bind(&key.image_sha256)
        .bind(&key.model)
        .bind(&key.prompt_hash)
        .bind(caption)
        .bind(now_ms())
        .execute(&self.writer)
        .await?;
        Ok(())
    }
}
