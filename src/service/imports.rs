//! Batch imports of traversal JSONL. While the upload streams in, it is stored in the
//! database in chunks of whole lines; then a job processes it in batches. Each batch's
//! places, its per-line errors and the job's progress (`next_line`) commit in one
//! transaction, so an interrupted job resumes where its last batch ended: nothing is lost and,
//! since upserts are idempotent on (traversal, key), nothing is duplicated.
//!
//! A job is worked on by the server holding its lease (`store.job_lease_ms`), renewed with
//! every batch and by a heartbeat. Every server looks for jobs whose lease ran out (its
//! holder killed, or cut off from the database) and takes them over. On a shared
//! PostgreSQL that is any replica: the upload is in the database, not on the dead replica's
//! disk, and cancelling marks the job there, where its worker sees it.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use futures_util::{Stream, StreamExt};
use tokio::io::AsyncReadExt;
use tracing::Instrument;

use super::Service;
use super::api::{ImportAccepted, ImportLineError, ImportStatus};
use super::cpu_pool::Lane;
use super::error::ServiceError;
use super::places::{BuiltPlace, DEFAULT_TRAVERSAL, PreparedPlace};
use crate::store::{
    FrameKind, Job, JobStatus, Lease, NewFrame, NewJob, Store, StoreError, UPLOAD_IN_DATABASE,
    UploadChunk,
};
use crate::traversal::parse_line;

/// Lines processed per transaction.
const BATCH_LINES: usize = 64;
/// An import's places are searchable within this of the last refresh, plus the refresh's own
/// time (~130 ms at 5–10k places): refreshing once per batch instead spent ~40 % of an
/// import's CPU on recomputing every place's weights.
const IMPORT_REFRESH_WITHIN: std::time::Duration = std::time::Duration::from_millis(750);
/// Lines parsed per CPU job (a few ms each): requests overtake an import between jobs.
const PARSE_JOB_LINES: usize = 8;
/// Per-line errors listed by `GET /imports/{id}`.
const ERRORS_LISTED: u32 = 100;
/// Bytes of whole lines per stored chunk of an upload (a longer line makes a longer chunk).
const CHUNK_BYTES: usize = 1 << 20;
/// A server takes over others' jobs only while it works on fewer than this many.
const CLAIMED_JOBS: usize = 2;
/// An upload with no job whose newest chunk is this old was cut off by a dying server.
pub(super) const ORPHAN_UPLOAD_MS: i64 = 3_600_000;

pub struct ImportRunner {
    /// This server in the leases it takes: host, process id and a random part.
    replica: String,
    claims: AtomicU64,
    shutdown: AtomicBool,
    /// The jobs this server works on, by lease owner.
    running: Mutex<HashMap<String, tokio::task::JoinHandle<()>>>,
}

impl Default for ImportRunner {
    fn default() -> Self {
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map(|h| h.trim().to_owned())
            .unwrap_or_default();
        let random = uuid::Uuid::new_v4().simple().to_string();
        Self {
            replica: format!(
                "{}:{}:{}",
                if host.is_empty() { "t2g" } else { &host },
                std::process::id(),
                &random[..8]
            ),
            claims: AtomicU64::new(0),
            shutdown: AtomicBool::new(false),
            running: Mutex::new(HashMap::new()),
        }
    }
}

impl ImportRunner {
    /// This server's name in import leases (`GET /imports/{id}` shows it as `worker`).
    pub fn replica(&self) -> &str {
        &self.replica
    }

    /// A new lease, unique to this claim: `replica#n`.
    fn lease(&self, ms: u64) -> Lease {
        let n = self.claims.fetch_add(1, Ordering::Relaxed) + 1;
        Lease {
            owner: format!("{}#{n}", self.replica),
            ms: i64::try_from(ms).unwrap_or(i64::MAX),
        }
    }

    fn working_on(&self) -> usize {
        self.running.lock().map_or(usize::MAX, |mut r| {
            r.retain(|_, h| !h.is_finished());
            r.len()
        })
    }

