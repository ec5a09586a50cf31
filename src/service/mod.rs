//! The service behind `t2g serve`: the store, the models and the ranking engine, and the
//! operations the HTTP routes call (upsert a place, query, explain, import).
//!
//! Start-up is two-phase so that `/healthz` answers at once and `/readyz` turns true only when
//! the models are loaded and the in-memory index is rebuilt from SQLite: [`Service::open`]
//! opens the database, [`Service::load`] does the rest.

pub mod api;
pub mod compaction;
pub mod config;
pub mod cpu_pool;
pub mod db_breaker;
pub mod embed_queue;
pub mod error;
pub mod explained;
pub mod follow;
pub mod frames;
pub mod imports;
pub mod index;
pub mod matches;
pub mod models;
pub mod place_graphs;
pub mod places;
pub mod query;

use std::sync::{Arc, OnceLock, RwLock};
use std::time::{Duration, Instant};

pub use error::ServiceError;

use crate::caption::captioner::VlmCaptioner;
use crate::caption::client::{ChatClient, ModelRole};
use crate::config::Config;
use crate::parse::llm::LlmParser;
use crate::place::PlaceBuilder;
use crate::search::Engine;
use crate::store::Store;
use models::Models;

/// What is only there once start-up finished.
pub struct Loaded {
    pub models: Models,
    pub engine: RwLock<Engine>,
    /// The index's statistics when last read without waiting ([`Loaded::index_stats`]).
    last_stats: std::sync::Mutex<Option<crate::search::engine::EngineStats>>,
    /// Places in the index, stored by each writer before it releases the write lock, so
    /// that readers count them without waiting ([`Loaded::index_len`]).
    places: std::sync::atomic::AtomicUsize,
    /// Held while a writer refreshes the index ([`Service::refresh_index`]): one refresh
    /// at a time, so that writers that come together share one rather than each computing
    /// its own.
    refreshing: std::sync::Mutex<()>,
    /// When a refresh was last put in use ([`Service::refresh_within`]).
    last_refresh: std::sync::Mutex<std::time::Instant>,
    /// Whether a refresh is scheduled ([`Service::refresh_within`]).
    refresh_scheduled: std::sync::atomic::AtomicBool,
    /// Whether a full refresh is scheduled ([`Service::settle_soon`]).
    settle_scheduled: std::sync::atomic::AtomicBool,
}

impl Loaded {
    /// The index's statistics, without waiting for a writer: `/readyz` and `/metrics` run
    /// on the async threads and must answer while an import batch holds the write lock.
    /// During one, the figures are those of the last read.
    pub fn index_stats(&self) -> Option<crate::search::engine::EngineStats> {
        let mut last = self.last_stats.lock().ok()?;
        if let Ok(engine) = self.engine.try_read() {
            *last = Some(engine.stats());
        }
        *last
    }

