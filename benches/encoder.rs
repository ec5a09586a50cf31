//! Phrase encoding: time **per phrase** for 32 short scene-graph phrases on 2 ONNX Runtime
//! threads (2 cores), plus the same on 1 thread and, for the ratio, the previous default
//! session set-up (`SkipLayerNormFusion` on). The default is the served model
//! (`model-dq8.onnx`, int8 matmuls, one phrase per call); `reference/*` is `model.onnx`
//! (fp32 compute) in length-sorted batches, what was served before.
//!
//! `cargo bench --bench encoder`
//!
//! Criterion's `time` is per phrase: each iteration encodes the batch of 32 and counts a 32nd
//! of its wall time. Needs `scripts/setup-models.sh`. Also measures `model-fp32.onnx` when it
//! is there (`scripts/setup-models.sh --fp32`) and, with `T2G_BENCH_ALL=1`, the int8 model with
//! thread spinning on and with graph optimisation off (weights dequantised on every call).
//!
//! At the end (not in `cargo test`'s smoke run) the default and the previous set-up are timed
//! alternately on 2 threads and their medians, minima, CPU time and ratio printed: on a machine
//! shared with other work the wall times vary from minute to minute, so only figures taken
//! back to back compare.

use std::path::Path;
use std::time::{Duration, Instant};

use criterion::Criterion;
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
    let default = OnnxOptions::default();
    let before = OnnxOptions {
        disabled_optimizers: Vec::new(),
        ..OnnxOptions::default()
    };
    // (name, options)
    let mut variants = vec![
        ("default/threads=2", default.clone()),
        (
            "default/threads=1",
            OnnxOptions {
                threads: 1,
                ..default.clone()
            },
        ),
        ("before/threads=2", before.clone()),
        (
            "reference/threads=2",
            OnnxOptions {
                model_file: Some("model.onnx".to_owned()),
                ..default.clone()
            },
        ),
        (
            "reference/threads=1",
            OnnxOptions {
                model_file: Some("model.onnx".to_owned()),
                threads: 1,
                ..default.clone()
            },
        ),
    ];
    if dir.join("model-fp32.onnx").is_file() {
        let fp32 = OnnxOptions {
            model_file: Some("model-fp32.onnx".to_owned()),
            ..default.clone()
        };
        variants.push(("fp32/threads=2", fp32));
    }
    if std::env::var_os("T2G_BENCH_ALL").is_some() {
        let spin = OnnxOptions {
            spin: true,
            ..default.clone()
        };
        let unoptimized = OnnxOptions {
            optimize: false,
            ..default.clone()
        };
        variants.push(("int8-spin/threads=2", spin));
        variants.push(("int8-unoptimized/threads=2", unoptimized));
    }
    let per = PHRASES.len() as u32;
    let mut group = c.benchmark_group("encoder_per_phrase_batch32");
    group
        .sample_size(20)
        .measurement_time(Duration::from_secs(8));
    for (name, opts) in variants {
        let e = OnnxPhraseEncoder::load_with(&dir, &opts).expect("load encoder");
        group.bench_function(name, |b| {
            b.iter_custom(|iters| {
                let t = Instant::now();
                for _ in 0..iters {
                    e.encode(&PHRASES).expect("encode");
                }
                t.elapsed() / per
            })
        });
    }
    group.finish();
    if bench_mode() {
        let new = OnnxPhraseEncoder::load_with(&dir, &default).expect("load encoder");
        let old = OnnxPhraseEncoder::load_with(&dir, &before).expect("load encoder");
        back_to_back(&new, &old);
    }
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

/// Per phrase (batch of 32, 2 threads): the default and the previous set-up alternately, in
/// 6 rounds of 10 batches each; median and minimum wall time, CPU time (all threads), and the
/// ratio of the medians. The minimum approaches the uncontended speed; the median includes
/// waiting for a core.
fn back_to_back(new: &OnnxPhraseEncoder, old: &OnnxPhraseEncoder) {
    let (rounds, batches) = (6, 10);
    let per = PHRASES.len() as f64;
    let (mut walls_new, mut walls_old) = (Vec::new(), Vec::new());
    let (mut cpu_new, mut cpu_old) = (0.0, 0.0);
    for _ in 0..rounds {
        for (e, walls, cpu) in [
            (new, &mut walls_new, &mut cpu_new),
            (old, &mut walls_old, &mut cpu_old),
        ] {
            let c0 = cpu_seconds().unwrap_or(0.0);
            for _ in 0..batches {
                let t = Instant::now();
                e.encode(&PHRASES).expect("encode");
                walls.push(t.elapsed().as_secs_f64() * 1e3 / per);
            }
            *cpu += cpu_seconds().unwrap_or(0.0) - c0;
        }
    }
    let n = rounds * batches;
    let report = |what: &str, walls: &mut Vec<f64>, cpu: f64| {
        walls.sort_by(f64::total_cmp);
        println!(
            "back to back, {what}: per phrase (batch of 32, 2 threads): median {:.3} ms, min {:.3} \
             ms wall; {:.3} ms CPU",
            walls[n / 2],
            walls[0],
            cpu * 1e3 / (per * n as f64)
        );
        walls[n / 2]
    };
    let m_new = report("default", &mut walls_new, cpu_new);
    let m_old = report("before (SkipLayerNormFusion on)", &mut walls_old, cpu_old);
    println!(
        "back to back: before/default median ratio {:.2}",
        m_old / m_new
    );
}

fn main() {
    let mut criterion = Criterion::default().configure_from_args();
    encoder(&mut criterion);
    criterion.final_summary();
}
