//! Keeping matches for `GET /explain/{match_id}` without making queries wait for SQLite:
//! a query's matches go to a small in-memory cache at once and to the database through one
//! background writer (the store's single writer connection is the bottleneck under load,
//! so a query only enqueues its write). What is kept is what an explanation is computed
//! from (see [`super::explained`]), not the explanation itself; explanations computed for
//! `GET /explain` are cached too.
//!
//! The writer takes the queries that arrive within `LINGER` into one transaction, and stores a
//! place graph only the first time a match refers to its content, then again every
//! `GRAPH_REFRESH_MS` while matches use it, which moves its `used_at` for pruning (it
//! remembers when it wrote each; pruning, which may delete graphs, goes through it and makes
//! it forget).

use std::collections::{HashMap, HashSet};
use std::num::NonZeroUsize;
use std::sync::{Arc, Mutex};

use lru::LruCache;
use tokio::sync::{mpsc, oneshot};

use super::api::MatchExplanation;
use super::place_graphs::{MatchSeedRef, PlaceGraph};
use crate::graph::SceneGraph;
use crate::search::alpha::AlphaChoice;
use crate::search::confidence::AnswerConfidence;
use crate::search::rerank::RankBreakdown;
use crate::search::{PlaceMeta, ScoreBreakdown};
use crate::store::{
    JsonText, MATCH_GRAPH_SLACK_MS, MatchGraph, NewMatch, NewQuery, Store, StoreError, now_ms,
};

/// Recent matches answered from memory (the database has them all until retention).
const RECENT_MATCHES: usize = 20_000;
/// Explanations computed for `GET /explain`, kept for the next ask.
const EXPLAINED: usize = 2_048;
/// Queries waiting to be written before `record` waits (back-pressure).
const QUEUE: usize = 4096;
/// Most queries written in one transaction.
const BATCH: usize = 256;
/// How long the writer waits for more queries to write with the first (fewer, larger
/// transactions: a commit and the WAL pages it rewrites cost more than the rows).
const LINGER: std::time::Duration = std::time::Duration::from_millis(50);
/// How often a kept place graph still used by matches is written again (its `used_at`):
/// half the margin pruning leaves, so the other half covers a slow write.
const GRAPH_REFRESH_MS: i64 = MATCH_GRAPH_SLACK_MS / 2;

/// One answered query, shared by its matches.
#[derive(Debug)]
pub struct RecentQuery {
    pub id: String,
    pub graph: SceneGraph,
    pub alpha: AlphaChoice,
    /// The request as stored (images replaced by their size).
    pub request: JsonText,
    /// The phrase encoder of the node similarities.
    pub encoder: String,
}

/// One ranked candidate: what its explanation is computed from.
#[derive(Debug)]
pub struct RecentMatch {
    pub match_id: String,
    pub query: Arc<RecentQuery>,
    /// 1-based.
    pub rank: usize,
    pub place: PlaceMeta,
    pub score: ScoreBreakdown,
    /// The learned ranking's parts, when it ranked this candidate.
    pub ranking: Option<RankBreakdown>,
    /// The place graph the query saw (`None`: the place was deleted before it was read).
    pub graph: Option<Arc<PlaceGraph>>,
    /// The answer's confidence, shared by its matches.
    pub answer: Option<Arc<AnswerConfidence>>,
}

enum Write {
    Query(Arc<RecentQuery>, Vec<Arc<RecentMatch>>),
    Prune(i64, oneshot::Sender<Result<u64, StoreError>>),
    Flush(oneshot::Sender<()>),
}

pub struct MatchLog {
    tx: mpsc::Sender<Write>,
    recent: Mutex<LruCache<String, Arc<RecentMatch>>>,
    explained: Mutex<LruCache<String, Arc<MatchExplanation>>>,
}

