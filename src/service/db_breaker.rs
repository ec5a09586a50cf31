//! What a CPU worker may wait for from the database. The phrase table and the place graphs
//! are caches in front of it that queries read on CPU workers; a database that is away (or
//! stalled) must not hold those workers, or every query queued behind them would be shed.
//! A read is given up after [`DbBreaker::WAIT`], and once one is given up the breaker opens:
//! for [`DbBreaker::OPEN_MS`] the caches do without the database altogether.

use std::future::Future;
use std::sync::atomic::{AtomicI64, Ordering};
use std::time::Duration;

use crate::store::{StoreError, now_ms};

#[derive(Debug, Default)]
pub struct DbBreaker {
    /// Until when (unix ms) the database is not tried from a CPU worker.
    open_until: AtomicI64,
}

/// Why a call through the breaker gave no answer.
#[derive(Debug, thiserror::Error)]
pub enum Skipped {
    /// The breaker is open, or the call ran past the wait and was given up (and opened it).
    #[error("the database is away (not tried again for a few seconds)")]
    Open,
    /// The store refused the call (the breaker opens if the database was unreachable).
    #[error(transparent)]
    Store(#[from] StoreError),
}

impl DbBreaker {
    /// The longest a CPU worker waits for one call (a few ms when the database is there).
    pub const WAIT: Duration = Duration::from_millis(250);
    /// How long the breaker stays open.
    pub const OPEN_MS: i64 = 5_000;

    pub fn is_open(&self) -> bool {
        now_ms() < self.open_until.load(Ordering::Relaxed)
    }

    fn trip(&self) {
        if !self.is_open() {
            tracing::warn!(
                "the database is away: CPU workers do without it for {} ms",
                Self::OPEN_MS
            );
        }
        self.open_until
            .store(now_ms() + Self::OPEN_MS, Ordering::Relaxed);
        metrics::counter!("t2g_db_breaker_trips_total").increment(1);
    }

    /// Awaits `call` for at most [`Self::WAIT`], unless the breaker is open.
    pub async fn call<T>(
        &self,
        call: impl Future<Output = Result<T, StoreError>>,
    ) -> Result<T, Skipped> {
        if self.is_open() {
            return Err(Skipped::Open);
        }
        match tokio::time::timeout(Self::WAIT, call).await {
            Ok(Ok(value)) => Ok(value),
            Ok(Err(e)) => {
                if e.is_unavailable() {
                    self.trip();
                }
                Err(Skipped::Store(e))
            }
            Err(_) => {
                self.trip();
                Err(Skipped::Open)
            }
        }
    }
}
