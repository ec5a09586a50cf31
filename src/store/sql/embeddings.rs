// Place embeddings (included by `store::backends` once per backend).

pub(crate) async fn put_embedding(
    p: &P,
    place_id: i64,
    model_id: &str,
    embedding: &[f32],
) -> Result<(), StoreError> {
    // Selecting from `places` turns a missing place into "0 rows" instead of a foreign-key
    // error the caller would have to pick apart. (SQLite needs the WHERE to read the
    // ON CONFLICT as the upsert's, not the SELECT's.)
    let result = sqlx::query(
        "INSERT INTO embeddings (place_id, model_id, vector) \
         SELECT id, $1, $2 FROM places WHERE id = $3 \
         ON CONFLICT (place_id, model_id) DO UPDATE SET vector = excluded.vector",
    )
    .bind(model_id)
    .bind(vector::encode(embedding))
    .bind(place_id)
    .execute(&p.writer)
    .await?;
    if result.rows_affected() == 0 {
        return Err(StoreError::not_found(format!("place {place_id}")));
    }
    Ok(())
}

pub(crate) async fn get_embedding(
    p: &P,
    place_id: i64,
    model_id: &str,
) -> Result<Option<Vec<f32>>, StoreError> {
    let row: Option<(Vec<u8>,)> =
        sqlx::query_as("SELECT vector FROM embeddings WHERE place_id = $1 AND model_id = $2")
            .bind(place_id)
            .bind(model_id)
            .fetch_optional(&p.reader)
            .await?;
    row.map(|(blob,)| {
        vector::decode(&blob, || {
            format!("embedding of place {place_id} ({model_id})")
        })
    })
    .transpose()
}
