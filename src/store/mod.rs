//! The service's persistence layer: places, their frames and embeddings, caches, import
//! jobs and explained matches, via sqlx, in one of two databases:
//!
//! - **SQLite** (the default): one file, `data_dir/t2g.sqlite`. SQLite allows one writer at
//!   a time, and a deferred transaction that reads and then writes fails with "database is
//!   locked" however long the busy timeout is. So every write goes through a
//!   single-connection writer pool (callers queue for it instead of racing for the file
//!   lock) and starts with `BEGIN IMMEDIATE`; reads use a separate pool of read-only
//!   connections, which WAL mode lets run alongside the writer.
//! - **PostgreSQL** (`store.url = "postgres://…"`), shared by several replicas: a small
//!   write pool and a read pool on the same server.
//!
//! Each concern has its own file, each adding an `impl Store` block that says what the store
//! does; the SQL itself is in `sql/`, written once and compiled for each backend (see
//! `backends`), with the few differences of dialect in `Dialect`.

mod caption_cache;
mod changes;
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
mod url;
pub mod vector;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

pub use caption_cache::CaptionKey;
pub use changes::{CHANGE_CHANNEL, ChangeListener, PlaceChange};
pub use connect::DB_FILE_NAME;
pub use error::StoreError;
pub use index::{IndexRow, PlaceViews};
pub use jobs::{Job, JobLineError, JobStatus, Lease, NewJob, UPLOAD_IN_DATABASE, UploadChunk};
pub use json_text::JsonText;
pub use listing::{PlaceFilter, PlacePage, PlaceSummary};
pub use matches::{MATCH_GRAPH_SLACK_MS, MatchGraph, NewMatch, NewQuery, StoredMatch};
pub use places::{FrameKind, NewFrame, NewPlace, StoredFrame, StoredPlace, UpsertOutcome};
pub use url::DatabaseUrl;

/// The `[store]` configuration section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StoreConfig {
    /// Where the data lives: unset for SQLite in `server.data_dir`, or `postgres://…` for a
    /// PostgreSQL shared by several replicas. Its password never reaches logs or `Debug`.
    pub url: Option<DatabaseUrl>,
    /// SQLite: how long a statement waits for a lock held by another connection (or
    /// process). PostgreSQL: the `statement_timeout` and `lock_timeout` of every connection.
    pub busy_timeout_ms: u64,
    /// The size of the read pool (SQLite: read-only connections to the file).
    pub read_connections: u32,
    /// How long an import job stays with a server that stopped renewing its claim (killed,
    /// cut off from the database) before another server takes it over.
    pub job_lease_ms: u64,
}

impl Default for StoreConfig {
    fn default() -> Self {
        Self {
            url: None,
            busy_timeout_ms: 5000,
            read_connections: 4,
            job_lease_ms: 10_000,
        }
    }
}

/// A handle on the database; cheap to clone (the pools are shared).
#[derive(Debug, Clone)]
pub struct Store {
    backend: Backend,
    data_dir: PathBuf,
}

/// The pools of one database.
#[derive(Debug, Clone)]
enum Backend {
    Sqlite(Pools<sqlx::Sqlite>),
    Postgres(Pools<sqlx::Postgres>),
}

/// Where writes and reads go. On SQLite the writer is exactly one connection (it serialises
/// all writes of this process) and the readers are read-only (`SQLITE_OPEN_READONLY`), so a
/// read path can never write.
#[derive(Debug)]
struct Pools<DB: sqlx::Database> {
    writer: sqlx::Pool<DB>,
    reader: sqlx::Pool<DB>,
    /// Who writes through these pools, recorded with each change (see [`Store::with_origin`]).
    origin: Arc<str>,
}

// Not derived: that would ask `DB: Clone`, which the database markers are not.
impl<DB: sqlx::Database> Clone for Pools<DB> {
    fn clone(&self) -> Self {
        Self {
            writer: self.writer.clone(),
            reader: self.reader.clone(),
            origin: self.origin.clone(),
        }
    }
}

