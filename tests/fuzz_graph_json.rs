//! Property-based fuzzing of the scene-graph JSON path (see `docs/robustness.md`):
//! arbitrary JSON and near-valid scene-graph JSON through deserialisation, validation,
//! normalisation, merging, `frames_from_json`, `traversal::parse_line`,
//! `PlaceBuilder::build`, the shortest-path kernel, lexical scoring, `explain` and `to_dot`.
//!
//! Bounded by default; a long run: `PROPTEST_CASES=20000 cargo test --release --test
//! fuzz_parser --test fuzz_graph_json`.

mod fuzz_common;

use std::collections::HashSet;
use std::sync::LazyLock;

use proptest::prelude::*;
use proptest::sample::select;
use proptest::test_runner::TestCaseError;
use serde_json::{Map, Value, json};

use fuzz_common::{ODD, STRUCTURE_ONLY, WORDS, check_normalised, config, description, quoted};
use t2g::graph::merge::{Frame, MergeOptions, merge_frames};
use t2g::graph::{GraphLimits, NormalizeOptions, SceneGraph, Vocabulary, normalize, validate};
use t2g::kernel::{SpFeatureMap, shared_features, sp_kernel, sp_kernel_batch, sp_kernel_raw};
use t2g::place::{FrameInput, PlaceBuilder, PlaceError, frames_from_json};
use t2g::search::lexical::{LexicalIndex, TermCounts};
use t2g::search::{ExplainOptions, ScoreBreakdown, explain, lexical_similarity};
use t2g::traversal::parse_line;

static BUILDER: LazyLock<PlaceBuilder> =
    LazyLock::new(|| PlaceBuilder::from_config(&Default::default()).expect("default builder"));

fn vocab() -> &'static Vocabulary {
    Vocabulary::builtin()
}

/// The limits a merged place graph is checked against ([`PlaceBuilder::build`]).
fn place_limits() -> GraphLimits {
    GraphLimits {
        max_attributes: usize::MAX,
        ..GraphLimits::default()
    }
}

// ---------------------------------------------------------------- generators

/// Keys that mean something somewhere in the JSON path, and a few that do not.
const KEYS: &[&str] = &[
    "nodes",
    "edges",
    "id",
    "label",
    "attributes",
    "frames",
    "source",
    "target",
    "relation",
    "relationship",
    "description",
    "graph",
    "place",
    "key",
    "traversal",
    "location",
    "lat",
    "lon",
    "",
    "Nodes",
    "extra",
];

fn json_leaf() -> BoxedStrategy<Value> {
    prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        any::<i64>().prop_map(Value::from),
        any::<u64>().prop_map(Value::from),
        any::<f64>()
            .prop_map(|f| serde_json::Number::from_f64(f).map_or(Value::Null, Value::Number)),
        select(KEYS).prop_map(Value::from),
        "\\PC{0,24}".prop_map(Value::from),
        select(ODD).prop_map(Value::from),
    ]
    .boxed()
}

/// Arbitrary JSON, up to 6 levels deep.
fn arb_json() -> BoxedStrategy<Value> {
    json_leaf()
        .prop_recursive(6, 96, 8, |inner| {
            let key = prop_oneof![3 => select(KEYS).prop_map(str::to_owned), 1 => "\\PC{0,8}"];
            prop_oneof![
                prop::collection::vec(inner.clone(), 0..8).prop_map(Value::Array),
                prop::collection::vec((key, inner), 0..8)
                    .prop_map(|kv| Value::Object(kv.into_iter().collect::<Map<_, _>>())),
            ]
        })
        .boxed()
}

/// A value nested `depth` times in arrays and objects.
fn nested(depth: usize) -> Value {
    let mut v = json!("bottom");
    for i in 0..depth {
        v = if i % 2 == 0 {
            json!([v])
        } else {
            json!({ "x": v })
        };
    }
    v
}

fn label_value() -> BoxedStrategy<Value> {
    let known = select(&WORDS.nouns[..]);
    prop_oneof![
        30 => known.clone().prop_map(Value::from),
        6 => known.clone().prop_map(|n| Value::from(format!("{n}s"))),
        4 => known.prop_map(|n| Value::from(format!("  {}  ", n.to_uppercase()))),
        1 => select(&["s", "ss", "sss", "ssss", "'s", "-s", "ies", "es", "i̇s", "ßs"][..])
            .prop_map(Value::from),
        1 => Just(Value::from("İ".repeat(64))),
        1 => Just(Value::from("Σ".repeat(40))),
        1 => Just(Value::from("Joe's \"Diner\"\\ \n\r{}[];->")),
        1 => "[^ \t\n]\\PC{0,12}(s|es|ies|ves|ses)".prop_map(Value::from),
        1 => "(?s).{1,20}".prop_map(Value::from),
        1 => select(ODD).prop_map(Value::from),
        1 => any::<i64>().prop_map(Value::from),
    ]
    .boxed()
}

