//! The committed JSON Schema (used for LLM structured output) must describe what the model
//! accepts and emits: same fields, and exactly the canonical relation set of the vocabulary.

use serde_json::Value;
use t2g::graph::{SceneGraph, Vocabulary};

fn schema() -> Value {
    serde_json::from_str(include_str!("../openapi/scene-graph.schema.json"))
        .expect("schema is JSON")
}

fn strings(v: &Value) -> Vec<String> {
    let mut out: Vec<String> = v
        .as_array()
        .expect("array")
        .iter()
        .map(|s| s.as_str().expect("string").to_string())
        .collect();
    out.sort();
    out
}

#[test]
fn schema_fields_match_the_model() {
    let s = schema();
    assert_eq!(strings(&s["required"]), ["edges", "nodes"]);
    let node = &s["properties"]["nodes"]["items"];
    assert_eq!(strings(&node["required"]), ["attributes", "id", "label"]);
    assert_eq!(node["additionalProperties"], false);
    let edge = &s["properties"]["edges"]["items"];
    assert_eq!(strings(&edge["required"]), ["relation", "source", "target"]);

    // A graph serialised by the model has exactly the schema's fields.
    let g: SceneGraph = serde_json::from_str(
        r#"{"nodes":[{"id":"1","label":"tree","attributes":["tall"]},{"id":"2","label":"sign","attributes":[]}],
            "edges":[{"source":"1","target":"2","relation":"left of"}]}"#,
    )
    .expect("graph");
    let v = serde_json::to_value(&g).expect("serialise");
    let keys = |o: &Value| {
        let mut k: Vec<String> = o.as_object().expect("object").keys().cloned().collect();
        k.sort();
        k
    };
    assert_eq!(keys(&v["nodes"][0]), strings(&node["required"]));
    assert_eq!(keys(&v["edges"][0]), strings(&edge["required"]));
}

#[test]
fn schema_relations_are_the_canonical_relations() {
    let s = schema();
    let from_schema = strings(&s["properties"]["edges"]["items"]["properties"]["relation"]["enum"]);
    let mut from_vocab: Vec<String> = Vocabulary::builtin().relations().to_vec();
    from_vocab.sort();
    assert_eq!(from_schema, from_vocab);
}
