//! Answered queries and their matches, kept so `GET /explain/{match_id}` can explain a
//! result after the fact (even when the place has since changed or been deleted).
//!
//! A match keeps what its explanation is computed from: its score parts
//! (`explanation_json`) and the content hash of its place at query time (`graph_hash`),
//! whose graph is kept once in `match_graphs` for every match of that content. Matches
//! written before that scheme keep their full explanation in `explanation_json` and no hash.

use std::sync::Arc;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::{JsonText, Store, StoreError, now_ms, parse_json};

/// How long a kept place graph outlives the last match known to use it. Its `used_at` is
/// refreshed only when the writer passes it again (at least every half of this while matches
/// use it), so a match may be up to that much younger than `used_at`: pruning keeps graphs
/// used within this margin before the cutoff, which covers the refresh and any delay of
/// the write.
pub const MATCH_GRAPH_SLACK_MS: i64 = 120_000;

#[derive(Debug, Clone, PartialEq)]
pub struct NewQuery {
    pub id: String,
    pub request_json: JsonText,
    pub query_graph: JsonText,
}

#[derive(Debug, Clone, PartialEq)]
pub struct NewMatch {
    pub id: String,
    pub place_id: i64,
    /// 1-based rank in the query's result list.
    pub rank: i64,
    pub explanation: JsonText,
    /// Content hash of the place at query time; its graph is a [`MatchGraph`].
    pub graph_hash: Option<String>,
}

/// A place graph as matches saw it: the stored `graph_json` of the place content with this
/// hash (`places.content_hash`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MatchGraph {
    pub content_hash: String,
    pub graph_json: Arc<str>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredMatch {
    pub id: String,
    pub query_id: String,
    pub place_id: i64,
    pub rank: i64,
    pub explanation: Value,
    /// The graph of the query this match answered.
    pub query_graph: Value,
    pub graph_hash: Option<String>,
    /// The place graph of `graph_hash`, if the match has one and it is kept.
    pub place_graph: Option<Value>,
    pub created_at: i64,
}

impl Store {
    /// Stores a query and its matches in one transaction. A reused query or match id is a
    /// [`StoreError::Conflict`] and stores nothing.
    pub async fn put_query_matches(
        &self,
        query: &NewQuery,
        matches: &[NewMatch],
    ) -> Result<(), StoreError> {
        self.put_query_batch(&[(query, matches)], &[]).await
    }

    /// Stores several queries with their matches, and the place graphs they refer to, in one
    /// transaction: all or nothing. A graph already kept is not written again; only its
    /// `used_at` moves to now (the writer passes a kept graph again at least every
    /// [`MATCH_GRAPH_SLACK_MS`]` / 2` while matches use it, see [`Self::prune_matches`]).
    pub async fn put_query_batch(
        &self,
        queries: &[(&NewQuery, &[NewMatch])],
        graphs: &[MatchGraph],
    ) -> Result<(), StoreError> {
        match self.put_query_batch_bulk(queries, graphs).await {
            // The multi-row statements cannot say which id was reused: the row by row
            // transaction names it (the failed one stored nothing).
            Err(StoreError::Sqlx(sqlx::Error::Database(db))) if db.is_unique_violation() => {
                self.put_query_batch_rows(queries, graphs).await
            }
            other => other,
        }
    }

