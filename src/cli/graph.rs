//! `t2g graph parse|merge|stats|kernel`: the symbolic pipeline over stdin/stdout.

use std::io::{BufRead, Read, Write};

use anyhow::{Context, bail};
use clap::Subcommand;
use serde::{Deserialize, Serialize};

use crate::config::Config;
use crate::graph::normalize::FALLBACK_RELATION;
use crate::graph::stats::stats;
use crate::graph::{SceneGraph, validate};
use crate::kernel::sp_kernel;
use crate::place::{PlaceBuilder, frames_from_json};

/// Largest stdin document accepted by parse/merge/stats (the kernel streams line by line).
const MAX_STDIN_BYTES: u64 = 64 * 1024 * 1024;

#[derive(Debug, Subcommand)]
pub enum GraphCommand {
    /// Description text on stdin → scene graph JSON on stdout.
    Parse,
    /// Frames on stdin (a JSON array of frame graphs, or {"frames":[{"description":..}|{"graph":..}]})
    /// → merged place graph JSON on stdout.
    Merge,
    /// Scene graph JSON on stdin → statistics JSON on stdout.
    Stats,
    /// How much of each description of a traversal JSONL reaches its graph: the share of
    /// static content words kept, and the losses by kind (JSON on stdout).
    Coverage {
        /// Traversal JSONL (one place per line, frames with descriptions).
        file: std::path::PathBuf,
        /// Also list this many descriptions that lost words, with the words.
        #[arg(long, default_value_t = 0)]
        examples: usize,
    },
    /// JSONL on stdin, each line {"a": graph, "b": graph} → one line {"sp": kernel} per pair.
    Kernel {
        /// Compare path lengths only, ignoring node labels.
        #[arg(long)]
        unlabelled: bool,
    },
}

pub fn run(command: GraphCommand, config: &Config) -> anyhow::Result<()> {
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    match command {
        GraphCommand::Parse => {
            let builder = PlaceBuilder::from_config(&config.graph)?;
            let text = read_stdin()?;
            let graph = builder.parse_description(0, &text).map_err(strip_frame)?;
            write_json(&mut out, &graph)?;
        }
        GraphCommand::Merge => {
            let builder = PlaceBuilder::from_config(&config.graph)?;
            let value: serde_json::Value =
                serde_json::from_str(&read_stdin()?).context("stdin is not valid JSON")?;
            let frames = frames_from_json(value)?;
            write_json(&mut out, &builder.build(&frames)?)?;
        }
        GraphCommand::Stats => {
            let graph: SceneGraph =
                serde_json::from_str(&read_stdin()?).context("stdin is not a scene graph")?;
            validate(&graph, &config.graph.limits)?;
            write_json(&mut out, &stats(&graph))?;
        }
        GraphCommand::Coverage { file, examples } => {
            let builder = PlaceBuilder::from_config(&config.graph)?;
            let records = crate::traversal::read_file(&file)
                .with_context(|| format!("cannot read {}", file.display()))?;
            let report = crate::eval::coverage::measure(
                &builder,
                &config.graph.coverage,
                &records,
                examples,
            )?;
            write_json(&mut out, &report)?;
        }
        GraphCommand::Kernel { unlabelled } => {
            let labelled = config.kernel.labelled && !unlabelled;
            kernel_lines(std::io::stdin().lock(), &mut out, labelled, config)?;
        }
    }
    out.flush()?;
    Ok(())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct KernelPair {
    a: SceneGraph,
    b: SceneGraph,
}

#[derive(Serialize)]
struct KernelValue {
    sp: f64,
}

fn kernel_lines(
    input: impl BufRead,
    out: &mut impl Write,
    labelled: bool,
    config: &Config,
) -> anyhow::Result<()> {
    for (i, line) in input.lines().enumerate() {
        let line_no = i + 1;
        let line = line.with_context(|| format!("line {line_no}: cannot read stdin"))?;
        if line.trim().is_empty() {
            continue;
        }
        let mut pair: KernelPair = serde_json::from_str(&line)
            .with_context(|| format!("line {line_no}: expected {{\"a\": graph, \"b\": graph}}"))?;
        for (name, g) in [("a", &mut pair.a), ("b", &mut pair.b)] {
            // A self-loop adds no shortest path: the kernel is defined with or without it,
            // so arbitrary graphs are compared as given rather than refused.
            // Likewise the kernel ignores relations, so an edge may omit its relation.
            g.edges.retain(|e| e.source != e.target);
            for e in g.edges.iter_mut().filter(|e| e.relation.trim().is_empty()) {
                e.relation = FALLBACK_RELATION.to_string();
            }
            validate(g, &config.graph.limits)
                .with_context(|| format!("line {line_no}: graph {name}"))?;
        }
        let value = KernelValue {
            sp: sp_kernel(&pair.a, &pair.b, labelled),
        };
        serde_json::to_writer(&mut *out, &value)?;
        out.write_all(b"\n")?;
    }
    Ok(())
}

fn read_stdin() -> anyhow::Result<String> {
    let mut text = String::new();
    let read = std::io::stdin()
        .lock()
        .take(MAX_STDIN_BYTES + 1)
        .read_to_string(&mut text)
        .context("stdin is not valid UTF-8 text")?;
    if read as u64 > MAX_STDIN_BYTES {
        bail!("stdin is larger than {MAX_STDIN_BYTES} bytes");
    }
    Ok(text)
}

/// `parse` reads a single description: "frame 0:" would only confuse.
fn strip_frame(e: crate::place::PlaceError) -> anyhow::Error {
    match e {
        crate::place::PlaceError::TextTooLong { actual, limit, .. } => anyhow::anyhow!(
            "description is {actual} bytes, more than graph.max_text_bytes = {limit}"
        ),
        other => other.into(),
    }
}

fn write_json(out: &mut impl Write, value: &impl Serialize) -> anyhow::Result<()> {
    serde_json::to_writer_pretty(&mut *out, value)?;
    out.write_all(b"\n")?;
    Ok(())
}
