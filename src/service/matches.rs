//! Keeping matches for `GET /explain/{match_id}` without making queries wait for SQLite:
//! explanations go to a small in-memory cache at once and to the database through one
//! background writer (the store's single writer connection is the bottleneck under load,
//! so a query only enqueues its write).

use std::num::NonZeroUsize;
use std::sync::{Arc, Mutex};

use lru::LruCache;
use tokio::sync::{mpsc, oneshot};

use super::query::MatchExplanation;
use crate::store::{NewMatch, NewQuery, Store};

/// Recent matches answered from memory (the database has them all until retention).
const RECENT_MATCHES: usize = 20_000;
/// Queries waiting to be written before `record` waits (back-pressure).
const QUEUE: usize = 4096;

enum Write {
    Query(NewQuery, Vec<NewMatch>),
    Flush(oneshot::Sender<()>),
}

pub struct MatchLog {
    tx: mpsc::Sender<Write>,
    recent: Mutex<LruCache<String, Arc<MatchExplanation>>>,
}

impl MatchLog {
    /// Starts the writer task (needs a tokio runtime).
    pub fn start(store: Store) -> Self {
        let (tx, mut rx) = mpsc::channel::<Write>(QUEUE);
        tokio::spawn(async move {
            while let Some(w) = rx.recv().await {
                match w {
                    Write::Query(query, matches) => {
                        if let Err(e) = store.put_query_matches(&query, &matches).await {
                            tracing::error!(query = %query.id, error = %e, "storing matches failed");
                            metrics::counter!("t2g_match_writes_total", "outcome" => "error")
                                .increment(1);
                        } else {
                            metrics::counter!("t2g_match_writes_total", "outcome" => "ok")
                                .increment(1);
                        }
                    }
                    Write::Flush(done) => {
                        let _ = done.send(());
                    }
                }
            }
        });
        Self {
            tx,
            recent: Mutex::new(LruCache::new(
                NonZeroUsize::new(RECENT_MATCHES).unwrap_or(NonZeroUsize::MIN),
            )),
        }
    }

    /// Remembers the explanations and queues their write.
    pub async fn record(
        &self,
        query: NewQuery,
        matches: Vec<NewMatch>,
        explanations: Vec<Arc<MatchExplanation>>,
    ) {
        if let Ok(mut recent) = self.recent.lock() {
            for e in explanations {
                recent.put(e.match_id.clone(), e);
            }
        }
        if self.tx.send(Write::Query(query, matches)).await.is_err() {
            tracing::error!("the match writer stopped; matches are kept in memory only");
        }
    }

    pub fn recent(&self, match_id: &str) -> Option<Arc<MatchExplanation>> {
        self.recent.lock().ok()?.get(match_id).cloned()
    }

    /// Waits until every queued write is in the database.
    pub async fn flush(&self) {
        let (done, wait) = oneshot::channel();
        if self.tx.send(Write::Flush(done)).await.is_ok() {
            let _ = wait.await;
        }
    }
}
