// Import jobs (included by `store::backends` once per backend).

pub(crate) async fn create_job(p: &P, id: &str, job: &NewJob) -> Result<Job, StoreError> {
    let row: JobRow = sqlx::query_as(&format!(
        "INSERT INTO import_jobs (id, status, traversal, source_path, total, created_at) \
         VALUES ($1, $2, $3, $4, $5, $6) RETURNING {JOB_COLUMNS}"
    ))
    .bind(id)
    .bind(JobStatus::Queued.as_str())
    .bind(&job.traversal)
    .bind(&job.source_path)
    .bind(job.total)
    .bind(now_ms())
    .fetch_one(&p.writer)
    .await?;
    row.try_into()
}

pub(crate) async fn get_job(p: &P, id: &str) -> Result<Option<Job>, StoreError> {
    let row: Option<JobRow> = sqlx::query_as(&format!(
        "SELECT {JOB_COLUMNS} FROM import_jobs WHERE id = $1"
    ))
    .bind(id)
    .fetch_optional(&p.reader)
    .await?;
    row.map(Job::try_from).transpose()
}

pub(crate) async fn job_errors(
    p: &P,
    id: &str,
    limit: u32,
    offset: u64,
) -> Result<Vec<JobLineError>, StoreError> {
    let offset = i64::try_from(offset).unwrap_or(i64::MAX);
    let rows: Vec<(i64, String)> = sqlx::query_as(
        "SELECT line, message FROM import_errors WHERE job_id = $1 \
         ORDER BY line LIMIT $2 OFFSET $3",
    )
    .bind(id)
    .bind(i64::from(limit))
    .bind(offset)
    .fetch_all(&p.reader)
    .await?;
    Ok(rows
        .into_iter()
        .map(|(line, message)| JobLineError { line, message })
        .collect())
}

pub(crate) async fn set_job_status(
    p: &P,
    id: &str,
    status: JobStatus,
    error: Option<&str>,
) -> Result<Option<Job>, StoreError> {
    let now = now_ms();
    let row: Option<JobRow> = sqlx::query_as(&format!(
        "UPDATE import_jobs SET status = $1, error = $2, \
         started_at = CASE WHEN $1 = 'running' THEN COALESCE(started_at, $3) \
                           ELSE started_at END, \
         finished_at = CASE WHEN $4 THEN $3 ELSE finished_at END \
         WHERE id = $5 AND status IN ('queued', 'running') RETURNING {JOB_COLUMNS}"
    ))
    .bind(status.as_str())
    .bind(error)
    .bind(now)
    .bind(status.is_terminal())
    .bind(id)
    .fetch_optional(&p.writer)
    .await?;
    row.map(Job::try_from).transpose()
}

pub(crate) async fn set_job_total(p: &P, id: &str, total: i64) -> Result<bool, StoreError> {
    let result = sqlx::query("UPDATE import_jobs SET total = $1 WHERE id = $2")
        .bind(total)
        .bind(id)
        .execute(&p.writer)
        .await?;
    Ok(result.rows_affected() > 0)
}

pub(crate) async fn unfinished_jobs(p: &P) -> Result<Vec<Job>, StoreError> {
    let rows: Vec<JobRow> = sqlx::query_as(&format!(
        "SELECT {JOB_COLUMNS} FROM import_jobs WHERE status IN ('queued', 'running') \
         ORDER BY {}",
        DIALECT.job_order
    ))
    .fetch_all(&p.reader)
    .await?;
    rows.into_iter().map(Job::try_from).collect()
}

/// The job, read on the writer so it reflects the write just made.
pub(crate) async fn require_job(p: &P, id: &str) -> Result<Job, StoreError> {
    let row: Option<JobRow> = sqlx::query_as(&format!(
        "SELECT {JOB_COLUMNS} FROM import_jobs WHERE id = $1"
    ))
    .bind(id)
    .fetch_optional(&p.writer)
    .await?;
    row.map(Job::try_from)
        .transpose()?
        .ok_or_else(|| StoreError::not_found(format!("job {id}")))
}
