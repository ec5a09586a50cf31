//! Import jobs: their status, progress counters, per-line errors, the upload they read (kept
//! in the database in chunks of whole lines, so any server of a shared database can resume
//! it) and the lease of whoever works on them.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use super::{Store, StoreError, dispatch, now_ms};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum JobStatus {
    Queued,
    Running,
    Succeeded,
    Failed,
    Cancelled,
}

impl JobStatus {
    pub fn as_str(self) -> &'static str {
        match self {
            JobStatus::Queued => "queued",
            JobStatus::Running => "running",
            JobStatus::Succeeded => "succeeded",
            JobStatus::Failed => "failed",
            JobStatus::Cancelled => "cancelled",
        }
    }

    /// A terminal job never changes status again.
    pub fn is_terminal(self) -> bool {
        matches!(
            self,
            JobStatus::Succeeded | JobStatus::Failed | JobStatus::Cancelled
        )
    }
}

impl fmt::Display for JobStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for JobStatus {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "queued" => Ok(JobStatus::Queued),
            "running" => Ok(JobStatus::Running),
            "succeeded" => Ok(JobStatus::Succeeded),
            "failed" => Ok(JobStatus::Failed),
            "cancelled" => Ok(JobStatus::Cancelled),
            other => Err(format!("unknown job status {other:?}")),
        }
    }
}

/// Where a job's upload is: its chunks in `import_chunks`. Jobs of older versions name the
/// spool file instead, read into chunks at start-up (see `Store::set_job_source`).
pub const UPLOAD_IN_DATABASE: &str = "database";

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NewJob {
    /// The job's id (the upload's chunks are keyed by it); `None` for a fresh UUID v4.
    pub id: Option<String>,
    /// Traversal for lines that do not name one.
    pub traversal: Option<String>,
    /// [`UPLOAD_IN_DATABASE`], or a legacy spool file.
    pub source_path: String,
    /// Number of lines, when known up front.
    pub total: Option<i64>,
    /// Created already claimed by this worker, so that no other claims it first.
    pub lease: Option<Lease>,
}

/// A worker's claim on a job: it alone commits the job's batches while it renews the claim
/// at least every `ms` milliseconds.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Lease {
    /// Unique per claim (a server that claims the same job twice holds two leases).
    pub owner: String,
    pub ms: i64,
}

impl Lease {
    pub(crate) fn until(&self) -> i64 {
        now_ms().saturating_add(self.ms)
    }
}

