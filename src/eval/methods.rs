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
