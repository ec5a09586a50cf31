//! `t2g train-ranker`: the learned re-ranker's weights from a training split, the L2
//! strength chosen on a selection split (see [`crate::train::ranker`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;
use serde_json::json;

use crate::config::Config;
use crate::encode::gat::{EncoderFeatures, GatEncoder};
use crate::encode::{CachedEncoder, OnnxPhraseEncoder};
use crate::eval::dataset::Side;
use crate::eval::recall::GroundTruth;
use crate::eval::served::build_engine;
use crate::place::PlaceBuilder;
use crate::search::rerank::{FEATURES, FORMAT, RankerModel, Shape};
use crate::train::embed_all;
use crate::train::ranker::{
    Candidates, FitOptions, SelectionRow, collect, fit, normalised, rerank_recall,
};

#[derive(Debug, Args)]
pub struct TrainRankerArgs {
    /// Training database traversal JSONL.
    #[arg(long)]
    database: PathBuf,
    /// Training queries (repeat for several conditions, e.g. same-time and changed).
    #[arg(long, required = true)]
    queries: Vec<PathBuf>,
    /// Selection database (the L2 strength is chosen on it; keep it apart from the data
    /// figures are reported on).
    #[arg(long)]
    select_database: PathBuf,
    #[arg(long, required = true)]
    select_queries: Vec<PathBuf>,
    /// Localisation radius (m, inclusive) of the positives.
    #[arg(long, default_value_t = 25.0)]
    radius_m: f64,
    /// First-stage candidates per query.
    #[arg(long, default_value_t = 100)]
    candidates: usize,
    /// L2 strengths tried.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "0.00001,0.0001,0.001,0.01"
    )]
    l2: Vec<f64>,
    /// GAT checkpoint directory.
    #[arg(long, default_value = "models/gat")]
    model: PathBuf,
    /// Phrase-encoder model directory.
    #[arg(long, default_value = crate::encode::DEFAULT_MODELS_DIR)]
    encoder_dir: PathBuf,
    /// Output directory: ranker.json (the model) and selection.json (the selection table).
    #[arg(long, default_value = "models/ranker")]
    out: PathBuf,
    /// Also fit without each feature in turn (at the chosen L2) and report the selection
    /// split's recall: which evidence earns its place.
    #[arg(long)]
    ablate: bool,
}

/// A split's query sets, each in every shape.
struct Split {
    /// (name, shape set) → candidates.
    sets: Vec<(String, Vec<Candidates>)>,
    evaluated: BTreeMap<String, usize>,
}

/// The query shapes trained and measured: all frames; each frame alone; all frames as one
/// text; a short text.
fn shapes(queries: &Side, builder: &PlaceBuilder) -> anyhow::Result<Vec<(String, Side)>> {
    let views = queries
        .records
        .iter()
        .map(|r| r.frames.len())
        .max()
        .unwrap_or(1);
    let mut out = vec![("frames".to_owned(), queries.clone())];
    for i in 0..views.min(4) {
        out.push((format!("frame {}", i + 1), queries.frame(i, builder)?));
    }
    out.push(("as text".to_owned(), queries.joined_text(builder)?));
    out.push(("short text".to_owned(), queries.short_text(builder)?));
    Ok(out)
}

#[allow(clippy::too_many_arguments)]
fn split(
    config: &Config,
    builder: &PlaceBuilder,
    model: &GatEncoder,
    features: &EncoderFeatures<CachedEncoder<OnnxPhraseEncoder>>,
    database: &Path,
    queries: &[PathBuf],
    radius_m: f64,
    candidates: usize,
) -> anyhow::Result<Split> {
    let db = Side::load(database, builder)
        .with_context(|| format!("database {}", database.display()))?;
    let engine = build_engine(config, &db, &embed_all(model, &db.graphs, features)?)?;
    let mut sets = Vec::new();
    let mut evaluated = BTreeMap::new();
    for path in queries {
        let q = Side::load(path, builder).with_context(|| format!("queries {}", path.display()))?;
        let stem = path.file_stem().map_or_else(
            || path.display().to_string(),
            |s| s.to_string_lossy().into_owned(),
        );
        for (shape, side) in shapes(&q, builder)? {
            let truth = GroundTruth::new(&db.locations(), &side.locations(), radius_m);
            let name = format!("{stem}, {shape}");
            evaluated.insert(
                name.clone(),
                truth.positives.iter().filter(|p| !p.is_empty()).count(),
            );
            let embeddings = embed_all(model, &side.graphs, features)?;
            let c = collect(&engine, config, &side, &embeddings, &truth, candidates)?;
            let reached = c.iter().filter(|c| c.has_positive()).count();
            eprintln!(
                "{name}: {} queries, a positive among the candidates for {:.1}% of those with one",
                c.len(),
                100.0 * reached as f64 / evaluated[&name].max(1) as f64
            );
            sets.push((name, c));
        }
    }
    Ok(Split { sets, evaluated })
}

