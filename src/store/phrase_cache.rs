//! Cached phrase-encoder outputs, looked up and stored in batches.

use std::collections::{HashMap, HashSet};

use super::{Store, StoreError, dispatch};

/// Phrases per `IN (…)` lookup: well under the bound-parameter limits (SQLite 999 in builds
/// before 3.32, 32766 after; PostgreSQL 65535), with one parameter left for the encoder id.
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
        dispatch!(self, phrase_vectors(encoder_id, &unique, LOOKUP_CHUNK))
    }

    /// Stores phrase vectors in one transaction. An existing entry is kept (`ON CONFLICT
    /// DO NOTHING`): the same encoder gives the same vector, and two requests that both missed
    /// the cache can then both store without conflict.
    pub async fn put_phrase_vectors(
        &self,
        encoder_id: &str,
        entries: &[(String, Vec<f32>)],
    ) -> Result<(), StoreError> {
        if entries.is_empty() {
            return Ok(());
        }
        dispatch!(self, put_phrase_vectors(encoder_id, entries))
    }
}
