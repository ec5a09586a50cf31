//! `t2g eval`: Recall@K of every retrieval method on a database/query split.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use serde::Serialize;

use crate::config::Config;
use crate::encode::gat::{EncoderFeatures, GatEncoder, PhraseFeatures};
use crate::encode::{CachedEncoder, OnnxPhraseEncoder};
use crate::eval::dataset::Side;
use crate::eval::methods::{
    ScoreMatrix, blend, blend_per_query, embedding_scores, graph_tfidf, mean_phrase_embeddings,
    raw_tfidf, sp_kernel,
};
use crate::eval::recall::{GroundTruth, recall_at_k, top_k};
use crate::graph::stats::stats;
use crate::graph::tfidf::TfidfOptions;
use crate::place::PlaceBuilder;
use crate::search::alpha::AlphaStrategy;
use crate::train::embed_all;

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
    /// GAT checkpoint directory.
    #[arg(long, default_value = "models/gat")]
    model: PathBuf,
    /// Phrase-encoder model directory.
    #[arg(long, default_value = crate::encode::DEFAULT_MODELS_DIR)]
    encoder_dir: PathBuf,
    /// Write the rows as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Debug, Serialize)]
struct Row {
    name: String,
    alpha_strategy: String,
    recall: BTreeMap<String, f64>,
}

#[derive(Debug, Serialize)]
struct Output {
    queries: usize,
    queries_without_positive: usize,
    radius_m: f64,
    frame_reversal_identical: bool,
    rows: Vec<Row>,
}

pub fn run_eval(args: EvalArgs, config: &Config) -> anyhow::Result<()> {
    let builder = PlaceBuilder::from_config(config)?;
    let database = Side::load(&args.database, &builder)
        .with_context(|| format!("database {}", args.database.display()))?;
    let queries = Side::load(&args.queries, &builder)
        .with_context(|| format!("queries {}", args.queries.display()))?;
    let truth = GroundTruth::new(&database.locations(), &queries.locations(), args.radius_m);
    let max_k = args.k.iter().copied().max().unwrap_or(20);
    let mut rows = Vec::new();
    let mut add = |name: &str, strategy: &str, scores: &ScoreMatrix| {
        let rankings: Vec<Vec<usize>> = scores.iter().map(|s| top_k(s, max_k)).collect();
        let r = recall_at_k(&rankings, &truth, &args.k);
        rows.push(Row {
            name: name.to_string(),
            alpha_strategy: strategy.to_string(),
            recall: r.recall.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
        });
    };

    add(
        "tfidf-raw-unigram",
        "-",
        &raw_tfidf(&database, &queries, TfidfOptions::default()),
    );
    add(
        "tfidf-raw-bigram",
        "-",
        &raw_tfidf(&database, &queries, TfidfOptions::bigram_baseline()),
    );
    let lexical = graph_tfidf(&database, &queries, TfidfOptions::default());
    add("tfidf-graph", "-", &lexical);
    let sp = sp_kernel(&database, &queries, config.kernel.labelled);
    add("sp-kernel", "constant 0.0", &sp);

    let encoder = OnnxPhraseEncoder::load(&args.encoder_dir, None, 2)?;
    let features = EncoderFeatures(CachedEncoder::new(encoder, 1_000_000));
    let mean_db = mean_phrase_embeddings(&database.graphs, &features)?;
    let mean_q = mean_phrase_embeddings(&queries.graphs, &features)?;
    add("mean-phrase", "-", &embedding_scores(&mean_db, &mean_q));

    let model = GatEncoder::load_for(&args.model, &features)
        .with_context(|| format!("GAT checkpoint {}", args.model.display()))?;
    let gat = gat_scores(&model, &database, &queries, &features)?;
    add("gat", "constant 1.0", &gat);
    let untrained = GatEncoder::new(model.config().clone(), features.id(), 0)?;
    add(
        "gat-untrained",
        "constant 1.0",
        &gat_scores(&untrained, &database, &queries, &features)?,
    );
    for name in ["constant", "threshold", "logistic"] {
        let strategy = AlphaStrategy::from_config(name, &config.search.alpha)?;
        let alphas: Vec<f64> = queries
            .graphs
            .iter()
            .map(|g| strategy.choose(&stats(g)).alpha)
            .collect();
        add(
            &format!("gat+sp {name}"),
            name,
            &blend_per_query(&gat, &sp, &alphas),
        );
    }
    for tenth in 0..=10 {
        let alpha = f64::from(tenth) / 10.0;
        add(
            &format!("gat+sp alpha={alpha:.1}"),
            &format!("constant {alpha:.1}"),
            &blend(&gat, &sp, alpha),
        );
    }

    // Further evidence (reported separately from the paper's two-term fusion): lexical overlap
    // of the place graphs' node phrases, which carry signage text and no transient object.
    for lexical_weight in [0.5, 0.6, 0.7, 0.8] {
        let semantic_lexical = blend(&lexical, &gat, lexical_weight);
        add(
            &format!("gat+lexical {lexical_weight:.1}+sp 0.1"),
            "constant 0.9",
            &blend(&semantic_lexical, &sp, 0.9),
        );
    }

    // Robustness of the best fused configuration: the same queries seen through fewer frames,
    // and with their frames reversed (the place graph is canonical, so scores must not move).
    let fused = |q: &Side| -> anyhow::Result<ScoreMatrix> {
        let gat = gat_scores(&model, &database, q, &features)?;
        let lexical = graph_tfidf(&database, q, TfidfOptions::default());
        let sp = sp_kernel(&database, q, config.kernel.labelled);
        Ok(blend(&blend(&lexical, &gat, 0.7), &sp, 0.9))
    };
    for frames in [1, 2] {
        let partial = queries.with_frames(frames, &builder)?;
        add(
            &format!("gat+lexical 0.7+sp 0.1, {frames} frame(s)"),
            "constant 0.9",
            &fused(&partial)?,
        );
    }
    // The full-query scores are already at hand: only the reversed side is scored anew.
    let full = blend(&blend(&lexical, &gat, 0.7), &sp, 0.9);
    let reversed_identical = fused(&queries.reversed(&builder)?)? == full;
    println!("frame reversal: scores identical = {reversed_identical}");

    let out = Output {
        queries: queries.records.len(),
        queries_without_positive: truth.queries_without_positive(),
        radius_m: args.radius_m,
        frame_reversal_identical: reversed_identical,
        rows,
    };
    print_table(&out, &args.k);
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&out)? + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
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

fn print_table(out: &Output, ks: &[usize]) {
    println!(
        "{} queries ({} without a positive within {} m, excluded)",
        out.queries, out.queries_without_positive, out.radius_m
    );
    let header: Vec<String> = ks.iter().map(|k| format!("R@{k:<3}")).collect();
    println!("{:40} {:14} {}", "method", "alpha", header.join(" "));
    for row in &out.rows {
        let cells: Vec<String> = ks
            .iter()
            .map(|k| {
                format!(
                    "{:5.1}",
                    row.recall.get(&k.to_string()).copied().unwrap_or(0.0)
                )
            })
            .collect();
        println!(
            "{:40} {:14} {}",
            row.name,
            row.alpha_strategy,
            cells.join(" ")
        );
    }
}
