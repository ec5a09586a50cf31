//! Per-query timings of the online path: build the query's place graph, encode it, search the
//! database with each method.
//!
//! Recall is computed in batches (whole score matrices), which says nothing about the latency
//! of one query. This module therefore replays every query on its own, the way a service would
//! answer it, with [`Instant`] around each stage. Work that belongs to indexing the database
//! (TF-IDF fit, kernel feature maps, database embeddings) happens once before the loop and is
//! reported as `index.*` stages, not charged to queries.

use std::collections::BTreeMap;
use std::hint::black_box;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::encode::gat::{GatEncoder, PhraseFeatures};
use crate::eval::dataset::{Side, raw_text};
use crate::eval::methods::{SpIndex, TfidfIndex, blend_row, embedding_row, graph_text};
use crate::eval::recall::top_k;
use crate::graph::stats::stats;
use crate::graph::tfidf::TfidfOptions;
use crate::place::PlaceBuilder;
use crate::search::alpha::AlphaStrategy;
use crate::traversal::PlaceRecord;

/// Weights of the best fused configuration (`gat+lexical 0.7+sp 0.1`): node-phrase TF-IDF
/// against GAT cosine, then that against the kernel. Shared with `t2g eval` so the timed
/// configuration is the one whose recall is reported.
pub const LEXICAL_WEIGHT: f64 = 0.7;
pub const LEXICAL_SEMANTIC_VS_KERNEL: f64 = 0.9;

/// Distribution of one stage's duration over the timed queries.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StageTiming {
    pub median_ms: f64,
    pub mean_ms: f64,
    pub max_ms: f64,
    pub total_ms: f64,
    /// Number of measurements (queries, or 1 for an `index.*` stage).
    pub samples: usize,
}

impl StageTiming {
    fn of(ms: &[f64]) -> Self {
        let mut sorted = ms.to_vec();
        sorted.sort_by(f64::total_cmp);
        let total: f64 = ms.iter().sum();
        Self {
            median_ms: if sorted.is_empty() {
                0.0
            } else {
                median_sorted(&sorted)
            },
            mean_ms: if ms.is_empty() {
                0.0
            } else {
                total / ms.len() as f64
            },
            max_ms: sorted.last().copied().unwrap_or(0.0),
            total_ms: total,
            samples: ms.len(),
        }
    }
}

/// The timings of one evaluation run. The `*_ms_per_query` fields are **medians** over the
/// queries (robust to the odd slow query); `*_ms_total` are sums over all of them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    /// "debug" or "release" (`cfg!(debug_assertions)` of the binary that measured): debug
    /// builds are several times slower and their figures are not latency claims.
    pub profile: String,
    /// Queries timed.
    pub queries: usize,
    /// Database places every query was scored against.
    pub database_places: usize,
    /// Parsing the query's frame descriptions and merging them into one place graph.
    pub build_ms_per_query: f64,
    /// Phrase encoding of the query graph's nodes and relations plus the GAT forward pass.
    pub encode_ms_per_query: f64,
    /// Scoring every database place with `search_method` and ranking the top K.
    pub search_ms_per_query: f64,
    /// The structural part of `search_ms_per_query`: shortest-path kernel against the
    /// candidates (every place, in exhaustive mode), α, blend and ranking.
    pub rerank_ms_per_query: f64,
    pub build_ms_total: f64,
    pub encode_ms_total: f64,
    pub search_ms_total: f64,
    /// The fused method the `search`/`rerank` fields measure.
    pub search_method: String,
    /// Every measured stage: `build`, `encode` (= `encode.phrases` + `encode.gat`),
    /// `search.<method>` for each timed method, `rerank`, and one-off `index.*` stages.
    pub stages: BTreeMap<String, StageTiming>,
    /// How the figures were taken, in words.
    pub note: String,
}

impl Timings {
    /// "debug" or "release" for the running binary.
    pub fn current_profile() -> &'static str {
        if cfg!(debug_assertions) {
            "debug"
        } else {
            "release"
        }
    }
}

/// Collected durations in milliseconds, per stage.
#[derive(Debug, Default)]
struct Samples(BTreeMap<String, Vec<f64>>);

impl Samples {
    fn push(&mut self, stage: &str, d: Duration) {
        self.0
            .entry(stage.to_string())
            .or_default()
            .push(d.as_secs_f64() * 1e3);
    }

    /// Runs `f`, recording its duration under `stage`.
    fn time<T>(&mut self, stage: &str, f: impl FnOnce() -> T) -> T {
        let start = Instant::now();
        let out = f();
        self.push(stage, start.elapsed());
        out
    }
}

/// Everything a query is answered against.
pub struct TimingContext<'a> {
    pub builder: &'a PlaceBuilder,
    pub database: &'a Side,
    /// The database places' GAT embeddings (computed when the recall rows were).
    pub database_embeddings: &'a [Vec<f32>],
    pub model: &'a GatEncoder,
    /// Phrase features for the queries. Pass one with an empty cache so that phrase encoding
    /// is measured as in a service that has seen only the earlier queries.
    pub features: &'a dyn PhraseFeatures,
    /// The α strategy of the timed fused search.
    pub strategy: &'a AlphaStrategy,
    pub labelled: bool,
    pub max_k: usize,
}