    /// [`Self::put_query_batch`] in a few multi-row `INSERT`s: each statement is a round
    /// trip to the writer connection's thread, and one per query and per match made the
    /// match writer a visible part of a query's CPU.
    async fn put_query_batch_bulk(
        &self,
        queries: &[(&NewQuery, &[NewMatch])],
        graphs: &[MatchGraph],
    ) -> Result<(), StoreError> {
        let now = now_ms();
        let mut tx = self.writer.begin_with("BEGIN IMMEDIATE").await?;
        insert_graphs(&mut tx, graphs, now).await?;
        let query_rows: Vec<&NewQuery> = queries.iter().map(|(q, _)| *q).collect();
        for chunk in row_chunks(&query_rows) {
            let mut insert = sqlx::QueryBuilder::<sqlx::Sqlite>::new(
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
            let mut insert = sqlx::QueryBuilder::<sqlx::Sqlite>::new(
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

    /// [`Self::put_query_batch`] one row per statement, naming a reused id.
    async fn put_query_batch_rows(
        &self,
        queries: &[(&NewQuery, &[NewMatch])],
        graphs: &[MatchGraph],
    ) -> Result<(), StoreError> {
        let now = now_ms();
        let mut tx = self.writer.begin_with("BEGIN IMMEDIATE").await?;
        insert_graphs(&mut tx, graphs, now).await?;
        for (query, matches) in queries {
            sqlx::query(
                "INSERT INTO queries (id, created_at, request_json, query_graph_json) \
                 VALUES (?, ?, ?, ?)",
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
                     graph_hash, created_at) VALUES (?, ?, ?, ?, ?, ?, ?)",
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

    pub async fn get_match(&self, match_id: &str) -> Result<Option<StoredMatch>, StoreError> {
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
             LEFT JOIN match_graphs g ON g.content_hash = m.graph_hash WHERE m.id = ?",
        )
        .bind(match_id)
        .fetch_optional(&self.reader)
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

    /// Deletes queries created before `older_than_ms` (unix ms) with their matches, and the
    /// place graphs no match has used since [`MATCH_GRAPH_SLACK_MS`] before that; returns
    /// the number of matches deleted.
    pub async fn prune_matches(&self, older_than_ms: i64) -> Result<u64, StoreError> {
        let mut tx = self.writer.begin_with("BEGIN IMMEDIATE").await?;
        let (n,): (i64,) = sqlx::query_as(
            "SELECT COUNT(*) FROM matches m JOIN queries q ON q.id = m.query_id \
             WHERE q.created_at < ?",
        )
        .bind(older_than_ms)
        .fetch_one(&mut *tx)
        .await?;
        sqlx::query("DELETE FROM queries WHERE created_at < ?")
            .bind(older_than_ms)
            .execute(&mut *tx)
            .await?;
        // Not "no match refers to it": that needs an index on the matches' hashes, whose
        // random inserts were most of the writer's I/O (migration 0003).
        sqlx::query("DELETE FROM match_graphs WHERE used_at < ?")
            .bind(older_than_ms.saturating_sub(MATCH_GRAPH_SLACK_MS))
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(u64::try_from(n).unwrap_or(0))
    }
}

/// Rows per multi-row `INSERT`, largest first. A batch is cut greedily into these sizes, so
/// that the statements have few shapes (each one prepared statement in the connection's
/// cache) and stay far below SQLite's limit of bound parameters (32766; 7 per match row).
const ROW_CHUNKS: [usize; 4] = [64, 16, 4, 1];

fn row_chunks<T>(rows: &[T]) -> Vec<&[T]> {
    let mut out = Vec::new();
    let mut rest = rows;
    while !rest.is_empty() {
        let n = ROW_CHUNKS
            .iter()
            .copied()
            .find(|&n| n <= rest.len())
            .unwrap_or(1);
        let (chunk, tail) = rest.split_at(n);
        out.push(chunk);
        rest = tail;
    }
    out
}

/// The place graphs of matches, each kept once (`INSERT OR IGNORE`).
async fn insert_graphs(
    conn: &mut sqlx::SqliteConnection,
    graphs: &[MatchGraph],
    now: i64,
) -> Result<(), StoreError> {
    for g in graphs {
        sqlx::query(
            "INSERT INTO match_graphs (content_hash, graph_json, created_at, used_at) \
             VALUES (?, ?, ?, ?) \
             ON CONFLICT (content_hash) DO UPDATE SET used_at = MAX(used_at, excluded.used_at)",
        )
        .bind(&g.content_hash)
        .bind(&*g.graph_json)
        .bind(now)
        .bind(now)
        .execute(&mut *conn)
        .await?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batches_are_cut_into_few_statement_shapes() {
        let rows: Vec<usize> = (0..103).collect();
        let sizes: Vec<usize> = row_chunks(&rows).iter().map(|c| c.len()).collect();
        assert_eq!(sizes, vec![64, 16, 16, 4, 1, 1, 1]);
        let again: Vec<usize> = row_chunks(&rows).concat();
        assert_eq!(again, rows);
        assert!(row_chunks::<usize>(&[]).is_empty());
    }
}
