//! Cached phrase-encoder outputs, looked up and stored in batches.

use std::collections::{HashMap, HashSet};

use super::{Store, StoreError, vector};

/// Phrases per `IN (…)` lookup: well under SQLite's bound-parameter limit (999 in builds
/// before 3.32, 32766 after), with one parameter left for the encoder id.
const LOOKUP_CHUNK: usize = 500;

impl Store {
    /// The cached vectors of those `phrases` that have one under `encoder_id`; a phrase
    /// missing from the map is a cache miss. Duplicates in `phrases` are looked up once.
    pub async fn phrase_vectors(
        &self,
        encoder_id: &str,
        phrases: &[String],
    ) -> Result<HashMap<String, Vec<f32>>, StoreError> {
        let mut seen = HashSet::new();
        let unique: Vec<&String> = phrases.iter().filter(|p| seen.insert(*p)).collect();
        let mut found = HashMap::new();
        let mut conn = self.reader.acquire().await?;
        for chunk in unique.chunks(LOOKUP_CHUNK) {
            let placeholders = vec!["?"; chunk.len()].join(", ");
            let sql = format!(
                "SELECT phrase, vector FROM phrase_cache \
                 WHERE encoder_id = ? AND phrase IN ({placeholders})"
            );
            let mut query = sqlx::query_as::<_, (String, Vec<u8>)>(&sql).bind(encoder_id);
            for phrase in chunk {
                query = query.bind(phrase.as_str());
            }
            for (phrase, blob) in query.fetch_all(&mut *conn).await? {
                let v =
                    vector::decode(&blob, || format!("phrase vector {phrase:?} ({encoder_id})"))?;
                found.insert(phrase, v);
            }
        }
        Ok(found)
    }

    /// Stores phrase vectors in one transaction. An existing entry is kept (`INSERT OR
    /// IGNORE`): the same encoder gives the same vector, and two requests that both missed
    /// the cache can then both store without conflict.
    pub async fn put_phrase_vectors(
        &self,
        encoder_id: &str,
        entries: &[(String, Vec<f32>)],
    ) -> Result<(), StoreError> {
        if entries.is_empty() {
            return Ok(());
        }
        let mut tx = self.writer.begin_with("BEGIN IMMEDIATE").await?;
        for (phrase, v) in entries {
            sqlx::query(
                "INSERT OR IGNORE INTO phrase_cache (encoder_id, phrase, vector) VALUES (?, ?, ?)",
            )
            .bind(encoder_id)
            .bind(phrase)
            .bind(vector::encode(v))
            .execute(&mut *tx)
            .await?;
        }
        tx.commit().await?;
        Ok(())
    }
}
