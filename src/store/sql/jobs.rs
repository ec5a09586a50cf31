// Import jobs (included by `store::backends` once per backend).

pub(crate) async fn create_job(p: &P, id: &str, job: &NewJob) -> Result<Job, StoreError> {
    let row: JobRow = sqlx::query_as(&format!(
        "INSERT INTO import_jobs (id, status, traversal, source_path, total, created_at, \
         lease_owner, lease_until) VALUES ($1, $2, $3, $4, $5, $6, $7, $8) \
         RETURNING {JOB_COLUMNS}"
    ))
    .bind(id)
    .bind(JobStatus::Queued.as_str())
    .bind(&job.traversal)
    .bind(&job.source_path)
    .bind(job.total)
    .bind(now_ms())
    .bind(job.lease.as_ref().map(|l| l.owner.as_str()))
    .bind(job.lease.as_ref().map(Lease::until))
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
    let mut tx = p.writer.begin_with(DIALECT.begin_write).await?;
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
    .fetch_optional(&mut *tx)
    .await?;
    if row.is_some() && status.is_terminal() {
        // Nobody reads a finished job's upload again.
        sqlx::query("DELETE FROM import_chunks WHERE job_id = $1")
            .bind(id)
            .execute(&mut *tx)
            .await?;
    }
    tx.commit().await?;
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

pub(crate) async fn claim_job(p: &P, lease: &Lease) -> Result<Option<Job>, StoreError> {
    let row: Option<JobRow> = sqlx::query_as(&format!(
        "UPDATE import_jobs SET lease_owner = $1, lease_until = $2 WHERE id = \
         (SELECT id FROM import_jobs WHERE status IN ('queued', 'running') \
          AND (lease_until IS NULL OR lease_until < $3) ORDER BY {} LIMIT 1{}) \
         RETURNING {JOB_COLUMNS}",
        DIALECT.job_order, DIALECT.skip_locked
    ))
    .bind(&lease.owner)
    .bind(lease.until())
    .bind(now_ms())
    .fetch_optional(&p.writer)
    .await?;
    row.map(Job::try_from).transpose()
}

pub(crate) async fn renew_lease(p: &P, id: &str, lease: &Lease) -> Result<bool, StoreError> {
    let result = sqlx::query(
        "UPDATE import_jobs SET lease_until = $1 WHERE id = $2 AND lease_owner = $3 \
         AND status IN ('queued', 'running')",
    )
    .bind(lease.until())
    .bind(id)
    .bind(&lease.owner)
    .execute(&p.writer)
    .await?;
    Ok(result.rows_affected() > 0)
}

pub(crate) async fn release_lease(p: &P, id: &str, lease: &Lease) -> Result<(), StoreError> {
    sqlx::query("UPDATE import_jobs SET lease_until = NULL WHERE id = $1 AND lease_owner = $2")
        .bind(id)
        .bind(&lease.owner)
        .execute(&p.writer)
        .await?;
    Ok(())
}

pub(crate) async fn release_all_leases(p: &P) -> Result<u64, StoreError> {
    let result = sqlx::query(
        "UPDATE import_jobs SET lease_until = NULL \
         WHERE lease_until IS NOT NULL AND status IN ('queued', 'running')",
    )
    .execute(&p.writer)
    .await?;
    Ok(result.rows_affected())
}

pub(crate) async fn put_upload_chunk(
    p: &P,
    job_id: &str,
    seq: i64,
    chunk: &UploadChunk,
) -> Result<(), StoreError> {
    sqlx::query(
        "INSERT INTO import_chunks (job_id, seq, first_line, lines, data, created_at) \
         VALUES ($1, $2, $3, $4, $5, $6)",
    )
    .bind(job_id)
    .bind(seq)
    .bind(chunk.first_line)
    .bind(chunk.lines)
    .bind(&chunk.data)
    .bind(now_ms())
    .execute(&p.writer)
    .await
    .map_err(|e| StoreError::conflict_or(e, || format!("chunk {seq} of upload {job_id}")))?;
    Ok(())
}

pub(crate) async fn upload_chunk(
    p: &P,
    job_id: &str,
    line: i64,
) -> Result<Option<UploadChunk>, StoreError> {
    let row: Option<(i64, i64, Vec<u8>)> = sqlx::query_as(
        "SELECT first_line, lines, data FROM import_chunks \
         WHERE job_id = $1 AND first_line + lines > $2 ORDER BY seq LIMIT 1",
    )
    .bind(job_id)
    .bind(line)
    .fetch_optional(&p.reader)
    .await?;
    Ok(row.map(|(first_line, lines, data)| UploadChunk {
        first_line,
        lines,
        data,
    }))
}

pub(crate) async fn delete_upload(p: &P, job_id: &str) -> Result<u64, StoreError> {
    let result = sqlx::query("DELETE FROM import_chunks WHERE job_id = $1")
        .bind(job_id)
        .execute(&p.writer)
        .await?;
    Ok(result.rows_affected())
}

pub(crate) async fn sweep_uploads(p: &P, cutoff_ms: i64) -> Result<u64, StoreError> {
    let result = sqlx::query(
        "DELETE FROM import_chunks WHERE job_id IN \
         (SELECT job_id FROM import_chunks GROUP BY job_id HAVING MAX(created_at) < $1) \
         AND job_id NOT IN (SELECT id FROM import_jobs)",
    )
    .bind(cutoff_ms)
    .execute(&p.writer)
    .await?;
    Ok(result.rows_affected())
}

pub(crate) async fn set_job_source(p: &P, id: &str, source_path: &str) -> Result<bool, StoreError> {
    let result = sqlx::query("UPDATE import_jobs SET source_path = $1 WHERE id = $2")
        .bind(source_path)
        .bind(id)
        .execute(&p.writer)
        .await?;
    Ok(result.rows_affected() > 0)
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
