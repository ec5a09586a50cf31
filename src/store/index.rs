//! What the in-memory search index is rebuilt from at start-up.

use futures_util::TryStreamExt as _;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use sqlx::Row as _;

use super::{Store, StoreError, parse_json_as, vector};

/// One place as the search index needs it. `G` is the graph's type: a `serde_json::Value`
/// by default, or the caller's own graph type via [`Store::index_rows_as`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IndexRow<G = Value> {
    pub id: i64,
    pub traversal: String,
    pub key: String,
    pub lat: f64,
    pub lon: f64,
    pub graph: G,
    /// `None` when the place has no embedding for the model (yet): the caller computes it.
    pub embedding: Option<Vec<f32>>,
}

impl<G> IndexRow<G> {
    /// The same row with its graph transformed.
    pub fn map_graph<H>(self, f: impl FnOnce(G) -> H) -> IndexRow<H> {
        IndexRow {
            id: self.id,
            traversal: self.traversal,
            key: self.key,
            lat: self.lat,
            lon: self.lon,
            graph: f(self.graph),
            embedding: self.embedding,
        }
    }
}

impl Store {
    /// Every place in id order with its embedding under `model_id`.
    pub async fn index_rows(&self, model_id: &str) -> Result<Vec<IndexRow>, StoreError> {
        self.index_rows_as(model_id).await
    }

    /// [`Store::index_rows`] with the graph parsed straight into `G` (say
    /// `crate::graph::SceneGraph`). For 100k places this is several times faster than
    /// building `Value` trees, whose every object key is a separate allocation.
    ///
    /// One query (a LEFT JOIN on the embeddings primary key), streamed so rows are decoded
    /// while SQLite reads on, with columns decoded from the row's own buffers (no copies).
    pub async fn index_rows_as<G: DeserializeOwned>(
        &self,
        model_id: &str,
    ) -> Result<Vec<IndexRow<G>>, StoreError> {
        let mut rows = sqlx::query(
            "SELECT p.id, p.traversal, p.key, p.lat, p.lon, p.graph_json, e.vector \
             FROM places p LEFT JOIN embeddings e ON e.place_id = p.id AND e.model_id = ? \
             ORDER BY p.id",
        )
        .bind(model_id)
        .fetch(&self.reader);
        let mut out = Vec::new();
        while let Some(row) = rows.try_next().await? {
            let id: i64 = row.try_get(0)?;
            let graph: &str = row.try_get(5)?;
            let blob: Option<&[u8]> = row.try_get(6)?;
            let embedding = blob
                .map(|b| vector::decode(b, || format!("embedding of place {id} ({model_id})")))
                .transpose()?;
            out.push(IndexRow {
                id,
                traversal: row.try_get(1)?,
                key: row.try_get(2)?,
                lat: row.try_get(3)?,
                lon: row.try_get(4)?,
                graph: parse_json_as(graph, || format!("place {id} graph"))?,
                embedding,
            });
        }
        Ok(out)
    }
}

/// The frame graphs of one place, in frame order, as view-aligned matching needs them.
#[derive(Debug, Clone, PartialEq)]
pub struct PlaceViews<G> {
    pub place_id: i64,
    /// `None` when a frame's stored graph does not parse as `G` (the place is then indexed
    /// without views, never dropped).
    pub frames: Option<Vec<G>>,
}

impl Store {
    /// Every place's frame graphs, in place id order and frame order within a place.
    pub async fn frame_graphs_as<G: DeserializeOwned>(
        &self,
    ) -> Result<Vec<PlaceViews<G>>, StoreError> {
        let mut rows =
            sqlx::query("SELECT place_id, graph_json FROM frames ORDER BY place_id, idx")
                .fetch(&self.reader);
        let mut out: Vec<PlaceViews<G>> = Vec::new();
        while let Some(row) = rows.try_next().await? {
            let place_id: i64 = row.try_get(0)?;
            let graph: &str = row.try_get(1)?;
            let parsed = serde_json::from_str::<G>(graph).ok();
            match out.last_mut() {
                Some(last) if last.place_id == place_id => match (&mut last.frames, parsed) {
                    (Some(frames), Some(g)) => frames.push(g),
                    (frames, _) => *frames = None,
                },
                _ => out.push(PlaceViews {
                    place_id,
                    frames: parsed.map(|g| vec![g]),
                }),
            }
        }
        Ok(out)
    }
}
