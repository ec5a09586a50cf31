//! Batch imports of traversal JSONL: the upload is spooled to a file in the data directory,
//! then a background job processes it in batches. Each batch's places, its per-line errors and
//! the job's progress (`next_line`) commit in one transaction, so a killed server resumes each
//! unfinished job where its last batch ended: nothing is lost and, since upserts are idempotent
//! on (traversal, key), nothing is duplicated.

use std::collections::HashSet;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use futures_util::{Stream, StreamExt};
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};

use super::Service;
use super::api::{ImportAccepted, ImportLineError, ImportStatus};
use super::cpu_pool::Lane;
use super::error::ServiceError;
use super::places::{BuiltPlace, DEFAULT_TRAVERSAL, PreparedPlace};
use crate::store::{FrameKind, Job, JobStatus, NewFrame, NewJob};
use crate::traversal::parse_line;

/// Lines processed per transaction.
const BATCH_LINES: usize = 64;
/// Lines parsed per CPU job (a few ms each): requests overtake an import between jobs.
const PARSE_JOB_LINES: usize = 8;
/// Per-line errors listed by `GET /imports/{id}`.
const ERRORS_LISTED: u32 = 100;

#[derive(Default)]
pub struct ImportRunner {
    cancelled: Mutex<HashSet<String>>,
    shutdown: AtomicBool,
    running: Mutex<Vec<tokio::task::JoinHandle<()>>>,
}

impl ImportRunner {
    fn is_cancelled(&self, id: &str) -> bool {
        self.cancelled
            .lock()
            .map(|c| c.contains(id))
            .unwrap_or(false)
    }

    /// Stops every job after its current batch; they stay `running` and resume at start-up.
    pub async fn shutdown(&self) {
        self.shutdown.store(true, Ordering::SeqCst);
        let handles: Vec<_> = match self.running.lock() {
            Ok(mut r) => r.drain(..).collect(),
            Err(_) => Vec::new(),
        };
        for h in handles {
            let _ = h.await;
        }
    }
}

impl Service {
    fn spool_dir(&self) -> PathBuf {
        self.config.server.data_dir.join("imports")
    }

