//! Places: one merged scene graph per (traversal, key), with the frames it was merged from
//! and optionally an embedding.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use sqlx::SqliteConnection;

use super::hash::content_hash;
use super::{Store, StoreError, json_text, now_ms, parse_json, to_i64, vector};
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
        let mut tx = self.writer.begin_with("BEGIN IMMEDIATE").await?;
        let (id, outcome) = upsert_in(&mut tx, place, now_ms()).await?;
        let stored = fetch_place(&mut tx, id)
            .await?
            .ok_or_else(|| StoreError::not_found(format!("place {id}")))?;
        tx.commit().await?;
        Ok((stored, outcome))
    }

    pub async fn get_place(&self, id: i64) -> Result<Option<StoredPlace>, StoreError> {
        let mut conn = self.reader.acquire().await?;
        fetch_place(&mut conn, id).await
    }

    pub async fn get_place_by_key(
        &self,
        traversal: &str,
        key: &str,
    ) -> Result<Option<StoredPlace>, StoreError> {
        let mut conn = self.reader.acquire().await?;
        let id: Option<(i64,)> =
            sqlx::query_as("SELECT id FROM places WHERE traversal = ? AND key = ?")
                .bind(traversal)
                .bind(key)
                .fetch_optional(&mut *conn)
                .await?;
        match id {
            Some((id,)) => fetch_place(&mut conn, id).await,
            None => Ok(None),
        }
    }

    /// The merged graphs of `ids` (missing ids are left out), in one query: what a ranking
    /// needs to explain its hits.
    pub async fn place_graphs(
        &self,
        ids: &[i64],
    ) -> Result<std::collections::HashMap<i64, serde_json::Value>, StoreError> {
        let mut out = std::collections::HashMap::with_capacity(ids.len());
        for chunk in ids.chunks(500) {
            let placeholders = vec!["?"; chunk.len()].join(",");
            let sql = format!("SELECT id, graph_json FROM places WHERE id IN ({placeholders})");
            let mut query = sqlx::query_as::<_, (i64, String)>(&sql);
            for id in chunk {
                query = query.bind(id);
            }
            for (id, json) in query.fetch_all(&self.reader).await? {
                let value = serde_json::from_str(&json).map_err(|e| StoreError::Corrupt {
                    what: format!("graph of place {id}: {e}"),
                })?;
                out.insert(id, value);
            }
        }
        Ok(out)
    }

    /// The content hash of each of `ids` (missing ids are left out): a cheap check whether
    /// a copy of a place graph is still current.
    pub async fn place_hashes(
        &self,
        ids: &[i64],
    ) -> Result<std::collections::HashMap<i64, String>, StoreError> {
        let mut out = std::collections::HashMap::with_capacity(ids.len());
        for chunk in ids.chunks(500) {
            let placeholders = vec!["?"; chunk.len()].join(",");
            let sql = format!("SELECT id, content_hash FROM places WHERE id IN ({placeholders})");
            let mut query = sqlx::query_as::<_, (i64, String)>(&sql);
            for id in chunk {
                query = query.bind(id);
            }
            out.extend(query.fetch_all(&self.reader).await?);
        }
        Ok(out)
    }

    /// The content hash and the merged graph as stored (JSON text, not parsed) of each of
    /// `ids` (missing ids are left out).
    pub async fn place_graph_texts(
        &self,
        ids: &[i64],
    ) -> Result<std::collections::HashMap<i64, (String, String)>, StoreError> {
        let mut out = std::collections::HashMap::with_capacity(ids.len());
        for chunk in ids.chunks(500) {
            let placeholders = vec!["?"; chunk.len()].join(",");
            let sql = format!(
                "SELECT id, content_hash, graph_json FROM places WHERE id IN ({placeholders})"
            );
            let mut query = sqlx::query_as::<_, (i64, String, String)>(&sql);
            for id in chunk {
                query = query.bind(id);
            }
            for (id, hash, json) in query.fetch_all(&self.reader).await? {
                out.insert(id, (hash, json));
            }
        }
        Ok(out)
    }

    /// Deletes a place with its frames and embeddings; `false` if there was none.
    pub async fn delete_place(&self, id: i64) -> Result<bool, StoreError> {
        let result = sqlx::query("DELETE FROM places WHERE id = ?")
            .bind(id)
            .execute(&self.writer)
            .await?;
        Ok(result.rows_affected() > 0)
    }

    pub async fn count_places(&self) -> Result<i64, StoreError> {
        let (n,): (i64,) = sqlx::query_as("SELECT COUNT(*) FROM places")
            .fetch_one(&self.reader)
            .await?;
        Ok(n)
    }
}

