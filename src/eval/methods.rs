//! Scoring methods compared by `t2g eval`: each scores every (query, database place) pair.

use crate::eval::dataset::Side;
use crate::graph::SceneGraph;
use crate::graph::tfidf::{SparseVec, TfidfModel, TfidfOptions, cosine};
use crate::kernel::SpFeatureMap;

/// Scores, `[query][database place]`.
pub type ScoreMatrix = Vec<Vec<f64>>;

/// A TF-IDF vectoriser fitted on the database documents, with their rows: the per-query
/// side of the baseline kept apart from the fit so that query time can be measured alone.
#[derive(Debug, Clone)]
pub struct TfidfIndex {
    model: TfidfModel,
    database: Vec<SparseVec>,
}

impl TfidfIndex {
    pub fn fit<S: AsRef<str>>(database: &[S], options: TfidfOptions) -> Self {
        let (model, database) = TfidfModel::fit_transform(database, options);
        Self { model, database }
    }

    /// Cosine of `query` (transformed with the database vocabulary) to every database document.
    pub fn score(&self, query: &str) -> Vec<f64> {
        let qv = self.model.transform(query);
        self.database.iter().map(|d| cosine(&qv, d)).collect()
    }
}

/// TF-IDF fitted on the database documents, queries transformed with that vocabulary.
pub fn tfidf_scores(database: &[String], queries: &[String], options: TfidfOptions) -> ScoreMatrix {
    let index = TfidfIndex::fit(database, options);
    queries.iter().map(|q| index.score(q)).collect()
}

/// The baseline of the data README: TF-IDF over the raw concatenated descriptions.
pub fn raw_tfidf(database: &Side, queries: &Side, options: TfidfOptions) -> ScoreMatrix {
    tfidf_scores(&database.raw_texts(), &queries.raw_texts(), options)
}

/// The text of a place graph: its node phrases (shared with the ranking engine's lexical
/// index, so evaluation and service tokenise alike).
pub use crate::search::lexical::graph_text;

/// TF-IDF over the node phrases of the merged place graphs.
pub fn graph_tfidf(database: &Side, queries: &Side, options: TfidfOptions) -> ScoreMatrix {
    let db: Vec<String> = database.graphs.iter().map(graph_text).collect();
    let q: Vec<String> = queries.graphs.iter().map(graph_text).collect();
    tfidf_scores(&db, &q, options)
}

/// The shortest-path feature maps of the database graphs, computed once.
#[derive(Debug, Clone)]
pub struct SpIndex {
    database: Vec<SpFeatureMap>,
    labelled: bool,
}

impl SpIndex {
    pub fn new(database: &[SceneGraph], labelled: bool) -> Self {
        Self {
            database: database
                .iter()
                .map(|g| SpFeatureMap::from_scene_graph(g, labelled))
                .collect(),
            labelled,
        }
    }

    /// The normalised shortest-path kernel of `query` with every database graph.
    pub fn score(&self, query: &SceneGraph) -> Vec<f64> {
        let q = SpFeatureMap::from_scene_graph(query, self.labelled);
        crate::kernel::sp_kernel_batch(&q, &self.database)
    }
}

/// The normalised shortest-path kernel between place graphs.
pub fn sp_kernel(database: &Side, queries: &Side, labelled: bool) -> ScoreMatrix {
    let index = SpIndex::new(&database.graphs, labelled);
    queries.graphs.iter().map(|g| index.score(g)).collect()
}

/// `alpha·a + (1−alpha)·b`, element-wise.
pub fn blend(a: &ScoreMatrix, b: &ScoreMatrix, alpha: f64) -> ScoreMatrix {
    a.iter()
        .zip(b)
        .map(|(ra, rb)| blend_row(ra, rb, alpha))
        .collect()
}

/// One query's row of [`blend`].
pub fn blend_row(a: &[f64], b: &[f64], alpha: f64) -> Vec<f64> {
    a.iter()
        .zip(b)
        .map(|(x, y)| alpha * x + (1.0 - alpha) * y)
        .collect()
}

/// Cosine scores of L2-normalised embeddings (dot products).
pub fn embedding_scores(database: &[Vec<f32>], queries: &[Vec<f32>]) -> ScoreMatrix {
    queries.iter().map(|q| embedding_row(database, q)).collect()
}

/// One query's row of [`embedding_scores`].
pub fn embedding_row(database: &[Vec<f32>], query: &[f32]) -> Vec<f64> {
    database
        .iter()
        .map(|d| {
            query
                .iter()
                .zip(d)
                .map(|(a, b)| f64::from(*a) * f64::from(*b))
                .sum()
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
        .map(|((ra, rb), alpha)| blend_row(ra, rb, *alpha))
        .collect()
}

/// The raw-text baseline's "static" text: its words (`[A-Za-z0-9']+`) with the transient
/// ones deleted (`../shared/tools/raw_text_baseline.py`, whose list `[graph.coverage]
/// transient_words` holds).
pub fn static_text(text: &str, transient: &std::collections::HashSet<String>) -> String {
    crate::parse::coverage::words(text)
        .filter(|w| !transient.contains(w))
        .collect::<Vec<_>>()
        .join(" ")
}

/// One place's frame descriptions, in order ("" for a frame given as a graph).
fn frame_texts(record: &crate::traversal::PlaceRecord) -> Vec<&str> {
    record
        .frames
        .iter()
        .map(|f| match f {
            crate::place::FrameInput::Description { description, .. } => description.as_str(),
            crate::place::FrameInput::Graph { .. } => "",
        })
        .collect()
}

/// The raw-text baseline's rows on static text (TF-IDF 1–2-grams, English stop words,
/// sublinear tf): `static` (each place's frames joined, query against place) and
/// `static-views` (`0.5·static + 0.5·` the mean over frame positions `i` of frame `i` against
/// frame `i`, each position fitted on the database's frames at it, "" where a place has no
/// such frame).
pub fn static_tfidf(
    database: &Side,
    queries: &Side,
    transient: &std::collections::HashSet<String>,
) -> (ScoreMatrix, ScoreMatrix) {
    let options = TfidfOptions::bigram_baseline();
    let clean = |t: &str| static_text(t, transient);
    let joined = |s: &Side| -> Vec<String> {
        s.records
            .iter()
            .map(|r| clean(&frame_texts(r).join(" ")))
            .collect()
    };
    let whole = tfidf_scores(&joined(database), &joined(queries), options);
    let views = database
        .records
        .iter()
        .map(|r| r.frames.len())
        .max()
        .unwrap_or(0);
    let at = |s: &Side, i: usize| -> Vec<String> {
        s.records
            .iter()
            .map(|r| clean(frame_texts(r).get(i).copied().unwrap_or("")))
            .collect()
    };
    let mut side = vec![vec![0.0; database.records.len()]; queries.records.len()];
    for i in 0..views {
        let m = tfidf_scores(&at(database, i), &at(queries, i), options);
        for (row, add) in side.iter_mut().zip(m) {
            for (x, y) in row.iter_mut().zip(add) {
                *x += y / views as f64;
            }
        }
    }
    let combined = blend(&whole, &side, 0.5);
    (whole, combined)
}