    /// Places in the index, without waiting for a writer.
    pub fn index_len(&self) -> usize {
        self.places.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Called by writers with the index they hold: keeps [`Self::index_len`] and the
    /// `t2g_index_places` gauge in step.
    pub(crate) fn record_len(&self, engine: &Engine) {
        let places = engine.len();
        self.places
            .store(places, std::sync::atomic::Ordering::Relaxed);
        metrics::gauge!("t2g_index_places").set(places as f64);
    }
}

/// How long the change log keeps a change that replicas follow (`follow`).
const CHANGE_LOG_KEEP_MS: i64 = 3_600_000;

pub struct Service {
    pub config: Config,
    pub store: Store,
    pub builder: PlaceBuilder,
    pub captioner: Option<VlmCaptioner>,
    pub llm_parser: Option<LlmParser>,
    /// Fetches `image_url` frames, refusing internal addresses (SSRF).
    pub images: crate::fetch::GuardedFetcher,
    /// Runs CPU-bound work (GAT, search, matched nodes, import batches), `cpu_workers` at
    /// a time.
    pub cpu: cpu_pool::CpuPool,
    pub imports: imports::ImportRunner,
    pub matches: matches::MatchLog,
    /// Query graphs waiting for their embedding, computed together.
    pub embed_queue: embed_queue::EmbedQueue,
    /// Place graphs of recent results, parsed.
    pub place_graphs: place_graphs::PlaceGraphCache,
    /// How far the index has followed other replicas' writes (PostgreSQL).
    pub follow: follow::FollowState,
    pub compaction: compaction::Compaction,
    /// What CPU workers may wait for from the database (caches read on them).
    pub db_breaker: Arc<db_breaker::DbBreaker>,
    loaded: OnceLock<Loaded>,
    load_error: OnceLock<String>,
    started: Instant,
}

impl Service {
    /// Opens the database and sets up the clients; models and index come with [`Self::load`].
    pub async fn open(config: Config) -> anyhow::Result<Arc<Self>> {
        let imports = imports::ImportRunner::default();
        // Changes it logs name this server, so that its follower skips its own writes.
        let store = Store::open(&config.server.data_dir, &config.store)
            .await?
            .with_origin(imports.replica());
        let builder = PlaceBuilder::from_config(&config.graph)?;
        let captioner = if config.vlm.base_url.trim().is_empty() {
            None
        } else {
            Some(VlmCaptioner::new(ChatClient::new(
                ModelRole::Vlm,
                config.vlm.clone(),
            )?))
        };
        let llm_parser = if config.llm.base_url.trim().is_empty() {
            None
        } else {
            Some(LlmParser::new(ChatClient::new(
                ModelRole::Llm,
                config.llm.clone(),
            )?))
        };
        if config.parse.backend == config::ParserBackend::Llm && llm_parser.is_none() {
            anyhow::bail!("parse.backend = \"llm\" needs llm.base_url and llm.model");
        }
        let workers = match config.server.cpu_workers {
            0 => std::thread::available_parallelism().map_or(2, |n| n.get()),
            n => n,
        };
        let matches = matches::MatchLog::start(store.clone());
        Ok(Arc::new(Self {
            store,
            builder,
            captioner,
            llm_parser,
            images: crate::fetch::GuardedFetcher::new(crate::fetch::Allowlist::parse(
                &config.limits.image_url_allowlist,
            )?),
            cpu: cpu_pool::CpuPool::start_with(
                workers,
                &tokio::runtime::Handle::current(),
                cpu_pool::Admission {
                    max_queued: config.server.max_queued,
                    max_wait: Duration::from_millis(config.server.max_queue_wait_ms),
                },
            )?,
            imports,
            matches,
            embed_queue: embed_queue::EmbedQueue::default(),
            place_graphs: place_graphs::PlaceGraphCache::default(),
            follow: follow::FollowState::default(),
            compaction: compaction::Compaction::default(),
            db_breaker: Arc::default(),
            loaded: OnceLock::new(),
            load_error: OnceLock::new(),
            started: Instant::now(),
            config,
        }))
    }

    /// Loads the models, rebuilds the index from SQLite, then resumes unfinished imports.
    pub async fn load(self: &Arc<Self>) -> anyhow::Result<()> {
        let started = Instant::now();
        let this = self.clone();
        let handle = tokio::runtime::Handle::current();
        let models = tokio::task::spawn_blocking(move || {
            Models::load(
                &this.config.models,
                &this.config.search,
                this.store.clone(),
                handle,
                this.db_breaker.clone(),
            )
        })
        .await??;
        imports::adopt_spooled_uploads(self).await?;
        // Read before the rebuild: changes committed meanwhile are applied again (harmless).
        let followed_from = self.store.latest_change().await?;
        let engine = index::rebuild(self, &models).await?;
        tracing::info!(
            places = engine.len(),
            seconds = started.elapsed().as_secs_f64(),
            "index rebuilt from the database"
        );
        let places = std::sync::atomic::AtomicUsize::new(engine.len());
        metrics::gauge!("t2g_index_places").set(engine.len() as f64);
        if self
            .loaded
            .set(Loaded {
                models,
                engine: RwLock::new(engine),
                last_stats: std::sync::Mutex::new(None),
                places,
                refreshing: std::sync::Mutex::new(()),
                last_refresh: std::sync::Mutex::new(std::time::Instant::now()),
                refresh_scheduled: std::sync::atomic::AtomicBool::new(false),
                settle_scheduled: std::sync::atomic::AtomicBool::new(false),
            })
            .is_err()
        {
            anyhow::bail!("the service was already loaded");
        }
        tokio::spawn(self.clone().follow_changes(followed_from));
        if !self.store.is_shared() {
            // A SQLite file has one server: the leases in it are its previous process's.
            self.store.release_all_leases().await?;
        }
        tokio::spawn(self.clone().claim_jobs());
        Ok(())
    }