fn attribute_value() -> BoxedStrategy<Value> {
    prop_oneof![
        6 => select(&WORDS.modifiers[..]).prop_map(Value::from),
        2 => quoted().prop_map(|q| Value::from(q.chars().take(256).collect::<String>())),
        1 => select(&WORDS.nouns[..]).prop_map(|n| Value::from(format!("filled with {n}s"))),
        1 => select(&["", " ", "tree", "Tree", "  red  ", "RED", "a\"b\"c", "\\", "İ"][..])
            .prop_map(Value::from),
        1 => "(?s).{0,30}".prop_map(Value::from),
        1 => Just(Value::from("y".repeat(256))),
    ]
    .boxed()
}

fn relation_value() -> BoxedStrategy<Value> {
    prop_oneof![
        8 => select(&WORDS.relations[..]).prop_map(Value::from),
        2 => select(&WORDS.relations[..])
            .prop_map(|r| Value::from(format!(" {} ", r.to_uppercase()))),
        1 => select(&["vaguely associated with", "left  of", "\"", "a\\\"b", "}"][..])
            .prop_map(Value::from),
        1 => "[a-z]\\PC{0,16}".prop_map(Value::from),
    ]
    .boxed()
}

/// Optional extra field on a node or edge: ignored by serde, but it may be deep or huge.
fn extra_field() -> BoxedStrategy<Option<(String, Value)>> {
    prop_oneof![
        12 => Just(None),
        1 => (0usize..100).prop_map(|d| Some(("meta".to_owned(), nested(d)))),
        1 => Just(Some(("note".to_owned(), Value::from("z".repeat(100_000))))),
        1 => Just(Some(("frames".to_owned(), json!(["f1", "f0"])))),
    ]
    .boxed()
}

/// What can be wrong with a scene graph sent as JSON.
#[derive(Debug, Clone)]
enum Defect {
    DuplicateId,
    Id(Value),
    Label(Option<Value>),
    DanglingEdge(Value),
    SelfLoop,
    Relation(Option<Value>),
    Attributes(Value),
    Top(u8),
}

fn defect() -> BoxedStrategy<Defect> {
    let bad_id = select(vec![
        json!(""),
        json!(" "),
        json!("\u{3000}"),
        json!(1.5),
        json!(null),
        json!(["1"]),
        json!(u64::MAX),
        json!("1"),
        json!(2),
    ]);
    prop_oneof![
        2 => Just(Defect::DuplicateId),
        2 => bad_id.clone().prop_map(Defect::Id),
        2 => select(
            vec![
                None,
                Some(json!("")),
                Some(json!(" \t")),
                Some(json!(true)),
                Some(json!(1.5)),
                Some(json!("x".repeat(65))),
                Some(json!("y".repeat(5000))),
            ],
        )
        .prop_map(Defect::Label),
        2 => prop_oneof![bad_id, Just(json!("404")), Just(json!(404))]
            .prop_map(Defect::DanglingEdge),
        1 => Just(Defect::SelfLoop),
        1 => select(vec![None, Some(json!("")), Some(json!("  ")), Some(json!(3))])
            .prop_map(Defect::Relation),
        2 => select(
            vec![
                json!(vec!["red"; 17]),
                json!(["y".repeat(257)]),
                json!([7]),
                json!("red"),
                json!(null),
            ],
        )
        .prop_map(Defect::Attributes),
        1 => (0u8..6).prop_map(Defect::Top),
    ]
    .boxed()
}

fn apply(graph: &mut Value, defect: Defect, at: prop::sample::Index) {
    if !graph.is_object() {
        return;
    }
    let count = |key: &str| graph[key].as_array().map_or(0, Vec::len);
    let (n_nodes, n_edges) = (count("nodes"), count("edges"));
    let node = (n_nodes > 0).then(|| at.index(n_nodes));
    let edge = (n_edges > 0).then(|| at.index(n_edges));
    match (defect, node, edge) {
        (Defect::DuplicateId, Some(i), _) if n_nodes > 1 => {
            let other = usize::from(i == 0);
            graph["nodes"][i]["id"] = graph["nodes"][other]["id"].clone();
        }
        (Defect::Id(id), Some(i), _) => graph["nodes"][i]["id"] = id,
        (Defect::Label(Some(label)), Some(i), _) => graph["nodes"][i]["label"] = label,
        (Defect::Label(None), Some(i), _) => {
            graph["nodes"][i]
                .as_object_mut()
                .expect("node")
                .remove("label");
        }
        (Defect::Attributes(a), Some(i), _) => graph["nodes"][i]["attributes"] = a,
        (Defect::DanglingEdge(id), _, Some(j)) => graph["edges"][j]["target"] = id,
        (Defect::SelfLoop, _, Some(j)) => {
            graph["edges"][j]["target"] = graph["edges"][j]["source"].clone();
        }
        (Defect::Relation(r), _, Some(j)) => {
            let e = graph["edges"][j].as_object_mut().expect("edge");
            e.remove("relation");
            e.remove("relationship");
            if let Some(r) = r {
                e.insert("relation".into(), r);
            }
        }
        (Defect::Top(kind), _, _) => {
            let top = graph.as_object_mut().expect("object");
            match kind {
                0 => {
                    top.insert("extra".into(), json!(1));
                }
                1 => {
                    top.remove("nodes");
                }
                2 => {
                    top.insert("edges".into(), Value::Null);
                }
                3 => {
                    top.insert("nodes".into(), json!({"1": "tree"}));
                }
                4 => {
                    top.remove("edges");
                }
                _ => *graph = json!([graph.clone()]),
            }
        }
        _ => {}
    }
}