/// What the SQL of the two backends does not share.
struct Dialect {
    /// Starts a write transaction.
    begin_write: &'static str,
    /// The larger of two values (`MAX(a, b)` is an aggregate in PostgreSQL).
    greatest: &'static str,
    /// Orders jobs created in the same millisecond as they were created.
    job_order: &'static str,
    /// Ends the subquery that picks a job to claim: servers claiming at once skip each
    /// other's candidates. SQLite's one writer serialises claims already.
    skip_locked: &'static str,
    /// Run before a transaction adds to the change log (and held until it commits), so that
    /// change numbers follow commit order; also wakes the followers at commit.
    change_lock: Option<&'static str>,
}

/// Calls the backend's function `name` with the store's pools and the arguments, and awaits
/// it: `dispatch!(self, upsert_place(place))`.
macro_rules! dispatch {
    ($store:expr, $name:ident($($arg:expr),* $(,)?)) => {
        match &$store.backend {
            $crate::store::Backend::Sqlite(pools) => {
                $crate::store::backends::sqlite::$name(pools, $($arg),*).await
            }
            $crate::store::Backend::Postgres(pools) => {
                $crate::store::backends::postgres::$name(pools, $($arg),*).await
            }
        }
    };
}
use dispatch;

/// The SQL of `sql/`, compiled once per backend: `Db` is the backend's sqlx database, and
/// `DIALECT` what its SQL does differently. The statements use `$N` placeholders, which both
/// drivers read.
mod backends {
    macro_rules! backend {
        ($name:ident, $db:ty, $dialect:expr) => {
            pub(super) mod $name {
                #![allow(clippy::too_many_arguments)]
                use std::collections::HashMap;

                use futures_util::TryStreamExt as _;
                use serde::de::DeserializeOwned;
                use serde_json::Value;
                use sqlx::Row as _;

                use crate::geo::{Location, haversine_m};
                use crate::store::hash::content_hash;
                use crate::store::jobs::{JOB_COLUMNS, JobRow, Lease, UploadChunk};
                use crate::store::listing::{BoundingBox, SCAN_BATCH, SummaryRow, radius_filter};
                use crate::store::matches::{MATCH_GRAPH_SLACK_MS, row_chunks};
                use crate::store::places::{count_items, hashed_content, validate};
                use crate::store::*;

                type Db = $db;
                type Conn = <Db as sqlx::Database>::Connection;
                type P = Pools<Db>;
                const DIALECT: Dialect = $dialect;

                include!("sql/places.rs");
                include!("sql/import.rs");
                include!("sql/index.rs");
                include!("sql/embeddings.rs");
                include!("sql/jobs.rs");
                include!("sql/matches.rs");
                include!("sql/caches.rs");
                include!("sql/listing.rs");
                include!("sql/changes.rs");
            }
        };
    }

    backend!(
        sqlite,
        sqlx::Sqlite,
        crate::store::Dialect {
            begin_write: "BEGIN IMMEDIATE",
            greatest: "MAX",
            job_order: "created_at, rowid",
            skip_locked: "",
            // One writer at a time already.
            change_lock: None,
        }
    );
    backend!(
        postgres,
        sqlx::Postgres,
        crate::store::Dialect {
            begin_write: "BEGIN",
            greatest: "GREATEST",
            job_order: "created_at, seq",
            skip_locked: " FOR UPDATE SKIP LOCKED",
            change_lock: Some(
                "SELECT pg_advisory_xact_lock(7243001), pg_notify('t2g_place_changes', '')"
            ),
        }
    );
}

