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

use super::{JsonText, Store, StoreError, dispatch};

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
        match dispatch!(self, put_query_batch_bulk(queries, graphs)) {
            // The multi-row statements cannot say which id was reused: the row by row
            // transaction names it (the failed one stored nothing).
            Err(StoreError::Sqlx(sqlx::Error::Database(db))) if db.is_unique_violation() => {
                dispatch!(self, put_query_batch_rows(queries, graphs))
            }
            other => other,
        }
    }

    /// The queries and matches that `GET /explain` reads back.
    pub async fn get_match(&self, match_id: &str) -> Result<Option<StoredMatch>, StoreError> {
        dispatch!(self, get_match(match_id))
    }

    /// Deletes queries created before `older_than_ms` (unix ms) with their matches, and the
    /// place graphs no match has used since [`MATCH_GRAPH_SLACK_MS`] before that; returns
    /// the number of matches deleted.
    pub async fn prune_matches(&self, older_than_ms: i64) -> Result<u64, StoreError> {
        dispatch!(self, prune_matches(older_than_ms))
    }
}

/// Rows per multi-row `INSERT`, largest first. A batch is cut greedily into these sizes, so
/// that the statements have few shapes (each one prepared statement in the connection's
/// cache) and stay far below the limits of bound parameters (SQLite 32766, PostgreSQL
/// 65535; 7 per match row).
const ROW_CHUNKS: [usize; 4] = [64, 16, 4, 1];

pub(super) fn row_chunks<T>(rows: &[T]) -> Vec<&[T]> {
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