#[derive(Debug, Clone)]
struct NodeSpec {
    numeric_id: bool,
    label: Value,
    attributes: Option<Vec<Value>>,
    extra: Option<(String, Value)>,
}

#[derive(Debug, Clone)]
struct EdgeSpec {
    source: prop::sample::Index,
    target: prop::sample::Index,
    /// Write the id the other way (number ↔ string): the same node.
    flip: bool,
    relation: Value,
    key: u8,
    extra: Option<(String, Value)>,
}

fn node_spec() -> BoxedStrategy<NodeSpec> {
    (
        prop::bool::weighted(0.3),
        label_value(),
        prop::option::weighted(0.8, prop::collection::vec(attribute_value(), 0..5)),
        extra_field(),
    )
        .prop_map(|(numeric_id, label, attributes, extra)| NodeSpec {
            numeric_id,
            label,
            attributes,
            extra,
        })
        .boxed()
}

fn edge_spec() -> BoxedStrategy<EdgeSpec> {
    (
        any::<prop::sample::Index>(),
        any::<prop::sample::Index>(),
        any::<bool>(),
        relation_value(),
        0u8..16,
        extra_field(),
    )
        .prop_map(|(source, target, flip, relation, key, extra)| EdgeSpec {
            source,
            target,
            flip,
            relation,
            key,
            extra,
        })
        .boxed()
}

/// A valid scene graph as clients write it: positional ids as strings or numbers, edges
/// between distinct nodes under `relation`, `relationship` or both, extra fields (deep or
/// huge) that serde ignores.
fn clean_graph() -> BoxedStrategy<Value> {
    (
        prop::collection::vec(node_spec(), 0..10),
        prop::collection::vec(edge_spec(), 0..14),
    )
        .prop_map(|(nodes, edges)| {
            let ids: Vec<Value> = nodes
                .iter()
                .enumerate()
                .map(|(i, n)| {
                    if n.numeric_id {
                        Value::from(i as i64 + 1)
                    } else {
                        Value::from((i + 1).to_string())
                    }
                })
                .collect();
            let with_extra = |mut m: Map<String, Value>, extra: Option<(String, Value)>| {
                if let Some((k, v)) = extra {
                    m.insert(k, v);
                }
                Value::Object(m)
            };
            let nodes: Vec<Value> = nodes
                .into_iter()
                .zip(&ids)
                .map(|(n, id)| {
                    let mut m = Map::new();
                    m.insert("id".into(), id.clone());
                    m.insert("label".into(), n.label);
                    if let Some(attributes) = n.attributes {
                        m.insert("attributes".into(), Value::Array(attributes));
                    }
                    with_extra(m, n.extra)
                })
                .collect();
            let edges: Vec<Value> = if ids.len() < 2 {
                Vec::new()
            } else {
                edges
                    .into_iter()
                    .map(|e| {
                        let s = e.source.index(ids.len());
                        let mut t = e.target.index(ids.len());
                        if t == s {
                            t = (s + 1) % ids.len();
                        }
                        let end = |i: usize| match (&ids[i], e.flip) {
                            (Value::Number(n), true) => Value::from(n.to_string()),
                            (Value::String(s), true) => {
                                Value::from(s.parse::<i64>().expect("positional id"))
                            }
                            (v, _) => v.clone(),
                        };
                        let mut m = Map::new();
                        m.insert("source".into(), end(s));
                        m.insert("target".into(), end(t));
                        let keys: &[&str] = match e.key {
                            // Both keys: serde reports a duplicate field (an alias).
                            0 => &["relation", "relationship"],
                            1..=4 => &["relationship"],
                            _ => &["relation"],
                        };
                        for k in keys {
                            m.insert((*k).into(), e.relation.clone());
                        }
                        with_extra(m, e.extra)
                    })
                    .collect()
            };
            json!({ "nodes": nodes, "edges": edges })
        })
        .boxed()
}

/// Scene-graph JSON that is valid about half of the time: a clean graph with up to three
/// defects (duplicate, empty, wrongly typed or dangling ids, empty or missing labels and
/// relations, self-loops, over-limit sizes, bad top-level shapes).
fn near_graph() -> BoxedStrategy<Value> {
    (
        clean_graph(),
        prop_oneof![
            5 => Just(Vec::new()),
            5 => prop::collection::vec((defect(), any::<prop::sample::Index>()), 1..4),
        ],
    )
        .prop_map(|(mut graph, defects)| {
            for (d, at) in defects {
                apply(&mut graph, d, at);
            }
            graph
        })
        .boxed()
}

