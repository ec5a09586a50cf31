//! Import jobs: their status, progress counters and per-line errors.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use super::{Store, StoreError, dispatch};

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

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NewJob {
    /// Traversal for lines that do not name one.
    pub traversal: Option<String>,
    /// The spooled upload to read.
    pub source_path: String,
    /// Number of lines, when known up front.
    pub total: Option<i64>,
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
        })
    }
}

pub(super) const JOB_COLUMNS: &str = "id, status, traversal, source_path, total, done, failed, next_line, \
                           created_at, started_at, finished_at, error";

impl Store {
    /// Records a new queued job with a fresh UUID v4 id.
    pub async fn create_job(&self, job: &NewJob) -> Result<Job, StoreError> {
        let id = uuid::Uuid::new_v4().to_string();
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
    /// a worker finishing a batch cannot overwrite a cancellation that raced with it.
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

    /// Queued and running jobs, oldest first: what to resume at start-up.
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
