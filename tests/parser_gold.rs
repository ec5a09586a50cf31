//! The rule parser against the hand-written gold set, and over the real validation
//! descriptions. Run with `cargo test --test parser_gold -- --nocapture` to see the scores.

use t2g::graph::{NormalizeOptions, Vocabulary, normalize};
use t2g::parse::RuleParser;
use t2g::parse::gold::{load, score_by_style};

const GOLD: &str = include_str!("fixtures/parser-gold.jsonl");

/// Floors a little below what the parser reaches (see the printed scores).
const FLOORS: [(&str, f64, f64, f64, f64, f64, f64); 3] = [
    // style, node P, node R, attribute P, attribute R, edge P, edge R
    ("enumeration", 0.93, 0.94, 0.94, 0.94, 0.88, 0.92),
    ("prose", 0.92, 0.94, 0.93, 0.95, 0.80, 0.84),
    ("overall", 0.93, 0.94, 0.94, 0.95, 0.86, 0.90),
];

#[test]
fn gold_set_is_well_formed_and_normalised() {
    let cases = load(GOLD).expect("gold file parses");
    assert!(cases.len() >= 64);
    let vocab = Vocabulary::builtin();
    for style in ["enumeration", "prose"] {
        assert!(
            cases.iter().filter(|c| c.style == style).count() >= 32,
            "{style}"
        );
    }
    for c in &cases {
        let n = normalize(&c.expected, vocab, NormalizeOptions::default());
        assert_eq!(
            n, c.expected,
            "expected graph not in normalised form: {}",
            c.description
        );
    }
}

#[test]
fn parser_meets_gold_floors() {
    let cases = load(GOLD).expect("gold file parses");
    let parser = RuleParser::builtin();
    let scores = score_by_style(cases.iter().map(|c| {
        (
            c.style.clone(),
            parser.parse(&c.description),
            c.expected.clone(),
        )
    }));
    for (style, s) in &scores {
        println!("{style:>12}: {s}");
    }
    for (style, np, nr, ap, ar, ep, er) in FLOORS {
        let s = scores[style];
        let got = [
            s.node_precision,
            s.node_recall,
            s.attribute_precision,
            s.attribute_recall,
            s.edge_precision,
            s.edge_recall,
        ];
        for (value, floor) in got.iter().zip([np, nr, ap, ar, ep, er]) {
            assert!(*value >= floor, "{style}: {s} below floor {floor}");
        }
    }
}

#[test]
fn parses_every_validation_description() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/street360loc/val-all.jsonl"
    );
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| {
        panic!("{path}: {e}; the validation-set check needs ../shared/ beside the checkout")
    });
    let parser = RuleParser::builtin();
    let vocab = parser.vocabulary();
    let (mut frames, mut nodes, mut empty) = (0usize, 0usize, Vec::new());
    let started = std::time::Instant::now();
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let place: serde_json::Value = serde_json::from_str(line).expect("valid JSONL");
        for frame in place["frames"].as_array().expect("frames") {
            let description = frame["description"].as_str().unwrap_or("");
            let g = parser.parse(description);
            frames += 1;
            nodes += g.nodes.len();
            for n in &g.nodes {
                assert!(
                    !vocab.is_transient_label(&n.label),
                    "transient {:?} from {description}",
                    n.label
                );
            }
            if g.nodes.is_empty() {
                empty.push(description.to_string());
            }
        }
    }
    let elapsed = started.elapsed();
    println!(
        "val-all: {frames} frames, mean {:.2} nodes per frame, {:.1} µs per description (this build)",
        nodes as f64 / frames as f64,
        elapsed.as_secs_f64() * 1e6 / frames as f64
    );
    for d in &empty {
        println!("  no node: {d}");
    }
    // Only a frame that shows nothing but traffic may come out empty.
    assert!(
        empty.len() * 1000 <= frames,
        "{} of {frames} frames without nodes",
        empty.len()
    );
}
