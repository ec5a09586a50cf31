//! Rebuilding the in-memory ranking engine from SQLite at start-up.

use std::sync::Arc;

use super::Service;
use super::models::Models;
use crate::graph::SceneGraph;
use crate::search::{Engine, IndexedPlace, PlaceMeta};
use crate::traversal::Location;

/// Every stored place into a new engine. Places without an embedding for the current model
/// (a new model was deployed) are embedded now and their embedding stored.
pub async fn rebuild(service: &Arc<Service>, models: &Models) -> anyhow::Result<Engine> {
    let rows = service.store.index_rows(&models.model_id).await?;
    let labelled = service.config.kernel.labelled;
    let mut places = Vec::with_capacity(rows.len());
    let mut missing: Vec<(PlaceMeta, SceneGraph)> = Vec::new();
    let mut skipped = 0usize;
    for row in rows {
        let graph: SceneGraph = match serde_json::from_value(row.graph) {
            Ok(g) => g,
            Err(e) => {
                skipped += 1;
                tracing::error!(place = row.id, error = %e, "stored graph does not parse; not indexed");
                continue;
            }
        };
        let meta = PlaceMeta {
            id: row.id,
            key: row.key,
            traversal: row.traversal,
            location: Location {
                lat: row.lat,
                lon: row.lon,
            },
        };
        match row.embedding {
            Some(e) if e.len() == models.dim() => {
                places.push(IndexedPlace::new(meta, &graph, e, labelled));
            }
            _ => missing.push((meta, graph)),
        }
    }
    if !missing.is_empty() {
        tracing::info!(places = missing.len(), model = %models.model_id, "embedding places for the current model");
        for chunk in missing.chunks(256) {
            let graphs: Vec<SceneGraph> = chunk.iter().map(|(_, g)| g.clone()).collect();
            let embeddings = tokio::task::block_in_place(|| models.embed(&graphs))?;
            for ((meta, graph), e) in chunk.iter().zip(embeddings) {
                service
                    .store
                    .put_embedding(meta.id, &models.model_id, &e)
                    .await?;
                places.push(IndexedPlace::new(meta.clone(), graph, e, labelled));
            }
        }
    }
    if skipped > 0 {
        tracing::warn!(skipped, "places left out of the index");
    }
    let config = service.config.search.clone();
    let dim = models.dim();
    let engine = tokio::task::block_in_place(|| Engine::build(config, dim, labelled, places))?;
    Ok(engine)
}
