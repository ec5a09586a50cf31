//! `t2g eval`: Recall@K of every retrieval method on a database/query split, with per-query
//! timings and, on request, a Markdown report with figures.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, ValueEnum};

use crate::config::Config;
use crate::encode::gat::{EncoderFeatures, GatEncoder, PhraseFeatures};
use crate::encode::{CachedEncoder, OnnxPhraseEncoder};
use crate::eval::dataset::Side;
use crate::eval::methods::{
    ScoreMatrix, blend, blend_per_query, embedding_scores, graph_tfidf, mean_phrase_embeddings,
    raw_tfidf, sp_kernel,
};
use crate::eval::output::{GraphStatsReport, Output, Row, RowKind, ServedSummary, SideStats};
use crate::eval::recall::{GroundTruth, recall_at_k, top_k};
use crate::eval::report::{prepare_dir, write_report};
use crate::eval::served::{agreement, build_engine, run_queries};
use crate::eval::timing::{
    LEXICAL_SEMANTIC_VS_KERNEL, LEXICAL_WEIGHT, TimingContext, Timings, time_queries,
};
use crate::graph::stats::{GraphStats, stats};
use crate::graph::tfidf::TfidfOptions;
use crate::place::PlaceBuilder;
use crate::search::SearchMode;
use crate::search::alpha::AlphaStrategy;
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
    /// GAT checkpoint directory.
    #[arg(long, default_value = "models/gat")]
    model: PathBuf,
    /// Phrase-encoder model directory.
    #[arg(long, default_value = crate::encode::DEFAULT_MODELS_DIR)]
    encoder_dir: PathBuf,
    /// Write the output as JSON here: rows, checks, timings, graph statistics.
    #[arg(long)]
    json: Option<PathBuf>,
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
    let builder = PlaceBuilder::from_config(config)?;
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

    let encoder = OnnxPhraseEncoder::load(&args.encoder_dir, None, 2)?;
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

    let model = GatEncoder::load_for(&args.model, &features)
        .with_context(|| format!("GAT checkpoint {}", args.model.display()))?;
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

    // As served: the ranking engine with the shipped search configuration. "default" is the
    // configured α strategy in the configured mode (fast unless --exhaustive).
    let engine = build_engine(config, &database, &gat_db)?;
    let mode = if args.exhaustive {
        SearchMode::Exact
    } else {
        config.search.mode
    };
    let default_strategy =
        AlphaStrategy::from_config(&config.search.alpha.strategy, &config.search.alpha)?;
    let served = run_queries(
        &engine,
        config,
        &queries,
        &gat_q,
        &default_strategy,
        max_k,
        mode,
    )?;
    // With --exhaustive the served run already is the exact one.
    let exact = if mode == SearchMode::Exact {
        served.clone()
    } else {
        run_queries(
            &engine,
            config,
            &queries,
            &gat_q,
            &default_strategy,
            max_k,
            SearchMode::Exact,
        )?
    };
    let served_recall = |rankings: &[Vec<usize>]| -> BTreeMap<String, f64> {
        recall_at_k(rankings, &truth, &args.k)
            .recall
            .iter()
            .map(|(k, v)| (k.to_string(), *v))
            .collect()
    };
    let mut served_rows = vec![Row {
        name: "default".into(),
        alpha_strategy: default_strategy.name().into(),
        kind: RowKind::Served,
        alpha: None,
        recall: served_recall(&served.rankings),
    }];
    for strategy in &strategies {
        let run = run_queries(&engine, config, &queries, &gat_q, strategy, max_k, mode)?;
        served_rows.push(Row {
            name: format!("served {}", strategy.name()),
            alpha_strategy: strategy.name().into(),
            kind: RowKind::Served,
            alpha: None,
            recall: served_recall(&run.rankings),
        });
    }
    // The effect of view-aligned matching, reported on its own: the same engine without it.
    let mut without_views = config.clone();
    without_views.search.view_weight = 0.0;
    let plain_engine = build_engine(&without_views, &database, &gat_db)?;
    let plain = run_queries(
        &plain_engine,
        &without_views,
        &queries,
        &gat_q,
        &default_strategy,
        max_k,
        mode,
    )?;
    served_rows.push(Row {
        name: "default without views".into(),
        alpha_strategy: default_strategy.name().into(),
        kind: RowKind::Served,
        alpha: None,
        recall: served_recall(&plain.rankings),
    });
    // Partial observation as served (with two frames, the views still align).
    for (frames, partial) in &partials {
        let embeddings = embed_all(&model, &partial.graphs, &features)?;
        let run = run_queries(
            &engine,
            config,
            partial,
            &embeddings,
            &default_strategy,
            max_k,
            mode,
        )?;
        served_rows.push(Row {
            name: format!("default, {frames} frame(s)"),
            alpha_strategy: default_strategy.name().into(),
            kind: RowKind::Partial,
            alpha: None,
            recall: served_recall(&run.rankings),
        });
    }
    // Views are compared by position, so reversing the query's frames alone changes scores;
    // reversing the frames on both sides must not (the views still align, and the merged
    // place graphs are canonical).
    let reversed_database = database.reversed(&builder)?;
    let reversed_queries = queries.reversed(&builder)?;
    let reversed_engine = build_engine(
        config,
        &reversed_database,
        &embed_all(&model, &reversed_database.graphs, &features)?,
    )?;
    let reversed = run_queries(
        &reversed_engine,
        config,
        &reversed_queries,
        &embed_all(&model, &reversed_queries.graphs, &features)?,
        &default_strategy,
        max_k,
        mode,
    )?;
    let reversed_both_identical = reversed.rankings == served.rankings;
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
        lexical_weight: config.search.lexical_weight,
        view_weight: config.search.view_weight,
        reversed_both_sides_identical: Some(reversed_both_identical),
        default_strategy: default_strategy.name().into(),
        fast_exact_top10_identical_percent: agreement(&served.rankings, &exact.rankings, 10),
        search_ms_median: median(&served.search_ms),
        scored_median: median(&served.scored.iter().map(|&s| s as f64).collect::<Vec<_>>()),
    };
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
    };
    print_table(&out);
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
    print_timings(&out.timings);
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