fn of_shape(split: &Split, shape: Shape) -> Vec<&Candidates> {
    split
        .sets
        .iter()
        .flat_map(|(_, c)| c.iter())
        .filter(|c| c.shape == shape)
        .collect()
}

/// Mean over the selection split's query sets of `shape` of Recall@1 and @5 with `w`.
fn mean_selection_recall(select: &Split, shape: Shape, w: &[f64]) -> (f64, f64) {
    let (mut r1, mut r5, mut n) = (0.0f64, 0.0f64, 0.0f64);
    for (name, c) in &select.sets {
        let of: Vec<&Candidates> = c.iter().filter(|c| c.shape == shape).collect();
        if of.is_empty() {
            continue;
        }
        let r = rerank_recall(&of, w, &[1, 5], select.evaluated[name]);
        r1 += r[&1];
        r5 += r[&5];
        n += 1.0;
    }
    (r1 / n.max(1.0), r5 / n.max(1.0))
}

fn file_entry(path: &Path) -> anyhow::Result<serde_json::Value> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(json!({
        "path": path.display().to_string(),
        "sha256": crate::encode::gat::pairs::data_hash(&bytes),
        "lines": bytes.iter().filter(|&&b| b == b'\n').count(),
    }))
}

pub fn run_train_ranker(args: TrainRankerArgs, config: &Config) -> anyhow::Result<()> {
    anyhow::ensure!(args.candidates > 0, "--candidates must be positive");
    anyhow::ensure!(
        !args.l2.is_empty() && args.l2.iter().all(|l| l.is_finite() && *l >= 0.0),
        "--l2 needs non-negative strengths"
    );
    let builder = PlaceBuilder::from_config(&config.graph)?;
    let encoder = OnnxPhraseEncoder::load(&args.encoder_dir, None, 2)?;
    let features = EncoderFeatures(CachedEncoder::new(encoder, 1_000_000));
    let model = GatEncoder::load_for(&args.model, &features)
        .with_context(|| format!("GAT checkpoint {}", args.model.display()))?;
    let radius = config.search.rerank.neighbour_radius_m;
    let train = split(
        config,
        &builder,
        &model,
        &features,
        &args.database,
        &args.queries,
        args.radius_m,
        args.candidates,
    )?;
    let select = split(
        config,
        &builder,
        &model,
        &features,
        &args.select_database,
        &args.select_queries,
        args.radius_m,
        args.candidates,
    )?;

    let mut chosen = BTreeMap::new();
    let mut table: BTreeMap<&str, Vec<SelectionRow>> = BTreeMap::new();
    for shape in [Shape::Views, Shape::Single] {
        let data = of_shape(&train, shape);
        let mut best: Option<(f64, f64, f64, [f64; FEATURES.len()])> = None;
        for &l2 in &args.l2 {
            let (w, loss) = fit(
                &data,
                FitOptions {
                    l2,
                    ..FitOptions::default()
                },
            );
            let mut recall = BTreeMap::new();
            let (mut r1, mut r5, mut n) = (0.0f64, 0.0f64, 0.0f64);
            for (name, c) in &select.sets {
                let of: Vec<&Candidates> = c.iter().filter(|c| c.shape == shape).collect();
                if of.is_empty() {
                    continue;
                }
                let r = rerank_recall(&of, &w, &[1, 5, 10], select.evaluated[name]);
                r1 += r[&1];
                r5 += r[&5];
                n += 1.0;
                recall.insert(name.clone(), r);
            }
            let (r1, r5) = (r1 / n.max(1.0), r5 / n.max(1.0));
            eprintln!(
                "{} l2={l2}: train loss {loss:.4}, selection mean R@1 {r1:.2} R@5 {r5:.2}",
                shape.as_str()
            );
            table.entry(shape.as_str()).or_default().push(SelectionRow {
                l2,
                train_loss: loss,
                recall,
            });
            if best.is_none_or(|(b1, b5, _, _)| (r1, r5) > (b1, b5)) {
                best = Some((r1, r5, l2, w));
            }
        }
        let (r1, r5, l2, w) = best.context("no L2 strength was tried")?;
        chosen.insert(shape, (normalised(&w), l2, r1, r5));
    }
    let mut ablations = BTreeMap::new();
    if args.ablate {
        for shape in [Shape::Views, Shape::Single] {
            let data = of_shape(&train, shape);
            let l2 = chosen[&shape].1;
            for (j, feature) in FEATURES.iter().enumerate() {
                let mut without = [false; FEATURES.len()];
                without[j] = true;
                let (w, _) = fit(
                    &data,
                    FitOptions {
                        l2,
                        without,
                        ..FitOptions::default()
                    },
                );
                let (r1, r5) = mean_selection_recall(&select, shape, &w);
                eprintln!(
                    "{} without {feature}: selection mean R@1 {r1:.2} R@5 {r5:.2} (with: {:.2} / {:.2})",
                    shape.as_str(),
                    chosen[&shape].2,
                    chosen[&shape].3
                );
                ablations.insert(
                    format!("{} without {feature}", shape.as_str()),
                    json!({"r1": r1, "r5": r5}),
                );
            }
        }
    }
    let (views, views_l2, ..) = chosen[&Shape::Views].clone();
    let (single, single_l2, ..) = chosen[&Shape::Single].clone();
    let training = json!({
        "trainer": "t2g train-ranker",
        "version": env!("CARGO_PKG_VERSION"),
        "objective": "listwise softmax over the first stage's candidates, full-batch Adam from zero, L2",
        "radius_m": args.radius_m,
        "database": file_entry(&args.database)?,
        "queries": args.queries.iter().map(|p| file_entry(p)).collect::<anyhow::Result<Vec<_>>>()?,
        "select_database": file_entry(&args.select_database)?,
        "select_queries": args.select_queries.iter().map(|p| file_entry(p)).collect::<anyhow::Result<Vec<_>>>()?,
        "gat": file_entry(&args.model.join("model.safetensors"))?,
        "l2": {"views": views_l2, "single": single_l2},
        "selection_mean_recall": {
            "views": {"r1": chosen[&Shape::Views].2, "r5": chosen[&Shape::Views].3},
            "single": {"r1": chosen[&Shape::Single].2, "r5": chosen[&Shape::Single].3},
        },
        "ablations": ablations,
        "training_queries": {
            "views": of_shape(&train, Shape::Views).len(),
            "single": of_shape(&train, Shape::Single).len(),
        },
    });
    let ranker = RankerModel {
        format: FORMAT,
        features: FEATURES.iter().map(|s| s.to_string()).collect(),
        views,
        single,
        candidates: args.candidates,
        neighbour_radius_m: radius,
        training,
    };
    ranker.validate().map_err(anyhow::Error::msg)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let path = args.out.join("ranker.json");
    ranker
        .save(&path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    let selection = args.out.join("selection.json");
    std::fs::write(&selection, serde_json::to_string_pretty(&table)? + "\n")
        .with_context(|| format!("cannot write {}", selection.display()))?;
    for (name, w) in [("views", &ranker.views), ("single", &ranker.single)] {
        let parts: Vec<String> = FEATURES
            .iter()
            .zip(&w.weights)
            .map(|(f, x)| format!("{f} {x:.3}"))
            .collect();
        println!("{name} (scale {:.2}): {}", w.scale, parts.join(", "));
    }
    println!("wrote {} and {}", path.display(), selection.display());
    Ok(())
}
