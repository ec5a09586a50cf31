// The phrase-vector and caption caches (included by `store::backends` once per backend).

pub(crate) async fn phrase_vectors(
    p: &P,
    encoder_id: &str,
    unique: &[&String],
    chunk_size: usize,
) -> Result<HashMap<String, Vec<f32>>, StoreError> {
    let mut found = HashMap::new();
    let mut conn = p.reader.acquire().await?;
    for chunk in unique.chunks(chunk_size) {
        let sql = format!(
            "SELECT phrase, vector FROM phrase_cache \
             WHERE encoder_id = $1 AND phrase IN ({})",
            placeholders(2, chunk.len())
        );
        let mut query = sqlx::query_as::<_, (String, Vec<u8>)>(&sql).bind(encoder_id);
        for phrase in chunk {
            query = query.bind(phrase.as_str());
        }
        for (phrase, blob) in query.fetch_all(&mut *conn).await? {
            let v = vector::decode(&blob, || format!("phrase vector {phrase:?} ({encoder_id})"))?;
            found.insert(phrase, v);
        }
    }
    Ok(found)
}

pub(crate) async fn put_phrase_vectors(
    p: &P,
    encoder_id: &str,
    entries: &[(String, Vec<f32>)],
) -> Result<(), StoreError> {
    let mut tx = p.writer.begin_with(DIALECT.begin_write).await?;
    for (phrase, v) in entries {
        sqlx::query(
            "INSERT INTO phrase_cache (encoder_id, phrase, vector) VALUES ($1, $2, $3) \
             ON CONFLICT DO NOTHING",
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

pub(crate) async fn get_caption(p: &P, key: &CaptionKey) -> Result<Option<String>, StoreError> {
    let row: Option<(String,)> = sqlx::query_as(
        "SELECT caption FROM caption_cache \
         WHERE image_sha256 = $1 AND model = $2 AND prompt_hash = $3",
    )
    .bind(&key.image_sha256)
    .bind(&key.model)
    .bind(&key.prompt_hash)
    .fetch_optional(&p.reader)
    .await?;
    Ok(row.map(|(caption,)| caption))
}

pub(crate) async fn put_caption(p: &P, key: &CaptionKey, caption: &str) -> Result<(), StoreError> {
    sqlx::query(
        "INSERT INTO caption_cache (image_sha256, model, prompt_hash, caption, created_at) \
         VALUES ($1, $2, $3, $4, $5) ON CONFLICT (image_sha256, model, prompt_hash) \
         DO UPDATE SET caption = excluded.caption, created_at = excluded.created_at",
    )
    .bind(&key.image_sha256)
    .bind(&key.model)
    .bind(&key.prompt_hash)
    .bind(caption)
    .bind(now_ms())
    .execute(&p.writer)
    .await?;
    Ok(())
}