    /// `POST /imports`: spools the body, creates the job and starts it.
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
        let dir = self.spool_dir();
        tokio::fs::create_dir_all(&dir)
            .await
            .map_err(ServiceError::internal)?;
        let name = uuid::Uuid::new_v4().simple().to_string();
        let part = dir.join(format!("{name}.jsonl.part"));
        let path = dir.join(format!("{name}.jsonl"));
        let mut file = tokio::fs::File::create(&part)
            .await
            .map_err(ServiceError::internal)?;
        // Removes the spool file however this ends short of a job: an error, or the request
        // future dropped when the client goes away.
        let mut spooled = SpoolGuard(Some(part.clone()));
        let limit = self.config.limits.max_import_bytes;
        let idle_ms = self.config.limits.import_idle_timeout_ms;
        let idle = std::time::Duration::from_millis(idle_ms);
        let max_line = self.config.limits.max_import_line_bytes;
        let (mut size, mut lines, mut last, mut line_len) = (0u64, 0i64, b'\n', 0usize);
        let result: Result<(), ServiceError> = async {
            // The upload may take as long as the client needs (it is outside
            // `server.request_timeout_ms`), but not stall.
            while let Some(chunk) = tokio::time::timeout(idle, body.next())
                .await
                .map_err(|_| {
                    ServiceError::UploadIdle(format!(
                        "import: no data for {idle_ms} ms (limits.import_idle_timeout_ms) \
                         after {size} bytes; the upload was discarded"
                    ))
                })?
            {
                let chunk = chunk.map_err(|e| ServiceError::BadRequest(format!("upload: {e}")))?;
                size += chunk.len() as u64;
                if size > limit {
                    return Err(ServiceError::TooLarge(format!(
                        "import: more than limits.max_import_bytes = {limit}"
                    )));
                }
                // Lines are read whole when the job runs: refuse one that would not fit
                // now, while the client is still there to hear it.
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
                if let Some(&b) = chunk.last() {
                    last = b;
                }
                file.write_all(&chunk)
                    .await
                    .map_err(ServiceError::internal)?;
            }
            if last != b'\n' {
                lines += 1;
                file.write_all(b"\n")
                    .await
                    .map_err(ServiceError::internal)?;
            }
            file.sync_all().await.map_err(ServiceError::internal)?;
            Ok(())
        }
        .await;
        drop(file);
        result?;
        if size == 0 {
            return Err(ServiceError::Invalid("import: the body is empty".into()));
        }
        tokio::fs::rename(&part, &path)
            .await
            .map_err(ServiceError::internal)?;
        spooled.0 = None;
        let job = self
            .store
            .create_job(&NewJob {
                traversal,
                source_path: path.display().to_string(),
                total: Some(lines),
            })
            .await?;
        metrics::counter!("t2g_imports_total", "event" => "created").increment(1);
        self.spawn_job(job.id.clone());
        Ok(ImportAccepted {
            job_id: job.id,
            status: job.status.to_string(),
            total: lines,
        })
    }

    fn spawn_job(self: &Arc<Self>, id: String) {
        let this = self.clone();
        let handle = tokio::spawn(async move {
            if let Err(e) = this.run_job(&id).await {
                tracing::error!(job = %id, error = %e, "import failed");
                let _ = this
                    .store
                    .set_job_status(&id, JobStatus::Failed, Some(&e.to_string()))
                    .await;
                metrics::counter!("t2g_imports_total", "event" => "failed").increment(1);
            }
            // A finished job needs no cancellation mark.
            if let Ok(mut c) = this.imports.cancelled.lock() {
                c.remove(&id);
            }
        });
        if let Ok(mut running) = self.imports.running.lock() {
            running.retain(|h| !h.is_finished());
            running.push(handle);
        }
    }

    async fn run_job(self: &Arc<Self>, id: &str) -> Result<(), ServiceError> {
        let Some(job) = self.store.get_job(id).await? else {
            return Err(ServiceError::NotFound(format!("no import {id}")));
        };
        if job.status.is_terminal() {
            return Ok(());
        }
        self.store
            .set_job_status(id, JobStatus::Running, None)
            .await?;
        let span = tracing::info_span!("import", job = %id);
        let _enter = span.enter();
        let file = tokio::fs::File::open(&job.source_path).await.map_err(|e| {
            ServiceError::Internal(format!("spooled upload {}: {e}", job.source_path))
        })?;
        let mut reader = BufReader::new(file).lines();
        let skip = job.next_line.max(0) as usize;
        let mut line_no = 0usize;
        let mut batch: Vec<(usize, String)> = Vec::with_capacity(BATCH_LINES);
        let max_line = self.config.limits.max_import_line_bytes;
        loop {
            let next = reader
                .next_line()
                .await
                .map_err(|e| ServiceError::Internal(format!("reading the upload: {e}")))?;
            let at_end = next.is_none();
            if let Some(text) = next {
                line_no += 1;
                if line_no > skip {
                    batch.push((line_no, text));
                }
            }
            if batch.len() >= BATCH_LINES || (at_end && !batch.is_empty()) {
                if self.imports.shutdown.load(Ordering::SeqCst) {
                    tracing::info!("shutting down: the import resumes at the next start");
                    return Ok(());
                }
                if self.imports.is_cancelled(id) {
                    return Ok(());
                }
                let lines = std::mem::take(&mut batch);
                self.import_batch(&job, lines, max_line).await?;
            }
            if at_end {
                break;
            }
        }
        if !self.imports.is_cancelled(id) {
            self.store
                .set_job_status(id, JobStatus::Succeeded, None)
                .await?;
            metrics::counter!("t2g_imports_total", "event" => "succeeded").increment(1);
        }
        Ok(())
    }

    async fn import_batch(
        self: &Arc<Self>,
        job: &Job,
        lines: Vec<(usize, String)>,
        max_line: usize,
    ) -> Result<(), ServiceError> {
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
                for (line, text) in chunk {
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
                    match s.build_record(line, &text, &default_traversal) {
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
        if self.imports.is_cancelled(&job.id) {
            // Cancelled while this batch was being built: it is not committed.
            return Ok(());
        }
        let ids = self
            .store
            .upsert_places_for_job(&job.id, &rows, &errors, last_line)
            .await?;
        // Indexed in one hold of the index lock and refreshed with it, in the background
        // lane: the next query finds the index current instead of rebuilding it on its own
        // time (see `index_places`).
        let indexed: Vec<(i64, _)> = ids.iter().map(|(id, _)| *id).zip(prepared).collect();
        self.cpu_in(Lane::Background, move |s| {
            let batch: Vec<(i64, &PreparedPlace)> =
                indexed.iter().map(|(id, p)| (*id, p)).collect();
            s.index_places(&batch, true)
        })
        .await?;
        metrics::counter!("t2g_import_lines_total", "outcome" => "ok").increment(rows.len() as u64);
        metrics::counter!("t2g_import_lines_total", "outcome" => "error")
            .increment(errors.len() as u64);
        Ok(())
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

    /// `DELETE /imports/{id}`: cancels a queued or running job after its current batch.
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
        if let Ok(mut c) = self.imports.cancelled.lock() {
            c.insert(id.to_owned());
        }
        self.store.cancel_job(id).await?;
        self.import_status(id).await
    }
}

/// Deletes the spool file of an upload that did not become a job, unless disarmed.
struct SpoolGuard(Option<PathBuf>);

impl Drop for SpoolGuard {
    fn drop(&mut self) {
        if let Some(path) = self.0.take()
            && let Err(e) = std::fs::remove_file(&path)
            && e.kind() != std::io::ErrorKind::NotFound
        {
            tracing::warn!(path = %path.display(), error = %e, "could not remove a cut-off upload");
        }
    }
}

/// Removes the `*.part` files of uploads a previous process was receiving when it died: no
/// job refers to them, and nobody can finish them. Runs before the service accepts imports.
pub async fn sweep_spool(service: &Service) -> std::io::Result<usize> {
    let mut entries = match tokio::fs::read_dir(service.spool_dir()).await {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(e),
    };
    let mut removed = 0;
    while let Some(entry) = entries.next_entry().await? {
        let path = entry.path();
        if path.extension().is_some_and(|x| x == "part") {
            tokio::fs::remove_file(&path).await?;
            removed += 1;
        }
    }
    if removed > 0 {
        tracing::info!(
            files = removed,
            "removed uploads cut off by the last shutdown"
        );
    }
    Ok(removed)
}

/// Restarts every job a previous process left queued or running.
pub async fn resume_unfinished(service: &Arc<Service>) -> anyhow::Result<()> {
    for job in service.store.unfinished_jobs().await? {
        tracing::info!(job = %job.id, next_line = job.next_line, "resuming import");
        metrics::counter!("t2g_imports_total", "event" => "resumed").increment(1);
        service.spawn_job(job.id);
    }
    Ok(())
}
