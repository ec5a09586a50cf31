//! Storing, reading, listing and deleting places.

use std::sync::{Arc, RwLockReadGuard};
use std::time::Instant;

use super::Service;
use super::api::{FrameOut, PlaceIn, PlaceOut, PlacePageOut, PlaceSummaryOut};
use super::cpu_pool::Lane;
use super::error::ServiceError;
use super::frames::FrameTimings;
use crate::geo::Location;
use crate::graph::SceneGraph;
use crate::graph::stats::stats;
use crate::search::Engine;
use crate::search::{IndexedPlace, PlaceMeta};
use crate::store::{NewFrame, NewPlace, PlaceFilter, StoredPlace, UpsertOutcome};

pub const DEFAULT_TRAVERSAL: &str = "default";

/// Places embedded per CPU job by [`Service::embed_places_in`]: small enough that a request
/// waits little behind one (~4 ms per place with new phrases), large enough that the GAT
/// streams its weights for several graphs at once.
pub const EMBED_JOB_PLACES: usize = 8;

/// How long the index must go without a refresh before [`Service::settle_soon`] brings its
/// idf level with the writes.
pub const SETTLE_AFTER: std::time::Duration = std::time::Duration::from_secs(2);

/// A place's graphs, built from its frames, before embedding.
pub struct BuiltPlace {
    pub traversal: String,
    pub key: String,
    pub location: Location,
    pub graph: SceneGraph,
    pub frames: Vec<NewFrame>,
    /// The frames' own graphs in capture order.
    pub frame_graphs: Vec<SceneGraph>,
}

/// A place built and embedded, ready to be stored and indexed.
pub struct PreparedPlace {
    pub new: NewPlace,
    pub graph: SceneGraph,
    pub frame_graphs: Vec<SceneGraph>,
}

impl Service {
    /// Checks the place's identity fields.
    pub fn check_place_fields(
        &self,
        traversal: &str,
        key: &str,
        location: Location,
    ) -> Result<(), ServiceError> {
        if key.trim().is_empty() {
            return Err(ServiceError::Invalid("key: must not be empty".into()));
        }
        if key.len() > 256 || traversal.len() > 256 {
            return Err(ServiceError::TooLarge(
                "key and traversal: at most 256 bytes each".into(),
            ));
        }
        if traversal.trim().is_empty() {
            return Err(ServiceError::Invalid("traversal: must not be empty".into()));
        }
        if !location.is_valid() {
            return Err(ServiceError::Invalid(format!(
                "location: ({}, {}) is not a valid latitude/longitude",
                location.lat, location.lon
            )));
        }
        Ok(())
    }

    /// Frames → graphs → embedding, without storing anything.
    pub async fn prepare_place(
        self: &Arc<Self>,
        input: &PlaceIn,
    ) -> Result<PreparedPlace, ServiceError> {
        let traversal = input
            .traversal
            .clone()
            .unwrap_or_else(|| DEFAULT_TRAVERSAL.to_owned());
        self.check_place_fields(&traversal, &input.key, input.location)?;
        let mut timings = FrameTimings::default();
        let frames = self.resolve_frames(&input.frames, &mut timings).await?;
        let built = self.build_graphs(&frames).await?;
        let mut prepared = self
            .embed_places(vec![BuiltPlace {
                traversal,
                key: input.key.clone(),
                location: input.location,
                graph: built.place,
                frames: built.frames,
                frame_graphs: built.frame_graphs,
            }])
            .await?;
        prepared
            .pop()
            .ok_or_else(|| ServiceError::Internal("no place prepared".into()))
    }

    /// Embeds built places in one batch.
    pub async fn embed_places(
        self: &Arc<Self>,
        places: Vec<BuiltPlace>,
    ) -> Result<Vec<PreparedPlace>, ServiceError> {
        self.embed_places_in(Lane::Interactive, places).await
    }

