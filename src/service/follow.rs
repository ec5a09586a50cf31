//! Following the writes of other replicas: on a shared PostgreSQL, every replica keeps its
//! in-memory index in step with the database by reading the change log (`store::changes`)
//! after the last change it applied. A `NOTIFY` at each commit wakes it at once; polling
//! every [`POLL`] is the safety net for a lost notification or connection.
//!
//! A change only says which place changed: the follower reads the place as it is now and
//! indexes it, or removes it from the index when it is gone. So changes may be applied more
//! than once (its own writes too, and those between the start-up read and the rebuild) and
//! in batches: the index ends as the database is.

use std::collections::{HashMap, HashSet};
use std::sync::Arc;
use std::sync::atomic::{AtomicI64, Ordering};
use std::time::Duration;

use super::Service;
use super::error::ServiceError;
use crate::graph::SceneGraph;
use crate::search::IndexedPlace;
use crate::store::{IndexRow, PlaceChange, StoreError};

/// How often the change log is read without a notification.
pub const POLL: Duration = Duration::from_millis(500);

/// Changes read at once.
const BATCH: u32 = 1000;

/// How far the index has followed the change log, for `/readyz` and `/metrics`.
#[derive(Debug, Default)]
pub struct FollowState {
    /// The last change applied to this replica's index.
    pub applied: AtomicI64,
    /// The newest change seen in the log.
    pub latest: AtomicI64,
    /// Woken whenever `applied` moves (queries with `consistent=true` wait on it).
    moved: tokio::sync::Notify,
}

impl FollowState {
    pub fn behind(&self) -> i64 {
        (self.latest.load(Ordering::Relaxed) - self.applied.load(Ordering::Relaxed)).max(0)
    }

    fn set_applied(&self, seq: i64) {
        self.applied.store(seq, Ordering::SeqCst);
        self.moved.notify_waiters();
    }
}

impl Service {
    /// For a query with `consistent=true`: waits until this replica's index holds every
    /// change committed to the database when the query came, by any replica, or fails after
    /// `limit` (503). A SQLite file has this server's writes only, and each is in the index
    /// before it is acknowledged: nothing to wait for.
    pub async fn wait_consistent(&self, limit: Duration) -> Result<(), ServiceError> {
        if !self.store.is_shared() {
            return Ok(());
        }
        let head = self.store.latest_change().await?;
        let deadline = tokio::time::Instant::now() + limit;
        loop {
            let moved = self.follow.moved.notified();
            let applied = self.follow.applied.load(Ordering::SeqCst);
            if applied >= head {
                return Ok(());
            }
            if tokio::time::timeout_at(deadline, moved).await.is_err() {
                return Err(ServiceError::Unavailable(format!(
                    "consistent=true: this replica's index reached change {applied} of \
                     {head} within {} ms; retry, or query without consistent",
                    limit.as_millis()
                )));
            }
        }
    }
}

impl Service {
    /// Follows the change log from `applied` (read before the index was rebuilt) for as long
    /// as the service runs. Only on PostgreSQL: a SQLite file has this process's writes only.
    pub(super) async fn follow_changes(self: Arc<Self>, mut applied: i64) {
        let mut listener = match self.store.change_listener().await {
            Ok(Some(l)) => Some(l),
            Ok(None) => return,
            Err(e) => {
                tracing::warn!(error = %e, "cannot LISTEN for changes; polling");
                None
            }
        };
        self.follow.set_applied(applied);
        loop {
            match &mut listener {
                Some(l) => {
                    tokio::select! {
                        woken = l.next() => if let Err(e) = woken {
                            tracing::warn!(error = %e, "change notifications interrupted");
                            tokio::time::sleep(POLL).await;
                        },
                        () = tokio::time::sleep(POLL) => {}
                    }
                }
                None => tokio::time::sleep(POLL).await,
            }
            if let Err(e) = self.catch_up(&mut applied).await {
                tracing::warn!(error = %e, applied, "following the change log failed; retrying");
            }
        }
    }

    /// Applies every change after `applied`, in batches.
    async fn catch_up(self: &Arc<Self>, applied: &mut i64) -> Result<(), StoreError> {
        let latest = self.store.latest_change().await?;
        self.follow.latest.store(latest, Ordering::Relaxed);
        while *applied < latest {
            let changes = self.store.changes_since(*applied, BATCH).await?;
            let Some(last) = changes.last().map(|c| c.seq) else {
                break;
            };
            self.apply_changes(&changes).await?;
            *applied = last;
            self.follow.set_applied(last);
        }
        metrics::gauge!("t2g_follow_behind").set(self.follow.behind() as f64);
        Ok(())
    }

