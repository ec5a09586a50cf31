//! Places: one merged scene graph per (traversal, key), with the frames it was merged from
//! and optionally an embedding.

use std::fmt;
use std::str::FromStr;

use std::collections::HashMap;

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use super::{Store, StoreError, dispatch, to_i64};
use crate::geo::Location;

/// What a frame was given as; the graph is always stored, the rest is provenance.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FrameKind {
    Image,
    Description,
    Graph,
}

impl FrameKind {
    pub fn as_str(self) -> &'static str {
        match self {
            FrameKind::Image => "image",
            FrameKind::Description => "description",
            FrameKind::Graph => "graph",
        }
    }
}

impl fmt::Display for FrameKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for FrameKind {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "image" => Ok(FrameKind::Image),
            "description" => Ok(FrameKind::Description),
            "graph" => Ok(FrameKind::Graph),
            other => Err(format!("unknown frame kind {other:?}")),
        }
    }
}

/// A frame to store with a place.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NewFrame {
    pub kind: FrameKind,
    /// Hex SHA-256 of the image bytes, for image frames (images themselves are not kept).
    pub image_sha256: Option<String>,
    /// The text the graph was parsed from (given, or produced by `captioner`).
    pub description: Option<String>,
    /// The frame's own scene graph.
    pub graph: Value,
    /// The vision model that wrote the description, for image frames.
    pub captioner: Option<String>,
    /// The parser (and version) that turned the description into `graph`.
    pub parser: String,
}

/// A place to insert or update, identified by `(traversal, key)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NewPlace {
    pub traversal: String,
    pub key: String,
    pub lat: f64,
    pub lon: f64,
    /// The merged place graph.
    pub graph: Value,
    /// Its statistics (`t2g graph stats`).
    pub stats: Value,
    pub frames: Vec<NewFrame>,
    /// `(model_id, vector)`: the place embedding computed from `graph`, if any.
    pub embedding: Option<(String, Vec<f32>)>,
}

/// A stored frame; `idx` is its position in the place's frame list.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredFrame {
    pub idx: i64,
    pub kind: FrameKind,
    pub image_sha256: Option<String>,
    pub description: Option<String>,
    pub graph: Value,
    pub captioner: Option<String>,
    pub parser: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredPlace {
    pub id: i64,
    pub traversal: String,
    pub key: String,
    pub lat: f64,
    pub lon: f64,
    pub graph: Value,
    pub stats: Value,
    pub frames: Vec<StoredFrame>,
    pub created_at: i64,
    pub updated_at: i64,
}

/// What an upsert did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum UpsertOutcome {
    Inserted,
    /// The content differed: place row, frames and embeddings were replaced.
    Updated,
    /// Same content hash: nothing changed (except a given embedding, see [`Store::upsert_place`]).
    Unchanged,
}

impl Store {
    /// Inserts the place, or updates the one with the same `(traversal, key)`.
    ///
    /// Idempotent: the content hash (SHA-256 of the canonical graph, stats, frames and
    /// location) decides between `Updated` and `Unchanged`. An update replaces the frames and
    /// drops the embeddings of *every* model (they were computed from the old graph) before
    /// storing the given one. When unchanged, a given embedding is still stored, so a
    /// re-import with a new model fills it in. All in one transaction.
    pub async fn upsert_place(
        &self,
        place: &NewPlace,
    ) -> Result<(StoredPlace, UpsertOutcome), StoreError> {
        dispatch!(self, upsert_place(place))
    }

    pub async fn get_place(&self, id: i64) -> Result<Option<StoredPlace>, StoreError> {
        dispatch!(self, get_place(id))
    }

    pub async fn get_place_by_key(
        &self,
        traversal: &str,
        key: &str,
    ) -> Result<Option<StoredPlace>, StoreError> {
        dispatch!(self, get_place_by_key(traversal, key))
    }

    /// The merged graphs of `ids` (missing ids are left out), in one query: what a ranking
    /// needs to explain its hits.
    pub async fn place_graphs(&self, ids: &[i64]) -> Result<HashMap<i64, Value>, StoreError> {
        dispatch!(self, place_graphs(ids))
    }

    /// The content hash of each of `ids` (missing ids are left out): a cheap check whether
    /// a copy of a place graph is still current.
    pub async fn place_hashes(&self, ids: &[i64]) -> Result<HashMap<i64, String>, StoreError> {
        dispatch!(self, place_hashes(ids))
    }

    /// The content hash and the merged graph as stored (JSON text, not parsed) of each of
    /// `ids` (missing ids are left out).
    pub async fn place_graph_texts(
        &self,
        ids: &[i64],
    ) -> Result<HashMap<i64, (String, String)>, StoreError> {
        dispatch!(self, place_graph_texts(ids))
    }

    /// Deletes a place with its frames and embeddings; `false` if there was none.
    pub async fn delete_place(&self, id: i64) -> Result<bool, StoreError> {
        dispatch!(self, delete_place(id))
    }

    pub async fn count_places(&self) -> Result<i64, StoreError> {
        dispatch!(self, count_places())
    }
}

/// Rejects what the schema would reject anyway, with a message a client can act on.
pub(super) fn validate(place: &NewPlace) -> Result<(), StoreError> {
    if place.traversal.is_empty() || place.key.is_empty() {
        return Err(StoreError::Invalid(
            "a place needs a non-empty traversal and key".into(),
        ));
    }
    let location = Location {
        lat: place.lat,
        lon: place.lon,
    };
    if !location.is_valid() {
        return Err(StoreError::Invalid(format!(
            "place {}/{}: invalid coordinate ({}, {})",
            place.traversal, place.key, place.lat, place.lon
        )));
    }
    Ok(())
}

/// Everything whose change makes the stored place stale. Not the embedding: it is derived
/// from the graph, and replaced on its own terms.
pub(super) fn hashed_content(place: &NewPlace) -> Value {
    let frames: Vec<Value> = place
        .frames
        .iter()
        .map(|f| {
            json!({
                "kind": f.kind.as_str(),
                "image_sha256": f.image_sha256,
                "description": f.description,
                "graph": f.graph,
                "captioner": f.captioner,
                "parser": f.parser,
            })
        })
        .collect();
    json!({
        "lat": place.lat,
        "lon": place.lon,
        "graph": place.graph,
        "stats": place.stats,
        "frames": frames,
    })
}

/// Length of the graph's `nodes`/`edges` array (0 when absent).
pub(super) fn count_items(graph: &Value, field: &str) -> Result<i64, StoreError> {
    let n = graph
        .get(field)
        .and_then(Value::as_array)
        .map_or(0, Vec::len);
    to_i64(n, field)
}
