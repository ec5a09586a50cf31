//! `t2g eval`: Recall@K of every retrieval method on a database/query split, with per-query
//! timings and, on request, a Markdown report with figures.

use std::collections::{BTreeMap, HashSet};
use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, ValueEnum};

use crate::config::Config;
use crate::encode::gat::{EncoderFeatures, GatEncoder, PhraseFeatures};
use crate::encode::{CachedEncoder, OnnxPhraseEncoder};
use crate::eval::confidence::{
    absent_queries, collect_samples, markdown as confidence_markdown, report as confidence_report,
};
use crate::eval::dataset::Side;
use crate::eval::manifest::Manifest;
use crate::eval::methods::{
    ScoreMatrix, blend, blend_per_query, embedding_scores, graph_tfidf, mean_phrase_embeddings,
    raw_tfidf, sp_kernel, static_tfidf,
};
use crate::eval::output::{
    CoverageBlock, GraphStatsReport, Output, Row, RowKind, ServedSummary, ShapeComparison,
    SideStats,
};
use crate::eval::recall::{GroundTruth, recall_at_k, top_k};
use crate::eval::report::{prepare_dir, write_report};
use crate::eval::served::{EngineRun, NodeVectors, Serving, agreement, build_engine, run_queries};
use crate::eval::timing::{
    LEXICAL_SEMANTIC_VS_KERNEL, LEXICAL_WEIGHT, TimingContext, Timings, time_queries,
};
use crate::graph::stats::{GraphStats, stats};
use crate::graph::tfidf::TfidfOptions;
use crate::place::PlaceBuilder;
use crate::search::alpha::AlphaStrategy;
use crate::search::confidence::ConfidenceModel;
use crate::search::rerank::RankerModel;
use crate::search::{Ranking, SearchMode};
use crate::train::embed_all;

/// The α strategies of `[search.alpha]`, as `--alpha-strategy` accepts them (clap lists the
/// choices in its error for anything else).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum StrategyName {
    Constant,
    Threshold,
    Logistic,
}

impl StrategyName {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Constant => "constant",
            Self::Threshold => "threshold",
            Self::Logistic => "logistic",
        }
    }
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Database traversal JSONL.
    #[arg(long)]
    database: PathBuf,
    /// Query traversal JSONL.
    #[arg(long)]
    queries: PathBuf,
    /// Localisation radius (m, inclusive): database places this close to a query are positives.
    #[arg(long, default_value_t = 25.0)]
    radius_m: f64,
    /// Recall cut-offs, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1,5,10,20")]
    k: Vec<usize>,
    /// α strategies of the fused GAT + kernel rows (repeat or comma-separate).
    #[arg(
        long = "alpha-strategy",
        value_name = "NAME",
        value_enum,
        value_delimiter = ',',
        default_values_t = [StrategyName::Constant, StrategyName::Threshold, StrategyName::Logistic]
    )]
    alpha_strategy: Vec<StrategyName>,
    /// Score every database place exactly in the "default" (as served) rows, instead of the
    /// configured search.mode (fast: exact scores of only the places whose bound can rank).
    /// The other rows always score every place.
    #[arg(long)]
    exhaustive: bool,
    #[command(flatten)]
    models: super::ModelPaths,
    /// Write the output as JSON here: rows, checks, timings, graph statistics.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Share of queries made "not in the map" for the confidence figures: every database
    /// place within the radius is hidden from that query's own search. 0 = no confidence
    /// block.
    #[arg(long, default_value_t = 0.0)]
    absent_share: f64,
    /// Seed of the absent draw.
    #[arg(long, default_value_t = 1)]
    absent_seed: u64,
    /// The confidence model.
    #[arg(long, default_value = "models/confidence/confidence.json")]
    confidence: PathBuf,
    /// Write report.md, results.json and the figures (SVG and PNG) into this directory.
    #[arg(long, value_name = "DIR")]
    report: Option<PathBuf>,
}

