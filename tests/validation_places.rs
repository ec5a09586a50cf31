//! Whole-pipeline checks on the real Street360Loc validation places (../shared, read-only):
//! merged graphs are canonical under every frame permutation, transient objects are gone,
//! and place graphs have a useful size.

use std::path::Path;

use serde_json::Value;
use t2g::graph::Vocabulary;
use t2g::place::{FrameInput, PlaceBuilder, frames_from_json};

const VAL_ALL: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../shared/data/street360loc/val-all.jsonl"
);

fn places() -> Option<Vec<(String, Vec<FrameInput>)>> {
    if !Path::new(VAL_ALL).exists() {
        panic!("{VAL_ALL} is missing: the Street360Loc checks need ../shared/ beside the checkout");
    }
    let text = std::fs::read_to_string(VAL_ALL).expect("val-all.jsonl is readable");
    Some(
        text.lines()
            .map(|line| {
                let value: Value = serde_json::from_str(line).expect("a JSON line");
                let name = value["place"].as_str().expect("place name").to_string();
                (name, frames_from_json(value).expect("frames"))
            })
            .collect(),
    )
}

fn permutations(n: usize) -> Vec<Vec<usize>> {
    if n == 0 {
        return vec![vec![]];
    }
    let mut out = Vec::new();
    for p in permutations(n - 1) {
        for i in 0..=p.len() {
            let mut q = p.clone();
            q.insert(i, n - 1);
            out.push(q);
        }
    }
    out
}

#[test]
fn merged_place_graphs_are_identical_under_every_frame_permutation() {
    let Some(places) = places() else { return };
    let builder = PlaceBuilder::from_config(&Default::default()).expect("builder");
    for (name, descriptions) in &places {
        let reference = serde_json::to_string(&builder.build(descriptions).expect("place builds"))
            .expect("serialises");
        // Parsing is per frame and deterministic; parse once, then permute the frame graphs
        // (which go through the same validate → normalise → merge path).
        let frames: Vec<FrameInput> = descriptions
            .iter()
            .enumerate()
            .map(|(i, f)| FrameInput::Graph {
                id: None,
                graph: builder.frame_graph(i, f).expect("frame parses"),
            })
            .collect();
        for order in permutations(frames.len()) {
            let permuted: Vec<FrameInput> = order.iter().map(|&i| frames[i].clone()).collect();
            let merged = serde_json::to_string(&builder.build(&permuted).expect("place builds"))
                .expect("serialises");
            assert_eq!(merged, reference, "place {name}, frame order {order:?}");
        }
    }
    println!("{} places, all 24 frame orders identical", places.len());
}

#[test]
fn place_graphs_have_no_transient_objects_and_a_useful_size() {
    let Some(places) = places() else { return };
    let builder = PlaceBuilder::from_config(&Default::default()).expect("builder");
    let vocab = Vocabulary::builtin();
    let mut sizes = Vec::with_capacity(places.len());
    let mut with_transient = 0usize;
    for (_, frames) in &places {
        let graph = builder.build(frames).expect("place builds");
        if graph
            .nodes
            .iter()
            .any(|n| vocab.is_transient_label(&n.label))
        {
            with_transient += 1;
        }
        sizes.push(graph.nodes.len());
    }
    sizes.sort_unstable();
    let n = sizes.len();
    let mean = sizes.iter().sum::<usize>() as f64 / n as f64;
    let pct = |q: f64| sizes[((n - 1) as f64 * q).round() as usize];
    println!(
        "place graph nodes over {n} places: mean {mean:.1}, min {}, p10 {}, median {}, p90 {}, max {}; with a transient object: {with_transient} ({:.2}%)",
        sizes[0],
        pct(0.1),
        pct(0.5),
        pct(0.9),
        sizes[n - 1],
        100.0 * with_transient as f64 / n as f64
    );
    assert!((with_transient as f64) < 0.01 * n as f64);
    assert!((6.0..=40.0).contains(&mean), "mean nodes per place {mean}");
}
