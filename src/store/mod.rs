//! The service's persistence layer: places, their frames and embeddings, caches, import
//! jobs and explained matches, in one SQLite file (`data_dir/t2g.sqlite`) via sqlx.
//!
//! SQLite allows one writer at a time, and a deferred transaction that reads and then
//! writes fails with "database is locked" however long the busy timeout is. So every write
//! goes through a single-connection writer pool (callers queue for it instead of racing for
//! the file lock) and starts with `BEGIN IMMEDIATE`; reads use a separate pool of read-only
//! connections, which WAL mode lets run alongside the writer.
//!
//! Each concern has its own file, each adding an `impl Store` block.

mod caption_cache;
mod connect;
mod embeddings;
mod error;
mod hash;
mod import;
mod index;
mod jobs;
mod json_text;
mod listing;
mod matches;
mod phrase_cache;
mod places;
pub mod vector;

use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};
use sqlx::SqlitePool;

pub use caption_cache::CaptionKey;
pub use connect::DB_FILE_NAME;
pub use error::StoreError;
pub use index::{IndexRow, PlaceViews};
pub use jobs::{Job, JobLineError, JobStatus, NewJob};
pub use json_text::JsonText;
pub use listing::{PlaceFilter, PlacePage, PlaceSummary};
pub use matches::{MATCH_GRAPH_SLACK_MS, MatchGraph, NewMatch, NewQuery, StoredMatch};
pub use places::{FrameKind, NewFrame, NewPlace, StoredFrame, StoredPlace, UpsertOutcome};

/// The `[store]` configuration section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StoreConfig {
    /// How long a statement waits for a lock held by another connection (or process).
    pub busy_timeout_ms: u64,
    /// Size of the read-only connection pool.
    pub read_connections: u32,
}

impl Default for StoreConfig {
    fn default() -> Self {
        Self {
            busy_timeout_ms: 5000,
            read_connections: 4,
        }
    }
}

/// A handle on the database; cheap to clone (the pools are shared).
#[derive(Debug, Clone)]
pub struct Store {
    /// Exactly one connection: serialises all writes of this process.
    writer: SqlitePool,
    /// Read-only connections (`SQLITE_OPEN_READONLY`), so a read path can never write.
    reader: SqlitePool,
    data_dir: PathBuf,
}

impl Store {
    /// Opens (creating if needed) `data_dir/t2g.sqlite` and applies pending migrations.
    pub async fn open(data_dir: &Path, config: &StoreConfig) -> Result<Store, StoreError> {
        let (writer, reader) = connect::open_pools(data_dir, config).await?;
        Ok(Store {
            writer,
            reader,
            data_dir: data_dir.to_path_buf(),
        })
    }

    /// The directory holding the database (and spooled uploads).
    pub fn data_dir(&self) -> &Path {
        &self.data_dir
    }

    /// The database file.
    pub fn db_path(&self) -> PathBuf {
        self.data_dir.join(DB_FILE_NAME)
    }

    /// `PRAGMA integrity_check`: `"ok"` for a healthy file, otherwise the problems found, one
    /// per line.
    pub async fn integrity_check(&self) -> Result<String, StoreError> {
        let rows: Vec<(String,)> = sqlx::query_as("PRAGMA integrity_check")
            .fetch_all(&self.reader)
            .await?;
        Ok(rows
            .into_iter()
            .map(|(line,)| line)
            .collect::<Vec<_>>()
            .join("\n"))
    }

    /// Closes both pools, waiting for in-flight statements. The writer closes last so its
    /// final checkpoint folds the WAL back into the database file.
    pub async fn close(&self) {
        self.reader.close().await;
        self.writer.close().await;
    }
}

/// Now as unix milliseconds, the timestamp format of every table.
pub fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_millis()).unwrap_or(i64::MAX))
}

/// Serialises a JSON value for a TEXT column (`Value`'s `Display` cannot fail).
fn json_text(value: &serde_json::Value) -> String {
    value.to_string()
}

/// Parses a stored JSON column; a failure means the file was changed behind our back.
fn parse_json(text: &str, what: impl FnOnce() -> String) -> Result<serde_json::Value, StoreError> {
    parse_json_as(text, what)
}

/// [`parse_json`] into any deserialisable type.
fn parse_json_as<T: serde::de::DeserializeOwned>(
    text: &str,
    what: impl FnOnce() -> String,
) -> Result<T, StoreError> {
    serde_json::from_str(text).map_err(|e| StoreError::Corrupt {
        what: format!("{}: invalid JSON ({e})", what()),
    })
}

/// Converts a caller's count or line number to SQLite's integer type.
fn to_i64(value: usize, what: &str) -> Result<i64, StoreError> {
    i64::try_from(value).map_err(|_| StoreError::Invalid(format!("{what} {value} is too large")))
}
