use super::*;
use crate::graph::Edge;
use crate::kernel::sp_kernel;

fn node(id: &str, label: &str, attrs: &[&str]) -> Node {
    Node::new(id, label, attrs.iter().map(|a| (*a).to_owned()).collect())
}

fn graph(nodes: Vec<Node>, edges: &[(&str, &str, &str)]) -> SceneGraph {
    SceneGraph {
        nodes,
        edges: edges.iter().map(|&(s, t, r)| Edge::new(s, t, r)).collect(),
    }
}

fn query_place() -> (SceneGraph, SceneGraph) {
    let query = graph(
        vec![
            node("q1", "church", &["red", "brick"]),
            node("q2", "park", &[]),
            node("q3", "gas station", &[]),
        ],
        &[("q1", "q2", "next to"), ("q3", "q1", "left of")],
    );
    let place = graph(
        vec![
            node("p1", "church", &["red", "brick"]),
            node("p2", "park", &["green"]),
            node("p3", "bench", &[]),
        ],
        &[("p1", "p2", "next to"), ("p3", "p2", "near")],
    );
    (query, place)
}

fn score() -> ScoreBreakdown {
    ScoreBreakdown::new(0.75, 0.56, 0.8).expect("valid score")
}

/// The explanation with the fixture score, lexical similarity and default options.
fn explain_default(query: &SceneGraph, place: &SceneGraph) -> Explanation {
    explain(
        query,
        place,
        score(),
        &lexical_similarity,
        &ExplainOptions::default(),
    )
}

fn ids(c: &[Correspondence]) -> Vec<(&str, &str)> {
    c.iter()
        .map(|c| (c.query_node.as_str(), c.place_node.as_str()))
        .collect()
}

#[test]
fn lexical_similarity_components() {
    let a = node("1", "church", &["red", "brick"]);
    assert_eq!(
        lexical_similarity(&a, &node("2", "Church", &["Red", "brick"])),
        1.0
    );
    // Labels equal, attributes {red, brick} vs {red}: Jaccard 1/2.
    let half = lexical_similarity(&a, &node("2", "church", &["red"]));
    assert!((half - 0.8).abs() < 1e-12, "{half}");
    // Labels differ, attributes identical.
    let attrs_only = lexical_similarity(&a, &node("2", "chapel", &["red", "brick"]));
    assert!((attrs_only - 0.4).abs() < 1e-12);
    assert_eq!(lexical_similarity(&a, &node("2", "park", &["green"])), 0.0);
    // Unattributed nodes with equal labels are identical.
    assert_eq!(
        lexical_similarity(&node("1", "park", &[]), &node("2", "park", &[])),
        1.0
    );
}

#[test]
fn quoted_signage_counts_fully() {
    let a = node("1", "sign", &["\"Joe's Diner\""]);
    let b = node("2", "sign", &["\"JOE'S DINER\"", "red", "neon"]);
    assert_eq!(lexical_similarity(&a, &b), 1.0);
    // Without the signage bonus the word Jaccard would be 2/4.
    let c = node("3", "sign", &["joe's diner", "red", "neon"]);
    assert!((lexical_similarity(&a, &c) - (0.6 + 0.4 * 0.5)).abs() < 1e-12);
    // Different signage text: plain Jaccard ({joe's, diner} vs {bob's, diner} = 1/3).
    let d = node("4", "sign", &["\"Bob's Diner\""]);
    assert!((lexical_similarity(&a, &d) - (0.6 + 0.4 / 3.0)).abs() < 1e-12);
}

#[test]
fn church_park_gas_station_vs_church_park_bench() {
    let (query, place) = query_place();
    let e = explain_default(&query, &place);
    assert_eq!(ids(&e.correspondences), vec![("q1", "p1"), ("q2", "p2")]);
    let church = &e.correspondences[0];
    assert_eq!(church.query_phrase, "red brick church");
    assert_eq!(church.place_phrase, "red brick church");
    assert_eq!(
        (church.query_label.as_str(), church.place_label.as_str()),
        ("church", "church")
    );
    assert_eq!(church.similarity, 1.0);
    assert!((e.correspondences[1].similarity - 0.6).abs() < 1e-12);
    assert_eq!(e.correspondences[1].place_phrase, "green park");

    assert_eq!(
        e.matched_edges,
        vec![EdgeMatch {
            query_edge: EdgeRef {
                source: "q1".into(),
                target: "q2".into(),
                relation: "next to".into()
            },
            place_edge: EdgeRef {
                source: "p1".into(),
                target: "p2".into(),
                relation: "next to".into()
            },
            inverse: false,
        }]
    );
    assert_eq!(
        e.unmatched_query_nodes,
        vec![NodeRef {
            id: "q3".into(),
            label: "gas station".into(),
            phrase: "gas station".into()
        }]
    );
    assert_eq!(e.unmatched_place_nodes.len(), 1);
    assert_eq!(e.unmatched_place_nodes[0].id, "p3");

    let total: f64 = e.shared_sp_features.iter().map(|f| f.contribution).sum();
    assert!((total - sp_kernel(&query, &place, true)).abs() < 1e-12);
    assert!(
        e.shared_sp_features
            .iter()
            .any(|f| f.label_u == "church" && f.label_v == "park" && f.distance == 1)
    );
    assert_eq!(e.score, score());
}

