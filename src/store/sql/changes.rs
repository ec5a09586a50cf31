// The change log of places (included by `store::backends` once per backend).

/// Notes in the caller's write transaction that place `id` changed, written by `origin`.
async fn log_change(conn: &mut Conn, id: i64, now: i64, origin: &str) -> Result<(), StoreError> {
    if let Some(lock) = DIALECT.change_lock {
        sqlx::query(lock).execute(&mut *conn).await?;
    }
    sqlx::query("INSERT INTO place_changes (place_id, at, origin) VALUES ($1, $2, $3)")
        .bind(id)
        .bind(now)
        .bind((!origin.is_empty()).then_some(origin))
        .execute(&mut *conn)
        .await?;
    Ok(())
}

pub(crate) async fn latest_change(p: &P) -> Result<i64, StoreError> {
    let (n,): (Option<i64>,) = sqlx::query_as("SELECT MAX(seq) FROM place_changes")
        .fetch_one(&p.reader)
        .await?;
    Ok(n.unwrap_or(0))
}

pub(crate) async fn changes_since(
    p: &P,
    after: i64,
    limit: u32,
) -> Result<Vec<PlaceChange>, StoreError> {
    let rows: Vec<(i64, i64, Option<String>)> = sqlx::query_as(
        "SELECT seq, place_id, origin FROM place_changes WHERE seq > $1 ORDER BY seq LIMIT $2",
    )
    .bind(after)
    .bind(i64::from(limit))
    .fetch_all(&p.reader)
    .await?;
    Ok(rows
        .into_iter()
        .map(|(seq, place_id, origin)| PlaceChange {
            seq,
            place_id,
            origin,
        })
        .collect())
}

pub(crate) async fn prune_changes(p: &P, older_than_ms: i64) -> Result<u64, StoreError> {
    // The newest row stays whatever its age: it is where a follower starts.
    let result = sqlx::query(
        "DELETE FROM place_changes WHERE at < $1 \
         AND seq < (SELECT MAX(seq) FROM place_changes)",
    )
    .bind(older_than_ms)
    .execute(&p.writer)
    .await?;
    Ok(result.rows_affected())
}

pub(crate) async fn index_rows_of<G: DeserializeOwned>(
    p: &P,
    ids: &[i64],
    model_id: &str,
) -> Result<Vec<IndexRow<G>>, StoreError> {
    let mut out = Vec::with_capacity(ids.len());
    for chunk in ids.chunks(500) {
        let sql = format!(
            "SELECT p.id, p.traversal, p.key, p.lat, p.lon, p.graph_json, e.vector \
             FROM places p LEFT JOIN embeddings e ON e.place_id = p.id AND e.model_id = $1 \
             WHERE p.id IN ({}) ORDER BY p.id",
            placeholders(2, chunk.len())
        );
        let mut query = sqlx::query_as::<_, (i64, String, String, f64, f64, String, Option<Vec<u8>>)>(&sql)
            .bind(model_id);
        for id in chunk {
            query = query.bind(id);
        }
        for (id, traversal, key, lat, lon, graph, blob) in query.fetch_all(&p.reader).await? {
            let embedding = blob
                .map(|b| vector::decode(&b, || format!("embedding of place {id} ({model_id})")))
                .transpose()?;
            out.push(IndexRow {
                id,
                traversal,
                key,
                lat,
                lon,
                graph: parse_json_as(&graph, || format!("place {id} graph"))?,
                embedding,
            });
        }
    }
    Ok(out)
}

pub(crate) async fn frame_graphs_of<G: DeserializeOwned>(
    p: &P,
    ids: &[i64],
) -> Result<Vec<PlaceViews<G>>, StoreError> {
    let mut out: Vec<PlaceViews<G>> = Vec::new();
    for chunk in ids.chunks(500) {
        let sql = format!(
            "SELECT place_id, graph_json FROM frames WHERE place_id IN ({}) \
             ORDER BY place_id, idx",
            placeholders(1, chunk.len())
        );
        let mut query = sqlx::query_as::<_, (i64, String)>(&sql);
        for id in chunk {
            query = query.bind(id);
        }
        for (place_id, graph) in query.fetch_all(&p.reader).await? {
            PlaceViews::push_frame(&mut out, place_id, &graph);
        }
    }
    Ok(out)
}
