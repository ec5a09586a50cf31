// Places: upsert, read, delete (included by `store::backends` once per backend).

pub(crate) async fn upsert_place(
    p: &P,
    place: &NewPlace,
) -> Result<(StoredPlace, UpsertOutcome), StoreError> {
    let mut tx = p.writer.begin_with(DIALECT.begin_write).await?;
    let (id, outcome) = upsert_in(&mut tx, place, now_ms(), &p.origin).await?;
    let stored = fetch_place(&mut tx, id)
        .await?
        .ok_or_else(|| StoreError::not_found(format!("place {id}")))?;
    tx.commit().await?;
    Ok((stored, outcome))
}

pub(crate) async fn get_place(p: &P, id: i64) -> Result<Option<StoredPlace>, StoreError> {
    let mut conn = p.reader.acquire().await?;
    fetch_place(&mut conn, id).await
}

pub(crate) async fn get_place_by_key(
    p: &P,
    traversal: &str,
    key: &str,
) -> Result<Option<StoredPlace>, StoreError> {
    let mut conn = p.reader.acquire().await?;
    let id: Option<(i64,)> =
        sqlx::query_as("SELECT id FROM places WHERE traversal = $1 AND key = $2")
            .bind(traversal)
            .bind(key)
            .fetch_optional(&mut *conn)
            .await?;
    match id {
        Some((id,)) => fetch_place(&mut conn, id).await,
        None => Ok(None),
    }
}

/// `(id, columns…)` of the places among `ids`, in chunks of 500 ids per statement.
async fn places_by_ids<T>(p: &P, columns: &str, ids: &[i64]) -> Result<Vec<T>, StoreError>
where
    T: for<'r> sqlx::FromRow<'r, <Db as sqlx::Database>::Row> + Send + Unpin,
{
    let mut out = Vec::with_capacity(ids.len());
    for chunk in ids.chunks(500) {
        let sql = format!(
            "SELECT {columns} FROM places WHERE id IN ({})",
            placeholders(1, chunk.len())
        );
        let mut query = sqlx::query_as::<_, T>(&sql);
        for id in chunk {
            query = query.bind(id);
        }
        out.extend(query.fetch_all(&p.reader).await?);
    }
    Ok(out)
}

pub(crate) async fn place_graphs(
    p: &P,
    ids: &[i64],
) -> Result<HashMap<i64, Value>, StoreError> {
    let rows: Vec<(i64, String)> = places_by_ids(p, "id, graph_json", ids).await?;
    rows.into_iter()
        .map(|(id, json)| {
            let value = serde_json::from_str(&json).map_err(|e| StoreError::Corrupt {
                what: format!("graph of place {id}: {e}"),
            })?;
            Ok((id, value))
        })
        .collect()
}

pub(crate) async fn place_hashes(
    p: &P,
    ids: &[i64],
) -> Result<HashMap<i64, String>, StoreError> {
    let rows: Vec<(i64, String)> = places_by_ids(p, "id, content_hash", ids).await?;
    Ok(rows.into_iter().collect())
}

pub(crate) async fn place_graph_texts(
    p: &P,
    ids: &[i64],
) -> Result<HashMap<i64, (String, String)>, StoreError> {
    let rows: Vec<(i64, String, String)> =
        places_by_ids(p, "id, content_hash, graph_json", ids).await?;
    Ok(rows
        .into_iter()
        .map(|(id, hash, json)| (id, (hash, json)))
        .collect())
}

pub(crate) async fn delete_place(p: &P, id: i64) -> Result<bool, StoreError> {
    let mut tx = p.writer.begin_with(DIALECT.begin_write).await?;
    let result = sqlx::query("DELETE FROM places WHERE id = $1")
        .bind(id)
        .execute(&mut *tx)
        .await?;
    let deleted = result.rows_affected() > 0;
    if deleted {
        log_change(&mut tx, id, now_ms(), &p.origin).await?;
    }
    tx.commit().await?;
    Ok(deleted)
}

pub(crate) async fn count_places(p: &P) -> Result<i64, StoreError> {
    let (n,): (i64,) = sqlx::query_as("SELECT COUNT(*) FROM places")
        .fetch_one(&p.reader)
        .await?;
    Ok(n)
}

