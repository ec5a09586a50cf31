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
use crate::eval::served::{NodeVectors, build_engine};
use crate::place::PlaceBuilder;
use crate::search::rerank::{
    FEATURES, FORMAT, N_FEATURES, N_REFINED, NODE_FEATURES, RankerModel, Refine, Shape,
    ShapeWeights,
};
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
    /// Candidates the second stage re-scores with their node correspondences (0: none).
    #[arg(long, default_value_t = 10)]
    refine_depth: usize,
    /// Also write every query's candidates (features in `FEATURES` order, positives) of both
    /// splits to this JSONL file, one query per line: for analysing the evidence offline.
    #[arg(long)]
    dump_features: Option<PathBuf>,
}

/// A split's query sets, each in every shape.
struct Split<'a> {
    /// (name, shape set) → candidates.
    sets: Vec<(String, Vec<Candidates>)>,
    /// Per set, each query's node vectors (the second stage's evidence).
    query_nodes: Vec<Vec<Vec<Vec<f32>>>>,
    /// The database's node vectors.
    nodes: NodeVectors<'a>,
    evaluated: BTreeMap<String, usize>,
}

/// The query shapes trained and measured, as the service gets them: all frames (the `views`
/// weights); the first frame alone, a camera's (`frame`); all frames as one text and a short
/// text, an operator's (`single`). A later frame alone is none of these: the service takes
/// a single frame as the first of the capture order, and a text as having no position.
fn shapes(queries: &Side, builder: &PlaceBuilder) -> anyhow::Result<Vec<(String, Side)>> {
    let mut out = vec![
        ("frames".to_owned(), queries.clone()),
        ("frame 1".to_owned(), queries.frame(0, builder)?),
    ];
    out.push(("as text".to_owned(), queries.joined_text(builder)?));
    out.push(("short text".to_owned(), queries.short_text(builder)?));
    Ok(out)
}

#[allow(clippy::too_many_arguments)]
fn split<'a>(
    config: &Config,
    builder: &PlaceBuilder,
    model: &GatEncoder,
    features: &'a EncoderFeatures<CachedEncoder<OnnxPhraseEncoder>>,
    database: &Path,
    queries: &[PathBuf],
    radius_m: f64,
    candidates: usize,
) -> anyhow::Result<Split<'a>> {
    let db = Side::load(database, builder)
        .with_context(|| format!("database {}", database.display()))?;
    let engine = build_engine(config, &db, &embed_all(model, &db.graphs, features)?)?;
    let mut sets = Vec::new();
    let mut query_nodes = Vec::new();
    let nodes = NodeVectors::new(features, &db.graphs)?;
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
            query_nodes.push(
                side.graphs
                    .iter()
                    .map(|g| nodes.query(g))
                    .collect::<anyhow::Result<Vec<_>>>()?,
            );
            let reached = c.iter().filter(|c| c.has_positive()).count();
            eprintln!(
                "{name}: {} queries, a positive among the candidates for {:.1}% of those with one",
                c.len(),
                100.0 * reached as f64 / evaluated[&name].max(1) as f64
            );
            sets.push((name, c));
        }
    }
    Ok(Split {
        sets,
        query_nodes,
        nodes,
        evaluated,
    })
}

fn of_shape<'s>(split: &'s Split<'_>, shape: Shape) -> Vec<&'s Candidates> {
    split
        .sets
        .iter()
        .flat_map(|(_, c)| c.iter())
        .filter(|c| c.shape == shape)
        .collect()
}

/// Mean over the selection split's query sets of `shape` of Recall@1 and @5 with `w`.
fn mean_selection_recall(select: &Split, shape: Shape, w: &[f64]) -> (f64, f64) {
    let sets = select.sets.iter().map(|(name, c)| {
        let of: Vec<&Candidates> = c.iter().filter(|c| c.shape == shape).collect();
        (name.as_str(), of)
    });
    mean_recall(sets, &select.evaluated, w)
}