    /// Stops every job after its current batch and gives up its lease: another server takes
    /// it over at once, or this one when it starts again.
    pub async fn shutdown(&self) {
        self.shutdown.store(true, Ordering::SeqCst);
        let handles: Vec<_> = match self.running.lock() {
            Ok(mut r) => r.drain().map(|(_, h)| h).collect(),
            Err(_) => Vec::new(),
        };
        for h in handles {
            let _ = h.await;
        }
    }
}

/// How a worker stopped short of the end of its job, or that it got there.
#[derive(Debug, PartialEq, Eq)]
enum Ended {
    /// Through the whole upload (the job may have been cancelled meanwhile).
    Done,
    /// The server is shutting down; the lease was given up.
    Shutdown,
    /// Another server took the job over, or it was cancelled or finished elsewhere.
    LeaseLost,
}

impl Service {
    fn spool_dir(&self) -> PathBuf {
        self.config.server.data_dir.join("imports")
    }

    /// `POST /imports`: stores the body, creates the job and starts it.
    pub async fn start_import<S, E>(
        self: &Arc<Self>,
        traversal: Option<String>,
        mut body: S,
    ) -> Result<ImportAccepted, ServiceError>
    where
        S: Stream<Item = Result<bytes::Bytes, E>> + Unpin,
        E: std::fmt::Display,
    {
        self.loaded()?;
        if let Some(t) = &traversal
            && (t.trim().is_empty() || t.len() > 256)
        {
            return Err(ServiceError::Invalid(
                "traversal: must be 1 to 256 bytes".into(),
            ));
        }
        let id = uuid::Uuid::new_v4().to_string();
        // Deletes the stored chunks however this ends short of a job: an error, or the
        // request future dropped when the client goes away.
        let mut guard = UploadGuard(Some((self.store.clone(), id.clone())));
        let mut upload = ChunkWriter::new(&self.store, &id);
        let limit = self.config.limits.max_import_bytes;
        let idle_ms = self.config.limits.import_idle_timeout_ms;
        let idle = std::time::Duration::from_millis(idle_ms);
        let max_line = self.config.limits.max_import_line_bytes;
        let (mut size, mut lines, mut line_len) = (0u64, 0i64, 0usize);
        // The upload may take as long as the client needs (it is outside
        // `server.request_timeout_ms`), but not stall.
        while let Some(chunk) = tokio::time::timeout(idle, body.next()).await.map_err(|_| {
            ServiceError::UploadIdle(format!(
                "import: no data for {idle_ms} ms (limits.import_idle_timeout_ms) \
                     after {size} bytes; the upload was discarded"
            ))
        })? {
            let chunk = chunk.map_err(|e| ServiceError::BadRequest(format!("upload: {e}")))?;
            size += chunk.len() as u64;
            if size > limit {
                return Err(ServiceError::TooLarge(format!(
                    "import: more than limits.max_import_bytes = {limit}"
                )));
            }
            // Lines are read whole when the job runs: refuse one that would not fit now,
            // while the client is still there to hear it.
            for &b in chunk.iter() {
                if b == b'\n' {
                    lines += 1;
                    line_len = 0;
                } else {
                    line_len += 1;
                    if line_len > max_line {
                        return Err(ServiceError::TooLarge(format!(
                            "import line {}: more than limits.max_import_line_bytes = {max_line}",
                            lines + 1
                        )));
                    }
                }
            }
            upload.push(&chunk).await?;
        }
        if size == 0 {
            return Err(ServiceError::Invalid("import: the body is empty".into()));
        }
        let lines = upload.finish().await?;
        let lease = self.imports.lease(self.config.store.job_lease_ms);
        let job = self
            .store
            .create_job(&NewJob {
                id: Some(id),
                traversal,
                source_path: UPLOAD_IN_DATABASE.to_owned(),
                total: Some(lines),
                lease: Some(lease.clone()),
            })
            .await?;
        guard.0 = None;
        metrics::counter!("t2g_imports_total", "event" => "created").increment(1);
        let accepted = ImportAccepted {
            job_id: job.id.clone(),
            status: job.status.to_string(),
            total: lines,
        };
        self.spawn_job(job, lease);
        Ok(accepted)
    }

