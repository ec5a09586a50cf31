//! Place embeddings, one per (place, model).

use super::{Store, StoreError, dispatch};

impl Store {
    /// Stores (replacing) the embedding of `place_id` under `model_id`.
    pub async fn put_embedding(
        &self,
        place_id: i64,
        model_id: &str,
        embedding: &[f32],
    ) -> Result<(), StoreError> {
        dispatch!(self, put_embedding(place_id, model_id, embedding))
    }

    pub async fn get_embedding(
        &self,
        place_id: i64,
        model_id: &str,
    ) -> Result<Option<Vec<f32>>, StoreError> {
        dispatch!(self, get_embedding(place_id, model_id))
    }
}