    /// [`embed_places`](Self::embed_places) in `lane`, in jobs of at most
    /// [`EMBED_JOB_PLACES`] places run side by side: an import's batch spreads over the
    /// workers, and requests overtake it between jobs.
    pub async fn embed_places_in(
        self: &Arc<Self>,
        lane: Lane,
        places: Vec<BuiltPlace>,
    ) -> Result<Vec<PreparedPlace>, ServiceError> {
        let model_id = self.loaded()?.models.model_id.clone();
        let started = Instant::now();
        let jobs = places.chunks(EMBED_JOB_PLACES).map(|chunk| {
            let graphs: Vec<SceneGraph> = chunk.iter().map(|p| p.graph.clone()).collect();
            self.cpu_in(lane, move |s| {
                s.loaded()?
                    .models
                    .embed(&graphs)
                    .map_err(|e| ServiceError::Internal(format!("embedding: {e:#}")))
            })
        });
        let embeddings: Vec<Vec<f32>> = futures_util::future::try_join_all(jobs)
            .await?
            .into_iter()
            .flatten()
            .collect();
        metrics::histogram!("t2g_embed_seconds").record(started.elapsed().as_secs_f64());
        // A graph that does not serialise is an error, never a null graph stored in its place.
        places
            .into_iter()
            .zip(embeddings)
            .map(|(p, e)| {
                Ok(PreparedPlace {
                    new: NewPlace {
                        traversal: p.traversal,
                        key: p.key,
                        lat: p.location.lat,
                        lon: p.location.lon,
                        graph: serde_json::to_value(&p.graph).map_err(ServiceError::internal)?,
                        stats: serde_json::to_value(stats(&p.graph))
                            .map_err(ServiceError::internal)?,
                        frames: p.frames,
                        embedding: Some((model_id.clone(), e)),
                    },
                    graph: p.graph,
                    frame_graphs: p.frame_graphs,
                })
            })
            .collect()
    }

    /// Adds or replaces the stored place in the in-memory index (call once the place is
    /// committed: this also drops its cached graph). Returns the index's share of tombstones
    /// (for `Service::compact_soon`).
    pub fn index_place(&self, id: i64, prepared: &PreparedPlace) -> Result<f64, ServiceError> {
        self.index_places(&[(id, prepared)], true)
    }

    /// [`index_place`](Self::index_place) for a batch, then, when `refresh`, one refresh for
    /// all of it ([`Service::refresh_index`]); imports refresh on their own schedule
    /// ([`Service::refresh_within`]). Each place enters under a write hold of its own, so
    /// queries are not held up for the whole batch; none of it is searched before the
    /// refresh, which makes it searchable at once.
    pub fn index_places(
        &self,
        places: &[(i64, &PreparedPlace)],
        refresh: bool,
    ) -> Result<f64, ServiceError> {
        let loaded = self.loaded()?;
        let mut built = Vec::with_capacity(places.len());
        for &(id, prepared) in places {
            self.place_graphs.invalidate(id);
            let Some((_, embedding)) = &prepared.new.embedding else {
                return Err(ServiceError::Internal("place without embedding".into()));
            };
            built.push(
                IndexedPlace::new(
                    PlaceMeta {
                        id,
                        key: prepared.new.key.clone(),
                        traversal: prepared.new.traversal.clone(),
                        location: Location {
                            lat: prepared.new.lat,
                            lon: prepared.new.lon,
                        },
                    },
                    &prepared.graph,
                    embedding.clone(),
                    self.config.kernel.labelled,
                )
                .with_views(&prepared.frame_graphs),
            );
        }
        let poisoned = || ServiceError::Internal("index lock poisoned".into());
        for place in built {
            let mut engine = loaded.engine.write().map_err(|_| poisoned())?;
            engine.upsert(place)?;
            loaded.record_len(&engine);
        }
        if refresh {
            self.refresh_index()?;
        }
        let engine = loaded.engine.read().map_err(|_| poisoned())?;
        Ok(engine.tombstone_ratio())
    }

    /// `POST /places`: idempotent upsert on (traversal, key).
    pub async fn upsert_place(self: &Arc<Self>, input: PlaceIn) -> Result<PlaceOut, ServiceError> {
        let prepared = self.prepare_place(&input).await?;
        let (stored, outcome) = self.store.upsert_place(&prepared.new).await?;
        if outcome != UpsertOutcome::Unchanged || !self.indexed(stored.id) {
            let id = stored.id;
            // Indexing is CPU work under the index's blocking lock: not on an async worker.
            let tombstones = self
                .cpu_in(Lane::Interactive, move |s| s.index_place(id, &prepared))
                .await?;
            self.compact_soon(tombstones);
            self.settle_soon();
        }
        let mut out = place_out(stored)?;
        out.outcome = Some(
            match outcome {
                UpsertOutcome::Inserted => "inserted",
                UpsertOutcome::Updated => "updated",
                UpsertOutcome::Unchanged => "unchanged",
            }
            .to_owned(),
        );
        Ok(out)
    }

