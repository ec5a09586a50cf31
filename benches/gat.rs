//! GAT place encoder per place graph of 16 nodes / 24 edges, on ONE core, phrase encoding
//! excluded (phrase vectors come from a table, as a warm phrase cache serves them). The
//! model is the shipped checkpoint (`models/gat`: 384 → 4×256 → 4×256 → 1024).
//!
//! `cargo bench --bench gat`
//!
//! One core: candle's CPU matmul (gemm) sizes its parallelism from `RAYON_NUM_THREADS` on
//! every call, and rayon's global pool reads it once, so `main` sets it to 1 before anything
//! else runs; no environment needed (and any value given is overridden).
//!
//! * `gat/inference_embed_1_graph` — **the figure**: [`GatInference::embed`], scene
//!   graph in, embedding out (packing + forward).
//! * `gat/inference_forward_1_graph` — the same from an already packed `GraphTensors`.
//! * `gat/training_forward_1_graph` — [`GatEncoder::forward`], the training definition, on
//!   the same batch (the old inference path), for the ratio.
//! * `gat/*_32_graphs` — a batch of 32 such graphs; criterion's throughput line gives graphs/s.
//! * `gat/inference_snapshot` — [`GatEncoder::inference`], paid once per model load.
//!
//! At the end (not in `cargo test`'s smoke run) the two forwards are timed alternately, 1 graph
//! and 32 graphs, and the medians, their ratio and the CPU time per graph are printed: a
//! comparison under the same (noisy, shared-machine) conditions.

use std::collections::HashMap;
use std::hint::black_box;
use std::path::Path;
use std::time::{Duration, Instant};

use criterion::{Criterion, Throughput};
use t2g::encode::DEFAULT_ENCODER_ID;
use t2g::encode::gat::{GatEncoder, GatInference, GraphTensors, HashedBagOfWords, PhraseFeatures};
use t2g::graph::{Edge, Node, SceneGraph};

const LABELS: [&str; 12] = [
    "building", "tree", "sign", "lamp", "bench", "church", "fence", "window", "door", "pole",
    "awning", "hydrant",
];
const ATTRS: [&str; 8] = [
    "red", "tall", "brick", "green", "old", "white", "small", "metal",
];
const RELS: [&str; 5] = ["left of", "right of", "behind", "next to", "in front of"];

/// A place graph with 16 nodes and 24 distinct directed edges (varied by `seed`).
fn place_graph(seed: usize) -> SceneGraph {
    let nodes = (0..16)
        .map(|i| {
            Node::new(
                i.to_string(),
                LABELS[(i + seed) % LABELS.len()],
                vec![
                    ATTRS[(i * 3 + seed) % ATTRS.len()].to_string(),
                    ATTRS[(i + 5 * seed) % ATTRS.len()].to_string(),
                ],
            )
        })
        .collect();
    let mut edges = Vec::new();
    for i in 0..16usize {
        edges.push(Edge::new(
            i.to_string(),
            ((i + 1) % 16).to_string(),
            RELS[(i + seed) % 5],
        ));
    }
    for i in 0..8usize {
        edges.push(Edge::new(
            i.to_string(),
            (i + 5).to_string(),
            RELS[(i * 2 + seed) % 5],
        ));
    }
    SceneGraph { nodes, edges }
}

/// Phrase vectors looked up from a table (as a warm phrase cache would serve them), under the
/// shipped model's encoder id.
struct Precomputed {
    table: HashMap<String, Vec<f32>>,
}

impl PhraseFeatures for Precomputed {
    fn id(&self) -> &str {
        DEFAULT_ENCODER_ID
    }
    fn dim(&self) -> usize {
        384
    }
    fn features(&self, phrases: &[&str]) -> anyhow::Result<Vec<Vec<f32>>> {
        phrases
            .iter()
            .map(|p| {
                self.table
                    .get(*p)
                    .cloned()
                    .ok_or_else(|| anyhow::anyhow!("missing {p}"))
            })
            .collect()
    }
}

