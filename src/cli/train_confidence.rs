//! `t2g train-confidence`: the calibrated confidence of the first candidate
//! ([`crate::search::confidence`]) from a split of the training traversal, with a share of
//! queries made "not in the map". Keep the split apart from the re-ranker's and from the
//! data figures are reported on (the shipped model uses `cal-*`, see the model card).

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use serde_json::json;

use crate::config::Config;
use crate::encode::gat::{EncoderFeatures, GatEncoder};
use crate::encode::{CachedEncoder, OnnxPhraseEncoder};
use crate::eval::confidence::{
    Sample, absent_queries, candidate_samples, collect_samples, markdown, report,
};
use crate::eval::dataset::Side;
use crate::eval::recall::GroundTruth;
use crate::eval::served::{NodeVectors, Serving, build_engine};
use crate::place::PlaceBuilder;
use crate::search::alpha::AlphaStrategy;
use crate::search::confidence::{CANDIDATE_FEATURES, ConfidenceModel, FEATURES, FORMAT};
use crate::search::rerank::RankerModel;
use crate::train::confidence::fit_logistic;
use crate::train::embed_all;

#[derive(Debug, Args)]
pub struct TrainConfidenceArgs {
    /// Database traversal JSONL of the calibration split.
    #[arg(long)]
    database: PathBuf,
    /// Its queries (repeat for several conditions); each is also sent as its first frame
    /// alone, so that single-frame answers are calibrated too.
    #[arg(long, required = true)]
    queries: Vec<PathBuf>,
    /// Share of queries whose places are hidden from their own search.
    #[arg(long, default_value_t = 0.25)]
    absent_share: f64,
    /// Seed of the absent draw.
    #[arg(long, default_value_t = 19)]
    seed: u64,
    /// L2 penalty of the logistic regression (per sample, on standardised features).
    #[arg(long, default_value_t = 0.001)]
    l2: f64,
    /// Candidates ranked per query (the spread and consensus read the first 10).
    #[arg(long, default_value_t = 10)]
    k: usize,
    #[command(flatten)]
    models: super::ModelPaths,
    /// Also write every answer here as JSONL, for studying features: its features, shape,
    /// frames, query size, whether it was absent and right, and its ranked hits with their
    /// score parts and which of them lie within the radius.
    #[arg(long)]
    dump: Option<PathBuf>,
    /// Output directory: confidence.json.
    #[arg(long, default_value = "models/confidence")]
    out: PathBuf,
}

pub fn run_train_confidence(args: TrainConfidenceArgs, config: &Config) -> anyhow::Result<()> {
    anyhow::ensure!(
        (0.0..1.0).contains(&args.absent_share),
        "--absent-share must be in [0, 1)"
    );
    anyhow::ensure!(args.k >= 2, "--k must be at least 2");
    let radius_m = config.search.confidence_radius_m;
    let builder = PlaceBuilder::from_config(&config.graph)?;
    let encoder = OnnxPhraseEncoder::load(&args.models.encoder_dir, None, 2)?;
    let features = EncoderFeatures(CachedEncoder::new(encoder, 1_000_000));
    let gat = GatEncoder::load_for(&args.models.gat, &features)
        .with_context(|| format!("GAT checkpoint {}", args.models.gat.display()))?;
    let ranker = RankerModel::load(&args.models.ranker)?;
    let db = Side::load(&args.database, &builder)
        .with_context(|| format!("database {}", args.database.display()))?;
    let engine = build_engine(config, &db, &embed_all(&gat, &db.graphs, &features)?)?;
    let nodes = NodeVectors::new(&features, &db.graphs)?;
    let serving = Serving {
        engine: &engine,
        config,
        ranking: config.search.rerank.ranking,
        ranker: Some(&ranker),
        nodes: Some(&nodes),
    };
    let strategy = AlphaStrategy::from_config(&config.search.alpha.strategy, &config.search.alpha)?;
    let mut samples: Vec<Sample> = Vec::new();
    let mut sets = Vec::new();
    for (file_index, path) in args.queries.iter().enumerate() {
        let q =
            Side::load(path, &builder).with_context(|| format!("queries {}", path.display()))?;
        for (shape_index, (shape, side)) in
            [("frames", q.clone()), ("frame 1", q.frame(0, &builder)?)]
                .into_iter()
                .enumerate()
        {
            let truth = GroundTruth::new(&db.locations(), &side.locations(), radius_m);
            let embeddings = embed_all(&gat, &side.graphs, &features)?;
            let seed = args.seed + 100 * file_index as u64 + shape_index as u64;
            let absent = absent_queries(side.graphs.len(), args.absent_share, seed);
            let got = collect_samples(
                serving,
                &side,
                &embeddings,
                &truth,
                &strategy,
                args.k,
                config.search.mode,
                &absent,
            )?;
            eprintln!(
                "{} ({shape}): {} queries, {} absent, {} right",
                path.display(),
                got.len(),
                got.iter().filter(|s| s.absent).count(),
                got.iter().filter(|s| s.correct).count()
            );
            sets.push(json!({ "queries": path.display().to_string(), "shape": shape, "samples": got.len() }));
            if let Some(dump) = &args.dump {
                use std::io::Write as _;
                let mut file = std::fs::OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(dump)
                    .with_context(|| format!("open {}", dump.display()))?;
                for (i, s) in got.iter().enumerate() {
                    writeln!(
                        file,
                        "{}",
                        json!({ "shape": shape, "file": file_index, "frames": side.frame_graphs[i].len(), "query_nodes": side.graphs[i].nodes.len(), "features": s.features.to_vec(), "score": s.score, "margin": s.margin, "correct": s.correct, "absent": s.absent, "hits": s.hits, "hits_correct": s.hits_correct })
                    )?;
                }
            }
            samples.extend(got);
        }
    }
    let x: Vec<Vec<f64>> = samples.iter().map(|s| s.features.to_vec()).collect();
    let y: Vec<bool> = samples.iter().map(|s| s.correct).collect();
    let model = fit_logistic(&FEATURES, &x, &y, args.l2);
    let (cx, cy) = candidate_samples(&samples, radius_m);
    let candidate = fit_logistic(&CANDIDATE_FEATURES, &cx, &cy, args.l2);
    let column =
        |f: fn(&Sample) -> f64| -> Vec<Vec<f64>> { samples.iter().map(|s| vec![f(s)]).collect() };
    let confidence = ConfidenceModel {
        format: FORMAT,
        radius_m,
        model,
        candidate,
        baseline_score: fit_logistic(&["score"], &column(|s| s.score), &y, 0.0),
        baseline_margin: fit_logistic(&["margin"], &column(|s| s.margin), &y, 0.0),
        trained_on: json!({
            "database": args.database.display().to_string(),
            "sets": sets,
            "absent_share": args.absent_share,
            "seed": args.seed,
            "l2": args.l2,
            "k": args.k,
            "ranking": config.search.rerank.ranking.as_str(),
        }),
    };
    confidence
        .validate()
        .map_err(|e| anyhow::anyhow!("fitted model: {e}"))?;
    std::fs::create_dir_all(&args.out)?;
    let path = args.out.join("confidence.json");
    std::fs::write(&path, serde_json::to_string_pretty(&confidence)? + "\n")
        .with_context(|| format!("write {}", path.display()))?;
    eprintln!("wrote {}", path.display());
    println!("On the calibration split itself (not a held-out figure):\n");
    println!(
        "{}",
        markdown(&report(&confidence, &samples, args.absent_share))
    );
    Ok(())
}
