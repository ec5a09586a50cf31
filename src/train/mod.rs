//! `t2g train`: contrastive training of the GAT place encoder on traversal JSONL.
//!
//! Pairs are neighbouring places (≤ `max_distance_m`) and disjoint frame subsets of one place;
//! InfoNCE with in-batch negatives (no place twice in a batch); AdamW with cosine annealing;
//! validation Recall@K on a held-out database/query split, early stopping on R@5, and the best
//! checkpoint kept.

mod batches;
pub mod confidence;
mod corpus;
pub mod ranker;
mod validation;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use crate::encode::gat::pairs::{PairOptions, build_pairs, data_hash};
use crate::encode::gat::{
    GatConfig, GatEncoder, PhraseFeatures, TrainConfig, Trainer, TrainingMeta,
};
use crate::eval::recall::GroundTruth;
use crate::graph::SceneGraph;
use crate::place::PlaceBuilder;
use crate::traversal::{PlaceRecord, read_file};

pub use batches::epoch_batches;
pub use corpus::{Corpus, phrases};
pub use validation::{ValidationSplit, embed_all, recall};

#[derive(Debug, Clone)]
pub struct TrainOptions {
    pub train: PathBuf,
    pub val_database: Option<PathBuf>,
    pub val_queries: Option<PathBuf>,
    pub val_radius_m: f64,
    pub out: PathBuf,
    pub resume: Option<PathBuf>,
    pub epochs: usize,
    pub batch_size: usize,
    pub lr: f64,
    pub weight_decay: f64,
    pub temperature: f64,
    pub seed: u64,
    pub pairs: PairOptions,
    pub val_every: usize,
    /// Stop after this many validations without an R@5 improvement.
    pub patience: usize,
    /// Stop (keeping the best checkpoint) once this much wall time has passed.
    pub max_minutes: Option<f64>,
    pub model: GatConfig,
}