    /// Works on `job` under `lease` in a task of its own.
    fn spawn_job(self: &Arc<Self>, job: Job, lease: Lease) {
        let this = self.clone();
        let owner = lease.owner.clone();
        // Not under the request that started it: the job outlives the request.
        let span = tracing::info_span!(parent: None, "import", job = %job.id, lease = %lease.owner);
        let handle = tokio::spawn(
            async move {
                let id = job.id.clone();
                match this.run_job(job, &lease).await {
                    Ok(Ended::Done) => {}
                    Ok(Ended::Shutdown) => {
                        tracing::info!("shutting down: the import is left to be taken over");
                    }
                    Ok(Ended::LeaseLost) => {
                        tracing::info!("the import was taken over, cancelled or finished elsewhere");
                        metrics::counter!("t2g_imports_total", "event" => "lease_lost")
                            .increment(1);
                    }
                    // The database (or this server) is going away: the job is not at fault.
                    // Its lease runs out, and whoever reaches the database next takes it.
                    Err(ServiceError::Unavailable(why)) => {
                        tracing::warn!(error = %why, "import interrupted; it resumes when its lease runs out");
                        metrics::counter!("t2g_imports_total", "event" => "interrupted")
                            .increment(1);
                    }
                    Err(e) => {
                        tracing::error!(error = %e, "import failed");
                        // Only the lease's holder may end the job.
                        if let Ok(true) = this.store.renew_lease(&id, &lease).await {
                            let _ = this
                                .store
                                .set_job_status(&id, JobStatus::Failed, Some(&e.to_string()))
                                .await;
                            metrics::counter!("t2g_imports_total", "event" => "failed")
                                .increment(1);
                        }
                    }
                }
            }
            .instrument(span),
        );
        if let Ok(mut running) = self.imports.running.lock() {
            running.retain(|_, h| !h.is_finished());
            running.insert(owner, handle);
        }
    }

