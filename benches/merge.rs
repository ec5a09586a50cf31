//! `cargo bench --bench merge`: merging one realistic place, and TF-IDF pairwise cosine.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use t2g::graph::merge::{Frame, MergeOptions, merge_frames};
use t2g::graph::tfidf::{TfidfOptions, pairwise_cosine};
use t2g::graph::{Edge, Node, SceneGraph};

/// Four views × five objects, chained left to right, with overlapping descriptions.
fn place() -> Vec<Frame> {
    let views: [[(&str, &[&str]); 5]; 4] = [
        [
            ("building", &["low", "reddish wall"]),
            ("parking lot", &["large"]),
            ("building", &["tall", "glass"]),
            ("skyscraper", &["prominent"]),
            ("utility pole", &[]),
        ],
        [
            ("utility pole", &["wooden", "power lines"]),
            ("building", &["light-colored facade"]),
            ("tree", &["palm"]),
            ("sign", &["verizon", "red"]),
            ("parking meter", &[]),
        ],
        [
            ("roof", &["decorative", "diamond pattern"]),
            ("wall", &["light green", "rectangular indents"]),
            ("window", &["three", "horizontal"]),
            ("sign", &["verizon"]),
            ("parking meter", &["grey"]),
        ],
        [
            (
                "building",
                &["light-colored", "unique architectural design"],
            ),
            ("tree", &["palm", "tall"]),
            ("building", &["tall", "tower"]),
            ("awning", &["black"]),
            ("building", &["low", "reddish wall", "brick"]),
        ],
    ];
    views
        .iter()
        .map(|view| {
            let nodes: Vec<Node> = view
                .iter()
                .enumerate()
                .map(|(i, (label, attrs))| {
                    Node::new(
                        (i + 1).to_string(),
                        *label,
                        attrs.iter().map(|a| a.to_string()).collect(),
                    )
                })
                .collect();
            let edges = (1..nodes.len())
                .map(|i| Edge::new(i.to_string(), (i + 1).to_string(), "left of"))
                .collect();
            Frame::new(SceneGraph { nodes, edges })
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let frames = place();
    let options = MergeOptions::default();
    c.bench_function("merge_frames 4x5", |b| {
        b.iter(|| merge_frames(black_box(&frames), &options))
    });

    let texts: Vec<String> = frames
        .iter()
        .flat_map(|f| f.graph.nodes.iter().map(|n| n.attributes.join(" ")))
        .collect();
    assert_eq!(texts.len(), 20);
    c.bench_function("tfidf pairwise_cosine 20 texts", |b| {
        b.iter(|| pairwise_cosine(black_box(&texts), TfidfOptions::default()))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