fn frame_value() -> BoxedStrategy<Value> {
    let id = prop_oneof![
        8 => Just(None),
        4 => select(&["a", "b", "a", "", "f1"][..]).prop_map(|s| Some(Value::from(s))),
        2 => any::<i64>().prop_map(|n| Some(Value::from(n))),
        1 => Just(Some(json!(1.25))),
        1 => Just(Some(json!({"x": 1}))),
        1 => Just(Some(Value::Null)),
    ];
    let body = prop_oneof![
        8 => description().prop_map(|d| json!({ "description": d })),
        6 => clean_graph().prop_map(|g| json!({ "graph": g })),
        3 => clean_graph(),
        3 => near_graph().prop_map(|g| json!({ "graph": g })),
        1 => near_graph(),
        1 => Just(json!({ "description": "x".repeat(9000) })),
        1 => Just(json!({ "description": 3 })),
        1 => Just(json!({ "description": "a tree", "graph": {"nodes": []} })),
        1 => arb_json(),
    ];
    (id, body)
        .prop_map(|(id, mut body)| {
            if let (Some(id), Value::Object(m)) = (id, &mut body) {
                m.insert("id".into(), id);
            }
            body
        })
        .boxed()
}

fn location_value() -> BoxedStrategy<Option<Value>> {
    let coord = prop_oneof![
        8 => (-90.0f64..=90.0).prop_map(Value::from),
        2 => (-200.0f64..200.0).prop_map(Value::from),
        1 => any::<i64>().prop_map(Value::from),
        1 => Just(Value::from(f64::MAX)),
        1 => Just(Value::from("40.7")),
        1 => Just(Value::Null),
    ];
    prop_oneof![
        20 => (coord.clone(), coord).prop_map(|(lat, lon)| Some(json!({"lat": lat, "lon": lon}))),
        1 => Just(Some(json!({"lat": 1.0, "lon": 2.0, "alt": 3.0}))),
        1 => Just(Some(json!({"lat": 1.0}))),
        1 => Just(Some(json!([1.0, 2.0]))),
        1 => Just(None),
    ]
    .boxed()
}

/// A traversal JSONL line (as a value), or a bare frames array.
fn traversal_value() -> BoxedStrategy<Value> {
    let key = prop_oneof![
        12 => "[a-z0-9-]{1,12}".prop_map(Value::from),
        1 => select(&["", " "][..]).prop_map(Value::from),
        1 => any::<i64>().prop_map(Value::from),
        1 => Just(Value::Null),
    ];
    let traversal = prop_oneof![
        2 => Just(None),
        2 => Just(Some(Value::from("t1"))),
        1 => Just(Some(Value::Null)),
        1 => Just(Some(json!(5))),
    ];
    (
        prop::collection::vec(frame_value(), 0..4),
        key,
        select(&["place", "place", "place", "key", "name"][..]),
        traversal,
        location_value(),
        0u8..24,
    )
        .prop_map(|(frames, key, key_name, traversal, location, shape)| {
            if shape == 0 {
                return Value::Array(frames);
            }
            let mut m = Map::new();
            m.insert(key_name.into(), key);
            if let Some(t) = traversal {
                m.insert("traversal".into(), t);
            }
            if let Some(l) = location {
                m.insert("location".into(), l);
            }
            let frames = match shape {
                1 => json!({"not": "an array"}),
                _ => Value::Array(frames),
            };
            if shape != 2 {
                m.insert("frames".into(), frames);
            }
            Value::Object(m)
        })
        .boxed()
}

// ---------------------------------------------------------------- checks

/// An independent reading of the validation rules (README: unique non-empty ids, non-empty
/// labels, no dangling edges, no self-loops, size limits).
fn reference_valid(g: &SceneGraph, l: &GraphLimits) -> bool {
    let mut ids = HashSet::new();
    g.nodes.len() <= l.max_nodes
        && g.edges.len() <= l.max_edges
        && g.nodes.iter().all(|n| {
            !n.id.trim().is_empty()
                && ids.insert(n.id.as_str())
                && !n.label.trim().is_empty()
                && n.label.chars().count() <= l.max_label_chars
                && n.attributes.len() <= l.max_attributes
                && n.attributes
                    .iter()
                    .all(|a| a.chars().count() <= l.max_attribute_chars)
        })
        && g.edges.iter().all(|e| {
            ids.contains(e.source.as_str())
                && ids.contains(e.target.as_str())
                && e.source != e.target
                && !e.relation.trim().is_empty()
        })
}

