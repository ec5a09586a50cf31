//! `t2g train`: train the GAT place encoder (see [`crate::train`]).

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::config::Config;
use crate::encode::gat::pairs::PairOptions;
use crate::encode::gat::{EncoderFeatures, GatConfig};
use crate::encode::{CachedEncoder, OnnxPhraseEncoder};
use crate::place::PlaceBuilder;
use crate::train::{TrainOptions, run};

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Training traversal JSONL.
    #[arg(long)]
    train: PathBuf,
    /// Validation database JSONL (with --val-queries: Recall@K each epoch, early stopping).
    #[arg(long, requires = "val_queries")]
    val_database: Option<PathBuf>,
    #[arg(long, requires = "val_database")]
    val_queries: Option<PathBuf>,
    /// Localisation radius of the validation positives, metres.
    #[arg(long, default_value_t = 25.0)]
    val_radius_m: f64,
    /// Checkpoint directory (model.safetensors + config.json; the best epoch is kept).
    #[arg(long, default_value = "models/gat")]
    out: PathBuf,
    /// Continue from this checkpoint (weights and epoch count; optimiser state restarts).
    #[arg(long)]
    resume: Option<PathBuf>,
    #[arg(long, default_value_t = 30)]
    epochs: usize,
    /// Anchor–positive pairs per batch (2B embeddings).
    #[arg(long, default_value_t = 128)]
    batch_size: usize,
    #[arg(long, default_value_t = 1e-4)]
    lr: f64,
    #[arg(long, default_value_t = 1e-5)]
    weight_decay: f64,
    /// InfoNCE temperature τ.
    #[arg(long, default_value_t = 0.07)]
    temperature: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Places within this distance (m) are positives of each other.
    #[arg(long, default_value_t = 15.0)]
    max_distance_m: f64,
    /// Frame-subset augmentation pairs per place (0: none).
    #[arg(long, default_value_t = 1)]
    splits_per_place: usize,
    /// Validate every N epochs.
    #[arg(long, default_value_t = 1)]
    val_every: usize,
    /// Early stop after N validations without R@5 gain.
    #[arg(long, default_value_t = 5)]
    patience: usize,
    /// Wall-time budget in minutes (the best checkpoint so far is kept).
    #[arg(long)]
    max_minutes: Option<f64>,
    /// GAT layers (1–3).
    #[arg(long, default_value_t = 2)]
    layers: usize,
    #[arg(long, default_value_t = 4)]
    heads: usize,
    /// Hidden units per head.
    #[arg(long, default_value_t = 256)]
    hidden: usize,
    /// Phrase-encoder model directory (scripts/setup-models.sh).
    #[arg(long, default_value = crate::encode::DEFAULT_MODELS_DIR)]
    encoder_dir: PathBuf,
    /// ONNX Runtime intra-op threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Write the training report (per-epoch loss and recall) as JSON here.
    #[arg(long)]
    report: Option<PathBuf>,
}

pub fn run_train(args: TrainArgs, config: &Config) -> anyhow::Result<()> {
    let builder = PlaceBuilder::from_config(&config.graph)?;
    let encoder = OnnxPhraseEncoder::load(&args.encoder_dir, None, args.threads)?;
    let features = EncoderFeatures(CachedEncoder::new(encoder, 1_000_000));
    let model = GatConfig {
        layers: args.layers,
        heads: args.heads,
        hidden: args.hidden,
        ..GatConfig::default()
    };
    let options = TrainOptions {
        train: args.train,
        val_database: args.val_database,
        val_queries: args.val_queries,
        val_radius_m: args.val_radius_m,
        out: args.out,
        resume: args.resume,
        epochs: args.epochs,
        batch_size: args.batch_size,
        lr: args.lr,
        weight_decay: args.weight_decay,
        temperature: args.temperature,
        seed: args.seed,
        pairs: PairOptions {
            max_distance_m: args.max_distance_m,
            splits_per_place: args.splits_per_place,
        },
        val_every: args.val_every,
        patience: args.patience,
        max_minutes: args.max_minutes,
        model,
    };
    let report = run(&options, &builder, &features)?;
    let json = serde_json::to_string_pretty(&report)?;
    if let Some(path) = &args.report {
        std::fs::write(path, &json).with_context(|| format!("cannot write {}", path.display()))?;
    }
    println!("{json}");
    Ok(())
}
