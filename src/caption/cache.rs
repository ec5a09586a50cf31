//! Caption cache: a frame's caption depends only on its bytes, the model and the prompt, and
//! VLM calls are slow and paid for, so a frame seen again is never captioned twice.

use std::num::NonZeroUsize;
use std::sync::Mutex;

use async_trait::async_trait;
use lru::LruCache;

/// What a caption is a function of. Changing the model or the prompt invalidates it.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct CaptionKey {
    /// Lower-case hex SHA-256 of the image bytes.
    pub image_sha256: String,
    /// The configured model name.
    pub model: String,
    /// Lower-case hex SHA-256 of the prompt text.
    pub prompt_hash: String,
}

/// Storage for captions. Implementations must be cheap to call concurrently; a failing
/// store should behave as a miss (`get`) or a no-op (`put`) rather than fail the caption.
#[async_trait]
pub trait CaptionCache: Send + Sync {
    async fn get(&self, key: &CaptionKey) -> Option<String>;
    async fn put(&self, key: &CaptionKey, caption: &str);
}

/// An in-process LRU cache (lost on restart), bounded so that a long-running service does
/// not grow without limit.
#[derive(Debug)]
pub struct MemoryCaptionCache {
    entries: Mutex<LruCache<CaptionKey, String>>,
}

impl MemoryCaptionCache {
    /// Default capacity: about 10 MB of captions at ~1 KB each plus keys.
    pub const DEFAULT_CAPACITY: usize = 10_000;

    /// A cache holding at most `capacity` captions (at least one).
    pub fn new(capacity: usize) -> Self {
        let capacity = NonZeroUsize::new(capacity).unwrap_or(NonZeroUsize::MIN);
        Self {
            entries: Mutex::new(LruCache::new(capacity)),
        }
    }

    pub fn len(&self) -> usize {
        self.lock().len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The map even if a panicking holder poisoned the lock: entries are plain strings,
    /// never left half-written.
    fn lock(&self) -> std::sync::MutexGuard<'_, LruCache<CaptionKey, String>> {
        self.entries
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }
}

impl Default for MemoryCaptionCache {
    fn default() -> Self {
        Self::new(Self::DEFAULT_CAPACITY)
    }
}

#[async_trait]
impl CaptionCache for MemoryCaptionCache {
    async fn get(&self, key: &CaptionKey) -> Option<String> {
        self.lock().get(key).cloned()
    }

    async fn put(&self, key: &CaptionKey, caption: &str) {
        self.lock().put(key.clone(), caption.to_string());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(image: &str) -> CaptionKey {
        CaptionKey {
            image_sha256: image.into(),
            model: "m".into(),
            prompt_hash: "p".into(),
        }
    }

    #[tokio::test]
    async fn stores_and_evicts_least_recently_used() {
        let cache = MemoryCaptionCache::new(2);
        assert!(cache.is_empty());
        cache.put(&key("a"), "caption a").await;
        cache.put(&key("b"), "caption b").await;
        assert_eq!(cache.get(&key("a")).await.as_deref(), Some("caption a"));
        cache.put(&key("c"), "caption c").await;
        assert_eq!(
            cache.get(&key("b")).await,
            None,
            "b was least recently used"
        );
        assert_eq!(cache.len(), 2);
        let other_model = CaptionKey {
            model: "other".into(),
            ..key("a")
        };
        assert_eq!(cache.get(&other_model).await, None);
    }
}