/// Deserialise; on success check validation and, for accepted graphs, normalisation.
/// Returns the normalised graph when the input was accepted.
fn accept(value: &Value) -> Result<Option<SceneGraph>, TestCaseError> {
    let from_value = serde_json::from_value::<SceneGraph>(value.clone());
    let from_str = serde_json::from_str::<SceneGraph>(&value.to_string());
    match (&from_value, &from_str) {
        (Ok(a), Ok(b)) => prop_assert_eq!(a, b, "from_value and from_str disagree"),
        (Err(_), Err(_)) => {}
        _ => prop_assert!(false, "from_value {from_value:?} vs from_str {from_str:?}"),
    }
    let g = match from_value {
        Ok(g) => g,
        Err(e) => {
            prop_assert!(!e.to_string().is_empty());
            return Ok(None);
        }
    };
    // The kernel takes any graph, valid or not.
    check_kernel(&g, &g)?;
    let limits = GraphLimits::default();
    let verdict = validate(&g, &limits);
    prop_assert_eq!(
        verdict.is_ok(),
        reference_valid(&g, &limits),
        "validate disagrees with the rules: {:?}",
        verdict
    );
    let accepted = BUILDER.accept_graph(4, &g);
    if let Err(e) = verdict {
        prop_assert!(!e.to_string().is_empty());
        prop_assert_eq!(
            accepted,
            Err(PlaceError::InvalidGraph {
                index: 4,
                source: e
            })
        );
        return Ok(None);
    }

    // Normalising a valid graph keeps it well-formed ...
    let n = normalize(&g, vocab(), NormalizeOptions::default());
    check_normalised(&n, vocab(), true)?;
    // ... and `accept_graph` returns it if it is also within the limits (lower-casing can
    // lengthen a label), else names the frame.
    match (accepted, validate(&n, &limits)) {
        (Ok(a), Ok(())) => prop_assert_eq!(&a, &n),
        (Err(e), Err(source)) => {
            prop_assert_eq!(e, PlaceError::InvalidGraph { index: 4, source });
            return Ok(None);
        }
        (accepted, normalised) => prop_assert!(
            false,
            "accept_graph {:?} but the normalised graph validates as {:?}",
            accepted,
            normalised
        ),
    }
    // Nodes keep their ids and order; only transient ones go.
    let mut rest = g.nodes.iter().map(|n| n.id.as_str());
    for node in &n.nodes {
        prop_assert!(rest.any(|id| id == node.id), "node order or ids changed");
    }
    prop_assert_eq!(
        &normalize(&n, vocab(), NormalizeOptions::default()),
        &n,
        "normalisation is not idempotent"
    );
    let json = serde_json::to_string(&n).expect("serialise");
    prop_assert_eq!(
        &serde_json::from_str::<SceneGraph>(&json).expect("reads back"),
        &n
    );

    let all = normalize(
        &g,
        vocab(),
        NormalizeOptions {
            drop_transient: false,
        },
    );
    check_normalised(&all, vocab(), false)?;
    prop_assert_eq!(all.nodes.len(), g.nodes.len());
    Ok(Some(n))
}

fn check_kernel(a: &SceneGraph, b: &SceneGraph) -> Result<(), TestCaseError> {
    for labelled in [true, false] {
        let ab = sp_kernel(a, b, labelled);
        let ba = sp_kernel(b, a, labelled);
        prop_assert!((0.0..=1.0).contains(&ab), "kernel {} out of [0, 1]", ab);
        prop_assert_eq!(ab.to_bits(), ba.to_bits(), "kernel not symmetric");
        let raw = sp_kernel_raw(a, b, labelled);
        prop_assert!(raw >= 0.0 && raw.is_finite());
        prop_assert_eq!(raw.to_bits(), sp_kernel_raw(b, a, labelled).to_bits());
        let (ma, mb) = (
            SpFeatureMap::from_scene_graph(a, labelled),
            SpFeatureMap::from_scene_graph(b, labelled),
        );
        prop_assert_eq!(sp_kernel_batch(&ma, std::slice::from_ref(&mb)), vec![ab]);
        for (g, m) in [(a, &ma), (b, &mb)] {
            let own = sp_kernel(g, g, labelled);
            if m.is_empty() {
                prop_assert_eq!(own, 0.0);
            } else {
                prop_assert!((own - 1.0).abs() < 1e-9, "self kernel {}", own);
            }
        }
    }
    let shared: f64 = shared_features(a, b).iter().map(|f| f.contribution).sum();
    prop_assert!(
        (shared - sp_kernel(a, b, true)).abs() < 1e-9,
        "shared features sum to {} not the kernel",
        shared
    );
    Ok(())
}

/// DOT output is one balanced `digraph` whose quoted strings are all closed on their line,
/// with one statement per node of either graph.
fn check_dot(dot: &str, query: &SceneGraph, place: &SceneGraph) -> Result<(), TestCaseError> {
    prop_assert!(dot.starts_with("digraph explanation {\n"), "bad start");
    prop_assert!(dot.ends_with("}\n"), "bad end");
    let mut depth = 0i64;
    let mut labels = Vec::new();
    for line in dot.lines() {
        let (mut in_string, mut escaped) = (false, false);
        let mut current = String::new();
        for c in line.chars() {
            if in_string {
                if escaped {
                    current.push(match c {
                        'n' => '\n',
                        c => c,
                    });
                    escaped = false;
                } else if c == '\\' {
                    escaped = true;
                } else if c == '"' {
                    in_string = false;
                    labels.push(std::mem::take(&mut current));
                } else {
                    current.push(c);
                }
                continue;
            }
            match c {
                '"' => in_string = true,
                '{' => depth += 1,
                '}' => {
                    depth -= 1;
                    prop_assert!(depth >= 0, "unbalanced braces in\n{}", dot);
                }
                _ => {}
            }
        }
        prop_assert!(
            !in_string && !escaped,
            "unterminated string in line {:?}",
            line
        );
    }
    prop_assert_eq!(depth, 0, "unbalanced braces in\n{}", dot);
    // Every phrase comes back out of its quotes unchanged (carriage returns are dropped).
    for n in query.nodes.iter().chain(&place.nodes) {
        let phrase = n.phrase().replace('\r', "");
        prop_assert!(
            labels.contains(&phrase),
            "phrase {:?} not in\n{}",
            phrase,
            dot
        );
    }
    let node_lines = dot
        .lines()
        .filter(|l| {
            let l = l.trim_start();
            (l.starts_with('q') || l.starts_with('p'))
                && l.split_once(' ')
                    .is_some_and(|(_, rest)| rest.starts_with("[label="))
        })
        .count();
    prop_assert_eq!(node_lines, query.nodes.len() + place.nodes.len());
    Ok(())
}