    /// Takes over jobs nobody works on (their lease free or run out) while this server works
    /// on fewer than [`CLAIMED_JOBS`], checking a few times per lease.
    pub(super) async fn claim_jobs(self: Arc<Self>) {
        let lease_ms = self.config.store.job_lease_ms;
        let mut every =
            tokio::time::interval(Duration::from_millis((lease_ms / 4).clamp(100, 1000)));
        every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            every.tick().await;
            if self.imports.shutdown.load(Ordering::SeqCst) {
                return;
            }
            while self.imports.working_on() < CLAIMED_JOBS {
                let lease = self.imports.lease(lease_ms);
                match self.store.claim_job(&lease).await {
                    Ok(Some(job)) => {
                        tracing::info!(job = %job.id, next_line = job.next_line, previous = ?job.lease_owner, lease = %lease.owner, "took over an import");
                        metrics::counter!("t2g_imports_total", "event" => "claimed").increment(1);
                        self.spawn_job(job, lease);
                    }
                    Ok(None) => break,
                    Err(e) => {
                        tracing::debug!(error = %e, "could not look for imports to take over");
                        break;
                    }
                }
            }
        }
    }

    async fn run_job(self: &Arc<Self>, job: Job, lease: &Lease) -> Result<Ended, ServiceError> {
        if job.status.is_terminal() {
            return Ok(Ended::Done);
        }
        let id = job.id.as_str();
        self.store
            .set_job_status(id, JobStatus::Running, None)
            .await?;
        let lost = Arc::new(AtomicBool::new(false));
        let _heartbeat = AbortOnDrop(tokio::spawn(heartbeat(
            self.store.clone(),
            job.id.clone(),
            lease.clone(),
            lost.clone(),
        )));
        let max_line = self.config.limits.max_import_line_bytes;
        // The 0-based number of the next line to read.
        let mut line = job.next_line.max(0);
        let mut batch: Vec<(usize, Vec<u8>)> = Vec::with_capacity(BATCH_LINES);
        loop {
            let chunk = self.store.upload_chunk(id, line).await?;
            let at_end = chunk.is_none();
            if let Some(chunk) = chunk {
                let texts = chunk.data.split(|&b| b == b'\n');
                for (n, text) in (chunk.first_line..chunk.first_line + chunk.lines).zip(texts) {
                    if n < line {
                        continue;
                    }
                    batch.push((
                        usize::try_from(n).unwrap_or(usize::MAX).saturating_add(1),
                        text.to_vec(),
                    ));
                    if batch.len() >= BATCH_LINES {
                        if let Some(stop) = self.stop_before_batch(id, lease, &lost).await {
                            return Ok(stop);
                        }
                        if !self
                            .import_batch(&job, lease, std::mem::take(&mut batch), max_line)
                            .await?
                        {
                            return Ok(Ended::LeaseLost);
                        }
                    }
                }
                line = chunk.first_line + chunk.lines;
            }
            if at_end {
                break;
            }
        }
        if !batch.is_empty() {
            if let Some(stop) = self.stop_before_batch(id, lease, &lost).await {
                return Ok(stop);
            }
            if !self.import_batch(&job, lease, batch, max_line).await? {
                return Ok(Ended::LeaseLost);
            }
        }
        // A succeeded job's places are all searchable, scored as a fresh build on the
        // places would score them.
        self.cpu_in(Lane::Background, |s| s.settle_index()).await?;
        let now = self
            .store
            .set_job_status(id, JobStatus::Succeeded, None)
            .await?;
        if now.status == JobStatus::Succeeded {
            metrics::counter!("t2g_imports_total", "event" => "succeeded").increment(1);
        }
        Ok(Ended::Done)
    }

    /// Why not to start another batch, if there is a reason: shutting down (the lease is
    /// given up), or the lease lost.
    async fn stop_before_batch(&self, id: &str, lease: &Lease, lost: &AtomicBool) -> Option<Ended> {
        if self.imports.shutdown.load(Ordering::SeqCst) {
            if let Err(e) = self.store.release_lease(id, lease).await {
                tracing::warn!(error = %e, "could not give up the import's lease; it runs out instead");
            }
            return Some(Ended::Shutdown);
        }
        lost.load(Ordering::SeqCst).then_some(Ended::LeaseLost)
    }

    async fn import_batch(
        self: &Arc<Self>,
        job: &Job,
        lease: &Lease,
        lines: Vec<(usize, Vec<u8>)>,
        max_line: usize,
    ) -> Result<bool, ServiceError> {
        let last_line = lines.last().map_or(0, |(n, _)| *n);
        let default_traversal = job
            .traversal
            .clone()
            .unwrap_or_else(|| DEFAULT_TRAVERSAL.to_owned());
        // Parse and merge in the CPU pool's background lane, in small jobs side by side (see
        // `cpu_pool`); each line fails on its own.
        let jobs = lines.chunks(PARSE_JOB_LINES).map(|chunk| {
            let chunk = chunk.to_vec();
            let default_traversal = default_traversal.clone();
            self.cpu_in(Lane::Background, move |s| {
                let mut built: Vec<(usize, BuiltPlace)> = Vec::new();
                let mut errors: Vec<(usize, String)> = Vec::new();
                for (line, bytes) in chunk {
                    let Ok(text) = std::str::from_utf8(&bytes) else {
                        errors.push((line, "the line is not valid UTF-8".to_owned()));
                        continue;
                    };
                    let text = text.strip_suffix('\r').unwrap_or(text);
                    if text.trim().is_empty() {
                        continue;
                    }
                    if text.len() > max_line {
                        errors.push((
                            line,
                            format!("line of {} bytes, more than limits.max_import_line_bytes = {max_line}", text.len()),
                        ));
                        continue;
                    }
                    match s.build_record(line, text, &default_traversal) {
                        Ok(b) => built.push(b),
                        Err(e) => errors.push((line, e)),
                    }
                }
                Ok((built, errors))
            })
        });
        let mut built = Vec::new();
        let mut errors = Vec::new();
        for (b, e) in futures_util::future::try_join_all(jobs).await? {
            built.extend(b);
            errors.extend(e);
        }
        let lines_of: Vec<usize> = built.iter().map(|b| b.0).collect();
        let prepared = self
            .embed_places_in(
                Lane::Background,
                built.into_iter().map(|(_, b)| b).collect(),
            )
            .await?;
        let rows: Vec<(usize, crate::store::NewPlace)> = lines_of
            .iter()
            .copied()
            .zip(prepared.iter().map(|p| p.new.clone()))
            .collect();
        errors.sort_unstable();
        // Not written if the job was cancelled or taken over while this batch was built.
        let ids = match self
            .store
            .upsert_places_for_job(&job.id, lease, &rows, &errors, last_line)
            .await
        {
            Ok(ids) => ids,
            Err(StoreError::LeaseLost(why)) => {
                tracing::info!(%why, "batch not written");
                return Ok(false);
            }
            Err(e) => return Err(e.into()),
        };
        // Indexed in the background lane, and searchable within IMPORT_REFRESH_WITHIN (the
        // refresh is computed beside the queries, see `index_places`).
        let indexed: Vec<(i64, _)> = ids.iter().map(|(id, _)| *id).zip(prepared).collect();
        let tombstones = self
            .cpu_in(Lane::Background, move |s| {
                let batch: Vec<(i64, &PreparedPlace)> =
                    indexed.iter().map(|(id, p)| (*id, p)).collect();
                s.index_places(&batch, false)
            })
            .await?;
        self.refresh_within(IMPORT_REFRESH_WITHIN).await?;
        // An import that stops short of its end is still settled once writes pause.
        self.settle_soon();
        // Re-imported places leave their earlier versions behind as tombstones.
        self.compact_soon(tombstones);
        metrics::counter!("t2g_import_lines_total", "outcome" => "ok").increment(rows.len() as u64);
        metrics::counter!("t2g_import_lines_total", "outcome" => "error")
            .increment(errors.len() as u64);
        Ok(true)
    }

    /// One traversal line → its place graph and frame provenance, or the reason it failed.
    fn build_record(
        &self,
        line: usize,
        text: &str,
        default_traversal: &str,
    ) -> Result<(usize, BuiltPlace), String> {
        let record = parse_line(line, text).map_err(|e| e.to_string())?;
        let traversal = record
            .traversal
            .clone()
            .unwrap_or_else(|| default_traversal.to_owned());
        self.check_place_fields(&traversal, &record.key, record.location)
            .map_err(|e| e.to_string())?;
        if record.frames.len() > self.config.limits.max_frames {
            return Err(format!(
                "{} frames, more than limits.max_frames = {}",
                record.frames.len(),
                self.config.limits.max_frames
            ));
        }
        // Each frame is parsed once: its graph is stored with the frame and merged.
        let (graph, frame_graphs) = self
            .builder
            .build_with_frames(&record.frames)
            .map_err(|e| e.to_string())?;
        if graph.nodes.is_empty() {
            return Err("no static object was recognised in the frames".into());
        }
        let mut frames = Vec::with_capacity(record.frames.len());
        for (f, g) in record.frames.iter().zip(&frame_graphs) {
            let (kind, description, parser) = match f {
                crate::place::FrameInput::Description { description, .. } => {
                    (FrameKind::Description, Some(description.clone()), "rules")
                }
                crate::place::FrameInput::Graph { .. } => (FrameKind::Graph, None, "client"),
            };
            frames.push(NewFrame {
                kind,
                image_sha256: None,
                description,
                graph: serde_json::to_value(g).map_err(|e| e.to_string())?,
                captioner: None,
                parser: parser.to_owned(),
            });
        }
        Ok((
            line,
            BuiltPlace {
                traversal,
                key: record.key,
                location: record.location,
                graph,
                frames,
                frame_graphs,
            },
        ))
    }

    pub async fn import_status(&self, id: &str) -> Result<ImportStatus, ServiceError> {
        let Some(job) = self.store.get_job(id).await? else {
            return Err(ServiceError::NotFound(format!("no import {id}")));
        };
        let errors = self.store.job_errors(id, ERRORS_LISTED + 1, 0).await?;
        let truncated = errors.len() > ERRORS_LISTED as usize;
        let processed = (job.done + job.failed) as f64;
        let now = crate::store::now_ms();
        let rate = job.started_at.map(|s| {
            let end = job.finished_at.unwrap_or(now);
            let seconds = ((end - s) as f64 / 1e3).max(1e-3);
            processed / seconds
        });
        let eta_s = match (rate, job.total, job.status) {
            (Some(r), Some(t), JobStatus::Running) if r > 0.0 => {
                Some(((t as f64 - processed).max(0.0)) / r)
            }
            _ => None,
        };
        Ok(ImportStatus {
            job_id: job.id,
            status: job.status.to_string(),
            total: job.total,
            done: job.done,
            failed: job.failed,
            rate,
            eta_s,
            created_at: job.created_at,
            started_at: job.started_at,
            finished_at: job.finished_at,
            error: job.error,
            worker: job.lease_owner,
            lease_until: job.lease_until.filter(|_| !job.status.is_terminal()),
            errors: errors
                .into_iter()
                .take(ERRORS_LISTED as usize)
                .map(|e| ImportLineError {
                    line: e.line,
                    message: e.message,
                })
                .collect(),
            errors_truncated: truncated,
        })
    }

    /// `DELETE /imports/{id}`: cancels a queued or running job. Whichever server works on it
    /// writes no further batch: its next commit and its heartbeat find the job cancelled.
    pub async fn cancel_import(&self, id: &str) -> Result<ImportStatus, ServiceError> {
        let Some(job) = self.store.get_job(id).await? else {
            return Err(ServiceError::NotFound(format!("no import {id}")));
        };
        if job.status.is_terminal() {
            return Err(ServiceError::Conflict(format!(
                "import {id} already {}: only queued or running imports can be cancelled",
                job.status
            )));
        }
        self.store.cancel_job(id).await?;
        self.import_status(id).await
    }
}