/// One JSON line per query: its split, set, shape, candidates' features and positives.
fn dump(path: &Path, splits: &[(&str, &Split)]) -> anyhow::Result<()> {
    use std::io::Write;
    let file =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut out = std::io::BufWriter::new(file);
    for (split, s) in splits {
        for (set, candidates) in &s.sets {
            for c in candidates {
                let line = json!({
                    "split": split,
                    "set": set,
                    "shape": c.shape.as_str(),
                    "features": c.features,
                    "positive": c.positive,
                });
                writeln!(out, "{line}")?;
            }
        }
    }
    out.flush()
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// Per query set of `split`, each query of `shape` with its best `depth` candidates by the
/// re-ranker weights `w` (ties in the first stage's order), their node correspondences after
/// their features: the second stage's data, as served.
fn refined(
    split: &Split,
    shape: Shape,
    w: &[f64],
    depth: usize,
) -> Vec<(String, Vec<Candidates<N_REFINED>>)> {
    let mut sets = Vec::new();
    for ((name, candidates), query_nodes) in split.sets.iter().zip(&split.query_nodes) {
        let mut out = Vec::new();
        for (c, q) in candidates.iter().zip(query_nodes) {
            if c.shape != shape {
                continue;
            }
            let mut order: Vec<(usize, f64)> = c
                .features
                .iter()
                .map(|x| x.iter().zip(w).map(|(a, b)| a * b).sum())
                .enumerate()
                .collect();
            order.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
            let mut r = Candidates::<N_REFINED> {
                shape,
                features: Vec::with_capacity(depth),
                positive: Vec::with_capacity(depth),
                ids: Vec::with_capacity(depth),
            };
            for (i, _) in order.into_iter().take(depth) {
                let e = split.nodes.evidence(q, c.ids[i]).unwrap_or_default();
                let mut x = [0.0; N_REFINED];
                x[..N_FEATURES].copy_from_slice(&c.features[i]);
                x[N_FEATURES..].copy_from_slice(&e.values());
                r.features.push(x);
                r.positive.push(c.positive[i]);
                r.ids.push(c.ids[i]);
            }
            out.push(r);
        }
        if !out.is_empty() {
            sets.push((name.clone(), out));
        }
    }
    sets
}

/// Mean over the (non-empty) query sets of Recall@1 and @5 with `w`.
fn mean_recall<'c, const N: usize>(
    sets: impl IntoIterator<Item = (&'c str, Vec<&'c Candidates<N>>)>,
    evaluated: &BTreeMap<String, usize>,
    w: &[f64],
) -> (f64, f64) {
    let (mut r1, mut r5, mut n) = (0.0f64, 0.0f64, 0.0f64);
    for (name, of) in sets {
        if of.is_empty() {
            continue;
        }
        let r = rerank_recall(&of, w, &[1, 5], evaluated[name]);
        r1 += r[&1];
        r5 += r[&5];
        n += 1.0;
    }
    (r1 / n.max(1.0), r5 / n.max(1.0))
}

