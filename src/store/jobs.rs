//! Import jobs: their status, progress counters and per-line errors.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use super::{Store, StoreError, now_ms};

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
struct JobRow {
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

const JOB_COLUMNS: &str = "id, status, traversal, source_path, total, done, failed, next_line, \
                           created_at, started_at, finished_at, error";

impl Store {
    /// Records a new queued job with a fresh UUID v4 id.
    pub async fn create_job(&self, job: &NewJob) -> Result<Job, StoreError> {
        let id = uuid::Uuid::new_v4().to_string();
        let row: JobRow = sqlx::query_as(&format!(
            "INSERT INTO import_jobs (id, status, traversal, source_path, total, created_at) \
             VALUES (?, ?, ?, ?, ?, ?) RETURNING {JOB_COLUMNS}"
        ))
        .bind(&id)
        .bind(JobStatus::Queued.as_str())
        .bind(&job.traversal)
        .bind(&job.source_path)
        .bind(job.total)
        .bind(now_ms())
        .fetch_one(&self.writer)
        .await?;
        row.try_into()
    }

    pub async fn get_job(&self, id: &str) -> Result<Option<Job>, StoreError> {
        let row: Option<JobRow> = sqlx::query_as(&format!(
            "SELECT {JOB_COLUMNS} FROM import_jobs WHERE id = ?"
        ))
        .bind(id)
        .fetch_optional(&self.reader)
        .await?;
        row.map(Job::try_from).transpose()
    }

    /// A page of a job's line errors, in line order.
    pub async fn job_errors(
        &self,
        id: &str,
        limit: u32,
        offset: u64,
    ) -> Result<Vec<JobLineError>, StoreError> {
        let offset = i64::try_from(offset).unwrap_or(i64::MAX);
        let rows: Vec<(i64, String)> = sqlx::query_as(
            "SELECT line, message FROM import_errors WHERE job_id = ? \
             ORDER BY line LIMIT ? OFFSET ?",
        )
        .bind(id)
        .bind(i64::from(limit))
        .bind(offset)
        .fetch_all(&self.reader)
        .await?;
        Ok(rows
            .into_iter()
            .map(|(line, message)| JobLineError { line, message })
            .collect())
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
        let now = now_ms();
        let row: Option<JobRow> = sqlx::query_as(&format!(
            "UPDATE import_jobs SET status = ?1, error = ?2, \
             started_at = CASE WHEN ?1 = 'running' THEN COALESCE(started_at, ?3) \
                               ELSE started_at END, \
             finished_at = CASE WHEN ?4 THEN ?3 ELSE finished_at END \
             WHERE id = ?5 AND status IN ('queued', 'running') RETURNING {JOB_COLUMNS}"
        ))
        .bind(status.as_str())
        .bind(error)
        .bind(now)
        .bind(status.is_terminal())
        .bind(id)
        .fetch_optional(&self.writer)
        .await?;
        match row {
            Some(row) => row.try_into(),
            None => self.require_job(id).await,
        }
    }

    pub async fn set_job_total(&self, id: &str, total: i64) -> Result<(), StoreError> {
        let result = sqlx::query("UPDATE import_jobs SET total = ? WHERE id = ?")
            .bind(total)
            .bind(id)
            .execute(&self.writer)
            .await?;
        if result.rows_affected() == 0 {
            return Err(StoreError::not_found(format!("job {id}")));
        }
        Ok(())
    }

    /// Queued and running jobs, oldest first: what to resume at start-up.
    pub async fn unfinished_jobs(&self) -> Result<Vec<Job>, StoreError> {
        let rows: Vec<JobRow> = sqlx::query_as(&format!(
            "SELECT {JOB_COLUMNS} FROM import_jobs WHERE status IN ('queued', 'running') \
             ORDER BY created_at, rowid"
        ))
        .fetch_all(&self.reader)
        .await?;
        rows.into_iter().map(Job::try_from).collect()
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

    /// The job, read on the writer so it reflects the write just made.
    async fn require_job(&self, id: &str) -> Result<Job, StoreError> {
        let row: Option<JobRow> = sqlx::query_as(&format!(
            "SELECT {JOB_COLUMNS} FROM import_jobs WHERE id = ?"
        ))
        .bind(id)
        .fetch_optional(&self.writer)
        .await?;
        row.map(Job::try_from)
            .transpose()?
            .ok_or_else(|| StoreError::not_found(format!("job {id}")))
    }
}
