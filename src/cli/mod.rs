//! Command-line interface: `t2g <command>`; the binary only parses arguments and calls here.

mod eval;
mod graph;
mod serve;
mod train;
mod train_confidence;
mod train_ranker;

use std::path::PathBuf;

use clap::{Parser, Subcommand};

use crate::config::Config;

#[derive(Debug, Parser)]
#[command(
    name = "t2g",
    version,
    about = "Explainable visual place recognition over text scene graphs"
)]
pub struct Cli {
    /// Configuration file (default: config/default.toml when present).
    #[arg(long, global = true, env = "T2G_CONFIG")]
    pub config: Option<PathBuf>,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Scene-graph tools: parse descriptions, merge frames, statistics, kernel.
    #[command(subcommand)]
    Graph(graph::GraphCommand),
    /// Recall@K of every retrieval method on a database/query split.
    Eval(eval::EvalArgs),
    /// Train the GAT place encoder on a traversal (contrastive, InfoNCE).
    Train(train::TrainArgs),
    /// Train the learned re-ranker's weights on a split, choosing L2 on another.
    TrainRanker(train_ranker::TrainRankerArgs),
    /// Fit the calibrated confidence of the first candidate on a split, with a share of
    /// queries made "not in the map".
    TrainConfidence(train_confidence::TrainConfidenceArgs),
    /// Run the HTTP service.
    Serve(serve::ServeArgs),
    /// Print the OpenAPI document of the HTTP API.
    Openapi,
}

/// The trained models a command reads (`t2g eval`, `t2g train-confidence`).
#[derive(Debug, clap::Args)]
pub struct ModelPaths {
    /// GAT checkpoint directory.
    #[arg(long = "model", default_value = "models/gat")]
    pub gat: PathBuf,
    /// The learned re-ranker's model.
    #[arg(long, default_value = "models/ranker/ranker.json")]
    pub ranker: PathBuf,
    /// Phrase-encoder model directory.
    #[arg(long, default_value = crate::encode::DEFAULT_MODELS_DIR)]
    pub encoder_dir: PathBuf,
}

/// Run one command; the error is meant to be printed as a single line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    let config = Config::load(cli.config.as_deref())?;
    match cli.command {
        Command::Graph(command) => graph::run(command, &config),
        Command::Train(args) => train::run_train(args, &config),
        Command::TrainRanker(args) => train_ranker::run_train_ranker(args, &config),
        Command::TrainConfidence(args) => train_confidence::run_train_confidence(args, &config),
        Command::Eval(args) => eval::run_eval(args, &config),
        Command::Serve(args) => serve::run_serve(args, config),
        Command::Openapi => {
            print!("{}", crate::http::openapi::spec_json());
            Ok(())
        }
    }
}
