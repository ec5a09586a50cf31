//! The first layer's output rows, kept by phrase.
//!
//! A node's input to the GAT is its phrase vector alone, so its row of the first layer's
//! product (`x·[lin | a_src | a_dst]`, 1032 values with the default size) depends on nothing but
//! the phrase: computing it was most of a query's GAT time (`N × 384 × 1032` multiply-adds for
//! an `N`-node graph), while a service sees the same few thousand phrases again and again.
//! Rows are computed once and kept here, LRU, shared by every request.
//!
//! **Same results, bit for bit**: each output of the packed product is one chain over its
//! own row in a fixed order, with the AVX2 kernels or the portable one alike (see `packed`;
//! a process runs one of them), so a row computed alone, in another batch or long ago is the
//! row the full product would give.

use std::num::NonZeroUsize;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use lru::LruCache;

use crate::encode::CacheStats;

/// First-layer rows by phrase (see the module docs).
pub struct FirstLayerCache {
    rows: Mutex<LruCache<String, Arc<[f32]>>>,
    capacity: usize,
    hits: AtomicU64,
    misses: AtomicU64,
}

impl std::fmt::Debug for FirstLayerCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FirstLayerCache")
            .field("capacity", &self.capacity)
            .field("stats", &self.stats())
            .finish_non_exhaustive()
    }
}

impl FirstLayerCache {
    /// Holds at most `capacity` rows; 0 keeps none (every row is computed).
    pub fn new(capacity: usize) -> Self {
        Self {
            rows: Mutex::new(LruCache::new(
                NonZeroUsize::new(capacity).unwrap_or(NonZeroUsize::MIN),
            )),
            capacity,
            hits: AtomicU64::new(0),
            misses: AtomicU64::new(0),
        }
    }

    pub fn is_enabled(&self) -> bool {
        self.capacity > 0
    }

    /// The rows of `phrases` held now (`None` where missing), counted as hits and misses.
    pub(super) fn get(&self, phrases: &[&str]) -> Vec<Option<Arc<[f32]>>> {
        let found: Vec<Option<Arc<[f32]>>> = match self.rows.lock() {
            Ok(mut rows) if self.is_enabled() => {
                phrases.iter().map(|p| rows.get(*p).cloned()).collect()
            }
            _ => vec![None; phrases.len()],
        };
        let hits = found.iter().filter(|r| r.is_some()).count() as u64;
        self.hits.fetch_add(hits, Ordering::Relaxed);
        self.misses
            .fetch_add(phrases.len() as u64 - hits, Ordering::Relaxed);
        found
    }

    pub(super) fn put(&self, rows: impl IntoIterator<Item = (String, Arc<[f32]>)>) {
        if !self.is_enabled() {
            return;
        }
        if let Ok(mut cache) = self.rows.lock() {
            for (phrase, row) in rows {
                cache.put(phrase, row);
            }
        }
    }

    pub fn stats(&self) -> CacheStats {
        CacheStats {
            hits: self.hits.load(Ordering::Relaxed),
            misses: self.misses.load(Ordering::Relaxed),
            len: if self.is_enabled() {
                self.rows.lock().map_or(0, |r| r.len())
            } else {
                0
            },
            capacity: self.capacity,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_rows_by_phrase_and_counts() {
        let cache = FirstLayerCache::new(2);
        assert_eq!(cache.get(&["a"]), vec![None]);
        cache.put([("a".to_owned(), Arc::from(vec![1.0f32, 2.0]))]);
        cache.put([("b".to_owned(), Arc::from(vec![3.0f32]))]);
        let got = cache.get(&["a", "b", "c"]);
        assert_eq!(got[0].as_deref(), Some(&[1.0f32, 2.0][..]));
        assert_eq!(got[1].as_deref(), Some(&[3.0f32][..]));
        assert!(got[2].is_none());
        // LRU: "b" was read after "a", so "c" evicts "a".
        cache.put([("c".to_owned(), Arc::from(vec![4.0f32]))]);
        assert!(cache.get(&["a"])[0].is_none());
        let stats = cache.stats();
        assert_eq!((stats.hits, stats.misses, stats.len), (2, 3, 2));
    }

    #[test]
    fn capacity_zero_keeps_nothing() {
        let cache = FirstLayerCache::new(0);
        cache.put([("a".to_owned(), Arc::from(vec![1.0f32]))]);
        assert!(!cache.is_enabled());
        assert_eq!(cache.get(&["a"]), vec![None]);
        assert_eq!(cache.stats().len, 0);
    }
}