/// Kernel, lexical score, explanation and DOT between two accepted graphs.
fn check_pair(
    query: &SceneGraph,
    place: &SceneGraph,
    semantic: f64,
    alpha: f64,
    lambda: f64,
) -> Result<(), TestCaseError> {
    check_kernel(query, place)?;

    let options = Default::default();
    let mut index = LexicalIndex::new(options);
    index.insert(0, &TermCounts::from_graph(place, &options));
    index.insert(1, &TermCounts::from_graph(query, &options));
    index.refresh();
    let q = index.query(&TermCounts::from_graph(query, &options));
    let all: Vec<f64> = (0..2).map(|slot| index.score(&q, slot)).collect();
    for s in &all {
        prop_assert!((-1e-12..=1.0 + 1e-9).contains(s), "lexical score {}", s);
    }
    let lexical = all[0];

    let structural = sp_kernel(query, place, true);
    let score = ScoreBreakdown::fused(semantic, lexical, structural, alpha, lambda)
        .expect("finite scores, weights in [0, 1]");
    prop_assert_eq!(
        score.final_score,
        score.semantic_part + score.lexical_part + score.structural_part
    );
    prop_assert!((score.semantic_part - alpha * (1.0 - lambda) * semantic).abs() < 1e-12);
    prop_assert!((score.lexical_part - alpha * lambda * lexical).abs() < 1e-12);
    prop_assert!((score.structural_part - (1.0 - alpha) * structural).abs() < 1e-12);
    prop_assert!(ScoreBreakdown::fused(semantic, lexical, structural, 1.5, lambda).is_err());
    prop_assert!(ScoreBreakdown::fused(f64::NAN, lexical, structural, alpha, lambda).is_err());

    let options = ExplainOptions::default();
    let e = explain(query, place, score, &lexical_similarity, &options);
    prop_assert_eq!(e.score, score);
    prop_assert_eq!(
        e.correspondences.len() + e.unmatched_query_nodes.len(),
        query.nodes.len()
    );
    prop_assert_eq!(
        e.correspondences.len() + e.unmatched_place_nodes.len(),
        place.nodes.len()
    );
    let (mut qs, mut ps) = (HashSet::new(), HashSet::new());
    for c in &e.correspondences {
        prop_assert!(c.similarity >= options.threshold && c.similarity <= 1.0);
        prop_assert!(
            qs.insert(&c.query_node) && ps.insert(&c.place_node),
            "not one-to-one"
        );
        prop_assert!(query.index_of(&c.query_node).is_some());
        prop_assert!(place.index_of(&c.place_node).is_some());
    }
    prop_assert!(e.matched_edges.len() <= query.edges.len());
    for m in &e.matched_edges {
        prop_assert!(query.edges.iter().any(|q| q.source == m.query_edge.source
            && q.target == m.query_edge.target
            && q.relation == m.query_edge.relation));
    }
    prop_assert!(!e.summary.is_empty());
    let json = serde_json::to_string(&e).expect("explanations serialise");
    prop_assert!(json.contains("\"final\""));
    check_dot(&e.to_dot(query, place), query, place)?;
    Ok(())
}

fn check_merge(frames: &[Frame]) -> Result<SceneGraph, TestCaseError> {
    let options = MergeOptions::default();
    let merged = merge_frames(frames, &options);
    check_normalised(&merged, vocab(), true)?;
    prop_assert_eq!(validate(&merged, &place_limits()), Ok(()));
    let ids: HashSet<&str> = frames.iter().map(|f| f.id.as_str()).collect();
    for n in &merged.nodes {
        prop_assert!(!n.frames.is_empty() && n.frames.iter().all(|f| ids.contains(f.as_str())));
    }
    for e in &merged.edges {
        prop_assert!(!e.frames.is_empty() && e.frames.iter().all(|f| ids.contains(f.as_str())));
    }
    // Canonical: independent of frame order, and of repeated frames.
    let mut reversed = frames.to_vec();
    reversed.reverse();
    reversed.extend(frames.first().cloned());
    prop_assert_eq!(
        serde_json::to_string(&merge_frames(&reversed, &options)).unwrap(),
        serde_json::to_string(&merged).unwrap(),
        "merge depends on frame order"
    );
    Ok(merged)
}

// ---------------------------------------------------------------- properties