/// Consecutive whole lines of an upload.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UploadChunk {
    /// The 0-based number of the chunk's first line in the upload.
    pub first_line: i64,
    pub lines: i64,
    pub data: Vec<u8>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Job {
    pub id: String,
    pub status: JobStatus,
    pub traversal: Option<String>,
    pub source_path: String,
    pub total: Option<i64>,
    /// Lines imported successfully.
    pub done: i64,
    /// Lines that failed (see [`Store::job_errors`]).
    pub failed: i64,
    /// 0-based count of lines fully processed: where a resumed job continues.
    pub next_line: i64,
    pub created_at: i64,
    pub started_at: Option<i64>,
    pub finished_at: Option<i64>,
    /// Why the job as a whole failed.
    pub error: Option<String>,
    /// Who holds (or last held) the job's lease, and until when it holds unless renewed.
    pub lease_owner: Option<String>,
    pub lease_until: Option<i64>,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct JobLineError {
    /// 1-based line number in the source.
    pub line: i64,
    pub message: String,
}

#[derive(sqlx::FromRow)]
pub(super) struct JobRow {
    id: String,
    status: String,
    traversal: Option<String>,
    source_path: String,
    total: Option<i64>,
    done: i64,
    failed: i64,
    next_line: i64,
    created_at: i64,
    started_at: Option<i64>,
    finished_at: Option<i64>,
    error: Option<String>,
    lease_owner: Option<String>,
    lease_until: Option<i64>,
}

impl TryFrom<JobRow> for Job {
    type Error = StoreError;

    fn try_from(r: JobRow) -> Result<Self, StoreError> {
        let status = r
            .status
            .parse()
            .map_err(|e: String| StoreError::corrupt(format!("job {}: {e}", r.id)))?;
        Ok(Job {
            id: r.id,
            status,
            traversal: r.traversal,
            source_path: r.source_path,
            total: r.total,
            done: r.done,
            failed: r.failed,
            next_line: r.next_line,
            created_at: r.created_at,
            started_at: r.started_at,
            finished_at: r.finished_at,
            error: r.error,
            lease_owner: r.lease_owner,
            lease_until: r.lease_until,
        })
    }
}

pub(super) const JOB_COLUMNS: &str = "id, status, traversal, source_path, total, done, failed, next_line, \
                           created_at, started_at, finished_at, error, lease_owner, lease_until";

impl Store {
    /// Records a new queued job, with `job.id` or a fresh UUID v4 id.
    pub async fn create_job(&self, job: &NewJob) -> Result<Job, StoreError> {
        let id = job
            .id
            .clone()
            .unwrap_or_else(|| uuid::Uuid::new_v4().to_string());
        dispatch!(self, create_job(&id, job))
    }

    pub async fn get_job(&self, id: &str) -> Result<Option<Job>, StoreError> {
        dispatch!(self, get_job(id))
    }

    /// A page of a job's line errors, in line order.
    pub async fn job_errors(
        &self,
        id: &str,
        limit: u32,
        offset: u64,
    ) -> Result<Vec<JobLineError>, StoreError> {
        dispatch!(self, job_errors(id, limit, offset))
    }

    /// Moves a job to `status`, stamping `started_at` on the first `Running` and
    /// `finished_at` on a terminal status, and returns the job as it now is.
    ///
    /// A job already in a terminal state is left as it is (the returned job shows that), so
    /// a worker finishing a batch cannot overwrite a cancellation that raced with it. A job
    /// reaching a terminal state loses its upload, in the same transaction.
    pub async fn set_job_status(
        &self,
        id: &str,
        status: JobStatus,
        error: Option<&str>,
    ) -> Result<Job, StoreError> {
        match dispatch!(self, set_job_status(id, status, error))? {
            Some(job) => Ok(job),
            None => dispatch!(self, require_job(id)),
        }
    }

    pub async fn set_job_total(&self, id: &str, total: i64) -> Result<(), StoreError> {
        if !dispatch!(self, set_job_total(id, total))? {
            return Err(StoreError::not_found(format!("job {id}")));
        }
        Ok(())
    }

    /// Claims the oldest queued or running job whose lease is free or has run out, for
    /// `lease`. On PostgreSQL, servers claiming at once skip each other's candidate rows
    /// (`FOR UPDATE SKIP LOCKED`) instead of waiting on them.
    pub async fn claim_job(&self, lease: &Lease) -> Result<Option<Job>, StoreError> {
        dispatch!(self, claim_job(lease))
    }

    /// Extends `lease` on job `id`; `false` if it is no longer held (taken over) or the job
    /// is no longer queued or running (cancelled, finished): its worker should stop.
    pub async fn renew_lease(&self, id: &str, lease: &Lease) -> Result<bool, StoreError> {
        dispatch!(self, renew_lease(id, lease))
    }

    /// Gives up `lease` on job `id` (a server shutting down), so another takes it at once.
    pub async fn release_lease(&self, id: &str, lease: &Lease) -> Result<(), StoreError> {
        dispatch!(self, release_lease(id, lease))
    }

    /// Frees every unfinished job's lease. Only for a database one server owns (SQLite at
    /// start-up): the leases there are the previous process's, and it is gone.
    pub async fn release_all_leases(&self) -> Result<u64, StoreError> {
        dispatch!(self, release_all_leases())
    }

    /// Stores chunk `seq` of the upload of job `job_id` (which need not exist yet).
    pub async fn put_upload_chunk(
        &self,
        job_id: &str,
        seq: i64,
        chunk: &UploadChunk,
    ) -> Result<(), StoreError> {
        dispatch!(self, put_upload_chunk(job_id, seq, chunk))
    }

    /// The chunk of job `job_id`'s upload holding its 0-based line `line`, or the first one
    /// after it; `None` past the end.
    pub async fn upload_chunk(
        &self,
        job_id: &str,
        line: i64,
    ) -> Result<Option<UploadChunk>, StoreError> {
        dispatch!(self, upload_chunk(job_id, line))
    }

    /// Deletes the upload of `job_id`; returns the chunks removed.
    pub async fn delete_upload(&self, job_id: &str) -> Result<u64, StoreError> {
        dispatch!(self, delete_upload(job_id))
    }

    /// Deletes uploads that never became a job (the server receiving them died) and whose
    /// newest chunk is older than `cutoff_ms`; returns the chunks removed.
    pub async fn sweep_uploads(&self, cutoff_ms: i64) -> Result<u64, StoreError> {
        dispatch!(self, sweep_uploads(cutoff_ms))
    }

    /// Records that job `id`'s upload now lives where `source_path` says.
    pub async fn set_job_source(&self, id: &str, source_path: &str) -> Result<(), StoreError> {
        if !dispatch!(self, set_job_source(id, source_path))? {
            return Err(StoreError::not_found(format!("job {id}")));
        }
        Ok(())
    }

    /// Queued and running jobs, oldest first.
    pub async fn unfinished_jobs(&self) -> Result<Vec<Job>, StoreError> {
        dispatch!(self, unfinished_jobs())
    }

    /// Cancels a queued or running job; a finished one is returned unchanged. `None` if
    /// there is no such job.
    pub async fn cancel_job(&self, id: &str) -> Result<Option<Job>, StoreError> {
        match self.set_job_status(id, JobStatus::Cancelled, None).await {
            Ok(job) => Ok(Some(job)),
            Err(StoreError::NotFound { .. }) => Ok(None),
            Err(e) => Err(e),
        }
    }
}
