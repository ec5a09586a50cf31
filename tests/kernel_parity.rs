//! Parity with GraKeL's `ShortestPath` on random labelled (directed and undirected) graphs.
//!
//! The fixture comes from `scripts/kernel_parity.py` (see its header to regenerate).

use serde::Deserialize;
use t2g::kernel::{KernelGraph, SpFeatureMap};

#[derive(Deserialize)]
struct Fixture {
    graphs: Vec<FixtureGraph>,
    pairs: Vec<Pair>,
}

#[derive(Deserialize)]
struct FixtureGraph {
    labels: Vec<String>,
    edges: Vec<(usize, usize)>,
}

#[derive(Deserialize)]
struct Pair {
    a: usize,
    b: usize,
    labelled_raw: f64,
    labelled_normalized: Option<f64>,
    unlabelled_raw: f64,
    unlabelled_normalized: Option<f64>,
}

const TOLERANCE: f64 = 1e-9;

fn load() -> Fixture {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/kernel-parity.json"
    );
    let text = std::fs::read_to_string(path).expect("read kernel-parity fixture");
    serde_json::from_str(&text).expect("parse kernel-parity fixture")
}

#[test]
fn matches_grakel_shortest_path() {
    let fixture = load();
    let graphs: Vec<KernelGraph> = fixture
        .graphs
        .iter()
        .map(|g| KernelGraph::directed(g.labels.clone(), g.edges.iter().copied()))
        .collect();
    let labelled: Vec<_> = graphs
        .iter()
        .map(|g| SpFeatureMap::from_graph(g, true))
        .collect();
    let unlabelled: Vec<_> = graphs
        .iter()
        .map(|g| SpFeatureMap::from_graph(g, false))
        .collect();

    let mut max_err: f64 = 0.0;
    let (mut compared, mut nan) = (0, 0);
    let mut check = |what: &str, pair: &Pair, ours: f64, theirs: Option<f64>| match theirs {
        Some(expected) => {
            let err = (ours - expected).abs();
            assert!(
                err < TOLERANCE,
                "{what} ({}, {}): ours {ours}, grakel {expected}",
                pair.a,
                pair.b
            );
            max_err = max_err.max(err);
            compared += 1;
        }
        None => {
            // GraKeL NaN: a graph with no finite off-diagonal pair. We return 0.
            assert_eq!(
                ours, 0.0,
                "{what} ({}, {}): expected 0 for NaN",
                pair.a, pair.b
            );
            nan += 1;
        }
    };
    for pair in &fixture.pairs {
        let (la, lb) = (&labelled[pair.a], &labelled[pair.b]);
        let (ua, ub) = (&unlabelled[pair.a], &unlabelled[pair.b]);
        check(
            "labelled raw",
            pair,
            la.raw_dot(lb),
            Some(pair.labelled_raw),
        );
        check(
            "labelled normalised",
            pair,
            la.dot(lb),
            pair.labelled_normalized,
        );
        check(
            "unlabelled raw",
            pair,
            ua.raw_dot(ub),
            Some(pair.unlabelled_raw),
        );
        check(
            "unlabelled normalised",
            pair,
            ua.dot(ub),
            pair.unlabelled_normalized,
        );
    }
    eprintln!(
        "GraKeL parity: {} pairs, {compared} values compared, {nan} NaN → 0, max |err| = {max_err:e}",
        fixture.pairs.len()
    );
    assert!(fixture.pairs.len() >= 300);
    assert!(compared >= 4 * 250);
}

#[test]
fn batch_matches_grakel_rows() {
    let fixture = load();
    let maps: Vec<_> = fixture
        .graphs
        .iter()
        .map(|g| {
            SpFeatureMap::from_graph(
                &KernelGraph::directed(g.labels.clone(), g.edges.iter().copied()),
                true,
            )
        })
        .collect();
    for pair in &fixture.pairs {
        let row = t2g::kernel::sp_kernel_batch(&maps[pair.a], &maps);
        let expected = pair.labelled_normalized.unwrap_or(0.0);
        assert!((row[pair.b] - expected).abs() < TOLERANCE);
    }
}