#[test]
fn inverse_relations_match_swapped_direction() {
    let query = graph(
        vec![
            node("a", "tree", &[]),
            node("b", "sign", &[]),
            node("c", "car", &[]),
            node("d", "lamp", &[]),
        ],
        &[
            ("a", "b", "left of"),
            ("c", "d", "above"),
            ("a", "c", "in front of"),
            ("b", "d", "left of"),
        ],
    );
    let place = graph(
        vec![
            node("x", "tree", &[]),
            node("y", "sign", &[]),
            node("z", "car", &[]),
            node("w", "lamp", &[]),
        ],
        &[
            ("y", "x", "right of"), // inverse of a left of b
            ("w", "z", "below"),    // inverse of c above d
            ("x", "z", "in front of"),
            ("y", "w", "right of"), // contradicts b left of d
        ],
    );
    let e = explain_default(&query, &place);
    assert_eq!(e.correspondences.len(), 4);
    let got: Vec<(&str, &str, bool)> = e
        .matched_edges
        .iter()
        .map(|m| {
            (
                m.query_edge.relation.as_str(),
                m.place_edge.relation.as_str(),
                m.inverse,
            )
        })
        .collect();
    assert_eq!(
        got,
        vec![
            ("left of", "right of", true),
            ("above", "below", true),
            ("in front of", "in front of", false),
        ]
    );
    assert_eq!(e.matched_edges[0].place_edge.source, "y");
    assert_eq!(e.matched_edges[0].place_edge.target, "x");
}

/// Similarity by id pair, 0 elsewhere.
fn table(pairs: &'static [(&'static str, &'static str, f64)]) -> impl Fn(&Node, &Node) -> f64 {
    move |q: &Node, p: &Node| {
        pairs
            .iter()
            .find(|(a, b, _)| *a == q.id && *b == p.id)
            .map_or(0.0, |t| t.2)
    }
}

#[test]
fn hungarian_beats_greedy() {
    // Greedy takes A–X (0.9) and is left with B–Y (0.1, below threshold): total 1.0.
    // The optimum is A–Y + B–X = 1.6.
    let sim = table(&[
        ("A", "X", 0.9),
        ("A", "Y", 0.8),
        ("B", "X", 0.8),
        ("B", "Y", 0.1),
    ]);
    let query = graph(vec![node("A", "a", &[]), node("B", "b", &[])], &[]);
    let place = graph(vec![node("X", "x", &[]), node("Y", "y", &[])], &[]);
    let e = explain(&query, &place, score(), &sim, &ExplainOptions::default());
    assert_eq!(ids(&e.correspondences), vec![("A", "Y"), ("B", "X")]);
    assert_eq!(e.correspondences[0].similarity, 0.8);
    assert!(e.unmatched_query_nodes.is_empty());
    assert!(e.unmatched_place_nodes.is_empty());
}

#[test]
fn more_query_than_place_nodes_is_transposed() {
    let sim = table(&[
        ("A", "X", 0.9),
        ("A", "Y", 0.8),
        ("B", "X", 0.8),
        ("B", "Y", 0.1),
        ("C", "X", 0.7),
        ("C", "Y", 0.6),
    ]);
    let query = graph(
        vec![
            node("A", "a", &[]),
            node("B", "b", &[]),
            node("C", "c", &[]),
        ],
        &[],
    );
    let place = graph(vec![node("X", "x", &[]), node("Y", "y", &[])], &[]);
    let e = explain(&query, &place, score(), &sim, &ExplainOptions::default());
    // Best: A–Y 0.8 + B–X 0.8 = 1.6 (A–X + C–Y = 1.5, C–X + A–Y = 1.5).
    assert_eq!(ids(&e.correspondences), vec![("A", "Y"), ("B", "X")]);
    assert_eq!(e.unmatched_query_nodes.len(), 1);
    assert_eq!(e.unmatched_query_nodes[0].id, "C");
}

