//! Opening the database: file creation, connection settings, migrations, the two pools.

use std::path::Path;
use std::time::Duration;

use sqlx::SqlitePool;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};

use super::{StoreConfig, StoreError};

/// The database file name inside the data directory.
pub const DB_FILE_NAME: &str = "t2g.sqlite";

/// Opens the writer pool (running migrations on it) and then the reader pool.
pub(super) async fn open_pools(
    data_dir: &Path,
    config: &StoreConfig,
) -> Result<(SqlitePool, SqlitePool), StoreError> {
    if config.read_connections == 0 {
        return Err(StoreError::Invalid(
            "store.read_connections must be at least 1".into(),
        ));
    }
    std::fs::create_dir_all(data_dir).map_err(|source| StoreError::Io {
        path: data_dir.to_path_buf(),
        source,
    })?;
    let path = data_dir.join(DB_FILE_NAME);
    let busy = Duration::from_millis(config.busy_timeout_ms);
    let base = SqliteConnectOptions::new()
        .filename(&path)
        .busy_timeout(busy)
        .foreign_keys(true);

    // WAL is persistent in the file, so only the writer needs to set it; it also lets readers
    // proceed while the writer commits. NORMAL sync is safe under WAL (a power cut may lose
    // the last commits, never corrupt the file).
    let writer_options = base
        .clone()
        .create_if_missing(true)
        .journal_mode(SqliteJournalMode::Wal)
        .synchronous(SqliteSynchronous::Normal)
        .optimize_on_close(true, 400);
    // The writer connection stays open for the life of the store: reopening it would mean a
    // checkpoint and a WAL reset each time the pool reaped an idle connection.
    // No ping before each acquire (sqlx's default): a connection to a local file does not
    // go stale, and the ping is one more round trip to the connection's worker thread on
    // every query and every match write.
    let writer = SqlitePoolOptions::new()
        .max_connections(1)
        .min_connections(1)
        .idle_timeout(None)
        .max_lifetime(None)
        .test_before_acquire(false)
        .connect_with(writer_options)
        .await?;
    sqlx::migrate!().run(&writer).await?;

    let reader_options = base.read_only(true);
    let reader = SqlitePoolOptions::new()
        .max_connections(config.read_connections)
        .test_before_acquire(false)
        .connect_with(reader_options)
        .await?;
    tracing::debug!(path = %path.display(), "store opened");
    Ok((writer, reader))
}