/// The α strategies asked for, each once, in the order given.
fn selected_strategies(names: &[StrategyName]) -> Vec<StrategyName> {
    let mut out: Vec<StrategyName> = Vec::new();
    for &n in names {
        if !out.contains(&n) {
            out.push(n);
        }
    }
    out
}

pub fn run_eval(args: EvalArgs, config: &Config) -> anyhow::Result<()> {
    anyhow::ensure!(
        !args.k.is_empty() && args.k.iter().all(|&k| k >= 1),
        "--k needs cut-offs of at least 1"
    );
    if let Some(dir) = &args.report {
        prepare_dir(dir)?;
    }
    let strategies = selected_strategies(&args.alpha_strategy);
    // Parse every strategy before the slow work, so a bad [search.alpha] fails fast.
    let strategies: Vec<AlphaStrategy> = strategies
        .iter()
        .map(|s| AlphaStrategy::from_config(s.as_str(), &config.search.alpha))
        .collect::<Result<_, _>>()?;
    let builder = PlaceBuilder::from_config(&config.graph)?;
    let database = Side::load(&args.database, &builder)
        .with_context(|| format!("database {}", args.database.display()))?;
    let queries = Side::load(&args.queries, &builder)
        .with_context(|| format!("queries {}", args.queries.display()))?;
    let truth = GroundTruth::new(&database.locations(), &queries.locations(), args.radius_m);
    let max_k = args.k.iter().copied().max().unwrap_or(20);
    let mut rows = Vec::new();
    let mut add =
        |kind: RowKind, name: &str, strategy: &str, alpha: Option<f64>, scores: &ScoreMatrix| {
            let rankings: Vec<Vec<usize>> = scores.iter().map(|s| top_k(s, max_k)).collect();
            let r = recall_at_k(&rankings, &truth, &args.k);
            rows.push(Row {
                name: name.to_string(),
                alpha_strategy: strategy.to_string(),
                kind,
                alpha,
                recall: r.recall.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
            });
        };
    let baseline = RowKind::Baseline;

    add(
        baseline,
        "tfidf-raw-unigram",
        "-",
        None,
        &raw_tfidf(&database, &queries, TfidfOptions::default()),
    );
    add(
        baseline,
        "tfidf-raw-bigram",
        "-",
        None,
        &raw_tfidf(&database, &queries, TfidfOptions::bigram_baseline()),
    );
    let lexical = graph_tfidf(&database, &queries, TfidfOptions::default());
    add(baseline, "tfidf-graph", "-", None, &lexical);
    let sp = sp_kernel(&database, &queries, config.kernel.labelled);
    add(baseline, "sp-kernel", "constant 0.0", None, &sp);

    let encoder = OnnxPhraseEncoder::load(&args.models.encoder_dir, None, 2)?;
    let encoder_model = encoder.model_path().to_path_buf();
    let features = EncoderFeatures(CachedEncoder::new(encoder, 1_000_000));
    let mean_db = mean_phrase_embeddings(&database.graphs, &features)?;
    let mean_q = mean_phrase_embeddings(&queries.graphs, &features)?;
    add(
        baseline,
        "mean-phrase",
        "-",
        None,
        &embedding_scores(&mean_db, &mean_q),
    );

    let model = GatEncoder::load_for(&args.models.gat, &features)
        .with_context(|| format!("GAT checkpoint {}", args.models.gat.display()))?;
    let gat_db = embed_all(&model, &database.graphs, &features)?;
    let gat_q = embed_all(&model, &queries.graphs, &features)?;
    let gat = embedding_scores(&gat_db, &gat_q);
    add(baseline, "gat", "constant 1.0", None, &gat);
    let untrained = GatEncoder::new(model.config().clone(), features.id(), 0)?;
    add(
        baseline,
        "gat-untrained",
        "constant 1.0",
        None,
        &gat_scores(&untrained, &database, &queries, &features)?,
    );
    let query_stats: Vec<GraphStats> = queries.graphs.iter().map(stats).collect();
    for strategy in &strategies {
        let alphas: Vec<f64> = query_stats
            .iter()
            .map(|s| strategy.choose(s).alpha)
            .collect();
        let name = strategy.name();
        add(
            RowKind::Strategy,
            &format!("gat+sp {name}"),
            name,
            None,
            &blend_per_query(&gat, &sp, &alphas),
        );
    }
    for tenth in 0..=10 {
        let alpha = f64::from(tenth) / 10.0;
        add(
            RowKind::AlphaGrid,
            &format!("gat+sp alpha={alpha:.1}"),
            &format!("constant {alpha:.1}"),
            Some(alpha),
            &blend(&gat, &sp, alpha),
        );
    }

    // Further evidence (reported separately from the paper's two-term fusion): lexical overlap
    // of the place graphs' node phrases, which carry signage text and no transient object.
    let kernel_weight = 1.0 - LEXICAL_SEMANTIC_VS_KERNEL;
    for lexical_weight in [0.5, 0.6, 0.7, 0.8] {
        let semantic_lexical = blend(&lexical, &gat, lexical_weight);
        add(
            RowKind::Lexical,
            &format!("gat+lexical {lexical_weight:.1}+sp {kernel_weight:.1}"),
            &format!("constant {LEXICAL_SEMANTIC_VS_KERNEL:.1}"),
            None,
            &blend(&semantic_lexical, &sp, LEXICAL_SEMANTIC_VS_KERNEL),
        );
    }

    // Robustness of the best fused configuration: the same queries seen through fewer frames,
    // and with their frames reversed (the place graph is canonical, so scores must not move).
    let best = format!("gat+lexical {LEXICAL_WEIGHT:.1}+sp {kernel_weight:.1}");
    let fused = |q: &Side| -> anyhow::Result<ScoreMatrix> {
        let gat = embedding_scores(&gat_db, &embed_all(&model, &q.graphs, &features)?);
        let lexical = graph_tfidf(&database, q, TfidfOptions::default());
        let sp = sp_kernel(&database, q, config.kernel.labelled);
        Ok(blend(
            &blend(&lexical, &gat, LEXICAL_WEIGHT),
            &sp,
            LEXICAL_SEMANTIC_VS_KERNEL,
        ))
    };
    let mut partials = Vec::new();
    for frames in [1, 2] {
        let partial = queries.with_frames(frames, &builder)?;
        add(
            RowKind::Partial,
            &format!("{best}, {frames} frame(s)"),
            &format!("constant {LEXICAL_SEMANTIC_VS_KERNEL:.1}"),
            None,
            &fused(&partial)?,
        );
        partials.push((frames, partial));
    }
    // The full-query scores are already at hand: only the reversed side is scored anew.
    let full = blend(
        &blend(&lexical, &gat, LEXICAL_WEIGHT),
        &sp,
        LEXICAL_SEMANTIC_VS_KERNEL,
    );
    let reversed_identical = fused(&queries.reversed(&builder)?)? == full;

    // As served: the ranking engine with the shipped search configuration, and the learned
    // re-ranker unless `search.rerank.ranking` says otherwise. "default" is what `t2g serve`
    // returns, in the configured mode (fast unless --exhaustive).
    let ranker = RankerModel::load(&args.models.ranker)?;
    anyhow::ensure!(
        ranker.neighbour_radius_m == config.search.rerank.neighbour_radius_m,
        "the ranker {} was trained with neighbour_radius_m = {}, search.rerank.neighbour_radius_m is {}",
        args.models.ranker.display(),
        ranker.neighbour_radius_m,
        config.search.rerank.neighbour_radius_m
    );
    let engine = build_engine(config, &database, &gat_db)?;
    let nodes = NodeVectors::new(&features, &database.graphs)?;
    let serving = Serving {
        engine: &engine,
        config,
        ranking: config.search.rerank.ranking,
        ranker: Some(&ranker),
        nodes: Some(&nodes),
    };
    let mode = if args.exhaustive {
        SearchMode::Exact
    } else {
        config.search.mode
    };
    let default_strategy =
        AlphaStrategy::from_config(&config.search.alpha.strategy, &config.search.alpha)?;
    let served = run_queries(serving, &queries, &gat_q, &default_strategy, max_k, mode)?;
    // With --exhaustive the served run already is the exact one.
    let exact = if mode == SearchMode::Exact {
        served.clone()
    } else {
        run_queries(
            serving,
            &queries,
            &gat_q,
            &default_strategy,
            max_k,
            SearchMode::Exact,
        )?
    };
    let served_recall = |rankings: &[Vec<usize>], truth: &GroundTruth| -> BTreeMap<String, f64> {
        recall_at_k(rankings, truth, &args.k)
            .recall
            .iter()
            .map(|(k, v)| (k.to_string(), *v))
            .collect()
    };
    let served_row = |name: &str, kind: RowKind, strategy: &str, run: &EngineRun, truth| Row {
        name: name.into(),
        alpha_strategy: strategy.into(),
        kind,
        alpha: None,
        recall: served_recall(&run.rankings, truth),
    };
    let default_name = default_strategy.name();
    let mut served_rows = vec![served_row(
        "default",
        RowKind::Served,
        default_name,
        &served,
        &truth,
    )];

    // Every query shape a user sends, as served, beside the raw-text baseline of its shape.
    let transient: HashSet<String> = config
        .graph
        .coverage
        .transient_words
        .iter()
        .map(|w| w.to_ascii_lowercase())
        .collect();
    let (static_whole, static_views) = static_tfidf(&database, &queries, &transient);
    let mut baseline_rows = vec![Row {
        name: "static-views".into(),
        alpha_strategy: "-".into(),
        kind: RowKind::Baseline,
        alpha: None,
        recall: served_recall(&top_rankings(&static_views, max_k), &truth),
    }];
    let mut comparisons = vec![ShapeComparison::of(
        "frames",
        &served_rows[0],
        &baseline_rows[0],
    )];
    let static_row = |name: &str, scores: &ScoreMatrix| Row {
        name: name.into(),
        alpha_strategy: "-".into(),
        kind: RowKind::Baseline,
        alpha: None,
        recall: served_recall(&top_rankings(scores, max_k), &truth),
    };
    let joined = queries.joined_text(&builder)?;
    let short = queries.short_text(&builder)?;
    let mut shapes: Vec<(String, String, &Side)> = Vec::new();
    for (frames, partial) in &partials {
        shapes.push((
            format!("default, {frames} frame(s)"),
            format!("static, {frames} frame(s)"),
            partial,
        ));
    }
    shapes.push(("default, as text".into(), "static".into(), &joined));
    shapes.push((
        "default, short text".into(),
        "static, short text".into(),
        &short,
    ));
    for (served_name, baseline_name, side) in shapes {
        let embeddings = embed_all(&model, &side.graphs, &features)?;
        let run = run_queries(serving, side, &embeddings, &default_strategy, max_k, mode)?;
        let row = served_row(&served_name, RowKind::Partial, default_name, &run, &truth);
        let baseline = if baseline_name == "static" {
            static_row(&baseline_name, &static_whole)
        } else {
            static_row(&baseline_name, &static_tfidf(&database, side, &transient).0)
        };
        comparisons.push(ShapeComparison::of(
            served_name.trim_start_matches("default, "),
            &row,
            &baseline,
        ));
        served_rows.push(row);
        baseline_rows.push(baseline);
    }

    // The rankings a request may name instead, and the first stage's α strategies. The
    // `fusion` row is the default strategy's fusion run: computed once when it is selected.
    let fusion_runs = strategies
        .iter()
        .map(|strategy| {
            run_queries(
                serving.with(Ranking::Fusion),
                &queries,
                &gat_q,
                strategy,
                max_k,
                mode,
            )
        })
        .collect::<Result<Vec<_>, _>>()?;
    let default_at = strategies
        .iter()
        .position(|s| s.name() == default_strategy.name());
    let fusion_other = default_at
        .is_none()
        .then(|| {
            run_queries(
                serving.with(Ranking::Fusion),
                &queries,
                &gat_q,
                &default_strategy,
                max_k,
                mode,
            )
        })
        .transpose()?;
    let paper = run_queries(
        serving.with(Ranking::Paper),
        &queries,
        &gat_q,
        &default_strategy,
        max_k,
        mode,
    )?;
    let fusion = default_at
        .map_or(fusion_other.as_ref(), |i| fusion_runs.get(i))
        .context("no fusion run of the default α strategy")?;
    for (name, run) in [("fusion", fusion), ("paper", &paper)] {
        served_rows.push(served_row(name, RowKind::Served, default_name, run, &truth));
    }
    for (strategy, run) in strategies.iter().zip(&fusion_runs) {
        served_rows.push(served_row(
            &format!("fusion {}", strategy.name()),
            RowKind::Served,
            strategy.name(),
            run,
            &truth,
        ));
    }
    // The first stage without view-aligned matching.
    let mut without_views = config.clone();
    without_views.search.view_weight = 0.0;
    let plain_engine = build_engine(&without_views, &database, &gat_db)?;
    let plain = run_queries(
        Serving {
            config: &without_views,
            ..serving.with(Ranking::Fusion).on(&plain_engine)
        },
        &queries,
        &gat_q,
        &default_strategy,
        max_k,
        mode,
    )?;
    served_rows.push(served_row(
        "fusion without views",
        RowKind::Served,
        default_name,
        &plain,
        &truth,
    ));
    // Views are compared by position, so reversing the query's frames alone changes scores;
    // reversing the frames on both sides must not (the views still align, the merged place
    // graphs are canonical, and the re-ranker's view evidence is symmetric).
    let reversed_database = database.reversed(&builder)?;
    let reversed_queries = queries.reversed(&builder)?;
    let reversed_engine = build_engine(
        config,
        &reversed_database,
        &embed_all(&model, &reversed_database.graphs, &features)?,
    )?;
    let reversed = run_queries(
        serving.on(&reversed_engine),
        &reversed_queries,
        &embed_all(&model, &reversed_queries.graphs, &features)?,
        &default_strategy,
        max_k,
        mode,
    )?;
    let reversed_both_identical = reversed.rankings == served.rankings;
    let confidence = if args.absent_share > 0.0 {
        anyhow::ensure!(args.absent_share < 1.0, "--absent-share must be below 1");
        let model = ConfidenceModel::load(&args.confidence)?;
        anyhow::ensure!(
            (model.radius_m - args.radius_m).abs() < 1e-9,
            "the confidence model {} was fitted at {} m, --radius-m is {}",
            args.confidence.display(),
            model.radius_m,
            args.radius_m
        );
        let absent = absent_queries(queries.graphs.len(), args.absent_share, args.absent_seed);
        let samples = collect_samples(
            serving,
            &queries,
            &gat_q,
            &truth,
            &default_strategy,
            max_k.max(10),
            mode,
            &absent,
        )?;
        Some(confidence_report(&model, &samples, args.absent_share))
    } else {
        None
    };
    let median = |v: &[f64]| -> f64 {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(0.0)
    };
    let served_summary = ServedSummary {
        mode: match mode {
            SearchMode::Fast => "fast".into(),
            SearchMode::Exact => "exact".into(),
        },
        ranking: serving.ranking.as_str().into(),
        ranker: Some(args.models.ranker.display().to_string()),
        lexical_weight: config.search.lexical_weight,
        view_weight: config.search.view_weight,
        reversed_both_sides_identical: Some(reversed_both_identical),
        default_strategy: default_strategy.name().into(),
        fast_exact_top10_identical_percent: agreement(&served.rankings, &exact.rankings, 10),
        search_ms_median: median(&served.search_ms),
        rerank_ms_median: median(&served.rerank_ms),
        refine_ms_median: median(&served.refine_ms),
        scored_median: median(&served.scored.iter().map(|&s| s as f64).collect::<Vec<_>>()),
    };
    rows.append(&mut baseline_rows);
    served_rows.append(&mut rows);
    let rows = served_rows;

    // Latency, one query at a time. A phrase cache of its own, empty at the start, so query
    // phrases are not served from the batch passes above.
    let timing_features = EncoderFeatures(CachedEncoder::new(features.0.inner(), 1_000_000));
    let timed_strategy = strategies
        .first()
        .context("--alpha-strategy selected no strategy")?;
    let timings = time_queries(
        &TimingContext {
            builder: &builder,
            database: &database,
            database_embeddings: &gat_db,
            model: &model,
            features: &timing_features,
            strategy: timed_strategy,
            labelled: config.kernel.labelled,
            max_k,
        },
        &queries.records,
    )?;

    let db_coverage =
        crate::eval::coverage::measure(&builder, &config.graph.coverage, &database.records, 0)?;
    let q_coverage =
        crate::eval::coverage::measure(&builder, &config.graph.coverage, &queries.records, 0)?;
    let coverage = CoverageBlock {
        database_frames: db_coverage.frames,
        database_places: db_coverage.places,
        queries_frames: q_coverage.frames,
        queries_places: q_coverage.places,
    };
    let gat_seed = model
        .training_meta()
        .and_then(|m| m.seed)
        .map_or(serde_json::Value::Null, serde_json::Value::from);
    let manifest = Manifest::new(
        args.radius_m,
        &args.k,
        queries.records.len(),
        truth.queries_without_positive(),
        &[
            ("database", args.database.as_path()),
            ("queries", args.queries.as_path()),
            ("gat_weights", &args.models.gat.join("model.safetensors")),
            ("gat_config", &args.models.gat.join("config.json")),
            ("ranker", args.models.ranker.as_path()),
            ("encoder_model", encoder_model.as_path()),
            (
                "encoder_tokenizer",
                &args.models.encoder_dir.join("tokenizer.json"),
            ),
        ],
        config,
        [
            ("gat".to_owned(), gat_seed),
            (
                "ranker".to_owned(),
                serde_json::Value::from("deterministic (full-batch fit from zero)"),
            ),
            ("eval".to_owned(), serde_json::Value::from("none drawn")),
        ]
        .into_iter()
        .collect(),
    );
    let database_stats: Vec<GraphStats> = database.graphs.iter().map(stats).collect();
    let out = Output {
        queries: queries.records.len(),
        queries_without_positive: truth.queries_without_positive(),
        radius_m: args.radius_m,
        ks: args.k.clone(),
        exhaustive: args.exhaustive,
        search_mode: served_summary.mode.clone(),
        alpha_strategies: strategies.iter().map(|s| s.name().to_string()).collect(),
        frame_reversal_identical: reversed_identical,
        frame_reversal_method: best,
        rows,
        timings,
        graph_stats: GraphStatsReport {
            database: SideStats::from_stats(&database_stats),
            queries: SideStats::from_stats(&query_stats),
        },
        command_line: std::env::args().collect(),
        served: Some(served_summary),
        comparisons,
        coverage: Some(coverage),
        manifest: Some(manifest),
        confidence,
    };
    print_table(&out);
    if let Some(c) = &out.confidence {
        println!("{}", confidence_markdown(c));
    }
    println!(
        "frame reversal ({}): scores identical = {}",
        out.frame_reversal_method, out.frame_reversal_identical
    );
    if let Some(s) = &out.served {
        println!(
            "frame reversal on both sides (default, views side by side): rankings identical = {}",
            s.reversed_both_sides_identical.unwrap_or(false)
        );
    }
    if let Some(c) = &out.coverage {
        println!(
            "coverage (static content words kept): database frames {:.1}%, places {:.1}%; queries frames {:.1}%, places {:.1}%",
            c.database_frames.kept_percent,
            c.database_places.kept_percent,
            c.queries_frames.kept_percent,
            c.queries_places.kept_percent
        );
    }
    for c in &out.comparisons {
        println!(
            "{:12} {} vs {}: R@1 {:+.1}, R@5 {:+.1}",
            c.shape, c.served, c.baseline, c.r1_gain, c.r5_gain
        );
    }
    print_timings(&out.timings);
    if let Some(s) = &out.served {
        println!(
            "  {:32} {:9.3} ms   (median per query, {} ranking, {} mode; whole search {:.3} ms)",
            "served rerank stage", s.rerank_ms_median, s.ranking, s.mode, s.search_ms_median
        );
        println!(
            "  {:32} {:9.3} ms   (median per query: the node correspondences of the first candidates, which the service computes for their matched objects anyway)",
            "served second stage", s.refine_ms_median
        );
    }
    if let Some(path) = &args.json {
        out.write_json(path)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    if let Some(dir) = &args.report {
        let files = write_report(&out, dir)?;
        println!("report: {}", files.report_md.display());
    }
    Ok(())
}

/// The best `k` database places of every query.
fn top_rankings(scores: &ScoreMatrix, k: usize) -> Vec<Vec<usize>> {
    scores.iter().map(|s| top_k(s, k)).collect()
}

fn gat_scores(
    model: &GatEncoder,
    database: &Side,
    queries: &Side,
    features: &dyn PhraseFeatures,
) -> anyhow::Result<ScoreMatrix> {
    let db = embed_all(model, &database.graphs, features)?;
    let q = embed_all(model, &queries.graphs, features)?;
    Ok(embedding_scores(&db, &q))
}

fn print_table(out: &Output) {
    println!(
        "{} queries ({} without a positive within {} m, excluded)",
        out.queries, out.queries_without_positive, out.radius_m
    );
    let header: Vec<String> = out.ks.iter().map(|k| format!("R@{k:<3}")).collect();
    println!("{:40} {:14} {}", "method", "alpha", header.join(" "));
    for row in &out.rows {
        let cells: Vec<String> = out
            .ks
            .iter()
            .map(|&k| format!("{:5.1}", row.recall_at(k).unwrap_or(0.0)))
            .collect();
        println!(
            "{:40} {:14} {}",
            row.name,
            row.alpha_strategy,
            cells.join(" ")
        );
    }
}

fn print_timings(t: &Timings) {
    println!(
        "timings ({} build, {} queries, {} database places; medians per query, totals):",
        t.profile, t.queries, t.database_places
    );
    let lines = [
        (
            "build (parse + merge)",
            t.build_ms_per_query,
            t.build_ms_total,
        ),
        (
            "encode (phrases + GAT)",
            t.encode_ms_per_query,
            t.encode_ms_total,
        ),
        ("search", t.search_ms_per_query, t.search_ms_total),
    ];
    for (label, median, total) in lines {
        println!("  {label:32} {median:9.3} ms   total {total:10.1} ms");
    }
    println!(
        "  {:32} {:9.3} ms   (kernel + fusion part of search, {})",
        "rerank", t.rerank_ms_per_query, t.search_method
    );
    for (stage, s) in t.stages.iter().filter(|(k, _)| k.starts_with("search.")) {
        println!(
            "  {:32} {:9.3} ms   total {:10.1} ms",
            stage, s.median_ms, s.total_ms
        );
    }
}
