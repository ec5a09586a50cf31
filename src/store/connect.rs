//! Opening the database: connection settings, migrations (`migrations/sqlite/` or
//! `migrations/postgres/`), the two pools.

use std::path::Path;
use std::str::FromStr as _;
use std::time::Duration;

use sqlx::postgres::{PgConnectOptions, PgPoolOptions};
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::{PgPool, SqlitePool};

use super::{DatabaseUrl, StoreConfig, StoreError};

/// The database file name inside the data directory.
pub const DB_FILE_NAME: &str = "t2g.sqlite";

/// Connections of the PostgreSQL write pool: writes of one replica rarely overlap (the match
/// writer, an import batch, an upsert), and each holds its connection for one transaction.
const PG_WRITE_CONNECTIONS: u32 = 4;

/// Opens the SQLite writer pool (running migrations on it) and then the reader pool.
pub(super) async fn open_sqlite(
    data_dir: &Path,
    config: &StoreConfig,
) -> Result<(SqlitePool, SqlitePool), StoreError> {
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
    sqlx::migrate!("migrations/sqlite").run(&writer).await?;

    let reader_options = base.read_only(true);
    let reader = SqlitePoolOptions::new()
        .max_connections(config.read_connections)
        .test_before_acquire(false)
        .connect_with(reader_options)
        .await?;
    tracing::debug!(path = %path.display(), "store opened");
    Ok((writer, reader))
}

/// Opens the PostgreSQL pools and applies pending migrations (under sqlx's advisory lock, so
/// replicas starting together apply each once).
pub(super) async fn open_postgres(
    url: &DatabaseUrl,
    config: &StoreConfig,
) -> Result<(PgPool, PgPool), StoreError> {
    if !url.is_postgres() {
        return Err(StoreError::Invalid(format!(
            "store.url must be postgres://… (or unset for SQLite in server.data_dir), got {url}"
        )));
    }
    let timeout = config.busy_timeout_ms.to_string();
    let options = PgConnectOptions::from_str(url.expose())
        .map_err(|e| StoreError::Invalid(format!("store.url {url}: {}", redact_error(&e, url))))?
        .application_name("t2g")
        .options([
            ("statement_timeout", timeout.as_str()),
            ("lock_timeout", timeout.as_str()),
        ]);
    let acquire = Duration::from_millis(config.busy_timeout_ms.max(1000));
    let connect = |size: u32| {
        PgPoolOptions::new()
            .max_connections(size)
            .acquire_timeout(acquire)
            .connect_with(options.clone())
    };
    let writer = connect(PG_WRITE_CONNECTIONS)
        .await
        .map_err(|e| StoreError::Unavailable(format!("{url}: {}", redact_error(&e, url))))?;
    sqlx::migrate!("migrations/postgres").run(&writer).await?;
    let reader = connect(config.read_connections)
        .await
        .map_err(|e| StoreError::Unavailable(format!("{url}: {}", redact_error(&e, url))))?;
    tracing::debug!(url = %url, "store opened");
    Ok((writer, reader))
}

/// A driver error's text with the URL's password taken out, should the driver quote it.
fn redact_error(e: &dyn std::fmt::Display, url: &DatabaseUrl) -> String {
    let text = e.to_string();
    match password_of(url.expose()) {
        Some(p) if !p.is_empty() => text.replace(p, "***"),
        _ => text,
    }
}

fn password_of(url: &str) -> Option<&str> {
    let rest = &url[url.find("://")? + 3..];
    let authority = &rest[..rest.find(['/', '?', '#']).unwrap_or(rest.len())];
    let userinfo = &authority[..authority.rfind('@')?];
    Some(&userinfo[userinfo.find(':')? + 1..])
}
