//! Place graphs as stored, parsed once and shared by the queries that rank them and the
//! explanations that read them, and the seed a match keeps to be explained later.

use std::collections::HashMap;
use std::num::NonZeroUsize;
use std::sync::{Arc, Mutex, OnceLock};

use lru::LruCache;
use serde::{Deserialize, Serialize};

use super::db_breaker::{DbBreaker, Skipped};
use super::error::ServiceError;
use crate::graph::{Node, SceneGraph};
use crate::search::alpha::AlphaChoice;
use crate::search::confidence::AnswerConfidence;
use crate::search::rerank::RankBreakdown;
use crate::search::{PlaceMeta, ScoreBreakdown};
use crate::store::{Store, StoreError};

/// Place graphs kept parsed in memory.
const PLACE_GRAPHS_CACHED: usize = 4096;

/// A place graph as stored, parsed once and shared by every query that ranks the place.
#[derive(Debug)]
pub struct PlaceGraph {
    /// `places.content_hash`: the version of the place this graph belongs to.
    pub content_hash: String,
    pub graph: SceneGraph,
    /// `places.graph_json` as stored (kept with the matches as is, never re-serialised).
    pub json: Arc<str>,
    /// [`Node::phrase`] of each node.
    pub phrases: Vec<String>,
    /// The phrase vector of each of `phrases`, set by the first query that ranks this graph
    /// and shared by every later one: looking a candidate's phrases up in the phrase cache
    /// again on every query (~200 locked LRU lookups, and sorting them) was half of the time
    /// spent on matched nodes. They are the phrase cache's own vectors (the phrase encoder of
    /// a process does not change; the cache is dropped with the graph when the place changes).
    pub(super) vectors: OnceLock<Vec<Arc<[f32]>>>,
}

impl PlaceGraph {
    pub(super) fn parse(content_hash: String, json: String) -> Result<Self, serde_json::Error> {
        let graph: SceneGraph = serde_json::from_str(&json)?;
        let phrases = graph.nodes.iter().map(Node::phrase).collect();
        Ok(Self {
            content_hash,
            graph,
            json: json.into(),
            phrases,
            vectors: OnceLock::new(),
        })
    }
}

/// Parsed place graphs by place id.
///
/// Every change of a place (upsert, import, delete) goes through the service, which calls
/// [`PlaceGraphCache::invalidate`] once the change is committed, together with the update of
/// the in-memory index; so a cached graph is the stored one and a warm query needs no SQLite
/// read at all (checking each candidate's content hash cost a read per query, two round trips
/// to a connection's worker thread and the place rows' overflow pages).
pub struct PlaceGraphCache {
    entries: Mutex<Entries>,
}

struct Entries {
    graphs: LruCache<i64, Arc<PlaceGraph>>,
    /// Counts invalidations: graphs read from SQLite are cached only when none happened
    /// while they were read (they might be older than the committed change).
    generation: u64,
}

impl Default for PlaceGraphCache {
    fn default() -> Self {
        Self {
            entries: Mutex::new(Entries {
                graphs: LruCache::new(
                    NonZeroUsize::new(PLACE_GRAPHS_CACHED).unwrap_or(NonZeroUsize::MIN),
                ),
                generation: 0,
            }),
        }
    }
}

impl PlaceGraphCache {
    /// The current graph of each of `ids` (`None`: no such place any more). Graphs are read
    /// and parsed only when not cached.
    pub async fn get(
        &self,
        store: &Store,
        ids: &[i64],
    ) -> Result<Vec<Option<Arc<PlaceGraph>>>, ServiceError> {
        let mut out: Vec<Option<Arc<PlaceGraph>>> = vec![None; ids.len()];
        let mut missing: Vec<i64> = Vec::new();
        let generation = {
            let mut entries = self.lock();
            for (slot, id) in out.iter_mut().zip(ids) {
                match entries.graphs.get(id) {
                    Some(entry) => *slot = Some(entry.clone()),
                    None => missing.push(*id),
                }
            }
            entries.generation
        };
        if missing.is_empty() {
            return Ok(out);
        }
        let rows = store.place_graph_texts(&missing).await?;
        let mut fresh: HashMap<i64, Arc<PlaceGraph>> = HashMap::with_capacity(rows.len());
        for (id, (hash, json)) in rows {
            let graph = PlaceGraph::parse(hash, json)
                .map_err(|e| ServiceError::Internal(format!("stored graph of place {id}: {e}")))?;
            fresh.insert(id, Arc::new(graph));
        }
        {
            let mut entries = self.lock();
            if entries.generation == generation {
                for (id, graph) in &fresh {
                    entries.graphs.put(*id, graph.clone());
                }
            }
        }
        for (slot, id) in out.iter_mut().zip(ids) {
            if slot.is_none() {
                // Absent: no such place (deleted since the search).
                *slot = fresh.get(id).cloned();
            }
        }
        Ok(out)
    }

    /// [`Self::get`] for a query on a CPU worker, which must not wait on a database that is
    /// away: uncached graphs are read through `breaker` (within its wait, or not at all:
    /// [`ServiceError::Unavailable`]).
    pub async fn get_bounded(
        &self,
        store: &Store,
        ids: &[i64],
        breaker: &DbBreaker,
    ) -> Result<Vec<Option<Arc<PlaceGraph>>>, ServiceError> {
        let all_cached = {
            let entries = self.lock();
            ids.iter().all(|id| entries.graphs.contains(id))
        };
        if all_cached {
            return self.get(store, ids).await;
        }
        match breaker.call(self.get_stored(store, ids)).await {
            Ok(graphs) => graphs,
            Err(Skipped::Open) => Err(ServiceError::Unavailable(
                "the database is away: place graphs not read".into(),
            )),
            Err(Skipped::Store(e)) => Err(e.into()),
        }
    }

    /// [`Self::get`] with the store's error kept apart from the others (for the breaker).
    async fn get_stored(
        &self,
        store: &Store,
        ids: &[i64],
    ) -> Result<Result<Vec<Option<Arc<PlaceGraph>>>, ServiceError>, StoreError> {
        match self.get(store, ids).await {
            Err(ServiceError::Unavailable(why)) => Err(StoreError::Unavailable(why)),
            other => Ok(other),
        }
    }

    /// Forgets the graph of place `id`: call after a change of the place is committed.
    pub fn invalidate(&self, id: i64) {
        let mut entries = self.lock();
        entries.graphs.pop(&id);
        entries.generation = entries.generation.wrapping_add(1);
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Entries> {
        // An entry is inserted whole or not at all: a poisoned lock leaves a usable cache.
        self.entries.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// What a match keeps in `matches.explanation_json` to be explained later.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MatchSeed {
    pub place: PlaceMeta,
    pub alpha: AlphaChoice,
    /// The candidate's score parts as ranked (the index may have changed since).
    pub score: ScoreBreakdown,
    /// The learned ranking's parts, when it ranked the candidate.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ranking: Option<RankBreakdown>,
    /// The phrase encoder whose vectors gave the node similarities.
    pub encoder: String,
    /// The confidence of the answer the match was part of (none before there was one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub answer: Option<AnswerConfidence>,
}

/// [`MatchSeed`] borrowed, for writing it: the same JSON (names and order of the fields).
#[derive(Serialize)]
pub struct MatchSeedRef<'a> {
    pub place: &'a PlaceMeta,
    pub alpha: &'a AlphaChoice,
    pub score: ScoreBreakdown,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ranking: Option<&'a RankBreakdown>,
    pub encoder: &'a str,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub answer: Option<&'a AnswerConfidence>,
}
