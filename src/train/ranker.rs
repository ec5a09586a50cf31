//! `t2g train-ranker`: the learned re-ranker's weights (see [`crate::search::rerank`]).
//!
//! For every query of the training split, in every shape a user sends (all frames; the first
//! frame alone; all frames as one text; a short text), the served first stage yields its candidates
//! and each candidate its features; a candidate is positive when it lies within the radius.
//! Per shape, the weights minimise the listwise softmax loss `−log Σ_positive softmax(w·x)`
//! over each query's candidates, plus `l2·|w|²`, by full-batch Adam from zero (deterministic).
//! The L2 strength is chosen on a separate selection split (Recall@1, then @5), never on
//! the data the figures are reported on.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::config::Config;
use crate::eval::dataset::Side;
use crate::eval::recall::GroundTruth;
use crate::graph::stats::stats;
use crate::search::alpha::AlphaStrategy;
use crate::search::rerank::{N_FEATURES, Shape, ShapeWeights};
use crate::search::{Engine, EngineQuery, SearchFilter};

/// One query's first-stage candidates: their features and which are positives.
#[derive(Debug, Clone)]
pub struct Candidates<const N: usize = N_FEATURES> {
    pub shape: Shape,
    pub features: Vec<[f64; N]>,
    pub positive: Vec<bool>,
    /// The candidates' place ids (database indices), in first-stage order.
    pub ids: Vec<i64>,
}

impl<const N: usize> Candidates<N> {
    pub fn has_positive(&self) -> bool {
        self.positive.iter().any(|&p| p)
    }
}

/// The first stage as served (configured mode, λ, μ and α strategy) and the candidates'
/// features, for every query of `queries` (database indices are the engine's place ids).
pub fn collect(
    engine: &Engine,
    config: &Config,
    queries: &Side,
    embeddings: &[Vec<f32>],
    truth: &GroundTruth,
    candidates: usize,
) -> anyhow::Result<Vec<Candidates>> {
    let strategy = AlphaStrategy::from_config(&config.search.alpha.strategy, &config.search.alpha)?;
    let mut out = Vec::with_capacity(queries.graphs.len());
    for (q, ((graph, embedding), frames)) in queries
        .graphs
        .iter()
        .zip(embeddings)
        .zip(&queries.frame_graphs)
        .enumerate()
    {
        let alpha = strategy.choose(&stats(graph)).alpha;
        let query = queries.query(
            EngineQuery::new(graph, embedding.clone(), alpha, config.kernel.labelled)
                .with_views(frames),
        );
        let (hits, _) = engine.search(
            &query,
            candidates,
            config.search.mode,
            &SearchFilter::default(),
        )?;
        let prepared = engine.rerank_query(&query);
        let positives = &truth.positives[q];
        let mut c = Candidates {
            shape: prepared.shape(),
            features: Vec::with_capacity(hits.len()),
            positive: Vec::with_capacity(hits.len()),
            ids: Vec::with_capacity(hits.len()),
        };
        for hit in &hits {
            if let Some(f) = engine.features(&query, &prepared, hit.meta.id, &[]) {
                c.features.push(f);
                c.positive.push(positives.contains(&(hit.meta.id as usize)));
                c.ids.push(hit.meta.id);
            }
        }
        out.push(c);
    }
    Ok(out)
}

/// Options of [`fit`].
#[derive(Debug, Clone)]
pub struct FitOptions {
    pub l2: f64,
    pub iterations: usize,
    pub learning_rate: f64,
    /// Features left out (their weight stays 0): ablations. Empty: none.
    pub without: Vec<bool>,
}

impl FitOptions {
    /// The default options with L2 strength `l2`.
    pub fn with_l2(l2: f64) -> Self {
        Self {
            l2,
            ..Self::default()
        }
    }
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            l2: 1e-3,
            iterations: 1500,
            learning_rate: 0.05,
            without: Vec::new(),
        }
    }
}

/// The weights (on the softmax's scale) minimising the listwise loss over `data`'s queries
/// that have a positive among their candidates, and the final mean loss.
pub fn fit<const N: usize>(data: &[&Candidates<N>], options: FitOptions) -> ([f64; N], f64) {
    let usable: Vec<&Candidates<N>> = data.iter().copied().filter(|c| c.has_positive()).collect();
    let mut w = [0.0; N];
    if usable.is_empty() {
        return (w, 0.0);
    }
    let (b1, b2, eps) = (0.9, 0.999, 1e-8);
    let mut m = [0.0; N];
    let mut v = [0.0; N];
    let mut loss = 0.0;
    for t in 1..=options.iterations {
        let (l, mut g) = loss_and_gradient(&usable, &w);
        loss = l;
        for (i, (gi, wi)) in g.iter_mut().zip(&w).enumerate() {
            *gi = if options.without.get(i).copied().unwrap_or(false) {
                0.0
            } else {
                *gi + 2.0 * options.l2 * wi
            };
        }
        for i in 0..N {
            m[i] = b1 * m[i] + (1.0 - b1) * g[i];
            v[i] = b2 * v[i] + (1.0 - b2) * g[i] * g[i];
            let mh = m[i] / (1.0 - b1.powi(t as i32));
            let vh = v[i] / (1.0 - b2.powi(t as i32));
            w[i] -= options.learning_rate * mh / (vh.sqrt() + eps);
        }
    }
    (w, loss)
}

