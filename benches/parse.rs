//! Rule-based parsing per description, and whole-place building, over real Street360Loc descriptions when
//! ../shared is present (else the example place).

use criterion::{Criterion, criterion_group, criterion_main};
use serde_json::Value;
use t2g::parse::RuleParser;
use t2g::place::{FrameInput, PlaceBuilder};

fn descriptions() -> Vec<String> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/street360loc/val-all.jsonl"
    );
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|_| include_str!("../docs/examples/place.json").replace('\n', " "));
    text.lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .flat_map(|v| {
            v["frames"]
                .as_array()
                .cloned()
                .unwrap_or_default()
                .into_iter()
                .filter_map(|f| f["description"].as_str().map(String::from))
        })
        .take(400)
        .collect()
}

fn parse(c: &mut Criterion) {
    let parser = RuleParser::builtin();
    let texts = descriptions();
    assert!(!texts.is_empty());
    let mut i = 0;
    c.bench_function("parse/description", |b| {
        b.iter(|| {
            i = (i + 1) % texts.len();
            parser.parse(&texts[i])
        })
    });
}

/// Parse + validate + normalise + merge for whole places (4 descriptions each).
fn place(c: &mut Criterion) {
    let builder = PlaceBuilder::from_config(&Default::default()).expect("default config");
    let places: Vec<Vec<FrameInput>> = descriptions()
        .chunks(4)
        .map(|chunk| {
            chunk
                .iter()
                .map(|d| FrameInput::Description {
                    id: None,
                    description: d.clone(),
                })
                .collect()
        })
        .collect();
    let mut i = 0;
    c.bench_function("place/build_4_descriptions", |b| {
        b.iter(|| {
            i = (i + 1) % places.len();
            builder.build(&places[i])
        })
    });
}

criterion_group!(benches, parse, place);
criterion_main!(benches);