    /// Indexes the changed places as they are now, and removes the deleted ones.
    async fn apply_changes(self: &Arc<Self>, changes: &[PlaceChange]) -> Result<(), StoreError> {
        let Ok(loaded) = self.loaded() else {
            return Ok(());
        };
        // This server's own writes are in its index already (indexed before they were
        // acknowledged); indexing them again would only leave tombstones.
        let own = self.imports.replica();
        let mut ids: Vec<i64> = changes
            .iter()
            .filter(|c| c.origin.as_deref() != Some(own))
            .map(|c| c.place_id)
            .collect();
        ids.sort_unstable();
        ids.dedup();
        if ids.is_empty() {
            return Ok(());
        }
        let model_id = loaded.models.model_id.clone();
        let rows: Vec<IndexRow<serde_json::Value>> =
            self.store.index_rows_of(&ids, &model_id).await?;
        let mut views: HashMap<i64, Vec<SceneGraph>> = self
            .store
            .frame_graphs_of::<SceneGraph>(&ids)
            .await?
            .into_iter()
            .filter_map(|v| Some((v.place_id, v.frames?)))
            .collect();
        let present: HashSet<i64> = rows.iter().map(|r| r.id).collect();
        let gone: Vec<i64> = ids
            .iter()
            .copied()
            .filter(|id| !present.contains(id))
            .collect();
        let places: Vec<(IndexRow<SceneGraph>, Vec<SceneGraph>)> = rows
            .into_iter()
            .filter_map(|r| {
                let id = r.id;
                let frames = views.remove(&id).unwrap_or_default();
                match serde_json::from_value::<SceneGraph>(r.graph.clone()) {
                    Ok(g) => Some((r.map_graph(|_| g), frames)),
                    Err(e) => {
                        tracing::error!(place = id, error = %e, "stored graph does not parse; not indexed");
                        None
                    }
                }
            })
            .collect();
        let service = self.clone();
        // Embedding (for a place stored under another model) and indexing are CPU work, and
        // the index's lock is a blocking one: off the async workers.
        let stored = tokio::task::spawn_blocking(move || service.index_followed(places, &gone))
            .await
            .map_err(|e| StoreError::Invalid(format!("following: {e}")))?;
        if let Some(ratio) = self
            .loaded()
            .ok()
            .and_then(|l| l.engine.try_read().ok().map(|e| e.tombstone_ratio()))
        {
            self.compact_soon(ratio);
        }
        self.settle_soon();
        for (id, embedding) in stored {
            self.store.put_embedding(id, &model_id, &embedding).await?;
        }
        Ok(())
    }

    /// Puts `places` into the index and takes `gone` out, under one hold of its write lock,
    /// then refreshes it beside the queries. Returns the embeddings it had to compute (to
    /// store them).
    fn index_followed(
        &self,
        places: Vec<(IndexRow<SceneGraph>, Vec<SceneGraph>)>,
        gone: &[i64],
    ) -> Vec<(i64, Vec<f32>)> {
        let Ok(loaded) = self.loaded() else {
            return Vec::new();
        };
        let labelled = self.config.kernel.labelled;
        let dim = loaded.models.dim();
        let unembedded: Vec<SceneGraph> = places
            .iter()
            .filter(|(r, _)| r.embedding.as_ref().is_none_or(|e| e.len() != dim))
            .map(|(r, _)| r.graph.clone())
            .collect();
        let mut computed = match loaded.models.embed(&unembedded) {
            Ok(e) => e.into_iter(),
            Err(e) => {
                tracing::error!(error = %format!("{e:#}"), "embedding followed places failed");
                Vec::new().into_iter()
            }
        };
        let mut stored = Vec::new();
        let mut built = Vec::with_capacity(places.len());
        for (row, frames) in places {
            let meta = super::index::meta_of(&row);
            let embedding = match row.embedding {
                Some(e) if e.len() == dim => e,
                _ => match computed.next() {
                    Some(e) => {
                        stored.push((row.id, e.clone()));
                        e
                    }
                    None => continue,
                },
            };
            built
                .push(IndexedPlace::new(meta, &row.graph, embedding, labelled).with_views(&frames));
        }
        let Ok(mut engine) = loaded.engine.write() else {
            tracing::error!("index lock poisoned");
            return stored;
        };
        for id in gone {
            self.place_graphs.invalidate(*id);
            engine.remove(*id);
        }
        for place in built {
            self.place_graphs.invalidate(place.meta.id);
            if let Err(e) = engine.upsert(place) {
                tracing::error!(error = %e, "indexing a followed place failed");
            }
        }
        loaded.record_len(&engine);
        drop(engine);
        if let Err(e) = self.refresh_index() {
            tracing::error!(error = %e, "refreshing the index after followed changes failed");
        }
        stored
    }
}
