//! Scoring methods compared by `t2g eval`: each scores every (query, database place) pair.

use crate::eval::dataset::Side;
use crate::graph::SceneGraph;
use crate::graph::tfidf::{TfidfModel, TfidfOptions, cosine};
use crate::kernel::SpFeatureMap;

/// Scores, `[query][database place]`.
pub type ScoreMatrix = Vec<Vec<f64>>;

/// TF-IDF fitted on the database documents, queries transformed with that vocabulary.
pub fn tfidf_scores(database: &[String], queries: &[String], options: TfidfOptions) -> ScoreMatrix {
    let (model, db) = TfidfModel::fit_transform(database, options);
    queries
        .iter()
        .map(|q| {
            let qv = model.transform(q);
            db.iter().map(|d| cosine(&qv, d)).collect()
        })
        .collect()
}

/// The baseline of the data README: TF-IDF over the raw concatenated descriptions.
pub fn raw_tfidf(database: &Side, queries: &Side, options: TfidfOptions) -> ScoreMatrix {
    tfidf_scores(&database.raw_texts(), &queries.raw_texts(), options)
}

/// The text of a place graph: its node phrases, which carry no transient object.
pub fn graph_text(g: &SceneGraph) -> String {
    g.nodes
        .iter()
        .map(|n| n.phrase())
        .collect::<Vec<_>>()
        .join(" . ")
}

/// TF-IDF over the node phrases of the merged place graphs.
pub fn graph_tfidf(database: &Side, queries: &Side, options: TfidfOptions) -> ScoreMatrix {
    let db: Vec<String> = database.graphs.iter().map(graph_text).collect();
    let q: Vec<String> = queries.graphs.iter().map(graph_text).collect();
    tfidf_scores(&db, &q, options)
}

/// The normalised shortest-path kernel between place graphs.
pub fn sp_kernel(database: &Side, queries: &Side, labelled: bool) -> ScoreMatrix {
    let db: Vec<SpFeatureMap> = database
        .graphs
        .iter()
        .map(|g| SpFeatureMap::from_scene_graph(g, labelled))
        .collect();
    queries
        .graphs
        .iter()
        .map(|g| crate::kernel::sp_kernel_batch(&SpFeatureMap::from_scene_graph(g, labelled), &db))
        .collect()
}

/// `alpha·a + (1−alpha)·b`, element-wise.
pub fn blend(a: &ScoreMatrix, b: &ScoreMatrix, alpha: f64) -> ScoreMatrix {
    a.iter()
        .zip(b)
        .map(|(ra, rb)| {
            ra.iter()
                .zip(rb)
                .map(|(x, y)| alpha * x + (1.0 - alpha) * y)
                .collect()
        })
        .collect()
}

/// Cosine scores of L2-normalised embeddings (dot products).
pub fn embedding_scores(database: &[Vec<f32>], queries: &[Vec<f32>]) -> ScoreMatrix {
    queries
        .iter()
        .map(|q| {
            database
                .iter()
                .map(|d| {
                    q.iter()
                        .zip(d)
                        .map(|(a, b)| f64::from(*a) * f64::from(*b))
                        .sum()
                })
                .collect()
        })
        .collect()
}

/// The "mean phrase embedding" baseline: the L2-normalised mean of a place graph's node
/// phrase vectors (the zero vector for an empty graph).
pub fn mean_phrase_embeddings(
    graphs: &[SceneGraph],
    features: &dyn crate::encode::gat::PhraseFeatures,
) -> anyhow::Result<Vec<Vec<f32>>> {
    graphs
        .iter()
        .map(|g| {
            let phrases: Vec<String> = g.nodes.iter().map(|n| n.phrase()).collect();
            let refs: Vec<&str> = phrases.iter().map(String::as_str).collect();
            let mut mean = vec![0f32; features.dim()];
            for v in features.features(&refs)? {
                for (m, x) in mean.iter_mut().zip(v) {
                    *m += x;
                }
            }
            let norm = mean.iter().map(|x| x * x).sum::<f32>().sqrt();
            if norm > 0.0 {
                mean.iter_mut().for_each(|x| *x /= norm);
            }
            Ok(mean)
        })
        .collect()
}

/// `alphas[q]·a + (1−alphas[q])·b` for each query row `q` (per-query α strategies).
pub fn blend_per_query(a: &ScoreMatrix, b: &ScoreMatrix, alphas: &[f64]) -> ScoreMatrix {
    a.iter()
        .zip(b)
        .zip(alphas)
        .map(|((ra, rb), alpha)| {
            ra.iter()
                .zip(rb)
                .map(|(x, y)| alpha * x + (1.0 - alpha) * y)
                .collect()
        })
        .collect()
}
