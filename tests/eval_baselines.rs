//! Parity of the evaluation pipeline (traversal reader, TF-IDF, haversine positives,
//! Recall@K) with the published baselines of ../shared/data/street360loc/README.md.

use std::path::Path;

use t2g::eval::dataset::Side;
use t2g::eval::methods::raw_tfidf;
use t2g::eval::recall::{GroundTruth, recall_at_k, top_k};
use t2g::graph::tfidf::TfidfOptions;
use t2g::place::PlaceBuilder;

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/street360loc");

fn recall_row(queries_file: &str, options: TfidfOptions) -> Option<Vec<f64>> {
    let dir = Path::new(DATA);
    if !dir.join("val-database.jsonl").exists() {
        // A missing data set fails the test, saying so: it never passes silently.
        panic!(
            "{DATA}/val-database.jsonl is missing: the baseline parity check needs ../shared/ beside the checkout"
        );
    }
    let builder = PlaceBuilder::from_config(&Default::default()).expect("builder");
    let db = Side::load(&dir.join("val-database.jsonl"), &builder).expect("database");
    let q = Side::load(&dir.join(queries_file), &builder).expect("queries");
    let truth = GroundTruth::new(&db.locations(), &q.locations(), 25.0);
    assert_eq!(truth.queries_without_positive(), 0);
    let scores = raw_tfidf(&db, &q, options);
    let rankings: Vec<Vec<usize>> = scores.iter().map(|s| top_k(s, 20)).collect();
    let r = recall_at_k(&rankings, &truth, &[1, 5, 10, 20]);
    assert_eq!(r.evaluated, 500);
    Some(r.recall.values().copied().collect())
}

fn assert_row(actual: &[f64], expected: [f64; 4]) {
    for (a, e) in actual.iter().zip(expected) {
        assert!(
            (a - e).abs() < 0.05,
            "got {actual:?}, published {expected:?}"
        );
    }
}

#[test]
fn tfidf_baselines_match_the_published_table() {
    if let Some(r) = recall_row("val-queries.jsonl", TfidfOptions::default()) {
        assert_row(&r, [54.8, 80.0, 88.0, 93.8]);
    }
    if let Some(r) = recall_row("val-queries.jsonl", TfidfOptions::bigram_baseline()) {
        assert_row(&r, [59.0, 85.2, 91.0, 96.4]);
    }
    if let Some(r) = recall_row("val-queries-changed.jsonl", TfidfOptions::bigram_baseline()) {
        assert_row(&r, [47.8, 75.8, 84.8, 91.8]);
    }
}
