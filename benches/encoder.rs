//! Phrase encoding, batch of 32 short scene-graph phrases, on 1 and 2 ONNX Runtime threads.
//! Criterion's throughput line gives phrases/s; time per phrase = batch time / 32.
//!
//! Needs `scripts/setup-models.sh`. Also measures `model-fp32.onnx` when it is there
//! (`scripts/setup-models.sh --fp32`) and, with `T2G_BENCH_UNOPTIMIZED=1`, the int8 model with
//! graph optimisation off (weights dequantised on every call).

use std::path::Path;
use std::time::Duration;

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
    let mut variants: Vec<(&str, Option<&str>, bool)> = vec![("int8", Some("model.onnx"), true)];
    if dir.join("model-fp32.onnx").is_file() {
        variants.push(("fp32", Some("model-fp32.onnx"), true));
    }
    if std::env::var_os("T2G_BENCH_UNOPTIMIZED").is_some() {
        variants.push(("int8-unoptimized", Some("model.onnx"), false));
    }
    let mut group = c.benchmark_group("encode_batch32");
    group
        .throughput(Throughput::Elements(PHRASES.len() as u64))
        .sample_size(20)
        .measurement_time(Duration::from_secs(8));
    for (name, model, optimize) in variants {
        for threads in [1, 2] {
            let opts = OnnxOptions {
                threads,
                model_file: model.map(String::from),
                optimize,
                ..OnnxOptions::default()
            };
            let e = OnnxPhraseEncoder::load_with(&dir, &opts).expect("load encoder");
            group.bench_function(format!("{name}/threads={threads}"), |b| {
                b.iter(|| e.encode(&PHRASES).expect("encode"))
            });
        }
    }
    group.finish();
}

criterion_group!(benches, encoder);
criterion_main!(benches);