/// The upsert itself, on a connection inside the caller's write transaction.
async fn upsert_in(
    conn: &mut Conn,
    place: &NewPlace,
    now: i64,
    origin: &str,
) -> Result<(i64, UpsertOutcome), StoreError> {
    validate(place)?;
    let hash = content_hash(&hashed_content(place));
    let graph_json = json_text(&place.graph);
    let stats_json = json_text(&place.stats);
    let nodes = count_items(&place.graph, "nodes")?;
    let edges = count_items(&place.graph, "edges")?;

    sqlx::query(
        "INSERT INTO traversals (name, created_at) VALUES ($1, $2) ON CONFLICT DO NOTHING",
    )
    .bind(&place.traversal)
    .bind(now)
    .execute(&mut *conn)
    .await?;
    let existing: Option<(i64, String)> =
        sqlx::query_as("SELECT id, content_hash FROM places WHERE traversal = $1 AND key = $2")
            .bind(&place.traversal)
            .bind(&place.key)
            .fetch_optional(&mut *conn)
            .await?;

    let (id, outcome) = match existing {
        Some((id, old_hash)) if old_hash == hash => (id, UpsertOutcome::Unchanged),
        Some((id, _)) => {
            sqlx::query(
                "UPDATE places SET lat = $1, lon = $2, graph_json = $3, stats_json = $4, \
                 node_count = $5, edge_count = $6, content_hash = $7, updated_at = $8 \
                 WHERE id = $9",
            )
            .bind(place.lat)
            .bind(place.lon)
            .bind(&graph_json)
            .bind(&stats_json)
            .bind(nodes)
            .bind(edges)
            .bind(&hash)
            .bind(now)
            .bind(id)
            .execute(&mut *conn)
            .await?;
            for table in ["frames", "embeddings"] {
                sqlx::query(&format!("DELETE FROM {table} WHERE place_id = $1"))
                    .bind(id)
                    .execute(&mut *conn)
                    .await?;
            }
            insert_frames(conn, id, &place.frames).await?;
            (id, UpsertOutcome::Updated)
        }
        None => {
            let (id,): (i64,) = sqlx::query_as(
                "INSERT INTO places (traversal, key, lat, lon, graph_json, stats_json, \
                 node_count, edge_count, content_hash, created_at, updated_at) \
                 VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11) RETURNING id",
            )
            .bind(&place.traversal)
            .bind(&place.key)
            .bind(place.lat)
            .bind(place.lon)
            .bind(&graph_json)
            .bind(&stats_json)
            .bind(nodes)
            .bind(edges)
            .bind(&hash)
            .bind(now)
            .bind(now)
            .fetch_one(&mut *conn)
            .await?;
            insert_frames(conn, id, &place.frames).await?;
            (id, UpsertOutcome::Inserted)
        }
    };
    // A follower re-reads the place as it is then: whatever changed, including an
    // embedding stored for an unchanged place.
    if outcome != UpsertOutcome::Unchanged || place.embedding.is_some() {
        log_change(conn, id, now, origin).await?;
    }
    if let Some((model_id, vec)) = &place.embedding {
        sqlx::query(
            "INSERT INTO embeddings (place_id, model_id, vector) VALUES ($1, $2, $3) \
             ON CONFLICT (place_id, model_id) DO UPDATE SET vector = excluded.vector",
        )
        .bind(id)
        .bind(model_id)
        .bind(vector::encode(vec))
        .execute(&mut *conn)
        .await?;
    }
    Ok((id, outcome))
}

async fn insert_frames(
    conn: &mut Conn,
    place_id: i64,
    frames: &[NewFrame],
) -> Result<(), StoreError> {
    for (idx, frame) in frames.iter().enumerate() {
        sqlx::query(
            "INSERT INTO frames (place_id, idx, kind, image_sha256, description, graph_json, \
             captioner, parser) VALUES ($1, $2, $3, $4, $5, $6, $7, $8)",
        )
        .bind(place_id)
        .bind(to_i64(idx, "frame index")?)
        .bind(frame.kind.as_str())
        .bind(&frame.image_sha256)
        .bind(&frame.description)
        .bind(json_text(&frame.graph))
        .bind(&frame.captioner)
        .bind(&frame.parser)
        .execute(&mut *conn)
        .await?;
    }
    Ok(())
}

type PlaceRow = (i64, String, String, f64, f64, String, String, i64, i64);
type FrameRow = (
    i64,
    String,
    Option<String>,
    Option<String>,
    String,
    Option<String>,
    String,
);

/// Reads a place and its frames on `conn` (a reader, or the writer inside a transaction so
/// the result reflects the uncommitted upsert).
async fn fetch_place(conn: &mut Conn, id: i64) -> Result<Option<StoredPlace>, StoreError> {
    let row: Option<PlaceRow> = sqlx::query_as(
        "SELECT id, traversal, key, lat, lon, graph_json, stats_json, created_at, updated_at \
         FROM places WHERE id = $1",
    )
    .bind(id)
    .fetch_optional(&mut *conn)
    .await?;
    let Some((id, traversal, key, lat, lon, graph, stats, created_at, updated_at)) = row else {
        return Ok(None);
    };
    let frame_rows: Vec<FrameRow> = sqlx::query_as(
        "SELECT idx, kind, image_sha256, description, graph_json, captioner, parser \
         FROM frames WHERE place_id = $1 ORDER BY idx",
    )
    .bind(id)
    .fetch_all(&mut *conn)
    .await?;
    let frames = frame_rows
        .into_iter()
        .map(
            |(idx, kind, image_sha256, description, graph, captioner, parser)| {
                Ok(StoredFrame {
                    idx,
                    kind: kind.parse().map_err(|e: String| {
                        StoreError::corrupt(format!("place {id} frame {idx}: {e}"))
                    })?,
                    image_sha256,
                    description,
                    graph: parse_json(&graph, || format!("place {id} frame {idx} graph"))?,
                    captioner,
                    parser,
                })
            },
        )
        .collect::<Result<Vec<_>, StoreError>>()?;
    Ok(Some(StoredPlace {
        id,
        graph: parse_json(&graph, || format!("place {id} graph"))?,
        stats: parse_json(&stats, || format!("place {id} stats"))?,
        traversal,
        key,
        lat,
        lon,
        frames,
        created_at,
        updated_at,
    }))
}