#[test]
fn threshold_filters_assigned_pairs() {
    let (query, place) = query_place();
    let options = ExplainOptions {
        threshold: 0.7,
        ..ExplainOptions::default()
    };
    let e = explain(&query, &place, score(), &lexical_similarity, &options);
    assert_eq!(ids(&e.correspondences), vec![("q1", "p1")]);
    assert!(e.matched_edges.is_empty());
    assert_eq!(e.unmatched_query_nodes.len(), 2);
}

#[test]
fn empty_graphs() {
    let empty = SceneGraph::default();
    let (query, _) = query_place();
    let opts = ExplainOptions::default();

    let e = explain(&empty, &empty, score(), &lexical_similarity, &opts);
    assert!(e.correspondences.is_empty() && e.matched_edges.is_empty());
    assert!(e.unmatched_query_nodes.is_empty() && e.unmatched_place_nodes.is_empty());
    assert!(e.shared_sp_features.is_empty());
    assert!(
        e.summary.starts_with("The query has no objects."),
        "{}",
        e.summary
    );

    let e = explain(&query, &empty, score(), &lexical_similarity, &opts);
    assert!(e.correspondences.is_empty());
    assert_eq!(e.unmatched_query_nodes.len(), 3);
    assert!(
        e.summary.starts_with("Matched 0 of 3 query objects."),
        "{}",
        e.summary
    );
    assert!(e.summary.contains("No query relations agree."));

    let e = explain(&empty, &query, score(), &lexical_similarity, &opts);
    assert_eq!(e.unmatched_place_nodes.len(), 3);
    let dot = e.to_dot(&empty, &query);
    assert!(dot.contains("cluster_query") && dot.contains("cluster_place"));
}

#[test]
fn score_is_exactly_additive() {
    for &(sem, st, alpha) in &[
        (0.75, 0.56, 0.8),
        (0.1, 0.7, 0.3),
        (0.333_333, 0.123_456_7, 0.61),
        (1.0, 0.0, 0.0),
        (0.0, 1.0, 1.0),
    ] {
        let s = ScoreBreakdown::new(sem, st, alpha).expect("valid");
        assert_eq!(s.semantic_part, alpha * sem);
        assert_eq!(s.structural_part, (1.0 - alpha) * st);
        assert!(s.final_score == s.semantic_part + s.structural_part);
    }
    let s = score();
    assert!((s.final_score - 0.712).abs() < 1e-12);
}

#[test]
fn score_rejects_invalid_inputs() {
    assert_eq!(
        ScoreBreakdown::new(0.5, 0.5, 1.5),
        Err(ExplainError::InvalidAlpha(1.5))
    );
    assert_eq!(
        ScoreBreakdown::new(0.5, 0.5, -0.1),
        Err(ExplainError::InvalidAlpha(-0.1))
    );
    assert!(matches!(
        ScoreBreakdown::new(0.5, 0.5, f64::NAN),
        Err(ExplainError::InvalidAlpha(a)) if a.is_nan()
    ));
    assert!(matches!(
        ScoreBreakdown::new(f64::INFINITY, 0.5, 0.5),
        Err(ExplainError::NonFinite {
            name: "semantic",
            ..
        })
    ));
    assert!(matches!(
        ScoreBreakdown::new(0.5, f64::NAN, 0.5),
        Err(ExplainError::NonFinite {
            name: "structural",
            ..
        })
    ));
    assert!(
        ScoreBreakdown::new(0.5, 0.5, 2.0)
            .unwrap_err()
            .to_string()
            .contains("alpha")
    );
}

#[test]
fn summary_contents() {
    let (query, place) = query_place();
    let e = explain_default(&query, &place);
    assert_eq!(
        e.summary,
        "Matched 2 of 3 query objects: red brick church ↔ red brick church (1.00), \
         park ↔ green park (0.60). 1 relation agrees (red brick church next to park). \
         Not found at this place: gas station. \
         Score 0.712 = 0.80 × semantic 0.750 + 0.20 × structural 0.560."
    );
}

