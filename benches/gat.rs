//! GAT encoder forward pass per place graph (16 nodes, 24 edges), precomputed phrase features.
//!
//! Run on one thread (candle sizes its CPU pools from these variables):
//! `RAYON_NUM_THREADS=1 CANDLE_NUM_THREADS=1 cargo bench --bench gat`

use std::collections::HashMap;
use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use t2g::encode::gat::{GatConfig, GatEncoder, HashedBagOfWords, PhraseFeatures};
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

/// Phrase vectors looked up from a table (as a warm phrase cache would serve them).
struct Precomputed {
    id: String,
    dim: usize,
    table: HashMap<String, Vec<f32>>,
}

impl PhraseFeatures for Precomputed {
    fn id(&self) -> &str {
        &self.id
    }
    fn dim(&self) -> usize {
        self.dim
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
    let config = GatConfig::default();
    let hashed = HashedBagOfWords::new(config.in_dim);
    let model = GatEncoder::new(config, hashed.id(), 0).expect("model");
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
    let features = Precomputed {
        id: hashed.id().to_string(),
        dim: hashed.dim(),
        table,
    };
    let one = model.tensors(&graphs[..1], &features).expect("batch");
    let batch = model.tensors(&graphs, &features).expect("batch");
    assert_eq!(one.num_nodes(), 16);
    assert_eq!(one.num_edges(), 48); // 24 edges, both directions

    let mut group = c.benchmark_group("gat");
    group.sample_size(30);
    group.warm_up_time(std::time::Duration::from_secs(1));
    group.measurement_time(std::time::Duration::from_secs(3));
    group.bench_function("forward_1_graph", |b| {
        b.iter(|| model.forward(black_box(&one)).unwrap())
    });
    group.bench_function("embed_1_graph", |b| {
        b.iter(|| model.embed(black_box(&graphs[..1]), &features).unwrap())
    });
    group.bench_function("forward_32_graphs", |b| {
        b.iter(|| model.forward(black_box(&batch)).unwrap())
    });
    group.bench_function("embed_32_graphs", |b| {
        b.iter(|| model.embed(black_box(&graphs), &features).unwrap())
    });
    group.finish();

    // A narrower variant (hidden 128 per head: 987,776 parameters) for the latency trade-off.
    let small = GatEncoder::new(
        GatConfig {
            hidden: 128,
            ..GatConfig::default()
        },
        hashed.id(),
        0,
    )
    .expect("model");
    let one_small = small.tensors(&graphs[..1], &features).expect("batch");
    let batch_small = small.tensors(&graphs, &features).expect("batch");
    let mut group = c.benchmark_group("gat_hidden128");
    group.sample_size(30);
    group.warm_up_time(std::time::Duration::from_secs(1));
    group.measurement_time(std::time::Duration::from_secs(3));
    group.bench_function("forward_1_graph", |b| {
        b.iter(|| small.forward(black_box(&one_small)).unwrap())
    });
    group.bench_function("forward_32_graphs", |b| {
        b.iter(|| small.forward(black_box(&batch_small)).unwrap())
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
