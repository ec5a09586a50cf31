// What the search index is rebuilt from (included by `store::backends` once per backend).

pub(crate) async fn index_rows_as<G: DeserializeOwned>(
    p: &P,
    model_id: &str,
) -> Result<Vec<IndexRow<G>>, StoreError> {
    let mut rows = sqlx::query(
        "SELECT p.id, p.traversal, p.key, p.lat, p.lon, p.graph_json, e.vector \
         FROM places p LEFT JOIN embeddings e ON e.place_id = p.id AND e.model_id = $1 \
         ORDER BY p.id",
    )
    .bind(model_id)
    .fetch(&p.reader);
    let mut out = Vec::new();
    while let Some(row) = rows.try_next().await? {
        let id: i64 = row.try_get(0)?;
        let graph: &str = row.try_get(5)?;
        let blob: Option<&[u8]> = row.try_get(6)?;
        let embedding = blob
            .map(|b| vector::decode(b, || format!("embedding of place {id} ({model_id})")))
            .transpose()?;
        out.push(IndexRow {
            id,
            traversal: row.try_get(1)?,
            key: row.try_get(2)?,
            lat: row.try_get(3)?,
            lon: row.try_get(4)?,
            graph: parse_json_as(graph, || format!("place {id} graph"))?,
            embedding,
        });
    }
    Ok(out)
}

pub(crate) async fn frame_graphs_as<G: DeserializeOwned>(
    p: &P,
) -> Result<Vec<PlaceViews<G>>, StoreError> {
    let mut rows = sqlx::query("SELECT place_id, graph_json FROM frames ORDER BY place_id, idx")
        .fetch(&p.reader);
    let mut out: Vec<PlaceViews<G>> = Vec::new();
    while let Some(row) = rows.try_next().await? {
        let place_id: i64 = row.try_get(0)?;
        let graph: &str = row.try_get(1)?;
        PlaceViews::push_frame(&mut out, place_id, graph);
    }
    Ok(out)
}