/// Mean of `−log Σ_positive softmax(w·x)` over the queries, and its gradient.
fn loss_and_gradient<const N: usize>(data: &[&Candidates<N>], w: &[f64; N]) -> (f64, [f64; N]) {
    let mut loss = 0.0;
    let mut grad = [0.0; N];
    for c in data {
        let scores: Vec<f64> = c
            .features
            .iter()
            .map(|x| x.iter().zip(w).map(|(a, b)| a * b).sum())
            .collect();
        let max = scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let exp: Vec<f64> = scores.iter().map(|s| (s - max).exp()).collect();
        let total: f64 = exp.iter().sum();
        let pos: f64 = exp
            .iter()
            .zip(&c.positive)
            .filter(|(_, p)| **p)
            .map(|(e, _)| e)
            .sum();
        loss += (total / pos).ln();
        // d/dw = Σ_j p_j x_j − Σ_{j positive} (e_j / pos) x_j
        for ((x, e), positive) in c.features.iter().zip(&exp).zip(&c.positive) {
            let coef = e / total - if *positive { e / pos } else { 0.0 };
            for (g, xi) in grad.iter_mut().zip(x) {
                *g += coef * xi;
            }
        }
    }
    let n = data.len() as f64;
    for g in &mut grad {
        *g /= n;
    }
    (loss / n, grad)
}

/// Weights scaled so that the positive ones sum to 1, with that factor as `scale`.
pub fn normalised(w: &[f64]) -> ShapeWeights {
    let scale: f64 = w.iter().filter(|x| **x > 0.0).sum();
    let scale = if scale > 0.0 { scale } else { 1.0 };
    ShapeWeights {
        weights: w.iter().map(|x| x / scale).collect(),
        scale,
    }
}

/// Recall@K in percent of `data` re-ranked with `weights` (ties keep the first stage's
/// order); a query without a positive among its candidates is a miss, as it is when served.
pub fn rerank_recall<const N: usize>(
    data: &[&Candidates<N>],
    weights: &[f64],
    ks: &[usize],
    evaluated: usize,
) -> BTreeMap<usize, f64> {
    let mut hits: BTreeMap<usize, usize> = ks.iter().map(|&k| (k, 0)).collect();
    for c in data {
        let mut order: Vec<(usize, f64)> = c
            .features
            .iter()
            .map(|x| x.iter().zip(weights).map(|(a, b)| a * b).sum())
            .enumerate()
            .collect();
        order.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        let first = order.iter().position(|(i, _)| c.positive[*i]);
        for (&k, n) in hits.iter_mut() {
            if first.is_some_and(|f| f < k) {
                *n += 1;
            }
        }
    }
    let denominator = evaluated.max(1) as f64;
    hits.into_iter()
        .map(|(k, n)| (k, 100.0 * n as f64 / denominator))
        .collect()
}

/// What the selection split said of one L2 strength.
#[derive(Debug, Clone, Serialize)]
pub struct SelectionRow {
    pub l2: f64,
    pub train_loss: f64,
    /// Per query set of the selection split: Recall@1/5/10.
    pub recall: BTreeMap<String, BTreeMap<usize, f64>>,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Queries whose positive has a high first feature and noise elsewhere: the fit must
    /// learn a positive first weight and rank positives first.
    #[test]
    fn fit_learns_the_informative_feature() {
        let mut data = Vec::new();
        let mut s = 7u64;
        let mut noise = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        for q in 0..60 {
            let mut c = Candidates {
                shape: Shape::Views,
                features: Vec::new(),
                positive: Vec::new(),
                ids: Vec::new(),
            };
            for j in 0..20 {
                let positive = j == q % 20;
                let mut x = [0.0; N_FEATURES];
                x[0] = if positive {
                    0.6 + 0.4 * noise()
                } else {
                    0.5 * noise()
                };
                for v in x.iter_mut().skip(1) {
                    *v = noise();
                }
                c.features.push(x);
                c.positive.push(positive);
            }
            data.push(c);
        }
        let refs: Vec<&Candidates> = data.iter().collect();
        let before = rerank_recall(&refs, &[0.0; N_FEATURES], &[1], refs.len())[&1];
        let (w, loss) = fit(&refs, FitOptions::default());
        assert!(w[0] > 1.0, "{w:?}");
        assert!(loss.is_finite());
        let after = rerank_recall(&refs, &w, &[1, 5], refs.len());
        assert!(
            after[&1] >= 90.0 && after[&1] > before,
            "{before} → {after:?}"
        );
        let n = normalised(&w);
        let positive: f64 = n.weights.iter().filter(|x| **x > 0.0).sum();
        assert!((positive - 1.0).abs() < 1e-12);
        assert!(n.scale > 0.0);
        // The same data give the same weights: training is deterministic.
        assert_eq!(fit(&refs, FitOptions::default()).0, w);
    }

    #[test]
    fn queries_without_positives_are_misses_and_do_not_train() {
        let c = Candidates {
            shape: Shape::Single,
            features: vec![[0.5; N_FEATURES]; 3],
            positive: vec![false; 3],
            ids: vec![0; 3],
        };
        let refs = vec![&c];
        assert_eq!(fit(&refs, FitOptions::default()).0, [0.0; N_FEATURES]);
        assert_eq!(rerank_recall(&refs, &[1.0; N_FEATURES], &[1], 1)[&1], 0.0);
    }
}