impl Store {
    /// Opens (creating if needed) the database of `config.url`, or `data_dir/t2g.sqlite`
    /// without one, and applies pending migrations.
    pub async fn open(data_dir: &Path, config: &StoreConfig) -> Result<Store, StoreError> {
        if config.read_connections == 0 {
            return Err(StoreError::Invalid(
                "store.read_connections must be at least 1".into(),
            ));
        }
        if !(500..=3_600_000).contains(&config.job_lease_ms) {
            return Err(StoreError::Invalid(format!(
                "store.job_lease_ms must be within [500, 3600000], got {}",
                config.job_lease_ms
            )));
        }
        std::fs::create_dir_all(data_dir).map_err(|source| StoreError::Io {
            path: data_dir.to_path_buf(),
            source,
        })?;
        let backend = match &config.url {
            None => {
                let (writer, reader) = connect::open_sqlite(data_dir, config).await?;
                Backend::Sqlite(Pools {
                    writer,
                    reader,
                    origin: Arc::from(""),
                })
            }
            Some(url) => {
                let (writer, reader) = connect::open_postgres(url, config).await?;
                Backend::Postgres(Pools {
                    writer,
                    reader,
                    origin: Arc::from(""),
                })
            }
        };
        Ok(Store {
            backend,
            data_dir: data_dir.to_path_buf(),
        })
    }

    /// The directory holding spooled uploads (and the SQLite database).
    pub fn data_dir(&self) -> &Path {
        &self.data_dir
    }

    /// `"sqlite"` or `"postgres"`.
    pub fn backend_name(&self) -> &'static str {
        match self.backend {
            Backend::Sqlite(_) => "sqlite",
            Backend::Postgres(_) => "postgres",
        }
    }

    /// This store, naming `origin` as the writer of the changes it logs ([`PlaceChange`]):
    /// a replica following the log skips its own, already in its index.
    pub fn with_origin(mut self, origin: &str) -> Store {
        match &mut self.backend {
            Backend::Sqlite(p) => p.origin = Arc::from(origin),
            Backend::Postgres(p) => p.origin = Arc::from(origin),
        }
        self
    }

    /// Whether several servers may share the database (PostgreSQL), rather than one owning
    /// it (a SQLite file).
    pub fn is_shared(&self) -> bool {
        matches!(self.backend, Backend::Postgres(_))
    }

    /// The SQLite database file, when the store is one.
    pub fn db_path(&self) -> Option<PathBuf> {
        matches!(self.backend, Backend::Sqlite(_)).then(|| self.data_dir.join(DB_FILE_NAME))
    }

    /// SQLite: `PRAGMA integrity_check`, `"ok"` for a healthy file, otherwise the problems
    /// found, one per line. PostgreSQL checks itself: `"ok"` once it answers.
    pub async fn integrity_check(&self) -> Result<String, StoreError> {
        match &self.backend {
            Backend::Sqlite(p) => {
                let rows: Vec<(String,)> = sqlx::query_as("PRAGMA integrity_check")
                    .fetch_all(&p.reader)
                    .await?;
                Ok(rows
                    .into_iter()
                    .map(|(line,)| line)
                    .collect::<Vec<_>>()
                    .join("\n"))
            }
            Backend::Postgres(p) => {
                sqlx::query("SELECT 1").execute(&p.reader).await?;
                Ok("ok".into())
            }
        }
    }

    /// Closes both pools, waiting for in-flight statements. The writer closes last so that
    /// SQLite's final checkpoint folds the WAL back into the database file.
    pub async fn close(&self) {
        match &self.backend {
            Backend::Sqlite(p) => {
                p.reader.close().await;
                p.writer.close().await;
            }
            Backend::Postgres(p) => {
                p.reader.close().await;
                p.writer.close().await;
            }
        }
    }
}

/// `$from, $from+1, …` for `n` parameters: an `IN (…)` list.
fn placeholders(from: usize, n: usize) -> String {
    (from..from + n)
        .map(|i| format!("${i}"))
        .collect::<Vec<_>>()
        .join(", ")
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

/// Converts a caller's count or line number to the databases' integer type.
fn to_i64(value: usize, what: &str) -> Result<i64, StoreError> {
    i64::try_from(value).map_err(|_| StoreError::Invalid(format!("{what} {value} is too large")))
}
