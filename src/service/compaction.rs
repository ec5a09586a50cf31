//! Compaction of the in-memory index off the query path. HNSW cannot delete, so removed and
//! replaced places stay as tombstones until the index is rebuilt without them. The rebuild
//! (HNSW, groups, sketch, postings: seconds at 100k places) is built from a read hold of the
//! index, so queries go on meanwhile, in the CPU pool's background lane, and swapped in under
//! a write hold that lasts one move. A write that lands while the copy is built makes the
//! copy stale: it is built again, and after a few such races the index is compacted in place
//! under the write lock, as a write-heavy moment leaves no quiet window.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use super::Service;
use super::cpu_pool::Lane;
use super::error::ServiceError;

/// Tombstones past this share of the index start a compaction.
pub(super) const COMPACT_AT: f64 = 0.2;
/// Copies built before falling back to compacting under the write lock.
const ATTEMPTS: usize = 3;

/// Whether a compaction is under way (one at a time).
#[derive(Default)]
pub struct Compaction {
    running: AtomicBool,
}

impl Service {
    /// Starts a compaction in the background when tombstones pass [`COMPACT_AT`] of the
    /// index, unless one is under way. Returns at once.
    pub(super) fn compact_soon(self: &Arc<Self>, tombstone_ratio: f64) {
        if tombstone_ratio <= COMPACT_AT || self.compaction.running.swap(true, Ordering::SeqCst) {
            return;
        }
        let this = self.clone();
        tokio::spawn(async move {
            let result = this.cpu_in(Lane::Background, |s| s.compact_index()).await;
            this.compaction.running.store(false, Ordering::SeqCst);
            if let Err(e) = result {
                tracing::warn!(error = %e, "index compaction failed; the next delete retries it");
            }
        });
    }

    /// Rebuilds the index without its tombstones (runs on the CPU pool).
    fn compact_index(&self) -> Result<(), ServiceError> {
        let loaded = self.loaded()?;
        let poisoned = || ServiceError::Internal("index lock poisoned".into());
        for _ in 0..ATTEMPTS {
            let started = Instant::now();
            let (copy, changes, before) = {
                let engine = loaded.engine.read().map_err(|_| poisoned())?;
                if engine.tombstone_ratio() <= COMPACT_AT {
                    return Ok(());
                }
                (
                    engine.compacted(),
                    engine.changes(),
                    engine.stats().tombstones,
                )
            };
            let built = started.elapsed();
            let held = Instant::now();
            let old = {
                let mut engine = loaded.engine.write().map_err(|_| poisoned())?;
                if engine.changes() != changes {
                    None
                } else {
                    let old = std::mem::replace(&mut *engine, copy);
                    loaded.record_len(&engine);
                    Some(old)
                }
            };
            let held = held.elapsed();
            if let Some(old) = old {
                // Freed outside the lock: dropping an index takes time too.
                drop(old);
                metrics::counter!("t2g_index_compactions_total", "outcome" => "swapped")
                    .increment(1);
                metrics::histogram!("t2g_index_compaction_seconds").record(built.as_secs_f64());
                tracing::info!(
                    tombstones = before,
                    built_ms = built.as_secs_f64() * 1e3,
                    write_hold_ms = held.as_secs_f64() * 1e3,
                    "index compacted beside the queries"
                );
                return Ok(());
            }
            metrics::counter!("t2g_index_compactions_total", "outcome" => "raced").increment(1);
        }
        let started = Instant::now();
        let mut engine = loaded.engine.write().map_err(|_| poisoned())?;
        if engine.tombstone_ratio() > COMPACT_AT {
            engine.compact();
            loaded.record_len(&engine);
            metrics::counter!("t2g_index_compactions_total", "outcome" => "in_place").increment(1);
            tracing::info!(
                write_hold_ms = started.elapsed().as_secs_f64() * 1e3,
                "index compacted under the write lock: writes kept racing the copy"
            );
        }
        Ok(())
    }
}
