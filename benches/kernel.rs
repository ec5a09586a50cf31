//! Shortest-path kernel benchmarks: `cargo bench --bench kernel`.
//!
//! - `pair`: normalised kernel of two 16-node / 24-edge scene graphs, including both
//!   feature-map constructions (what an uncached comparison costs).
//! - `feature_map`: one feature-map construction.
//! - `batch_1000`: one query map against 1000 precomputed candidate maps.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use t2g::graph::{Edge, Node, SceneGraph};
use t2g::kernel::{SpFeatureMap, sp_kernel, sp_kernel_batch, sp_kernel_batch_into};

const LABELS: &[&str] = &[
    "building", "tree", "car", "sign", "pole", "window", "door", "road", "sidewalk", "fence",
    "lamp", "bench", "wall", "person", "bicycle", "hydrant",
];
const RELATIONS: &[&str] = &["left of", "right of", "behind", "in front of", "near", "on"];

/// Small deterministic generator (SplitMix64), so the bench needs no RNG crate.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// A connected street-scene graph: a random spanning tree (15 edges) plus 9 extra edges,
/// labels drawn from 16 common objects (so labels repeat, as in real scenes).
fn scene_graph(seed: u64, nodes: usize, edges: usize) -> SceneGraph {
    let mut rng = Rng(seed);
    let nodes_vec: Vec<Node> = (0..nodes)
        .map(|i| {
            Node::new(
                i.to_string(),
                LABELS[rng.below(LABELS.len() / 2 + 4)],
                vec![],
            )
        })
        .collect();
    let mut pairs = std::collections::BTreeSet::new();
    for v in 1..nodes {
        pairs.insert((rng.below(v), v));
    }
    while pairs.len() < edges {
        let (a, b) = (rng.below(nodes), rng.below(nodes));
        if a != b {
            pairs.insert((a.min(b), a.max(b)));
        }
    }
    let edges_vec = pairs
        .into_iter()
        .map(|(a, b)| {
            Edge::new(
                a.to_string(),
                b.to_string(),
                RELATIONS[rng.below(RELATIONS.len())],
            )
        })
        .collect();
    SceneGraph {
        nodes: nodes_vec,
        edges: edges_vec,
    }
}

fn merge_dot(a: &[(u64, f64)], b: &[(u64, f64)]) -> f64 {
    let (mut i, mut j, mut sum) = (0, 0, 0.0);
    while i < a.len() && j < b.len() {
        let ((ka, wa), (kb, wb)) = (a[i], b[j]);
        sum += if ka == kb { wa * wb } else { 0.0 };
        i += usize::from(ka <= kb);
        j += usize::from(kb <= ka);
    }
    sum
}

fn bench(c: &mut Criterion) {
    let a = scene_graph(1, 16, 24);
    let b = scene_graph(2, 16, 24);
    c.bench_function("kernel/pair_16n_24e_with_feature_maps", |bench| {
        bench.iter(|| sp_kernel(black_box(&a), black_box(&b), true))
    });
    c.bench_function("kernel/feature_map_16n_24e", |bench| {
        bench.iter(|| SpFeatureMap::from_scene_graph(black_box(&a), true))
    });

    let query = SpFeatureMap::from_scene_graph(&a, true);
    let candidates: Vec<SpFeatureMap> = (0..1000)
        .map(|i| SpFeatureMap::from_scene_graph(&scene_graph(100 + i, 16, 24), true))
        .collect();
    let entries: usize = candidates.iter().map(SpFeatureMap::len).sum();
    eprintln!(
        "query map: {} features; candidate maps: {:.1} features on average",
        query.len(),
        entries as f64 / candidates.len() as f64
    );
    let mut out = Vec::with_capacity(candidates.len());
    c.bench_function("kernel/batch_1000_into", |bench| {
        bench.iter(|| {
            sp_kernel_batch_into(black_box(&query), black_box(&candidates), &mut out);
            black_box(out.last().copied())
        })
    });
    c.bench_function("kernel/batch_1000", |bench| {
        bench.iter(|| sp_kernel_batch(black_box(&query), black_box(&candidates)))
    });
    // Baseline for comparison: branch-free sorted merge per candidate.
    c.bench_function("kernel/batch_1000_sorted_merge_baseline", |bench| {
        bench.iter(|| {
            out.clear();
            let q = black_box(&query).entries();
            out.extend(
                black_box(&candidates)
                    .iter()
                    .map(|c| merge_dot(q, c.entries())),
            );
            black_box(out.last().copied())
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
