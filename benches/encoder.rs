//! Phrase encoding, batch of 32 short scene-graph phrases, on 1 and 2 ONNX Runtime threads.
//! Criterion's throughput line gives phrases/s; time per phrase = batch time / 32.
//!
//! Needs `scripts/setup-models.sh`. Also measures `model-fp32.onnx` when it is there
//! (`scripts/setup-models.sh --fp32`) and, with `T2G_BENCH_ALL=1`, the int8 model with thread
//! spinning on and with graph optimisation off (weights dequantised on every call).

use std::path::Path;
use std::time::{Duration, Instant};

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use t2g::encode::{OnnxOptions, OnnxPhraseEncoder, PhraseEncoder};

const PHRASES: [&str; 32] = [
    "red brick building",
    "left of",
    "tall palm tree",
    "white metal street light",
    "across from",
    "green wooden bench",
    "next to",
    "small glass bus stop",
    "yellow fire hydrant",
    "behind",
    "stone church with a clock tower",
    "in front of",
    "blue awning",
    "right of",
    "red metal mailbox",
    "on top of",
    "parking garage entrance",
    "near",
    "black iron fence",
    "above",
    "gray concrete bridge",
    "below",
    "stop sign",
    "between",
    "orange traffic cone",
    "attached to",
    "wooden telephone pole",
    "along",
    "white picket fence",
    "beside",
    "large billboard with text",
    "far from",
];

fn encoder(c: &mut Criterion) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/encoder");
    assert!(
        dir.join("manifest.json").is_file(),
        "the encoder benchmark needs {}: run scripts/setup-models.sh first",
        dir.display()
    );
    // (name, model file, graph optimisation, thread spinning)
    let mut variants = vec![("int8", "model.onnx", true, false)];
    if dir.join("model-fp32.onnx").is_file() {
        variants.push(("fp32", "model-fp32.onnx", true, false));
    }
    if std::env::var_os("T2G_BENCH_ALL").is_some() {
        variants.push(("int8-spin", "model.onnx", true, true));
        variants.push(("int8-unoptimized", "model.onnx", false, false));
    }
    let mut group = c.benchmark_group("encode_batch32");
    group
        .throughput(Throughput::Elements(PHRASES.len() as u64))
        .sample_size(20)
        .measurement_time(Duration::from_secs(8));
    for (name, model, optimize, spin) in variants {
        for threads in [1, 2] {
            let opts = OnnxOptions {
                threads,
                model_file: Some(model.to_owned()),
                optimize,
                spin,
                ..OnnxOptions::default()
            };
            let e = OnnxPhraseEncoder::load_with(&dir, &opts).expect("load encoder");
            let id = format!("{name}/threads={threads}");
            group.bench_function(&id, |b| b.iter(|| e.encode(&PHRASES).expect("encode")));
            if bench_mode() {
                cpu_time_per_phrase(&id, &e);
            }
        }
    }
    group.finish();
}

/// True under `cargo bench` (criterion's `--bench`), false in `cargo test`'s smoke run.
fn bench_mode() -> bool {
    std::env::args().any(|a| a == "--bench")
}

/// Process CPU time (user + system) from /proc/self/stat, in seconds (Linux).
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = &stat[stat.rfind(')')? + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0) // USER_HZ
}

/// Over 60 batches: median and minimum wall time per phrase, and CPU time per phrase. On a
/// machine shared with other work the minimum approaches the uncontended speed and the CPU
/// time shows the work done; the median includes waiting for a core.
fn cpu_time_per_phrase(id: &str, e: &OnnxPhraseEncoder) {
    let n = 60;
    let Some(c0) = cpu_seconds() else {
        return;
    };
    let mut walls: Vec<f64> = (0..n)
        .map(|_| {
            let t = Instant::now();
            e.encode(&PHRASES).expect("encode");
            t.elapsed().as_secs_f64()
        })
        .collect();
    let cpu = cpu_seconds().unwrap_or(c0) - c0;
    walls.sort_by(f64::total_cmp);
    let per = PHRASES.len() as f64;
    println!(
        "{id}: per phrase (batch of 32): median {:.3} ms, min {:.3} ms wall; {:.3} ms CPU (all threads)",
        walls[n / 2] * 1e3 / per,
        walls[0] * 1e3 / per,
        cpu * 1e3 / (per * n as f64)
    );
}

criterion_group!(benches, encoder);
criterion_main!(benches);