/// Renews `lease` a few times per its length while the job runs, so that a batch slower than
/// the lease (a long line, a slow encoder) does not lose it; marks `lost` when it no longer
/// holds (taken over, cancelled).
async fn heartbeat(store: Store, id: String, lease: Lease, lost: Arc<AtomicBool>) {
    let every = Duration::from_millis(u64::try_from(lease.ms / 3).unwrap_or(1000).max(100));
    loop {
        tokio::time::sleep(every).await;
        match store.renew_lease(&id, &lease).await {
            Ok(true) => {}
            Ok(false) => {
                lost.store(true, Ordering::SeqCst);
                return;
            }
            // The database is away: the next batch finds out whether the lease survived.
            Err(e) => tracing::warn!(job = %id, error = %e, "could not renew an import's lease"),
        }
    }
}

/// Aborts a task when dropped.
struct AbortOnDrop(tokio::task::JoinHandle<()>);

impl Drop for AbortOnDrop {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// Cuts an upload into chunks of whole lines as it streams in, and stores each.
struct ChunkWriter<'a> {
    store: &'a Store,
    job_id: &'a str,
    pending: Vec<u8>,
    seq: i64,
    lines: i64,
}

impl<'a> ChunkWriter<'a> {
    fn new(store: &'a Store, job_id: &'a str) -> Self {
        Self {
            store,
            job_id,
            pending: Vec::new(),
            seq: 0,
            lines: 0,
        }
    }

