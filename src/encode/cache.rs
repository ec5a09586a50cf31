//! An in-memory LRU cache in front of any [`PhraseEncoder`].

use std::collections::HashMap;
use std::num::NonZeroUsize;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use lru::LruCache;

use super::{EncodeError, PhraseEncoder};

/// Hit and miss counts of a [`CachedEncoder`] (for metrics).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CacheStats {
    /// Phrases answered from the cache.
    pub hits: u64,
    /// Phrases that had to be encoded.
    pub misses: u64,
    /// Phrases held now.
    pub len: usize,
    /// Most phrases held.
    pub capacity: usize,
}

/// Wraps an encoder with an LRU cache of phrase → vector.
///
/// The phrases of one [`encode`](PhraseEncoder::encode) call that miss the cache are
/// deduplicated and sent to the inner encoder in **one** call (which batches them). The lock is
/// not held while the inner encoder runs, so concurrent callers may both encode the same new
/// phrase; both get the same vector.
pub struct CachedEncoder<E> {
    inner: E,
    cache: Mutex<LruCache<String, Arc<[f32]>>>,
    hits: AtomicU64,
    misses: AtomicU64,
}

impl<E: PhraseEncoder> CachedEncoder<E> {
    /// A cache holding at most `capacity` phrases (at least 1).
    pub fn new(inner: E, capacity: usize) -> Self {
        let cap = NonZeroUsize::new(capacity.max(1)).expect("max(1) is non-zero");
        Self {
            inner,
            cache: Mutex::new(LruCache::new(cap)),
            hits: AtomicU64::new(0),
            misses: AtomicU64::new(0),
        }
    }

    /// The wrapped encoder.
    pub fn inner(&self) -> &E {
        &self.inner
    }

    /// Counters and occupancy.
    pub fn stats(&self) -> CacheStats {
        let cache = self.lock();
        CacheStats {
            hits: self.hits.load(Ordering::Relaxed),
            misses: self.misses.load(Ordering::Relaxed),
            len: cache.len(),
            capacity: cache.cap().get(),
        }
    }

    /// Drops every cached vector (the counters are kept).
    pub fn clear(&self) {
        self.lock().clear();
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, LruCache<String, Arc<[f32]>>> {
        // A panic while holding the lock cannot leave the LRU in a broken state that matters
        // here (at worst an entry is missing), so recover from poisoning.
        self.cache.lock().unwrap_or_else(|p| p.into_inner())
    }
}

impl<E: PhraseEncoder> PhraseEncoder for CachedEncoder<E> {
    fn id(&self) -> &str {
        self.inner.id()
    }

    fn dim(&self) -> usize {
        self.inner.dim()
    }

    fn encode(&self, phrases: &[&str]) -> Result<Vec<Vec<f32>>, EncodeError> {
        Ok(self
            .encode_shared(phrases)?
            .into_iter()
            .map(|v| v.to_vec())
            .collect())
    }
}

impl<E: PhraseEncoder> CachedEncoder<E> {
    /// [`PhraseEncoder::encode`] without copying: the cached vectors themselves.
    pub fn encode_shared(&self, phrases: &[&str]) -> Result<Vec<Arc<[f32]>>, EncodeError> {
        let mut out: Vec<Option<Arc<[f32]>>> = Vec::with_capacity(phrases.len());
        let mut missing: Vec<&str> = Vec::new();
        let mut missing_index: HashMap<&str, usize> = HashMap::new();
        {
            let mut cache = self.lock();
            for &p in phrases {
                match cache.get(p) {
                    Some(v) => out.push(Some(v.clone())),
                    None => {
                        missing_index.entry(p).or_insert_with(|| {
                            missing.push(p);
                            missing.len() - 1
                        });
                        out.push(None);
                    }
                }
            }
        }
        let n_miss = out.iter().filter(|v| v.is_none()).count() as u64;
        self.hits
            .fetch_add(phrases.len() as u64 - n_miss, Ordering::Relaxed);
        self.misses.fetch_add(n_miss, Ordering::Relaxed);

        if !missing.is_empty() {
            let vectors = self.inner.encode(&missing)?;
            if vectors.len() != missing.len() {
                return Err(EncodeError::Output(format!(
                    "inner encoder returned {} vectors for {} phrases",
                    vectors.len(),
                    missing.len()
                )));
            }
            let fresh: Vec<Arc<[f32]>> = vectors.into_iter().map(Into::into).collect();
            {
                let mut cache = self.lock();
                for (p, v) in missing.iter().zip(&fresh) {
                    cache.put((*p).to_owned(), v.clone());
                }
            }
            for (slot, p) in out.iter_mut().zip(phrases) {
                if slot.is_none() {
                    *slot = Some(fresh[missing_index[p]].clone());
                }
            }
        }
        Ok(out
            .into_iter()
            .map(|v| v.expect("every slot filled"))
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    /// Encodes a phrase as [len, first byte]; records every call.
    struct Fake {
        calls: Mutex<Vec<Vec<String>>>,
    }

    impl PhraseEncoder for Fake {
        fn id(&self) -> &str {
            "fake"
        }
        fn dim(&self) -> usize {
            2
        }
        fn encode(&self, phrases: &[&str]) -> Result<Vec<Vec<f32>>, EncodeError> {
            self.calls
                .lock()
                .unwrap()
                .push(phrases.iter().map(|p| p.to_string()).collect());
            Ok(phrases
                .iter()
                .map(|p| vec![p.len() as f32, f32::from(p.bytes().next().unwrap_or(0))])
                .collect())
        }
    }

    fn fake() -> Fake {
        Fake {
            calls: Mutex::new(Vec::new()),
        }
    }

    #[test]
    fn misses_go_in_one_deduplicated_batch() {
        let c = CachedEncoder::new(fake(), 10);
        let v = c.encode(&["ab", "c", "ab", "def"]).unwrap();
        assert_eq!(
            v,
            vec![vec![2., 97.], vec![1., 99.], vec![2., 97.], vec![3., 100.]]
        );
        assert_eq!(
            *c.inner().calls.lock().unwrap(),
            vec![vec!["ab".to_string(), "c".into(), "def".into()]]
        );
        let s = c.stats();
        assert_eq!((s.hits, s.misses, s.len), (0, 4, 3));

        let v2 = c.encode(&["c", "xyz", "ab"]).unwrap();
        assert_eq!(v2[0], v[1]);
        assert_eq!(v2[2], v[0]);
        assert_eq!(c.inner().calls.lock().unwrap()[1], vec!["xyz".to_string()]);
        let s = c.stats();
        assert_eq!((s.hits, s.misses, s.len), (2, 5, 4));

        // All hits: no call to the inner encoder.
        c.encode(&["xyz", "def"]).unwrap();
        assert_eq!(c.inner().calls.lock().unwrap().len(), 2);
        assert_eq!(c.id(), "fake");
        assert_eq!(c.dim(), 2);
    }

    #[test]
    fn least_recently_used_is_evicted() {
        let c = CachedEncoder::new(fake(), 2);
        c.encode(&["a", "b"]).unwrap();
        c.encode(&["a"]).unwrap(); // b is now the LRU entry
        c.encode(&["c"]).unwrap(); // evicts b
        c.encode(&["a"]).unwrap();
        assert_eq!(c.stats().hits, 2);
        c.encode(&["b"]).unwrap();
        let s = c.stats();
        assert_eq!((s.hits, s.misses, s.len, s.capacity), (2, 4, 2, 2));
        c.clear();
        assert_eq!(c.stats().len, 0);
    }
}
