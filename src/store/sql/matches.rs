// Answered queries and their matches (included by `store::backends` once per backend).

/// The batch in a few multi-row `INSERT`s: each statement is a round trip to the
/// connection, and one per query and per match made the match writer a visible part of a
/// query's CPU.
pub(crate) async fn put_query_batch_bulk(
    p: &P,
    queries: &[(&NewQuery, &[NewMatch])],
    graphs: &[MatchGraph],
) -> Result<(), StoreError> {
    let now = now_ms();
    let mut tx = p.writer.begin_with(DIALECT.begin_write).await?;
    insert_graphs(&mut tx, graphs, now).await?;
    let query_rows: Vec<&NewQuery> = queries.iter().map(|(q, _)| *q).collect();
    for chunk in row_chunks(&query_rows) {
        let mut insert = sqlx::QueryBuilder::<Db>::new(
            "INSERT INTO queries (id, created_at, request_json, query_graph_json) ",
        );
        insert.push_values(chunk, |mut row, query| {
            row.push_bind(&query.id)
                .push_bind(now)
                .push_bind(query.request_json.as_str())
                .push_bind(query.query_graph.as_str());
        });
        insert.build().execute(&mut *tx).await?;
    }
    let match_rows: Vec<(&str, &NewMatch)> = queries
        .iter()
        .flat_map(|(q, ms)| ms.iter().map(|m| (q.id.as_str(), m)))
        .collect();
    for chunk in row_chunks(&match_rows) {
        let mut insert = sqlx::QueryBuilder::<Db>::new(
            "INSERT INTO matches (id, query_id, place_id, rank, explanation_json, \
             graph_hash, created_at) ",
        );
        insert.push_values(chunk, |mut row, (query_id, m)| {
            row.push_bind(&m.id)
                .push_bind(*query_id)
                .push_bind(m.place_id)
                .push_bind(m.rank)
                .push_bind(m.explanation.as_str())
                .push_bind(&m.graph_hash)
                .push_bind(now);
        });
        insert.build().execute(&mut *tx).await?;
    }
    tx.commit().await?;
    Ok(())
}

/// The batch one row per statement, naming a reused id.
pub(crate) async fn put_query_batch_rows(
    p: &P,
    queries: &[(&NewQuery, &[NewMatch])],
    graphs: &[MatchGraph],
) -> Result<(), StoreError> {
    let now = now_ms();
    let mut tx = p.writer.begin_with(DIALECT.begin_write).await?;
    insert_graphs(&mut tx, graphs, now).await?;
    for (query, matches) in queries {
        sqlx::query(
            "INSERT INTO queries (id, created_at, request_json, query_graph_json) \
             VALUES ($1, $2, $3, $4)",
        )
        .bind(&query.id)
        .bind(now)
        .bind(query.request_json.as_str())
        .bind(query.query_graph.as_str())
        .execute(&mut *tx)
        .await
        .map_err(|e| StoreError::conflict_or(e, || format!("query {}", query.id)))?;
        for m in *matches {
            sqlx::query(
                "INSERT INTO matches (id, query_id, place_id, rank, explanation_json, \
                 graph_hash, created_at) VALUES ($1, $2, $3, $4, $5, $6, $7)",
            )
            .bind(&m.id)
            .bind(&query.id)
            .bind(m.place_id)
            .bind(m.rank)
            .bind(m.explanation.as_str())
            .bind(&m.graph_hash)
            .bind(now)
            .execute(&mut *tx)
            .await
            .map_err(|e| StoreError::conflict_or(e, || format!("match {}", m.id)))?;
        }
    }
    tx.commit().await?;
    Ok(())
}

pub(crate) async fn get_match(p: &P, match_id: &str) -> Result<Option<StoredMatch>, StoreError> {
    type Row = (
        String,
        String,
        i64,
        i64,
        String,
        String,
        Option<String>,
        Option<String>,
        i64,
    );
    let row: Option<Row> = sqlx::query_as(
        "SELECT m.id, m.query_id, m.place_id, m.rank, m.explanation_json, \
         q.query_graph_json, m.graph_hash, g.graph_json, m.created_at \
         FROM matches m JOIN queries q ON q.id = m.query_id \
         LEFT JOIN match_graphs g ON g.content_hash = m.graph_hash WHERE m.id = $1",
    )
    .bind(match_id)
    .fetch_optional(&p.reader)
    .await?;
    let Some((
        id,
        query_id,
        place_id,
        rank,
        explanation,
        query_graph,
        graph_hash,
        place_graph,
        created_at,
    )) = row
    else {
        return Ok(None);
    };
    let place_graph = match place_graph {
        Some(text) => Some(parse_json(&text, || format!("match {id} place graph"))?),
        None => None,
    };
    Ok(Some(StoredMatch {
        explanation: parse_json(&explanation, || format!("match {id} explanation"))?,
        query_graph: parse_json(&query_graph, || format!("query {query_id} graph"))?,
        id,
        query_id,
        place_id,
        rank,
        graph_hash,
        place_graph,
        created_at,
    }))
}

pub(crate) async fn prune_matches(p: &P, older_than_ms: i64) -> Result<u64, StoreError> {
    let mut tx = p.writer.begin_with(DIALECT.begin_write).await?;
    let (n,): (i64,) = sqlx::query_as(
        "SELECT COUNT(*) FROM matches m JOIN queries q ON q.id = m.query_id \
         WHERE q.created_at < $1",
    )
    .bind(older_than_ms)
    .fetch_one(&mut *tx)
    .await?;
    sqlx::query("DELETE FROM queries WHERE created_at < $1")
        .bind(older_than_ms)
        .execute(&mut *tx)
        .await?;
    // Not "no match refers to it": that needs an index on the matches' hashes, whose
    // random inserts were most of the writer's I/O (SQLite migration 0003).
    sqlx::query("DELETE FROM match_graphs WHERE used_at < $1")
        .bind(older_than_ms.saturating_sub(MATCH_GRAPH_SLACK_MS))
        .execute(&mut *tx)
        .await?;
    tx.commit().await?;
    Ok(u64::try_from(n).unwrap_or(0))
}

/// The place graphs of matches, each kept once; a kept one only has its `used_at` moved on.
async fn insert_graphs(conn: &mut Conn, graphs: &[MatchGraph], now: i64) -> Result<(), StoreError> {
    let sql = format!(
        "INSERT INTO match_graphs (content_hash, graph_json, created_at, used_at) \
         VALUES ($1, $2, $3, $4) \
         ON CONFLICT (content_hash) DO UPDATE \
         SET used_at = {}(match_graphs.used_at, excluded.used_at)",
        DIALECT.greatest
    );
    for g in graphs {
        sqlx::query(&sql)
            .bind(&g.content_hash)
            .bind(&*g.graph_json)
            .bind(now)
            .bind(now)
            .execute(&mut *conn)
            .await?;
    }
    Ok(())
}