proptest! {
    #![proptest_config(config(256))]

    /// Arbitrary JSON: deserialisation, `frames_from_json` and `parse_line` fail cleanly.
    #[test]
    fn arbitrary_json(value in arb_json()) {
        accept(&value)?;
        let _ = frames_from_json(value.clone()).map_err(|e| e.to_string());
        let _ = parse_line(1, &value.to_string()).map_err(|e| e.to_string());
    }

    /// Arbitrary text (often a cut-off JSON document) as a traversal line.
    #[test]
    fn arbitrary_lines(
        value in traversal_value(),
        cut in any::<prop::sample::Index>(),
        junk in "(?s).{0,40}",
    ) {
        let text = value.to_string();
        let boundaries: Vec<usize> =
            text.char_indices().map(|(i, _)| i).chain([text.len()]).collect();
        let prefix = &text[..boundaries[cut.index(boundaries.len())]];
        for line in [prefix.to_owned(), format!("{prefix}{junk}"), junk.clone()] {
            let _ = parse_line(7, &line).map_err(|e| e.to_string());
        }
    }

    /// Near-valid scene-graph JSON through validation, normalisation and a one-frame merge.
    #[test]
    fn near_valid_graph(value in near_graph()) {
        if let Some(n) = accept(&value)? {
            let merged = check_merge(&[Frame::new(n.clone())])?;
            prop_assert_eq!(merged.nodes.len(), n.nodes.len());
            prop_assert!(merged.edges.len() <= n.edges.len());
        }
    }

    /// Two graphs: merge, `PlaceBuilder::build`, kernel, lexical score, explanation, DOT.
    #[test]
    fn graph_pairs(
        a in near_graph(),
        b in near_graph(),
        semantic in -1.0f64..=1.0,
        alpha in 0.0f64..=1.0,
        lambda in prop_oneof![Just(0.0), 0.0f64..=1.0],
    ) {
        let (na, nb) = (accept(&a)?, accept(&b)?);
        // Whatever was deserialised, the kernel and the explanation must not panic.
        if let (Ok(ga), Ok(gb)) = (
            serde_json::from_value::<SceneGraph>(a.clone()),
            serde_json::from_value::<SceneGraph>(b.clone()),
        ) {
            check_kernel(&ga, &gb)?;
            let score = ScoreBreakdown::new(0.5, 0.5, 0.5).expect("score");
            let e = explain(&ga, &gb, score, &lexical_similarity, &ExplainOptions::default());
            let dot = e.to_dot(&ga, &gb);
            prop_assert!(dot.starts_with("digraph") && dot.ends_with("}\n"), "bad DOT");
        }
        let (Some(na), Some(nb)) = (na, nb) else {
            return Ok(());
        };
        check_pair(&na, &nb, semantic, alpha, lambda)?;
        check_merge(&[Frame::with_id("a", na.clone()), Frame::with_id("b", nb.clone())])?;

        let (ga, gb): (SceneGraph, SceneGraph) =
            (serde_json::from_value(a).unwrap(), serde_json::from_value(b).unwrap());
        let frames = [
            FrameInput::Graph { id: None, graph: ga },
            FrameInput::Graph { id: Some("b".into()), graph: gb },
        ];
        let place = BUILDER.build(&frames);
        prop_assert!(place.is_ok(), "two valid frames, yet {:?}", place);
        let place = place.unwrap();
        check_normalised(&place, vocab(), true)?;
        check_pair(&na, &place, semantic, alpha, lambda)?;
    }

    /// Frames and traversal lines: `frames_from_json`, `parse_line` and `build` agree, and
    /// every place they build is valid.
    #[test]
    fn traversal_lines(value in traversal_value()) {
        let frames = frames_from_json(value.clone());
        let line = parse_line(3, &value.to_string());
        match &line {
            Ok(record) => {
                prop_assert!(record.location.is_valid());
                prop_assert!(!record.key.trim().is_empty());
                prop_assert_eq!(Ok(&record.frames), frames.as_ref());
            }
            Err(e) => prop_assert!(e.to_string().starts_with("line 3: ")),
        }
        match frames {
            Ok(frames) => match BUILDER.build(&frames) {
                Ok(place) => {
                    check_normalised(&place, vocab(), true)?;
                    prop_assert_eq!(validate(&place, &place_limits()), Ok(()));
                    prop_assert!(!frames.is_empty());
                }
                Err(e) => prop_assert!(!e.to_string().is_empty()),
            },
            Err(e) => prop_assert!(e.to_string().starts_with("frame ")),
        }
    }
}

/// Structure of any merge output, whatever went in: ids `n1`, `n2`, … unique, edges between
/// distinct existing nodes, provenance naming input frames.
fn check_merge_structure(frames: &[Frame], merged: &SceneGraph) -> Result<(), TestCaseError> {
    let frame_ids: HashSet<&str> = frames.iter().map(|f| f.id.as_str()).collect();
    let mut ids = HashSet::new();
    for (i, n) in merged.nodes.iter().enumerate() {
        prop_assert_eq!(&n.id, &format!("n{}", i + 1));
        ids.insert(n.id.as_str());
        prop_assert!(n.frames.iter().all(|f| frame_ids.contains(f.as_str())));
    }
    for e in &merged.edges {
        prop_assert!(ids.contains(e.source.as_str()) && ids.contains(e.target.as_str()));
        prop_assert!(e.source != e.target, "self-loop {:?}", e);
    }
    Ok(())
}

