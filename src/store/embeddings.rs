//! Place embeddings, one per (place, model).

use super::{Store, StoreError, vector};

impl Store {
    /// Stores (replacing) the embedding of `place_id` under `model_id`.
    pub async fn put_embedding(
        &self,
        place_id: i64,
        model_id: &str,
        embedding: &[f32],
    ) -> Result<(), StoreError> {
        // Selecting from `places` turns a missing place into "0 rows" instead of a
        // foreign-key error the caller would have to pick apart.
        let result = sqlx::query(
            "INSERT OR REPLACE INTO embeddings (place_id, model_id, vector) \
             SELECT id, ?, ? FROM places WHERE id = ?",
        )
        .bind(model_id)
        .bind(vector::encode(embedding))
        .bind(place_id)
        .execute(&self.writer)
        .await?;
        if result.rows_affected() == 0 {
            return Err(StoreError::not_found(format!("place {place_id}")));
        }
        Ok(())
    }

    pub async fn get_embedding(
        &self,
        place_id: i64,
        model_id: &str,
    ) -> Result<Option<Vec<f32>>, StoreError> {
        let row: Option<(Vec<u8>,)> =
            sqlx::query_as("SELECT vector FROM embeddings WHERE place_id = ? AND model_id = ?")
                .bind(place_id)
                .bind(model_id)
                .fetch_optional(&self.reader)
                .await?;
        row.map(|(blob,)| {
            vector::decode(&blob, || {
                format!("embedding of place {place_id} ({model_id})")
            })
        })
        .transpose()
    }
}
