//! Validation during training: Recall@K of GAT-cosine retrieval on a database/query split.

use std::collections::BTreeMap;

use crate::encode::gat::{GatEncoder, PhraseFeatures};
use crate::eval::methods::embedding_scores;
use crate::eval::recall::{GroundTruth, recall_at_k, top_k};
use crate::graph::SceneGraph;

/// Graphs are embedded in chunks of this many (one packed tensor batch each).
const EMBED_CHUNK: usize = 64;

pub struct ValidationSplit {
    pub database: Vec<SceneGraph>,
    pub queries: Vec<SceneGraph>,
    pub truth: GroundTruth,
}

/// Embeds `graphs` with the model's current weights, through its inference path
/// ([`GatEncoder::inference`]: the same embeddings up to f32 rounding, several times faster).
pub fn embed_all(
    model: &GatEncoder,
    graphs: &[SceneGraph],
    features: &dyn PhraseFeatures,
) -> anyhow::Result<Vec<Vec<f32>>> {
    let fast = model.inference()?;
    let mut out = Vec::with_capacity(graphs.len());
    for chunk in graphs.chunks(EMBED_CHUNK) {
        out.extend(fast.embed(chunk, features)?);
    }
    Ok(out)
}

/// Recall@1/5/10/20 (percent) of cosine retrieval with `model`.
pub fn recall(
    model: &GatEncoder,
    split: &ValidationSplit,
    features: &dyn PhraseFeatures,
) -> anyhow::Result<BTreeMap<usize, f64>> {
    let db = embed_all(model, &split.database, features)?;
    let q = embed_all(model, &split.queries, features)?;
    let rankings: Vec<Vec<usize>> = embedding_scores(&db, &q)
        .iter()
        .map(|s| top_k(s, 20))
        .collect();
    Ok(recall_at_k(&rankings, &split.truth, &[1, 5, 10, 20]).recall)
}