/// The upsert itself, on a connection inside the caller's write transaction.
pub(super) async fn upsert_in(
    conn: &mut SqliteConnection,
    place: &NewPlace,
    now: i64,
) -> Result<(i64, UpsertOutcome), StoreError> {
    validate(place)?;
    let hash = content_hash(&hashed_content(place));
    let graph_json = json_text(&place.graph);
    let stats_json = json_text(&place.stats);
    let nodes = count_items(&place.graph, "nodes")?;
    let edges = count_items(&place.graph, "edges")?;

    sqlx::query("INSERT OR IGNORE INTO traversals (name, created_at) VALUES (?, ?)")
        .bind(&place.traversal)
        .bind(now)
        .execute(&mut *conn)
        .await?;
    let existing: Option<(i64, String)> =
        sqlx::query_as("SELECT id, content_hash FROM places WHERE traversal = ? AND key = ?")
            .bind(&place.traversal)
            .bind(&place.key)
            .fetch_optional(&mut *conn)
            .await?;

    let (id, outcome) = match existing {
        Some((id, old_hash)) if old_hash == hash => (id, UpsertOutcome::Unchanged),
        Some((id, _)) => {
            sqlx::query(
                "UPDATE places SET lat = ?, lon = ?, graph_json = ?, stats_json = ?, \
                 node_count = ?, edge_count = ?, content_hash = ?, updated_at = ? WHERE id = ?",
            )
            .bind(place.lat)
            .bind(place.lon)
            .bind(&graph_json)
            .bind(&stats_json)
            .bind(nodes)
            .bind(edges)
            .bind(&hash)
            .bind(now)
            .bind(id)
            .execute(&mut *conn)
            .await?;
            for table in ["frames", "embeddings"] {
                sqlx::query(&format!("DELETE FROM {table} WHERE place_id = ?"))
                    .bind(id)
                    .execute(&mut *conn)
                    .await?;
            }
            insert_frames(conn, id, &place.frames).await?;
            (id, UpsertOutcome::Updated)
        }
        None => {
            let (id,): (i64,) = sqlx::query_as(
                "INSERT INTO places (traversal, key, lat, lon, graph_json, stats_json, \
                 node_count, edge_count, content_hash, created_at, updated_at) \
                 VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?) RETURNING id",
            )
            .bind(&place.traversal)
            .bind(&place.key)
            .bind(place.lat)
            .bind(place.lon)
            .bind(&graph_json)
            .bind(&stats_json)
            .bind(nodes)
            .bind(edges)
            .bind(&hash)
            .bind(now)
            .bind(now)
            .fetch_one(&mut *conn)
            .await?;
            insert_frames(conn, id, &place.frames).await?;
            (id, UpsertOutcome::Inserted)
        }
    };
    if let Some((model_id, vec)) = &place.embedding {
        sqlx::query(
            "INSERT OR REPLACE INTO embeddings (place_id, model_id, vector) VALUES (?, ?, ?)",
        )
        .bind(id)
        .bind(model_id)
        .bind(vector::encode(vec))
        .execute(&mut *conn)
        .await?;
    }
    Ok((id, outcome))
}

/// Rejects what the schema would reject anyway, with a message a client can act on.
fn validate(place: &NewPlace) -> Result<(), StoreError> {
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
fn hashed_content(place: &NewPlace) -> Value {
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
fn count_items(graph: &Value, field: &str) -> Result<i64, StoreError> {
    let n = graph
        .get(field)
        .and_then(Value::as_array)
        .map_or(0, Vec::len);
    to_i64(n, field)
}

async fn insert_frames(
    conn: &mut SqliteConnection,
    place_id: i64,
    frames: &[NewFrame],
) -> Result<(), StoreError> {
    for (idx, frame) in frames.iter().enumerate() {
        sqlx::query(
            "INSERT INTO frames (place_id, idx, kind, image_sha256, description, graph_json, \
             captioner, parser) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
        )
        .bind(place_id)
        .bind(to_i64(idx, "frame index")?)
        .bind(frame.kind.as_str())
        .bind(&frame.image_sha256)
        .bind(&frame.description)
        .bind(json_text(&frame.graph))
        .bind(&frame.captioner)
        .bind(&frame.parser)
        .execute(&mut *conn)
        .await?;
    }
    Ok(())
}

type PlaceRow = (i64, String, String, f64, f64, String, String, i64, i64);
type FrameRow = (
    i64,
    String,
    Option<String>,
    Option<String>,
    String,
    Option<String>,
    String,
);

/// Reads a place and its frames on `conn` (a reader, or the writer inside a transaction so
/// the result reflects the uncommitted upsert).
pub(super) async fn fetch_place(
    conn: &mut SqliteConnection,
    id: i64,
) -> Result<Option<StoredPlace>, StoreError> {
    let row: Option<PlaceRow> = sqlx::query_as(
        "SELECT id, traversal, key, lat, lon, graph_json, stats_json, created_at, updated_at \
         FROM places WHERE id = ?",
    )
    .bind(id)
    .fetch_optional(&mut *conn)
    .await?;
    let Some((id, traversal, key, lat, lon, graph, stats, created_at, updated_at)) = row else {
        return Ok(None);
    };
    let frame_rows: Vec<FrameRow> = sqlx::query_as(
        "SELECT idx, kind, image_sha256, description, graph_json, captioner, parser \
         FROM frames WHERE place_id = ? ORDER BY idx",
    )
    .bind(id)
    .fetch_all(&mut *conn)
    .await?;
    let frames = frame_rows
        .into_iter()
        .map(
            |(idx, kind, image_sha256, description, graph, captioner, parser)| {
                Ok(StoredFrame {
                    idx,
                    kind: kind.parse().map_err(|e: String| {
                        StoreError::corrupt(format!("place {id} frame {idx}: {e}"))
                    })?,
                    image_sha256,
                    description,
                    graph: parse_json(&graph, || format!("place {id} frame {idx} graph"))?,
                    captioner,
                    parser,
                })
            },
        )
        .collect::<Result<Vec<_>, StoreError>>()?;
    Ok(Some(StoredPlace {
        id,
        graph: parse_json(&graph, || format!("place {id} graph"))?,
        stats: parse_json(&stats, || format!("place {id} stats"))?,
        traversal,
        key,
        lat,
        lon,
        frames,
        created_at,
        updated_at,
    }))
}
