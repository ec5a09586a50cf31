//! Rankings exactly as `t2g serve` computes them: the ranking engine with the shipped search
//! configuration, over a database split and its queries.

use std::time::Instant;

use crate::config::Config;
use crate::encode::gat::PhraseFeatures;
use crate::eval::dataset::Side;
use crate::graph::SceneGraph;
use crate::graph::stats::stats;
use crate::search::alpha::AlphaStrategy;
use crate::search::explain::correspondences;
use crate::search::rerank::{NodeEvidence, Ranked, RankerModel};
use crate::search::{
    Engine, EngineQuery, ExplainOptions, IndexedPlace, PlaceMeta, Ranking, SearchFilter, SearchMode,
};

/// Rankings (database indices, best first) and per-query search times.
#[derive(Debug, Clone)]
pub struct EngineRun {
    pub rankings: Vec<Vec<usize>>,
    /// The whole ranking (first stage and re-ranking), milliseconds per query.
    pub search_ms: Vec<f64>,
    /// The re-ranking stage alone (0 for the fusions), milliseconds per query.
    pub rerank_ms: Vec<f64>,
    /// The learned ranking's second stage (the query's node vectors, the correspondences of
    /// its first candidates, the new scores), milliseconds per query; 0 without it.
    pub refine_ms: Vec<f64>,
    /// Places scored exactly per query.
    pub scored: Vec<usize>,
}

/// The phrase vectors of the database places' nodes (by database index), and the encoder
/// of the queries' nodes: what the learned ranking's second stage reads. The service reads
/// the same vectors from its phrase table, through its place-graph cache.
pub struct NodeVectors<'a> {
    places: Vec<Vec<Vec<f32>>>,
    features: &'a dyn PhraseFeatures,
}

impl<'a> NodeVectors<'a> {
    pub fn new(features: &'a dyn PhraseFeatures, database: &[SceneGraph]) -> anyhow::Result<Self> {
        let places = database
            .iter()
            .map(|g| Self::encode(features, g))
            .collect::<anyhow::Result<_>>()?;
        Ok(Self { places, features })
    }

    fn encode(features: &dyn PhraseFeatures, graph: &SceneGraph) -> anyhow::Result<Vec<Vec<f32>>> {
        let phrases: Vec<String> = graph.nodes.iter().map(|n| n.phrase()).collect();
        let refs: Vec<&str> = phrases.iter().map(String::as_str).collect();
        features.features(&refs)
    }

    /// A query graph's node vectors.
    pub fn query(&self, graph: &SceneGraph) -> anyhow::Result<Vec<Vec<f32>>> {
        Self::encode(self.features, graph)
    }

    /// The correspondences of a query's nodes with database place `id`'s, as the service
    /// finds them (the explanation's assignment and threshold); `None` for an unknown id.
    pub fn evidence(&self, query: &[Vec<f32>], id: i64) -> Option<NodeEvidence> {
        let place = self.places.get(usize::try_from(id).ok()?)?;
        let q: Vec<&[f32]> = query.iter().map(Vec::as_slice).collect();
        let p: Vec<&[f32]> = place.iter().map(Vec::as_slice).collect();
        let found = correspondences(&q, &p, ExplainOptions::default().threshold);
        Some(NodeEvidence::of(&found, q.len()))
    }
}

/// How the service ranks: the engine, the configuration, the ranking and its model, and
/// the node vectors of its second stage (without them, the first stage and re-ranking
/// alone).
#[derive(Clone, Copy)]
pub struct Serving<'a> {
    pub engine: &'a Engine,
    pub config: &'a Config,
    pub ranking: Ranking,
    pub ranker: Option<&'a RankerModel>,
    pub nodes: Option<&'a NodeVectors<'a>>,
}

impl<'a> Serving<'a> {
    /// The best `k` places for `query` (whose merged graph is `graph`) as the service ranks
    /// them: the engine's ranking to the depth the service reads (at least the second
    /// stage's), the learned ranking's second stage over its first hits, then the best `k`.
    pub fn rank(
        &self,
        query: &EngineQuery,
        graph: &SceneGraph,
        k: usize,
        mode: SearchMode,
        filter: &SearchFilter,
    ) -> anyhow::Result<Ranked> {
        let refine = match (self.ranking, self.ranker, self.nodes) {
            (Ranking::Learned, Some(model), Some(nodes)) if model.refine.is_some() => {
                Some((model, nodes))
            }
            _ => None,
        };
        let depth = match refine {
            Some((model, _)) => k.max(model.refine_depth()),
            None => k,
        };
        let mut ranked = self.engine.rank(
            query,
            depth,
            mode,
            filter,
            self.ranking,
            self.ranker,
            self.config.search.rerank.candidates,
        )?;
        if let Some((model, nodes)) = refine {
            let started = Instant::now();
            let vectors = nodes.query(graph)?;
            let hits: Vec<_> = std::mem::take(&mut ranked.hits)
                .into_iter()
                .map(|h| {
                    let id = h.meta.id;
                    (h, id)
                })
                .collect();
            ranked.hits = model
                .refine(hits, |&id| nodes.evidence(&vectors, id))
                .into_iter()
                .map(|(h, _)| h)
                .collect();
            ranked.refine_ms = started.elapsed().as_secs_f64() * 1e3;
        }
        ranked.hits.truncate(k);
        Ok(ranked)
    }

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
        });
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
        refine_ms: Vec::with_capacity(n),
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
        let query = queries.query(
            EngineQuery::new(g, e.clone(), alpha, config.kernel.labelled).with_views(frames),
        );
        let ranked = serving.rank(&query, g, k, mode, &SearchFilter::default())?;
        run.search_ms.push(started.elapsed().as_secs_f64() * 1e3);
        run.rerank_ms.push(ranked.rerank_ms);
        run.refine_ms.push(ranked.refine_ms);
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
