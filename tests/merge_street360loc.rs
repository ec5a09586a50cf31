//! Merging the four views of every Street360Loc validation place is independent of their order:
//! all 24 permutations give byte-identical JSON.
//!
//! The data lives outside the project (`../shared/data/street360loc`); the test is skipped, with
//! a note, when it is absent.

use std::collections::HashSet;

use serde::Deserialize;
use t2g::graph::merge::{Frame, MergeOptions, merge_frames};
use t2g::graph::{Edge, Node, NormalizeOptions, SceneGraph, Vocabulary, normalize};

const VAL_ALL: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../shared/data/street360loc/val-all.jsonl"
);

#[derive(Deserialize)]
struct Place {
    place: String,
    frames: Vec<Description>,
}

#[derive(Deserialize)]
struct Description {
    description: String,
}

/// STAND-IN for `t2g::parse::RuleParser::builtin().parse(text)` (being written on another
/// branch): replace it once the parser lands. Splits the description on its numbered items
/// ("1. … 2. …"); in each item, the text before the first " with", "," or ";" gives the label
/// (last word) and the attributes (the other words, articles dropped); consecutive items are
/// chained with `left of`.
fn stand_in_parse(text: &str) -> SceneGraph {
    let mut items = Vec::new();
    let mut rest = text;
    let mut number = 1;
    // Items start at "1. ", "2. ", …; anything before "1. " is preamble.
    while let Some(start) = rest.find(&format!("{number}. ")) {
        let after = &rest[start + format!("{number}. ").len()..];
        let end = after
            .find(&format!("{}. ", number + 1))
            .unwrap_or(after.len());
        items.push(&after[..end]);
        rest = &after[end..];
        number += 1;
    }
    let mut graph = SceneGraph::default();
    for item in items {
        let head = [" with", ",", ";"]
            .iter()
            .filter_map(|sep| item.find(sep))
            .min()
            .map_or(item, |cut| &item[..cut]);
        let words: Vec<String> = head
            .split_whitespace()
            .map(|w| {
                w.trim_matches(|c: char| !c.is_alphanumeric())
                    .to_lowercase()
            })
            .filter(|w| !w.is_empty() && !matches!(w.as_str(), "a" | "an" | "the" | "and"))
            .collect();
        let Some((label, attributes)) = words.split_last() else {
            continue;
        };
        let id = (graph.nodes.len() + 1).to_string();
        if let Some(previous) = graph.nodes.last() {
            graph.edges.push(Edge::new(&previous.id, &id, "left of"));
        }
        graph.nodes.push(Node::new(id, label, attributes.to_vec()));
    }
    graph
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
fn stand_in_parser_reads_numbered_items() {
    let g = stand_in_parse(
        "From left to right: 1. A low building with a reddish wall; 2. A parking lot filled \
         with cars, and 3. Tall palm trees.",
    );
    let nodes: Vec<_> = g
        .nodes
        .iter()
        .map(|n| (n.label.as_str(), n.attributes.join(" ")))
        .collect();
    assert_eq!(
        nodes,
        vec![
            ("building", "low".to_string()),
            ("filled", "parking lot".to_string()),
            ("trees", "tall palm".to_string()),
        ]
    );
    assert_eq!(g.edges.len(), 2);
}

#[test]
fn merging_street360loc_places_is_order_independent() {
    let Ok(text) = std::fs::read_to_string(VAL_ALL) else {
        println!("note: {VAL_ALL} is absent; skipping the Street360Loc permutation check");
        return;
    };
    let vocab = Vocabulary::builtin();
    let options = MergeOptions::default();
    let (mut places, mut merged_nodes, mut frame_nodes) = (0, 0, 0);
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let place: Place = serde_json::from_str(line).expect("valid JSONL line");
        let frames: Vec<Frame> = place
            .frames
            .iter()
            .map(|f| {
                let graph = normalize(
                    &stand_in_parse(&f.description),
                    vocab,
                    NormalizeOptions::default(),
                );
                Frame::new(graph)
            })
            .collect();
        let ids: HashSet<&str> = frames.iter().map(|f| f.id.as_str()).collect();
        let expected = serde_json::to_string(&merge_frames(&frames, &options)).unwrap();
        for order in permutations(frames.len()) {
            let permuted: Vec<Frame> = order.iter().map(|&i| frames[i].clone()).collect();
            let actual = serde_json::to_string(&merge_frames(&permuted, &options)).unwrap();
            assert_eq!(actual, expected, "place {}: order {order:?}", place.place);
        }
        let merged = merge_frames(&frames, &options);
        assert!(
            merged
                .nodes
                .iter()
                .all(|n| n.frames.iter().all(|f| ids.contains(f.as_str())))
        );
        places += 1;
        merged_nodes += merged.nodes.len();
        frame_nodes += frames.iter().map(|f| f.graph.nodes.len()).sum::<usize>();
    }
    assert!(places > 0);
    println!("{places} places: {frame_nodes} frame nodes merged into {merged_nodes} place nodes");
}