/// A similarity table for [`explain`]: any `f64`, NaN and infinities included.
fn table_similarity(table: &[f64]) -> impl Fn(&t2g::graph::Node, &t2g::graph::Node) -> f64 + '_ {
    move |q, p| {
        let key = q.phrase().len() * 31 + p.phrase().len() * 7 + q.id.len() + p.label.len();
        table[key % table.len()]
    }
}

proptest! {
    #![proptest_config(config(256))]

    /// Whatever deserialises (valid or not): merging, the kernel and explanations with any
    /// similarity values (NaN, ±∞, out of range) and any threshold do not panic.
    #[test]
    fn unvalidated_graphs(
        a in near_graph(),
        b in near_graph(),
        table in prop::collection::vec(any::<f64>(), 1..16),
        threshold in prop_oneof![Just(0.5), any::<f64>()],
        max_summary_items in 0usize..4,
    ) {
        let (Ok(ga), Ok(gb)) = (
            serde_json::from_value::<SceneGraph>(a),
            serde_json::from_value::<SceneGraph>(b),
        ) else {
            return Ok(());
        };
        let frames = [Frame::new(ga.clone()), Frame::with_id("b", gb.clone())];
        let merged = merge_frames(&frames, &MergeOptions::default());
        check_merge_structure(&frames, &merged)?;
        check_kernel(&ga, &gb)?;
        check_kernel(&ga, &merged)?;

        let options = ExplainOptions { threshold, max_summary_items };
        let score = ScoreBreakdown::new(0.25, 0.75, 0.5).expect("score");
        let similarity = table_similarity(&table);
        let e = explain(&ga, &gb, score, &similarity, &options);
        prop_assert!(e.correspondences.len() <= ga.nodes.len().min(gb.nodes.len()));
        for c in &e.correspondences {
            prop_assert!(c.similarity.is_finite() && c.similarity >= threshold);
        }
        prop_assert!(!e.summary.is_empty());
        let dot = e.to_dot(&ga, &gb);
        prop_assert!(dot.starts_with("digraph") && dot.ends_with("}\n"), "bad DOT");
    }
}

/// Deeply nested text is refused by serde_json's recursion limit, not by a stack overflow.
#[test]
fn deep_nesting_is_an_error() {
    for depth in [127, 128, 129, 1_000, 100_000] {
        for (open, close) in [("[", "]"), ("{\"a\":", "}")] {
            let text = format!("{}1{}", open.repeat(depth), close.repeat(depth));
            assert!(parse_line(1, &text).is_err(), "depth {depth}");
            assert!(serde_json::from_str::<SceneGraph>(&text).is_err());
            let nodes = format!(r#"{{"nodes": [{{"id": 1, "label": "tree", "x": {text}}}]}}"#);
            let _ = serde_json::from_str::<SceneGraph>(&nodes);
        }
    }
    let deep = json!({"nodes": [{"id": 1, "label": "tree", "meta": nested(100)}]});
    assert!(accept(&deep).expect("checks hold").is_some());
}

/// `STRUCTURE_ONLY` is what it says: a graph far over the default limits passes it.
#[test]
fn structure_only_limits_ignore_sizes() {
    let nodes: Vec<Value> = (0..300)
        .map(|i| json!({"id": i, "label": "tree", "attributes": vec!["red"; 20]}))
        .collect();
    let g: SceneGraph = serde_json::from_value(json!({ "nodes": nodes })).expect("graph");
    assert!(validate(&g, &GraphLimits::default()).is_err());
    assert_eq!(validate(&g, &STRUCTURE_ONLY), Ok(()));
}

/// The generators reach every outcome: accepted and refused graphs, lines that build a
/// place and lines that do not (a guard against a generator that only produces junk).
#[test]
fn generators_reach_every_outcome() {
    use proptest::strategy::ValueTree;
    use proptest::test_runner::TestRunner;

    let mut runner = TestRunner::deterministic();
    let (mut accepted, mut edges, mut refused) = (0, 0, 0);
    for _ in 0..300 {
        let value = near_graph().new_tree(&mut runner).unwrap().current();
        match accept(&value).expect("checks hold") {
            Some(g) => {
                accepted += 1;
                edges += g.edges.len();
            }
            None => refused += 1,
        }
    }
    let (mut built, mut lines_ok, mut failed) = (0, 0, 0);
    for _ in 0..300 {
        let value = traversal_value().new_tree(&mut runner).unwrap().current();
        if parse_line(1, &value.to_string()).is_ok() {
            lines_ok += 1;
        }
        match frames_from_json(value).map(|f| BUILDER.build(&f)) {
            Ok(Ok(_)) => built += 1,
            _ => failed += 1,
        }
    }
    eprintln!(
        "near-valid graphs: {accepted} accepted ({edges} edges), {refused} refused; \
         traversal values: {lines_ok} lines read, {built} places built, {failed} failed"
    );
    assert!(accepted >= 60 && refused >= 60 && edges >= 100);
    assert!(lines_ok >= 20 && built >= 30 && failed >= 30);
}
