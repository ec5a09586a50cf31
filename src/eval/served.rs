//! Rankings exactly as `t2g serve` computes them: the ranking engine with the shipped search
//! configuration, over a database split and its queries.

use std::time::Instant;

use crate::config::Config;
use crate::eval::dataset::Side;
use crate::graph::stats::stats;
use crate::search::alpha::AlphaStrategy;
use crate::search::rerank::RankerModel;
use crate::search::{
    Engine, EngineQuery, IndexedPlace, PlaceMeta, Ranking, SearchFilter, SearchMode,
};

/// Rankings (database indices, best first) and per-query search times.
#[derive(Debug, Clone)]
pub struct EngineRun {
    pub rankings: Vec<Vec<usize>>,
    /// The whole ranking (first stage and re-ranking), milliseconds per query.
    pub search_ms: Vec<f64>,
    /// The re-ranking stage alone (0 for the fusions), milliseconds per query.
    pub rerank_ms: Vec<f64>,
    /// Places scored exactly per query.
    pub scored: Vec<usize>,
}

/// How the service ranks: the engine, the configuration, the ranking and its model.
#[derive(Clone, Copy)]
pub struct Serving<'a> {
    pub engine: &'a Engine,
    pub config: &'a Config,
    pub ranking: Ranking,
    pub ranker: Option<&'a RankerModel>,
}

impl<'a> Serving<'a> {
    pub fn with(self, ranking: Ranking) -> Self {
        Self { ranking, ..self }
    }

    pub fn on(self, engine: &'a Engine) -> Self {
        Self { engine, ..self }
    }
}

/// Builds the engine over `database` (with its GAT embeddings) as the service does.
pub fn build_engine(
    config: &Config,
    database: &Side,
    embeddings: &[Vec<f32>],
) -> anyhow::Result<Engine> {
    let dim = embeddings.first().map_or(0, Vec::len);
    let labelled = config.kernel.labelled;
    let places = database
        .graphs
        .iter()
        .zip(embeddings)
        .zip(&database.records)
        .zip(&database.frame_graphs)
        .enumerate()
        .map(|(i, (((g, e), r), frames))| {
            IndexedPlace::new(
                PlaceMeta {
                    id: i as i64,
                    key: r.key.clone(),
                    traversal: r.traversal.clone().unwrap_or_default(),
                    location: r.location,
                },
                g,
                e.clone(),
                labelled,
            )
            .with_views(frames)
        })
        .collect();
    Ok(Engine::build(config.search.clone(), dim, labelled, places)?)
}

/// Top-`k` rankings of every query, as served: α per query by `strategy` (the first stage's,
/// or the paper fusion's), then the serving's ranking.
pub fn run_queries(
    serving: Serving<'_>,
    queries: &Side,
    embeddings: &[Vec<f32>],
    strategy: &AlphaStrategy,
    k: usize,
    mode: SearchMode,
) -> anyhow::Result<EngineRun> {
    let n = queries.graphs.len();
    let mut run = EngineRun {
        rankings: Vec::with_capacity(n),
        search_ms: Vec::with_capacity(n),
        rerank_ms: Vec::with_capacity(n),
        scored: Vec::with_capacity(n),
    };
    let config = serving.config;
    for ((g, e), frames) in queries
        .graphs
        .iter()
        .zip(embeddings)
        .zip(&queries.frame_graphs)
    {
        let alpha = strategy.choose(&stats(g)).alpha;
        let started = Instant::now();
        let query =
            EngineQuery::new(g, e.clone(), alpha, config.kernel.labelled).with_views(frames);
        let ranked = serving.engine.rank(
            &query,
            k,
            mode,
            &SearchFilter::default(),
            serving.ranking,
            serving.ranker,
            config.search.rerank.candidates,
        )?;
        run.search_ms.push(started.elapsed().as_secs_f64() * 1e3);
        run.rerank_ms.push(ranked.rerank_ms);
        run.scored.push(ranked.stats.scored);
        run.rankings
            .push(ranked.hits.iter().map(|h| h.meta.id as usize).collect());
    }
    Ok(run)
}

/// Share of queries (percent) whose first `k` results are identical in `a` and `b`.
pub fn agreement(a: &[Vec<usize>], b: &[Vec<usize>], k: usize) -> f64 {
    if a.is_empty() {
        return 100.0;
    }
    let same = a
        .iter()
        .zip(b)
        .filter(|(x, y)| x.iter().take(k).eq(y.iter().take(k)))
        .count();
    100.0 * same as f64 / a.len() as f64
}