    /// Loads models and index (readiness) and prunes expired matches.
    pub fn start_background(self: &Arc<Self>) {
        let loading = self.clone();
        tokio::spawn(async move {
            if let Err(e) = loading.load().await {
                tracing::error!(error = %format!("{e:#}"), "start-up failed");
                loading.set_load_error(format!("{e:#}"));
            } else {
                tracing::info!("ready");
            }
        });
        let pruning = self.clone();
        tokio::spawn(async move {
            let retention = pruning.config.retention.clone();
            let mut every =
                tokio::time::interval(Duration::from_secs(retention.prune_interval_s.max(1)));
            loop {
                every.tick().await;
                let cutoff =
                    crate::store::now_ms() - (retention.matches_hours * 3_600_000.0) as i64;
                match pruning.matches.prune(cutoff).await {
                    Ok(0) => {}
                    Ok(n) => tracing::info!(queries = n, "expired matches pruned"),
                    Err(e) => tracing::warn!(error = %e, "pruning matches failed"),
                }
                // A replica away for longer rebuilds its index at start-up anyway.
                let changes = crate::store::now_ms() - CHANGE_LOG_KEEP_MS;
                if let Err(e) = pruning.store.prune_changes(changes).await {
                    tracing::warn!(error = %e, "pruning the change log failed");
                }
                let uploads = crate::store::now_ms() - imports::ORPHAN_UPLOAD_MS;
                match pruning.store.sweep_uploads(uploads).await {
                    Ok(0) => {}
                    Ok(n) => tracing::info!(chunks = n, "removed uploads cut off by a dead server"),
                    Err(e) => tracing::warn!(error = %e, "sweeping cut-off uploads failed"),
                }
            }
        });
    }

    /// Records why loading failed, for `/readyz`.
    pub fn set_load_error(&self, message: String) {
        let _ = self.load_error.set(message);
    }

    pub fn loaded(&self) -> Result<&Loaded, ServiceError> {
        self.loaded
            .get()
            .ok_or_else(|| match self.load_error.get() {
                Some(e) => ServiceError::Unavailable(format!("start-up failed: {e}")),
                None => ServiceError::NotReady("models and index are loading".into()),
            })
    }

    pub fn is_ready(&self) -> bool {
        self.loaded.get().is_some()
    }

    pub fn load_error(&self) -> Option<&str> {
        self.load_error.get().map(String::as_str)
    }

    pub fn uptime_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }

    /// Runs CPU-bound `f` on the CPU pool (`cpu_workers` at a time, in arrival order), in
    /// the interactive lane: work a request waits for.
    pub async fn cpu<T, F>(self: &Arc<Self>, f: F) -> Result<T, ServiceError>
    where
        T: Send + 'static,
        F: FnOnce(&Self) -> Result<T, ServiceError> + Send + 'static,
    {
        self.cpu_in(cpu_pool::Lane::Interactive, f).await
    }

    /// [`cpu`](Self::cpu) for query work, which admission control may refuse at once
    /// (`server.max_queued`, `server.max_queue_wait_ms`: 503 `/problems/overloaded`).
    pub async fn cpu_admitted<T, F>(
        self: &Arc<Self>,
        work: &'static str,
        f: F,
    ) -> Result<T, ServiceError>
    where
        T: Send + 'static,
        F: FnOnce(&Self) -> Result<T, ServiceError> + Send + 'static,
    {
        let this = self.clone();
        match self.cpu.run_admitted(move || f(&this)).await {
            Err(cpu_pool::PoolError::Overloaded(why)) => {
                metrics::counter!("t2g_overloaded_total", "work" => work).increment(1);
                Err(ServiceError::Overloaded(why))
            }
            other => other?,
        }
    }

    /// [`cpu`](Self::cpu) in the given lane (imports: [`cpu_pool::Lane::Background`], in
    /// small jobs, so that requests overtake them).
    pub async fn cpu_in<T, F>(
        self: &Arc<Self>,
        lane: cpu_pool::Lane,
        f: F,
    ) -> Result<T, ServiceError>
    where
        T: Send + 'static,
        F: FnOnce(&Self) -> Result<T, ServiceError> + Send + 'static,
    {
        let this = self.clone();
        self.cpu.run_in(lane, move || f(&this)).await?
    }
}
