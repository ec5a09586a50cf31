//! The write of one import batch: places, line errors and job progress commit together, so
//! an import interrupted at any point resumes from `next_line` and applies every line
//! exactly once.

use super::places::upsert_in;
use super::{NewPlace, Store, StoreError, UpsertOutcome, now_ms, to_i64};

impl Store {
    /// Applies one batch of job `job_id` in one transaction: upserts `places` (with their
    /// 1-based source line), records `errors` (`(line, message)`, replacing an earlier
    /// message for the same line), and advances the job's progress to `next_line`.
    ///
    /// Replaying a batch is harmless: upserts are idempotent, errors are keyed by line,
    /// `failed` is recounted from the error table, `done` only counts places whose line is
    /// past the job's previous `next_line`, and `next_line` never moves backwards.
    ///
    /// Returns `(place id, outcome)` for each entry of `places`, in order.
    pub async fn upsert_places_for_job(
        &self,
        job_id: &str,
        places: &[(usize, NewPlace)],
        errors: &[(usize, String)],
        next_line: usize,
    ) -> Result<Vec<(i64, UpsertOutcome)>, StoreError> {
        let next_line = to_i64(next_line, "next_line")?;
        let now = now_ms();
        let mut tx = self.writer.begin_with("BEGIN IMMEDIATE").await?;
        let previous: Option<(i64,)> =
            sqlx::query_as("SELECT next_line FROM import_jobs WHERE id = ?")
                .bind(job_id)
                .fetch_optional(&mut *tx)
                .await?;
        let Some((previous,)) = previous else {
            return Err(StoreError::not_found(format!("job {job_id}")));
        };

        let mut outcomes = Vec::with_capacity(places.len());
        let mut newly_done: i64 = 0;
        for (line, place) in places {
            let line = to_i64(*line, "line")?;
            let result = upsert_in(&mut tx, place, now).await.map_err(|e| match e {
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
                "INSERT OR REPLACE INTO import_errors (job_id, line, message) VALUES (?, ?, ?)",
            )
            .bind(job_id)
            .bind(to_i64(*line, "line")?)
            .bind(message)
            .execute(&mut *tx)
            .await?;
        }
        sqlx::query(
            "UPDATE import_jobs SET done = done + ?1, \
             failed = (SELECT COUNT(*) FROM import_errors WHERE job_id = ?3), \
             next_line = MAX(next_line, ?2) WHERE id = ?3",
        )
        .bind(newly_done)
        .bind(next_line)
        .bind(job_id)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(outcomes)
    }
}
