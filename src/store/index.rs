//! What the in-memory search index is rebuilt from at start-up.

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::{Store, StoreError, dispatch};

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
    /// while the database reads on, with columns decoded from the row's own buffers (no copies).
    pub async fn index_rows_as<G: DeserializeOwned>(
        &self,
        model_id: &str,
    ) -> Result<Vec<IndexRow<G>>, StoreError> {
        dispatch!(self, index_rows_as(model_id))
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

impl<G: DeserializeOwned> PlaceViews<G> {
    /// Adds a frame's stored graph to `out`, read in place id order and frame order: to the
    /// last place when it is the same, else as a new one.
    pub(super) fn push_frame(out: &mut Vec<Self>, place_id: i64, graph: &str) {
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
}

impl Store {
    /// Every place's frame graphs, in place id order and frame order within a place.
    pub async fn frame_graphs_as<G: DeserializeOwned>(
        &self,
    ) -> Result<Vec<PlaceViews<G>>, StoreError> {
        dispatch!(self, frame_graphs_as())
    }
}
