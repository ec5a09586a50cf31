//! The change log of places: what replicas of one shared database follow to keep their
//! in-memory index in step with each other's writes. Every upsert that changes a place and
//! every delete adds a row in its own transaction, numbered in commit order.

use serde::de::DeserializeOwned;

use super::{Backend, IndexRow, PlaceViews, Store, StoreError, dispatch};

/// The PostgreSQL channel notified when changes commit.
pub const CHANGE_CHANNEL: &str = "t2g_place_changes";

/// One logged change: place `place_id` was written or deleted (re-read it to know which).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlaceChange {
    pub seq: i64,
    pub place_id: i64,
    /// The server that wrote it ([`Store::with_origin`]), when it named itself.
    pub origin: Option<String>,
}

/// Wakes a follower when changes commit (PostgreSQL's `LISTEN`).
pub struct ChangeListener(sqlx::postgres::PgListener);

impl ChangeListener {
    /// Waits for the next notification. An error means the connection was lost; the
    /// listener reconnects on the next call.
    pub async fn next(&mut self) -> Result<(), StoreError> {
        self.0.recv().await?;
        Ok(())
    }
}

impl Store {
    /// The newest change's number (0 when none was logged).
    pub async fn latest_change(&self) -> Result<i64, StoreError> {
        dispatch!(self, latest_change())
    }

    /// Up to `limit` changes after `after`, in order.
    pub async fn changes_since(
        &self,
        after: i64,
        limit: u32,
    ) -> Result<Vec<PlaceChange>, StoreError> {
        dispatch!(self, changes_since(after, limit))
    }

    /// Deletes changes logged before `older_than_ms` (but never the newest).
    pub async fn prune_changes(&self, older_than_ms: i64) -> Result<u64, StoreError> {
        dispatch!(self, prune_changes(older_than_ms))
    }

    /// [`Store::index_rows_as`] for the places among `ids` (missing ones are left out).
    pub async fn index_rows_of<G: DeserializeOwned>(
        &self,
        ids: &[i64],
        model_id: &str,
    ) -> Result<Vec<IndexRow<G>>, StoreError> {
        dispatch!(self, index_rows_of(ids, model_id))
    }

    /// [`Store::frame_graphs_as`] for the places among `ids`.
    pub async fn frame_graphs_of<G: DeserializeOwned>(
        &self,
        ids: &[i64],
    ) -> Result<Vec<PlaceViews<G>>, StoreError> {
        dispatch!(self, frame_graphs_of(ids))
    }

    /// A listener woken by every committed change, on PostgreSQL (other writers may share
    /// the database); `None` on SQLite, whose one file has this process's writes only.
    pub async fn change_listener(&self) -> Result<Option<ChangeListener>, StoreError> {
        match &self.backend {
            Backend::Sqlite(_) => Ok(None),
            Backend::Postgres(p) => {
                let mut listener = sqlx::postgres::PgListener::connect_with(&p.reader).await?;
                listener.listen(CHANGE_CHANNEL).await?;
                Ok(Some(ChangeListener(listener)))
            }
        }
    }
}