    async fn push(&mut self, bytes: &[u8]) -> Result<(), StoreError> {
        self.pending.extend_from_slice(bytes);
        if self.pending.len() >= CHUNK_BYTES
            && let Some(end) = self.pending.iter().rposition(|&b| b == b'\n')
        {
            let rest = self.pending.split_off(end + 1);
            let whole = std::mem::replace(&mut self.pending, rest);
            self.store_chunk(whole).await?;
        }
        Ok(())
    }

    /// Stores what is left (ending its last line) and returns the upload's line count.
    async fn finish(mut self) -> Result<i64, StoreError> {
        if !self.pending.is_empty() {
            let mut last = std::mem::take(&mut self.pending);
            if last.last() != Some(&b'\n') {
                last.push(b'\n');
            }
            self.store_chunk(last).await?;
        }
        Ok(self.lines)
    }

    async fn store_chunk(&mut self, data: Vec<u8>) -> Result<(), StoreError> {
        let lines = data.iter().filter(|&&b| b == b'\n').count() as i64;
        let chunk = UploadChunk {
            first_line: self.lines,
            lines,
            data,
        };
        self.store
            .put_upload_chunk(self.job_id, self.seq, &chunk)
            .await?;
        self.seq += 1;
        self.lines += lines;
        Ok(())
    }
}