fn bench(c: &mut Criterion) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/gat");
    let model = GatEncoder::load(&dir, DEFAULT_ENCODER_ID).expect("shipped checkpoint");
    let fast = model.inference().expect("inference snapshot");
    let hashed = HashedBagOfWords::new(384);
    let graphs: Vec<SceneGraph> = (0..32).map(place_graph).collect();
    let mut table = HashMap::new();
    for g in &graphs {
        for n in &g.nodes {
            table.insert(n.phrase(), hashed.vector(&n.phrase()));
        }
        for e in &g.edges {
            table.insert(e.relation.clone(), hashed.vector(&e.relation));
        }
    }
    let features = Precomputed { table };
    let one = model.tensors(&graphs[..1], &features).expect("batch");
    let batch = model.tensors(&graphs, &features).expect("batch");
    assert_eq!(one.num_nodes(), 16);
    assert_eq!(one.num_edges(), 48); // 24 edges, both directions

    let mut group = c.benchmark_group("gat");
    group.sample_size(30);
    group.warm_up_time(Duration::from_secs(1));
    group.measurement_time(Duration::from_secs(3));
    group.bench_function("inference_embed_1_graph", |b| {
        b.iter(|| fast.embed(black_box(&graphs[..1]), &features).unwrap())
    });
    group.bench_function("inference_forward_1_graph", |b| {
        b.iter(|| fast.forward(black_box(&one)).unwrap())
    });
    group.bench_function("training_forward_1_graph", |b| {
        b.iter(|| model.forward(black_box(&one)).unwrap())
    });
    group.throughput(Throughput::Elements(32));
    group.bench_function("inference_embed_32_graphs", |b| {
        b.iter(|| fast.embed(black_box(&graphs), &features).unwrap())
    });
    group.bench_function("training_forward_32_graphs", |b| {
        b.iter(|| model.forward(black_box(&batch)).unwrap())
    });
    group.throughput(Throughput::Elements(1));
    group.bench_function("inference_snapshot", |b| {
        b.iter(|| model.inference().unwrap())
    });
    group.finish();

    if std::env::args().any(|a| a == "--bench") {
        back_to_back("1 graph", &model, &fast, &one, 1);
        back_to_back("32 graphs", &model, &fast, &batch, 32);
    }
}

/// Times the training forward and the inference forward alternately (31 rounds) and prints
/// the median wall time per graph of each, their ratio, and the CPU time per graph (this
/// process is single-threaded here, so CPU time is what one core spends, waiting for the core
/// excluded: the figure to read when the machine is shared).
fn back_to_back(
    what: &str,
    model: &GatEncoder,
    fast: &GatInference,
    batch: &GraphTensors,
    graphs: usize,
) {
    let reps = if graphs == 1 { 20 } else { 2 };
    let per_round = (reps * graphs) as f64;
    let time = |f: &dyn Fn(), cpu: &mut f64| {
        let c0 = cpu_seconds().unwrap_or(0.0);
        let t = Instant::now();
        for _ in 0..reps {
            f();
        }
        let wall = t.elapsed().as_secs_f64() / per_round;
        *cpu += cpu_seconds().unwrap_or(0.0) - c0;
        wall
    };
    let rounds = 31;
    let (mut old, mut new) = (Vec::new(), Vec::new());
    let (mut old_cpu, mut new_cpu) = (0.0, 0.0);
    for _ in 0..rounds {
        old.push(time(
            &|| {
                black_box(model.forward(batch).unwrap());
            },
            &mut old_cpu,
        ));
        new.push(time(
            &|| {
                black_box(fast.forward(batch).unwrap());
            },
            &mut new_cpu,
        ));
    }
    old.sort_by(f64::total_cmp);
    new.sort_by(f64::total_cmp);
    let (o, n) = (old[rounds / 2], new[rounds / 2]);
    let cpu = |total: f64| total * 1e3 / (per_round * rounds as f64);
    println!(
        "back to back, {what}, one core: training forward {:.3} ms/graph ({:.3} ms CPU), \
         inference forward {:.3} ms/graph ({:.3} ms CPU), wall ratio {:.2}",
        o * 1e3,
        cpu(old_cpu),
        n * 1e3,
        cpu(new_cpu),
        o / n
    );
}

/// Process CPU time (user + system) from /proc/self/stat, in seconds (Linux).
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = &stat[stat.rfind(')')? + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0) // USER_HZ
}

fn main() {
    // SAFETY: the first statement of `main`, before this process has started any thread, so
    // nothing reads the environment concurrently.
    unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    let mut criterion = Criterion::default().configure_from_args();
    bench(&mut criterion);
    criterion.final_summary();
}