#[test]
fn summary_truncates_long_lists() {
    let labels = ["a", "b", "c", "d", "e", "f", "g"];
    let query = graph(
        labels
            .iter()
            .map(|l| node(&format!("q{l}"), l, &[]))
            .collect(),
        &[],
    );
    let place = graph(
        labels
            .iter()
            .map(|l| node(&format!("p{l}"), l, &[]))
            .collect(),
        &[],
    );
    let e = explain_default(&query, &place);
    assert_eq!(e.correspondences.len(), 7);
    assert!(
        e.summary.starts_with(
            "Matched 7 of 7 query objects: a ↔ a (1.00), b ↔ b (1.00), c ↔ c (1.00), \
             d ↔ d (1.00), e ↔ e (1.00) and 2 more."
        ),
        "{}",
        e.summary
    );
    let again = explain_default(&query, &place);
    assert_eq!(e.summary, again.summary);
}

#[test]
fn serde_field_names_are_stable() {
    let (query, place) = query_place();
    let e = explain_default(&query, &place);
    let json = serde_json::to_value(&e).expect("serialise");
    for key in [
        "correspondences",
        "matched_edges",
        "unmatched_query_nodes",
        "unmatched_place_nodes",
        "shared_sp_features",
        "score",
        "summary",
    ] {
        assert!(json.get(key).is_some(), "missing {key}");
    }
    assert_eq!(
        json["score"]["final"],
        serde_json::json!(e.score.final_score)
    );
    assert_eq!(json["correspondences"][0]["query_node"], "q1");
    assert_eq!(
        json["matched_edges"][0]["place_edge"]["relation"],
        "next to"
    );
    let back: Explanation = serde_json::from_value(json).expect("deserialise");
    assert_eq!(back, e);
}

#[test]
fn dot_is_well_formed_and_escaped() {
    let query = graph(
        vec![
            node("q1", "sign", &["\"Joe's Diner\""]),
            node("q2", "door", &["blue"]),
        ],
        &[("q1", "q2", "above")],
    );
    let place = graph(
        vec![
            node("p1", "sign", &["\"Joe's Diner\""]),
            node("p2", "door", &["blue"]),
            node("p3", "back\\slash", &[]),
        ],
        &[("p2", "p1", "below"), ("p3", "p2", "near")],
    );
    let e = explain_default(&query, &place);
    assert_eq!(e.matched_edges.len(), 1);
    let dot = e.to_dot(&query, &place);
    assert!(dot.starts_with("digraph"), "{dot}");
    let opens = dot.matches('{').count();
    let closes = dot.matches('}').count();
    assert_eq!(opens, 3);
    assert_eq!(opens, closes);
    assert!(dot.trim_end().ends_with('}'));
    assert!(dot.contains("subgraph cluster_query {"));
    assert!(dot.contains("subgraph cluster_place {"));
    assert!(
        dot.contains(r#"q0 [label="\"Joe's Diner\" sign"];"#),
        "{dot}"
    );
    assert!(dot.contains(r#"p2 [label="back\\slash"];"#), "{dot}");
    assert!(
        dot.contains(r#"q0 -> q1 [label="above", style=bold];"#),
        "{dot}"
    );
    assert!(dot.contains(r#"p1 -> p0 [label="below"];"#), "{dot}");
    let svg = e
        .to_svg(&query, &place, "Why <this> & that")
        .expect("a layout");
    assert!(svg.contains("<svg") && svg.trim_end().ends_with("</svg>"));
    assert!(
        svg.contains("<title>Why &lt;this&gt; &amp; that</title>"),
        "{svg}"
    );
    // Labels are escaped by the writer: the quoted sign text appears as entities or as is,
    // never as a raw tag.
    assert!(svg.contains("Diner"), "node labels are drawn: {svg}");
    assert!(
        svg.contains("#fde68a"),
        "matched nodes are filled amber: {svg}"
    );
    assert!(svg.contains("above"), "relations are labelled: {svg}");
    assert!(dot.contains(r#"q0 -> p0 [style=dashed, dir=none, constraint=false, label="1.00"];"#));
    assert!(dot.contains(r#"q1 -> p1 [style=dashed"#));
    // Every quote inside a label is escaped: unescaped quotes pair up on each line.
    for line in dot.lines() {
        let unescaped = line
            .char_indices()
            .filter(|&(i, c)| c == '"' && !is_escaped(line, i))
            .count();
        assert_eq!(unescaped % 2, 0, "unbalanced quotes in {line}");
    }
}

/// Whether the byte at `i` is preceded by an odd number of backslashes.
fn is_escaped(line: &str, i: usize) -> bool {
    line[..i].chars().rev().take_while(|&c| c == '\\').count() % 2 == 1
}
