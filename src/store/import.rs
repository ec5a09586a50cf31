//! The write of one import batch: places, line errors and job progress commit together, so
//! an import interrupted at any point resumes from `next_line` and applies every line
//! exactly once.

use super::{Lease, NewPlace, Store, StoreError, UpsertOutcome, dispatch};

impl Store {
    /// Applies one batch of job `job_id` in one transaction: upserts `places` (with their
    /// 1-based source line), records `errors` (`(line, message)`, replacing an earlier
    /// message for the same line), and advances the job's progress to `next_line`.
    ///
    /// Replaying a batch is harmless: upserts are idempotent, errors are keyed by line,
    /// `failed` is recounted from the error table, `done` only counts places whose line is
    /// past the job's previous `next_line`, and `next_line` never moves backwards.
    ///
    /// Only the holder of the job's `lease` writes, and only while the job is queued or
    /// running: otherwise nothing is written and the error is [`StoreError::LeaseLost`].
    /// The batch renews the lease.
    ///
    /// Returns `(place id, outcome)` for each entry of `places`, in order.
    pub async fn upsert_places_for_job(
        &self,
        job_id: &str,
        lease: &Lease,
        places: &[(usize, NewPlace)],
        errors: &[(usize, String)],
        next_line: usize,
    ) -> Result<Vec<(i64, UpsertOutcome)>, StoreError> {
        dispatch!(
            self,
            upsert_places_for_job(job_id, lease, places, errors, next_line)
        )
    }
}