/// `refined` sets as [`mean_recall`] takes them.
fn as_sets<const N: usize>(
    sets: &[(String, Vec<Candidates<N>>)],
) -> impl Iterator<Item = (&str, Vec<&Candidates<N>>)> {
    sets.iter()
        .map(|(name, c)| (name.as_str(), c.iter().collect()))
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

    if let Some(path) = &args.dump_features {
        dump(path, &[("train", &train), ("select", &select)])?;
    }
    let mut chosen = BTreeMap::new();
    let mut table: BTreeMap<&str, Vec<SelectionRow>> = BTreeMap::new();
    for shape in Shape::ALL {
        let data = of_shape(&train, shape);
        let mut best: Option<(f64, f64, f64, [f64; FEATURES.len()])> = None;
        for &l2 in &args.l2 {
            let (w, loss) = fit(&data, FitOptions::with_l2(l2));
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
        for shape in Shape::ALL {
            let data = of_shape(&train, shape);
            let l2 = chosen[&shape].1;
            for (j, feature) in FEATURES.iter().enumerate() {
                let mut without = vec![false; FEATURES.len()];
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
    // The second stage: each query's best `refine_depth` by the re-ranker just chosen, with
    // their node correspondences; its L2 strength chosen on the selection split as well, and
    // kept for a shape only when it beats the re-ranker alone there.
    let mut refine_weights = BTreeMap::new();
    let mut refine_table = BTreeMap::new();
    if args.refine_depth > 0 {
        for shape in Shape::ALL {
            let base = &chosen[&shape].0.weights;
            let train_sets = refined(&train, shape, base, args.refine_depth);
            let select_sets = refined(&select, shape, base, args.refine_depth);
            let data: Vec<&Candidates<N_REFINED>> =
                train_sets.iter().flat_map(|(_, c)| c.iter()).collect();
            let mut base_weights = base.clone();
            base_weights.extend([0.0; NODE_FEATURES.len()]);
            let (b1, b5) = mean_recall(as_sets(&select_sets), &select.evaluated, &base_weights);
            eprintln!(
                "{} second stage: the re-ranker alone, selection mean R@1 {b1:.2} R@5 {b5:.2}",
                shape.as_str()
            );
            let mut best: Option<(f64, f64, f64, [f64; N_REFINED])> = None;
            for &l2 in &args.l2 {
                let (w, loss) = fit(&data, FitOptions::with_l2(l2));
                let (r1, r5) = mean_recall(as_sets(&select_sets), &select.evaluated, &w);
                eprintln!(
                    "{} second stage l2={l2}: train loss {loss:.4}, selection mean R@1 {r1:.2} R@5 {r5:.2}",
                    shape.as_str()
                );
                refine_table.insert(
                    format!("{} l2={l2}", shape.as_str()),
                    json!({"train_loss": loss, "r1": r1, "r5": r5}),
                );
                if best.is_none_or(|(a1, a5, _, _)| (r1, r5) > (a1, a5)) {
                    best = Some((r1, r5, l2, w));
                }
            }
            let (r1, r5, l2, w) = best.context("no L2 strength was tried")?;
            refine_table.insert(
                format!("{} without the second stage", shape.as_str()),
                json!({"r1": b1, "r5": b5}),
            );
            let kept = (r1, r5) > (b1, b5);
            let weights = if kept {
                normalised(&w)
            } else {
                // Not better on the selection split: the re-ranker's own weights.
                ShapeWeights {
                    weights: base_weights,
                    scale: chosen[&shape].0.scale,
                }
            };
            refine_weights.insert(shape, (weights, l2, r1, r5, kept));
        }
    }
    let refine = (args.refine_depth > 0).then(|| Refine {
        depth: args.refine_depth,
        views: refine_weights[&Shape::Views].0.clone(),
        frame: Some(refine_weights[&Shape::Frame].0.clone()),
        single: refine_weights[&Shape::Single].0.clone(),
    });
    let per_shape = |value: &dyn Fn(Shape) -> serde_json::Value| {
        Shape::ALL
            .iter()
            .map(|&s| (s.as_str(), value(s)))
            .collect::<BTreeMap<_, _>>()
    };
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
        "l2": per_shape(&|s| json!(chosen[&s].1)),
        "selection_mean_recall": per_shape(&|s| json!({"r1": chosen[&s].2, "r5": chosen[&s].3})),
        "ablations": ablations,
        "refine": {
            "depth": args.refine_depth,
            "selection": refine_table,
            "kept": refine_weights.iter().map(|(s, r)| (s.as_str(), r.4)).collect::<BTreeMap<_, _>>(),
            "l2": refine_weights.iter().map(|(s, r)| (s.as_str(), r.1)).collect::<BTreeMap<_, _>>(),
        },
        "training_queries": per_shape(&|s| json!(of_shape(&train, s).len())),
    });
    let ranker = RankerModel {
        format: FORMAT,
        features: FEATURES.iter().map(|s| s.to_string()).collect(),
        views: chosen[&Shape::Views].0.clone(),
        frame: Some(chosen[&Shape::Frame].0.clone()),
        single: chosen[&Shape::Single].0.clone(),
        candidates: args.candidates,
        neighbour_radius_m: radius,
        training,
        refine,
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
    for shape in Shape::ALL {
        let (name, w) = (shape.as_str(), ranker.weights(shape));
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