/// Deletes the stored chunks of an upload that did not become a job, unless disarmed.
struct UploadGuard(Option<(Store, String)>);

impl Drop for UploadGuard {
    fn drop(&mut self) {
        if let Some((store, id)) = self.0.take()
            && let Ok(runtime) = tokio::runtime::Handle::try_current()
        {
            runtime.spawn(async move {
                if let Err(e) = store.delete_upload(&id).await {
                    // Swept by age later (`ORPHAN_UPLOAD_MS`).
                    tracing::warn!(upload = %id, error = %e, "could not remove a cut-off upload");
                }
            });
        }
    }
}

/// Moves the uploads of jobs that older versions spooled to files into the database, then
/// empties the spool directory: what is left there is uploads cut off by a shutdown, which
/// nobody can finish, and files of jobs that ended. Runs before jobs are claimed.
pub async fn adopt_spooled_uploads(service: &Service) -> anyhow::Result<()> {
    let dir = service.spool_dir();
    if !tokio::fs::try_exists(&dir).await? {
        return Ok(());
    }
    for job in service.store.unfinished_jobs().await? {
        if job.source_path == UPLOAD_IN_DATABASE {
            continue;
        }
        let path = Path::new(&job.source_path);
        match tokio::fs::File::open(path).await {
            Ok(mut file) => {
                // From scratch each time: a start-up killed half-way left part of it.
                service.store.delete_upload(&job.id).await?;
                let mut upload = ChunkWriter::new(&service.store, &job.id);
                let mut buf = vec![0u8; 1 << 16];
                loop {
                    let n = file.read(&mut buf).await?;
                    if n == 0 {
                        break;
                    }
                    upload.push(&buf[..n]).await?;
                }
                upload.finish().await?;
                service
                    .store
                    .set_job_source(&job.id, UPLOAD_IN_DATABASE)
                    .await?;
                tracing::info!(job = %job.id, file = %path.display(), "moved a spooled upload into the database");
            }
            Err(e) => {
                service
                    .store
                    .set_job_status(
                        &job.id,
                        JobStatus::Failed,
                        Some(&format!(
                            "the spooled upload {} is gone: {e}",
                            path.display()
                        )),
                    )
                    .await?;
            }
        }
    }
    let mut entries = tokio::fs::read_dir(&dir).await?;
    let mut removed = 0;
    while let Some(entry) = entries.next_entry().await? {
        if entry.file_type().await?.is_file() {
            tokio::fs::remove_file(entry.path()).await?;
            removed += 1;
        }
    }
    let _ = tokio::fs::remove_dir(&dir).await;
    if removed > 0 {
        tracing::info!(files = removed, "emptied the old import spool directory");
    }
    Ok(())
}
