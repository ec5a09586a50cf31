// One import batch in one transaction (included by `store::backends` once per backend).

pub(crate) async fn upsert_places_for_job(
    p: &P,
    job_id: &str,
    lease: &Lease,
    places: &[(usize, NewPlace)],
    errors: &[(usize, String)],
    next_line: usize,
) -> Result<Vec<(i64, UpsertOutcome)>, StoreError> {
    let next_line = to_i64(next_line, "next_line")?;
    let now = now_ms();
    let mut tx = p.writer.begin_with(DIALECT.begin_write).await?;
    // First, so that the job's row stays locked until the commit: a server taking the job
    // over waits for (or skips) this batch instead of interleaving with it.
    let previous: Option<(i64,)> = sqlx::query_as(
        "UPDATE import_jobs SET lease_until = $1 WHERE id = $2 AND lease_owner = $3 \
         AND status IN ('queued', 'running') RETURNING next_line",
    )
    .bind(lease.until())
    .bind(job_id)
    .bind(&lease.owner)
    .fetch_optional(&mut *tx)
    .await?;
    let Some((previous,)) = previous else {
        let now: Option<(String, Option<String>)> =
            sqlx::query_as("SELECT status, lease_owner FROM import_jobs WHERE id = $1")
                .bind(job_id)
                .fetch_optional(&mut *tx)
                .await?;
        return Err(match now {
            None => StoreError::not_found(format!("job {job_id}")),
            Some((status, owner)) => StoreError::LeaseLost(format!(
                "job {job_id} is {status} and leased by {}, not {}: the batch was not written",
                owner.as_deref().unwrap_or("nobody"),
                lease.owner
            )),
        });
    };

    let mut outcomes = Vec::with_capacity(places.len());
    let mut newly_done: i64 = 0;
    for (line, place) in places {
        let line = to_i64(*line, "line")?;
        let result = upsert_in(&mut tx, place, now, &p.origin).await.map_err(|e| match e {
            StoreError::Invalid(msg) => StoreError::Invalid(format!("line {line}: {msg}")),
            other => other,
        })?;
        outcomes.push(result);
        if line > previous {
            newly_done += 1;
        }
    }
    for (line, message) in errors {
        sqlx::query(
            "INSERT INTO import_errors (job_id, line, message) VALUES ($1, $2, $3) \
             ON CONFLICT (job_id, line) DO UPDATE SET message = excluded.message",
        )
        .bind(job_id)
        .bind(to_i64(*line, "line")?)
        .bind(message)
        .execute(&mut *tx)
        .await?;
    }
    sqlx::query(&format!(
        "UPDATE import_jobs SET done = done + $1, \
         failed = (SELECT COUNT(*) FROM import_errors WHERE job_id = $3), \
         next_line = {}(next_line, $2) WHERE id = $3",
        DIALECT.greatest
    ))
    .bind(newly_done)
    .bind(next_line)
    .bind(job_id)
    .execute(&mut *tx)
    .await?;
    tx.commit().await?;
    Ok(outcomes)
}