impl MatchLog {
    /// Starts the writer task (needs a tokio runtime).
    pub fn start(store: Store) -> Self {
        let (tx, rx) = mpsc::channel::<Write>(QUEUE);
        tokio::spawn(write_loop(store, rx));
        Self {
            tx,
            recent: Mutex::new(LruCache::new(
                NonZeroUsize::new(RECENT_MATCHES).unwrap_or(NonZeroUsize::MIN),
            )),
            explained: Mutex::new(LruCache::new(
                NonZeroUsize::new(EXPLAINED).unwrap_or(NonZeroUsize::MIN),
            )),
        }
    }

    /// Remembers the matches of `query` and queues their write.
    pub async fn record(&self, query: Arc<RecentQuery>, matches: Vec<Arc<RecentMatch>>) {
        if let Ok(mut recent) = self.recent.lock() {
            for m in &matches {
                recent.put(m.match_id.clone(), m.clone());
            }
        }
        if self.tx.send(Write::Query(query, matches)).await.is_err() {
            tracing::error!("the match writer stopped; matches are kept in memory only");
        }
    }

    pub fn recent(&self, match_id: &str) -> Option<Arc<RecentMatch>> {
        self.recent.lock().ok()?.get(match_id).cloned()
    }

    /// An explanation computed before.
    pub fn explained(&self, match_id: &str) -> Option<Arc<MatchExplanation>> {
        self.explained.lock().ok()?.get(match_id).cloned()
    }

    pub fn remember_explained(&self, explanation: Arc<MatchExplanation>) {
        if let Ok(mut explained) = self.explained.lock() {
            explained.put(explanation.match_id.clone(), explanation);
        }
    }

    /// Deletes the queries created before `older_than_ms` (unix ms) with their matches and
    /// the place graphs no match refers to any more, after every write queued before.
    pub async fn prune(&self, older_than_ms: i64) -> Result<u64, StoreError> {
        let (done, wait) = oneshot::channel();
        if self
            .tx
            .send(Write::Prune(older_than_ms, done))
            .await
            .is_err()
        {
            return Ok(0);
        }
        wait.await.unwrap_or(Ok(0))
    }

    /// Waits until every queued write is in the database.
    pub async fn flush(&self) {
        let (done, wait) = oneshot::channel();
        if self.tx.send(Write::Flush(done)).await.is_ok() {
            let _ = wait.await;
        }
    }
}

async fn write_loop(store: Store, mut rx: mpsc::Receiver<Write>) {
    // Content hashes of the place graphs in `match_graphs` (as far as this writer knows),
    // with when it last wrote each.
    let mut stored: HashMap<String, i64> = HashMap::new();
    let mut pending: Vec<(Arc<RecentQuery>, Vec<Arc<RecentMatch>>)> = Vec::new();
    while let Some(first) = rx.recv().await {
        // Gather what comes within LINGER of the first query into one transaction.
        let deadline = tokio::time::Instant::now() + LINGER;
        let mut next = Some(first);
        while let Some(w) = next.take() {
            match w {
                Write::Query(query, matches) => pending.push((query, matches)),
                Write::Prune(cutoff, done) => {
                    write(&store, &mut stored, &mut pending).await;
                    let pruned = store.prune_matches(cutoff).await;
                    stored.clear();
                    let _ = done.send(pruned);
                }
                Write::Flush(done) => {
                    write(&store, &mut stored, &mut pending).await;
                    let _ = done.send(());
                }
            }
            next = if pending.is_empty() {
                rx.try_recv().ok()
            } else if pending.len() < BATCH {
                tokio::time::timeout_at(deadline, rx.recv())
                    .await
                    .ok()
                    .flatten()
            } else {
                None
            };
        }
        write(&store, &mut stored, &mut pending).await;
    }
}