    /// The index, read-locked, for a query. Queries never refresh it and never wait for a
    /// refresh: they search the places the last refresh covers. Every writer refreshes the
    /// index before it acknowledges ([`Service::refresh_index`]), so an acknowledged write
    /// is searchable; a write still in flight is not yet (and a place it replaces is out of
    /// the results until it is acknowledged).
    pub fn read_index(&self) -> Result<RwLockReadGuard<'_, Engine>, ServiceError> {
        self.loaded()?
            .engine
            .read()
            .map_err(|_| ServiceError::Internal("index lock poisoned".into()))
    }

    /// Makes the index's writes searchable: the derived weights (idf, the groups' term
    /// maxima, the sketch) are computed under a read hold, beside the queries, and put in use
    /// in one short write hold (timed in `t2g_index_refresh_seconds` and
    /// `t2g_index_refresh_hold_seconds`, counted by kind in `t2g_index_refreshes_total`).
    /// One refresh runs at a time; a writer that comes while another refreshes waits for it,
    /// and then refreshes what came since, if anything. Past 1024 places, a refresh after a
    /// few writes weighs only the places written since ([`Engine::prepare_refresh`]);
    /// [`settle_index`](Self::settle_index) brings the rest level. Blocking: call it on the
    /// CPU pool.
    pub fn refresh_index(&self) -> Result<(), ServiceError> {
        self.refresh_index_as(false)
    }

    /// [`refresh_index`](Self::refresh_index), always a full refresh ([`Engine::settle`]):
    /// afterwards the index scores as a fresh build on its places does. Imports settle it
    /// before they are marked succeeded; other writes schedule it
    /// ([`settle_soon`](Self::settle_soon)).
    pub fn settle_index(&self) -> Result<(), ServiceError> {
        self.refresh_index_as(true)
    }

    fn refresh_index_as(&self, full: bool) -> Result<(), ServiceError> {
        let loaded = self.loaded()?;
        let poisoned = || ServiceError::Internal("index lock poisoned".into());
        let _one = loaded.refreshing.lock().map_err(|_| poisoned())?;
        // A refresh prepared before a compaction swapped its copy in is refused; the copy
        // came refreshed, so the next round finds only the writes since, if any.
        for _ in 0..3 {
            let started = Instant::now();
            let mut prepared = {
                let engine = loaded.engine.read().map_err(|_| poisoned())?;
                if full && engine.needs_settle() {
                    engine.prepare_full_refresh()
                } else if !full && engine.needs_refresh() {
                    engine.prepare_refresh()
                } else {
                    return Ok(());
                }
            };
            let kind = if prepared.is_full() {
                "full"
            } else {
                "incremental"
            };
            let held = Instant::now();
            let applied = loaded
                .engine
                .write()
                .map_err(|_| poisoned())?
                .apply_refresh(&mut prepared);
            let held = held.elapsed();
            // The replaced weights, freed outside the lock.
            drop(prepared);
            if applied {
                if let Ok(mut last) = loaded.last_refresh.lock() {
                    *last = Instant::now();
                }
                metrics::histogram!("t2g_index_refresh_seconds")
                    .record(started.elapsed().as_secs_f64());
                metrics::histogram!("t2g_index_refresh_hold_seconds").record(held.as_secs_f64());
                metrics::counter!("t2g_index_refreshes_total", "kind" => kind).increment(1);
                return Ok(());
            }
        }
        Ok(())
    }

    /// Makes the index's pending writes searchable within `within` of the last refresh:
    /// refreshes now (in the CPU pool's background lane) if that one is older, or else
    /// schedules a refresh for when it will be (one scheduled at a time). Imports call this
    /// after each batch rather than refreshing each: at 5–10k places, a refresh per batch of
    /// 64 places took ~40 % of an import's CPU, as every place's weights are recomputed.
    pub async fn refresh_within(
        self: &Arc<Self>,
        within: std::time::Duration,
    ) -> Result<(), ServiceError> {
        let loaded = self.loaded()?;
        let since = loaded
            .last_refresh
            .lock()
            .map_or(within, |last| last.elapsed());
        if since >= within {
            return self.cpu_in(Lane::Background, |s| s.refresh_index()).await;
        }
        if loaded
            .refresh_scheduled
            .swap(true, std::sync::atomic::Ordering::SeqCst)
        {
            return Ok(());
        }
        let this = self.clone();
        tokio::spawn(async move {
            tokio::time::sleep(within - since).await;
            if let Ok(loaded) = this.loaded() {
                loaded
                    .refresh_scheduled
                    .store(false, std::sync::atomic::Ordering::SeqCst);
            }
            if let Err(e) = this.cpu_in(Lane::Background, |s| s.refresh_index()).await {
                tracing::warn!(error = %e, "a scheduled index refresh failed; the next write retries it");
            }
        });
        Ok(())
    }

    /// Schedules [`settle_index`](Self::settle_index) for when the writes pause:
    /// [`SETTLE_AFTER`] after the last refresh (one scheduled at a time). An incremental
    /// refresh leaves the idf of the older terms behind the writes (by at most 1/32 of the
    /// places); a quiet index is brought level.
    pub fn settle_soon(self: &Arc<Self>) {
        let Ok(loaded) = self.loaded() else {
            return;
        };
        if loaded
            .settle_scheduled
            .swap(true, std::sync::atomic::Ordering::SeqCst)
        {
            return;
        }
        let this = self.clone();
        tokio::spawn(async move {
            loop {
                tokio::time::sleep(SETTLE_AFTER).await;
                let Ok(loaded) = this.loaded() else {
                    return;
                };
                let quiet = loaded
                    .last_refresh
                    .lock()
                    .map_or(true, |last| last.elapsed() >= SETTLE_AFTER);
                if quiet {
                    loaded
                        .settle_scheduled
                        .store(false, std::sync::atomic::Ordering::SeqCst);
                    break;
                }
            }
            if let Err(e) = this.cpu_in(Lane::Background, |s| s.settle_index()).await {
                tracing::warn!(error = %e, "settling the index failed; the next write retries it");
            }
        });
    }

    fn indexed(&self, id: i64) -> bool {
        self.loaded()
            .ok()
            .and_then(|l| l.engine.read().ok().map(|e| e.contains(id)))
            .unwrap_or(false)
    }

    pub async fn get_place(&self, id: i64) -> Result<PlaceOut, ServiceError> {
        match self.store.get_place(id).await? {
            Some(p) => place_out(p),
            None => Err(ServiceError::NotFound(format!("no place with id {id}"))),
        }
    }

    pub async fn delete_place(self: &Arc<Self>, id: i64) -> Result<(), ServiceError> {
        self.loaded()?;
        if !self.store.delete_place(id).await? {
            return Err(ServiceError::NotFound(format!("no place with id {id}")));
        }
        self.place_graphs.invalidate(id);
        // The index's lock is a blocking one: taken off the async workers.
        let tombstones = self
            .cpu_in(Lane::Interactive, move |s| {
                let loaded = s.loaded()?;
                let mut engine = loaded
                    .engine
                    .write()
                    .map_err(|_| ServiceError::Internal("index lock poisoned".into()))?;
                engine.remove(id);
                loaded.record_len(&engine);
                drop(engine);
                // The place is out of the results already; the refresh takes it out of the
                // idf, beside the queries.
                s.refresh_index()?;
                let engine = loaded
                    .engine
                    .read()
                    .map_err(|_| ServiceError::Internal("index lock poisoned".into()))?;
                Ok(engine.tombstone_ratio())
            })
            .await?;
        self.compact_soon(tombstones);
        self.settle_soon();
        Ok(())
    }

    pub async fn list_places(&self, filter: PlaceFilter) -> Result<PlacePageOut, ServiceError> {
        let page = self.store.list_places(&filter).await?;
        Ok(PlacePageOut {
            places: page
                .places
                .into_iter()
                .map(|p| PlaceSummaryOut {
                    id: p.id,
                    traversal: p.traversal,
                    key: p.key,
                    location: Location {
                        lat: p.lat,
                        lon: p.lon,
                    },
                    nodes: p.nodes,
                    edges: p.edges,
                    updated_at: p.updated_at,
                })
                .collect(),
            next_cursor: page.next_cursor,
        })
    }
}

pub fn place_out(p: StoredPlace) -> Result<PlaceOut, ServiceError> {
    let graph: SceneGraph = serde_json::from_value(p.graph)
        .map_err(|e| ServiceError::Internal(format!("stored graph of place {}: {e}", p.id)))?;
    let stats = stats(&graph);
    Ok(PlaceOut {
        id: p.id,
        traversal: p.traversal,
        key: p.key,
        location: Location {
            lat: p.lat,
            lon: p.lon,
        },
        graph,
        stats,
        frames: p
            .frames
            .into_iter()
            .enumerate()
            .map(|(index, f)| FrameOut {
                index,
                kind: f.kind.to_string(),
                image_sha256: f.image_sha256,
                description: f.description,
                captioner: f.captioner,
                parser: f.parser,
                graph: f.graph,
            })
            .collect(),
        created_at: p.created_at,
        updated_at: p.updated_at,
        outcome: None,
    })
}
