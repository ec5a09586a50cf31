//! The one error type of the store, so the HTTP layer can map each kind to a status code.

use std::path::PathBuf;

use thiserror::Error;

#[derive(Debug, Error)]
pub enum StoreError {
    #[error("database error: {0}")]
    Sqlx(#[from] sqlx::Error),
    #[error("database migration failed: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Stored bytes that cannot be what we wrote (bad vector length, invalid JSON, unknown
    /// enum text): the file was edited or damaged outside the store.
    #[error("corrupt stored data: {what}")]
    Corrupt { what: String },
    #[error("{what} not found")]
    NotFound { what: String },
    /// A caller's argument the store refuses (bad coordinate, empty key, limit 0…).
    #[error("invalid argument: {0}")]
    Invalid(String),
    /// A row with this identity already exists (e.g. a reused query id).
    #[error("{what} already exists")]
    Conflict { what: String },
    /// A job's batch from a worker that no longer holds the job's lease (another took it
    /// over), or for a job no longer queued or running: nothing was written.
    #[error("{0}")]
    LeaseLost(String),
    /// The database server cannot be reached (PostgreSQL down, or every connection busy).
    #[error("database unavailable: {0}")]
    Unavailable(String),
}

impl StoreError {
    pub(crate) fn not_found(what: impl Into<String>) -> Self {
        StoreError::NotFound { what: what.into() }
    }

    pub(crate) fn corrupt(what: impl Into<String>) -> Self {
        StoreError::Corrupt { what: what.into() }
    }

    /// Whether the database could not be reached, rather than refusing the statement: a
    /// dropped or refused connection, or no free connection in time.
    pub fn is_unavailable(&self) -> bool {
        match self {
            StoreError::Unavailable(_) => true,
            // PostgreSQL's SQLSTATE classes 08 (connection exception) and 57 (operator
            // intervention: the server shutting down or restarting) say the same.
            StoreError::Sqlx(sqlx::Error::Database(db)) => db
                .code()
                .is_some_and(|c| c.starts_with("08") || c.starts_with("57")),
            StoreError::Sqlx(e) => matches!(
                e,
                sqlx::Error::Io(_)
                    | sqlx::Error::PoolTimedOut
                    | sqlx::Error::PoolClosed
                    | sqlx::Error::WorkerCrashed
            ),
            _ => false,
        }
    }

    /// Maps a unique-constraint violation to [`StoreError::Conflict`], anything else as is.
    pub(crate) fn conflict_or(err: sqlx::Error, what: impl FnOnce() -> String) -> Self {
        match &err {
            sqlx::Error::Database(db) if db.is_unique_violation() => {
                StoreError::Conflict { what: what() }
            }
            _ => StoreError::Sqlx(err),
        }
    }
}