/// Writes `pending` in one transaction (one by one if that fails, so that one bad query
/// loses only itself).
async fn write(
    store: &Store,
    stored: &mut HashMap<String, i64>,
    pending: &mut Vec<(Arc<RecentQuery>, Vec<Arc<RecentMatch>>)>,
) {
    if pending.is_empty() {
        return;
    }
    let mut planned: HashSet<String> = HashSet::new();
    let now = now_ms();
    let due = |hash: &str| {
        stored
            .get(hash)
            .is_none_or(|&at| now - at >= GRAPH_REFRESH_MS)
    };
    let rows: Vec<(NewQuery, Vec<NewMatch>, Vec<MatchGraph>)> = pending
        .drain(..)
        .map(|(q, ms)| rows(&q, &ms, &due, &mut planned))
        .collect();
    let all: Vec<(&NewQuery, &[NewMatch])> =
        rows.iter().map(|(q, ms, _)| (q, ms.as_slice())).collect();
    let graphs: Vec<MatchGraph> = rows.iter().flat_map(|(_, _, g)| g.clone()).collect();
    let outcome = match store.put_query_batch(&all, &graphs).await {
        Ok(()) => {
            stored.extend(graphs.into_iter().map(|g| (g.content_hash, now)));
            metrics::counter!("t2g_match_writes_total", "outcome" => "ok")
                .increment(rows.len() as u64);
            return;
        }
        Err(e) => e,
    };
    if outcome.is_unavailable() {
        // The database is down: one by one would wait out the connection timeout per query
        // while queries queue behind the writer. The matches stay explainable from memory
        // (the recent-match cache) and are counted as dropped.
        tracing::error!(queries = rows.len(), error = %outcome, "the database is unavailable: matches dropped");
        metrics::counter!("t2g_match_writes_total", "outcome" => "dropped")
            .increment(rows.len() as u64);
        return;
    }
    tracing::warn!(queries = rows.len(), error = %outcome, "storing a batch of matches failed; storing them one by one");
    match store.put_query_batch(&[], &graphs).await {
        Ok(()) => stored.extend(graphs.into_iter().map(|g| (g.content_hash, now))),
        Err(e) => tracing::error!(error = %e, "storing the place graphs of matches failed"),
    }
    for (query, matches, _) in &rows {
        match store.put_query_batch(&[(query, matches)], &[]).await {
            Ok(()) => {
                metrics::counter!("t2g_match_writes_total", "outcome" => "ok").increment(1);
            }
            Err(e) => {
                tracing::error!(query = %query.id, error = %e, "storing matches failed");
                metrics::counter!("t2g_match_writes_total", "outcome" => "error").increment(1);
            }
        }
    }
}

/// The rows of one query, and the place graphs of its matches that are `due` (not stored
/// yet, or stored long enough ago to refresh their `used_at`) and not `planned` by another
/// query of the batch.
fn rows(
    query: &RecentQuery,
    matches: &[Arc<RecentMatch>],
    due: &impl Fn(&str) -> bool,
    planned: &mut HashSet<String>,
) -> (NewQuery, Vec<NewMatch>, Vec<MatchGraph>) {
    let mut graphs: Vec<MatchGraph> = Vec::new();
    let new_matches = matches
        .iter()
        .map(|m| {
            if let Some(g) = &m.graph
                && due(&g.content_hash)
                && planned.insert(g.content_hash.clone())
            {
                graphs.push(MatchGraph {
                    content_hash: g.content_hash.clone(),
                    graph_json: g.json.clone(),
                });
            }
            let seed = MatchSeedRef {
                place: &m.place,
                alpha: &query.alpha,
                score: m.score,
                ranking: m.ranking.as_ref(),
                encoder: &query.encoder,
                answer: m.answer.as_deref(),
            };
            NewMatch {
                id: m.match_id.clone(),
                place_id: m.place.id,
                rank: i64::try_from(m.rank).unwrap_or(i64::MAX),
                explanation: JsonText::of(&seed),
                graph_hash: m.graph.as_ref().map(|g| g.content_hash.clone()),
            }
        })
        .collect();
    let query_row = NewQuery {
        id: query.id.clone(),
        request_json: query.request.clone(),
        query_graph: JsonText::of(&query.graph),
    };
    (query_row, new_matches, graphs)
}
