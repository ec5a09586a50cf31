//! Rebuilding the in-memory ranking engine from SQLite at start-up.

use std::sync::Arc;

use super::Service;
use super::models::Models;
use crate::geo::Location;
use crate::graph::SceneGraph;
use crate::search::{Engine, IndexedPlace, PlaceMeta};
use crate::store::IndexRow;

/// What the index keeps of a stored place besides its graph and embedding.
pub(super) fn meta_of<G>(row: &IndexRow<G>) -> PlaceMeta {
    PlaceMeta {
        id: row.id,
        key: row.key.clone(),
        traversal: row.traversal.clone(),
        location: Location {
            lat: row.lat,
            lon: row.lon,
        },
    }
}

/// Every stored place into a new engine. Places without an embedding for the current model
/// (a new model was deployed) are embedded now and their embedding stored.
pub async fn rebuild(service: &Arc<Service>, models: &Models) -> anyhow::Result<Engine> {
    // Typed decoding is several times faster at 100k places; a row whose graph does not
    // parse makes it fail, and the slower generic pass then skips just that row.
    let rows: Vec<IndexRow<Option<SceneGraph>>> = match service
        .store
        .index_rows_as::<SceneGraph>(&models.model_id)
        .await
    {
        Ok(rows) => rows.into_iter().map(|r| r.map_graph(Some)).collect(),
        Err(e) => {
            tracing::warn!(error = %e, "typed index read failed; reading row by row");
            service
                    .store
                    .index_rows(&models.model_id)
                    .await?
                    .into_iter()
                    .map(|r| {
                        let id = r.id;
                        r.map_graph(|v| match serde_json::from_value(v) {
                            Ok(g) => Some(g),
                            Err(e) => {
                                tracing::error!(place = id, error = %e, "stored graph does not parse; not indexed");
                                None
                            }
                        })
                    })
                    .collect()
        }
    };
    // Frame graphs for view-aligned matching; a place whose frames do not parse is indexed
    // without views.
    let mut views: std::collections::HashMap<i64, Vec<SceneGraph>> = service
        .store
        .frame_graphs_as::<SceneGraph>()
        .await?
        .into_iter()
        .filter_map(|v| Some((v.place_id, v.frames?)))
        .collect();
    let labelled = service.config.kernel.labelled;
    // What the engine is built from; each place's term counts are made only as the engine
    // takes it (see `Engine::build`).
    let mut places: Vec<(PlaceMeta, SceneGraph, Vec<SceneGraph>, Vec<f32>)> =
        Vec::with_capacity(rows.len());
    let mut missing: Vec<(PlaceMeta, SceneGraph, Vec<SceneGraph>)> = Vec::new();
    let mut skipped = 0usize;
    for row in rows {
        let meta = meta_of(&row);
        let Some(graph) = row.graph else {
            skipped += 1;
            continue;
        };
        let frames = views.remove(&row.id).unwrap_or_default();
        match row.embedding {
            Some(e) if e.len() == models.dim() => places.push((meta, graph, frames, e)),
            _ => missing.push((meta, graph, frames)),
        }
    }
    if !missing.is_empty() {
        tracing::info!(places = missing.len(), model = %models.model_id, "embedding places for the current model");
        for chunk in missing.chunks(256) {
            let graphs: Vec<SceneGraph> = chunk.iter().map(|(_, g, _)| g.clone()).collect();
            let embeddings = tokio::task::block_in_place(|| models.embed(&graphs))?;
            for ((meta, graph, frames), e) in chunk.iter().zip(embeddings) {
                service
                    .store
                    .put_embedding(meta.id, &models.model_id, &e)
                    .await?;
                places.push((meta.clone(), graph.clone(), frames.clone(), e));
            }
        }
    }
    if skipped > 0 {
        tracing::warn!(skipped, "places left out of the index");
    }
    let config = service.config.search.clone();
    let dim = models.dim();
    let places = places.into_iter().map(|(meta, graph, frames, e)| {
        IndexedPlace::new(meta, &graph, e, labelled).with_views(&frames)
    });
    let engine = tokio::task::block_in_place(|| Engine::build(config, dim, labelled, places))?;
    Ok(engine)
}