#[derive(Debug, Clone, Serialize)]
pub struct EpochLog {
    pub epoch: usize,
    pub steps: usize,
    pub loss: f64,
    pub seconds: f64,
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub recall: BTreeMap<usize, f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct TrainReport {
    pub places: usize,
    pub pairs: usize,
    pub phrases: usize,
    pub parameters: usize,
    pub data_hash: String,
    pub best_epoch: usize,
    pub best_recall: BTreeMap<usize, f64>,
    pub untrained_recall: BTreeMap<usize, f64>,
    pub seconds: f64,
    pub epochs: Vec<EpochLog>,
}

fn load_split(
    options: &TrainOptions,
    builder: &PlaceBuilder,
) -> anyhow::Result<Option<ValidationSplit>> {
    let (Some(db), Some(q)) = (&options.val_database, &options.val_queries) else {
        return Ok(None);
    };
    let build = |path: &PathBuf| -> anyhow::Result<(Vec<PlaceRecord>, Vec<SceneGraph>)> {
        let records = read_file(path)?;
        let graphs = records
            .iter()
            .map(|r| builder.build(&r.frames))
            .collect::<Result<Vec<_>, _>>()
            .with_context(|| format!("building place graphs of {}", path.display()))?;
        Ok((records, graphs))
    };
    let (db_records, database) = build(db)?;
    let (q_records, queries) = build(q)?;
    let locations = |r: &[PlaceRecord]| r.iter().map(|p| p.location).collect::<Vec<_>>();
    let truth = GroundTruth::new(
        &locations(&db_records),
        &locations(&q_records),
        options.val_radius_m,
    );
    Ok(Some(ValidationSplit {
        database,
        queries,
        truth,
    }))
}

fn bar(len: u64, template: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    if let Ok(style) = ProgressStyle::with_template(template) {
        bar.set_style(style);
    }
    bar
}

/// Encode every phrase once up front, in batches, so training steps only look vectors up.
fn warm_up(features: &dyn PhraseFeatures, phrases: &[String]) -> anyhow::Result<()> {
    let progress = bar(
        phrases.len() as u64,
        "encoding phrases {bar:40} {pos}/{len} [{elapsed_precise} < {eta_precise}]",
    );
    for chunk in phrases.chunks(256) {
        let refs: Vec<&str> = chunk.iter().map(String::as_str).collect();
        features.features(&refs)?;
        progress.inc(chunk.len() as u64);
    }
    progress.finish_and_clear();
    Ok(())
}

pub fn run(
    options: &TrainOptions,
    builder: &PlaceBuilder,
    features: &dyn PhraseFeatures,
) -> anyhow::Result<TrainReport> {
    let started = Instant::now();
    if options.batch_size < 2 {
        bail!("--batch-size must be at least 2 (in-batch negatives)");
    }
    let bytes = std::fs::read(&options.train)
        .with_context(|| format!("cannot read {}", options.train.display()))?;
    let hash = data_hash(&bytes);
    let places = read_file(&options.train)?;
    let pairs = build_pairs(&places, &options.pairs);
    if pairs.len() < 2 {
        bail!(
            "{} yields {} training pairs; at least 2 are needed",
            options.train.display(),
            pairs.len()
        );
    }
    tracing::info!(
        places = places.len(),
        pairs = pairs.len(),
        "building training graphs"
    );
    let corpus = Corpus::build(&places, &pairs, builder)?;
    let split = load_split(options, builder)?;
    let mut all_phrases = phrases(corpus.graphs());
    if let Some(s) = &split {
        all_phrases.extend(phrases(s.database.iter().chain(&s.queries)));
        all_phrases.sort();
        all_phrases.dedup();
    }
    warm_up(features, &all_phrases)?;

    let model = match &options.resume {
        Some(dir) => GatEncoder::load_for(dir, features)
            .with_context(|| format!("cannot resume from {}", dir.display()))?,
        None => GatEncoder::new(options.model.clone(), features.id(), options.seed)?,
    };
    let start_epoch = model
        .training_meta()
        .and_then(|m| m.epochs)
        .filter(|_| options.resume.is_some())
        .unwrap_or(0);
    let untrained_recall = match &split {
        Some(s) if options.resume.is_none() => recall(&model, s, features)?,
        _ => BTreeMap::new(),
    };
    if !untrained_recall.is_empty() {
        tracing::info!(?untrained_recall, "untrained model");
        eprintln!("untrained: {}", fmt_recall(&untrained_recall));
    }

    let steps_per_epoch = epoch_batches(&pairs, options.batch_size, options.seed).len();
    let total_steps = steps_per_epoch * options.epochs;
    let mut trainer = Trainer::new(
        &model,
        TrainConfig {
            lr: options.lr,
            min_lr: 0.0,
            weight_decay: options.weight_decay,
            temperature: options.temperature,
            total_steps,
            seed: options.seed,
        },
    )?;
    let mut logs = Vec::new();
    let mut best: Option<(usize, BTreeMap<usize, f64>)> = None;
    let mut since_best = 0;
    let progress = bar(
        (total_steps.saturating_sub(start_epoch * steps_per_epoch)) as u64,
        "{bar:40} {pos}/{len} steps {msg} [{elapsed_precise} < {eta_precise}]",
    );
    'epochs: for epoch in start_epoch + 1..=options.epochs {
        let epoch_started = Instant::now();
        let batches = epoch_batches(
            &pairs,
            options.batch_size,
            options.seed.wrapping_add(epoch as u64),
        );
        let mut loss_sum = 0.0;
        let mut done_pairs = 0usize;
        for batch in &batches {
            let (anchors, positives): (Vec<SceneGraph>, Vec<SceneGraph>) = batch
                .iter()
                .filter_map(|&i| corpus.pair(&pairs[i]))
                .map(|(a, b)| (a.clone(), b.clone()))
                .unzip();
            let loss = trainer.train_pairs(&anchors, &positives, features)?;
            loss_sum += f64::from(loss);
            done_pairs += anchors.len();
            let pairs_per_s = done_pairs as f64 / epoch_started.elapsed().as_secs_f64().max(1e-9);
            progress.set_message(format!(
                "epoch {epoch} loss {loss:.4} ({pairs_per_s:.0} pairs/s)"
            ));
            progress.inc(1);
        }
        let mut log = EpochLog {
            epoch,
            steps: trainer.steps(),
            loss: loss_sum / batches.len().max(1) as f64,
            seconds: epoch_started.elapsed().as_secs_f64(),
            recall: BTreeMap::new(),
        };
        let out_of_time = options
            .max_minutes
            .is_some_and(|m| started.elapsed().as_secs_f64() > m * 60.0);
        let validate_now =
            epoch % options.val_every.max(1) == 0 || epoch == options.epochs || out_of_time;
        if let (Some(s), true) = (&split, validate_now) {
            log.recall = recall(&model, s, features)?;
            say(
                &progress,
                format!(
                    "epoch {epoch}: loss {:.4}, {}",
                    log.loss,
                    fmt_recall(&log.recall)
                ),
            );
            let r5 = log.recall.get(&5).copied().unwrap_or(0.0);
            let improved = best
                .as_ref()
                .is_none_or(|(_, b)| r5 > b.get(&5).copied().unwrap_or(0.0));
            if improved {
                best = Some((epoch, log.recall.clone()));
                since_best = 0;
                save(&model, options, &hash, epoch, trainer.steps(), &log.recall)?;
            } else {
                since_best += 1;
            }
        } else if split.is_none() {
            save(
                &model,
                options,
                &hash,
                epoch,
                trainer.steps(),
                &BTreeMap::new(),
            )?;
            best = Some((epoch, BTreeMap::new()));
        }
        logs.push(log);
        if since_best >= options.patience.max(1) {
            say(
                &progress,
                format!("early stop: no R@5 gain in {since_best} validations"),
            );
            break 'epochs;
        }
        if out_of_time {
            say(&progress, "time budget reached".to_string());
            break 'epochs;
        }
    }
    progress.finish_and_clear();
    let (best_epoch, best_recall) = best.unwrap_or((0, BTreeMap::new()));
    Ok(TrainReport {
        places: places.len(),
        pairs: pairs.len(),
        phrases: all_phrases.len(),
        parameters: model.parameter_count(),
        data_hash: hash,
        best_epoch,
        best_recall,
        untrained_recall,
        seconds: started.elapsed().as_secs_f64(),
        epochs: logs,
    })
}

fn save(
    model: &GatEncoder,
    options: &TrainOptions,
    hash: &str,
    epoch: usize,
    steps: usize,
    recall: &BTreeMap<usize, f64>,
) -> anyhow::Result<()> {
    let meta = TrainingMeta {
        data_hash: Some(hash.to_string()),
        seed: Some(options.seed),
        epochs: Some(epoch),
        steps: Some(steps),
        validation: recall
            .iter()
            .map(|(k, v)| (format!("recall@{k}"), *v))
            .collect(),
    };
    model
        .save_with_meta(&options.out, Some(&meta))
        .with_context(|| format!("cannot write the checkpoint to {}", options.out.display()))?;
    Ok(())
}

/// A line for the person watching: above the bar on a terminal, plain stderr otherwise (a hidden
/// bar drops its messages).
fn say(progress: &ProgressBar, line: String) {
    if progress.is_hidden() {
        eprintln!("{line}");
    } else {
        progress.println(line);
    }
}

fn fmt_recall(r: &BTreeMap<usize, f64>) -> String {
    r.iter()
        .map(|(k, v)| format!("R@{k} {v:.1}"))
        .collect::<Vec<_>>()
        .join(" ")
}