/// Answers every query in `queries` on its own and times each stage.
pub fn time_queries(ctx: &TimingContext<'_>, queries: &[PlaceRecord]) -> anyhow::Result<Timings> {
    let mut samples = Samples::default();
    let raw_index = samples.time("index.tfidf-raw-bigram", || {
        TfidfIndex::fit(&ctx.database.raw_texts(), TfidfOptions::bigram_baseline())
    });
    let graph_texts: Vec<String> = ctx.database.graphs.iter().map(graph_text).collect();
    let lexical_index = samples.time("index.tfidf-graph", || {
        TfidfIndex::fit(&graph_texts, TfidfOptions::default())
    });
    let sp_index = samples.time("index.sp-kernel", || {
        SpIndex::new(&ctx.database.graphs, ctx.labelled)
    });
    let fused_name = format!("gat+sp {}", ctx.strategy.name());
    let fused_stage = format!("search.{fused_name}");
    let lexical_stage = format!(
        "search.gat+lexical {LEXICAL_WEIGHT:.1}+sp {:.1}",
        1.0 - LEXICAL_SEMANTIC_VS_KERNEL
    );
    let db = ctx.database_embeddings;

    for record in queries {
        let graph = samples.time("build", || ctx.builder.build(&record.frames))?;

        let start = Instant::now();
        let batch = ctx.model.tensors([&graph], ctx.features)?;
        let phrases = start.elapsed();
        let embedding = ctx
            .model
            .forward(&batch)?
            .to_dtype(candle_core::DType::F32)?
            .to_vec2::<f32>()?
            .pop()
            .unwrap_or_default();
        let total = start.elapsed();
        samples.push("encode.phrases", phrases);
        samples.push("encode.gat", total - phrases);
        samples.push("encode", total);

        // Single methods, each from the query's own representation to a ranked list.
        samples.time("search.tfidf-raw-bigram", || {
            black_box(top_k(&raw_index.score(&raw_text(record)), ctx.max_k))
        });
        samples.time("search.sp-kernel", || {
            black_box(top_k(&sp_index.score(&graph), ctx.max_k))
        });
        samples.time("search.gat", || {
            black_box(top_k(&embedding_row(db, &embedding), ctx.max_k))
        });

        // The paper's fusion: semantic scores, then the structural kernel (the part an
        // approximate search would restrict to a shortlist).
        let start = Instant::now();
        let semantic = embedding_row(db, &embedding);
        let semantic_done = start.elapsed();
        let structural = sp_index.score(&graph);
        let alpha = ctx.strategy.choose(&stats(&graph)).alpha;
        black_box(top_k(&blend_row(&semantic, &structural, alpha), ctx.max_k));
        let total = start.elapsed();
        samples.push(&fused_stage, total);
        samples.push("rerank", total - semantic_done);

        samples.time(&lexical_stage, || {
            let lexical = lexical_index.score(&graph_text(&graph));
            let semantic = blend_row(&lexical, &embedding_row(db, &embedding), LEXICAL_WEIGHT);
            let fused = blend_row(
                &semantic,
                &sp_index.score(&graph),
                LEXICAL_SEMANTIC_VS_KERNEL,
            );
            black_box(top_k(&fused, ctx.max_k))
        });
    }

    let stages: BTreeMap<String, StageTiming> = samples
        .0
        .iter()
        .map(|(stage, ms)| (stage.clone(), StageTiming::of(ms)))
        .collect();
    let get = |stage: &str| stages.get(stage).copied().unwrap_or(StageTiming::of(&[]));
    let profile = Timings::current_profile();
    Ok(Timings {
        profile: profile.to_string(),
        queries: queries.len(),
        database_places: ctx.database.graphs.len(),
        build_ms_per_query: get("build").median_ms,
        encode_ms_per_query: get("encode").median_ms,
        search_ms_per_query: get(&fused_stage).median_ms,
        rerank_ms_per_query: get("rerank").median_ms,
        build_ms_total: get("build").total_ms,
        encode_ms_total: get("encode").total_ms,
        search_ms_total: get(&fused_stage).total_ms,
        search_method: fused_name,
        stages,
        note: format!(
            "{profile} build; one query at a time on this machine, wall clock (std::time::Instant); \
             *_ms_per_query are medians; exhaustive search over all {} database places; the \
             phrase cache starts empty, so query phrases unseen in earlier queries are encoded",
            ctx.database.graphs.len()
        ),
    })
}

/// The median of an ascending, non-empty slice (mean of the middle two for even lengths).
pub(crate) fn median_sorted(sorted: &[f64]) -> f64 {
    let n = sorted.len();
    if n % 2 == 1 {
        sorted[n / 2]
    } else {
        (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stage_timing_statistics() {
        let t = StageTiming::of(&[3.0, 1.0, 2.0, 10.0]);
        assert_eq!(t.median_ms, 2.5);
        assert_eq!(t.mean_ms, 4.0);
        assert_eq!(t.max_ms, 10.0);
        assert_eq!(t.total_ms, 16.0);
        assert_eq!(t.samples, 4);
        let empty = StageTiming::of(&[]);
        assert_eq!(
            (empty.median_ms, empty.total_ms, empty.samples),
            (0.0, 0.0, 0)
        );
    }

    #[test]
    fn samples_record_every_call() {
        let mut s = Samples::default();
        assert_eq!(s.time("a", || 7), 7);
        s.time("a", || ());
        s.push("b", Duration::from_millis(2));
        assert_eq!(s.0["a"].len(), 2);
        assert!((s.0["b"][0] - 2.0).abs() < 1e-9);
    }
}
