//! The `t2g graph` commands as a user runs them: a real process, stdin in, stdout out.

mod support;

use std::io::Write;
use std::process::{Command, Output, Stdio};

use serde_json::Value;
use support::child::ChildGuard;

fn t2g(args: &[&str], stdin: &str) -> Output {
    let mut child = ChildGuard::new(
        Command::new(env!("CARGO_BIN_EXE_t2g"))
            .args(args)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .env_remove("T2G_CONFIG")
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("t2g starts"),
    );
    // A failed write panics with the child still held by the guard, which kills it.
    child
        .child_mut()
        .stdin
        .take()
        .expect("stdin is piped")
        .write_all(stdin.as_bytes())
        .expect("stdin accepts input");
    child.into_inner().wait_with_output().expect("t2g finishes")
}

fn json_out(output: &Output) -> Value {
    assert!(
        output.status.success(),
        "t2g failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).expect("stdout is JSON")
}

fn one_line_error(output: &Output) -> String {
    assert!(!output.status.success(), "expected a failure");
    let stderr = String::from_utf8_lossy(&output.stderr).to_string();
    assert_eq!(stderr.trim_end().lines().count(), 1, "stderr: {stderr}");
    assert!(stderr.starts_with("error: "), "stderr: {stderr}");
    stderr
}

#[test]
fn parse_prose_into_objects_and_relations() {
    let out = json_out(&t2g(
        &["graph", "parse"],
        "a red brick church next to a small park, across the street from a gas station",
    ));
    let labels: Vec<&str> = out["nodes"]
        .as_array()
        .expect("nodes")
        .iter()
        .map(|n| n["label"].as_str().expect("label"))
        .collect();
    assert_eq!(labels, vec!["church", "park", "gas station"]);
    let relations: Vec<&str> = out["edges"]
        .as_array()
        .expect("edges")
        .iter()
        .map(|e| e["relation"].as_str().expect("relation"))
        .collect();
    assert!(relations.contains(&"next to"), "{out}");
    assert!(relations.contains(&"across from"), "{out}");
}

#[test]
fn merge_is_identical_for_reversed_frames() {
    let place: Value =
        serde_json::from_str(include_str!("../docs/examples/place.json")).expect("example");
    let mut reversed = place.clone();
    reversed["frames"].as_array_mut().expect("frames").reverse();
    let a = t2g(&["graph", "merge"], &place.to_string());
    let b = t2g(&["graph", "merge"], &reversed.to_string());
    let merged = json_out(&a);
    assert_eq!(a.stdout, b.stdout);
    let labels: Vec<&str> = merged["nodes"]
        .as_array()
        .expect("nodes")
        .iter()
        .map(|n| n["label"].as_str().expect("label"))
        .collect();
    assert!(labels.contains(&"church"));
    assert!(
        !labels.contains(&"van"),
        "transient objects are dropped: {labels:?}"
    );
    assert!(
        !labels.contains(&"cyclist"),
        "transient objects are dropped: {labels:?}"
    );
    // The bakery appears in two frames with the same attributes: one node, two frames.
    let shop = merged["nodes"]
        .as_array()
        .expect("nodes")
        .iter()
        .find(|n| {
            n["attributes"]
                .as_array()
                .is_some_and(|a| a.iter().any(|v| v == "striped awning"))
        })
        .expect("the bakery is in the merged graph");
    assert_eq!(
        shop["frames"].as_array().expect("provenance").len(),
        2,
        "{shop}"
    );
}

#[test]
fn merge_accepts_an_array_of_graphs() {
    let frames = r#"[
        {"nodes":[{"id":"1","label":"tree","attributes":["tall","green"]},{"id":"2","label":"sign","attributes":["\"GOTHAM\""]}],
         "edges":[{"source":"1","target":"2","relationship":"left of"}]},
        {"nodes":[{"id":"a","label":"Trees","attributes":["tall","green"]}],"edges":[]}
    ]"#;
    let merged = json_out(&t2g(&["graph", "merge"], frames));
    assert_eq!(
        merged["nodes"].as_array().expect("nodes").len(),
        2,
        "{merged}"
    );
    assert_eq!(merged["edges"][0]["relation"], "left of");
}

#[test]
fn stats_of_a_path() {
    let g = r#"{"nodes":[{"id":"1","label":"a"},{"id":"2","label":"b"},{"id":"3","label":"c"}],
               "edges":[{"source":"1","target":"2","relation":"left of"},{"source":"2","target":"3","relation":"left of"}]}"#;
    let s = json_out(&t2g(&["graph", "stats"], g));
    assert_eq!(s["nodes"], 3);
    assert_eq!(s["edges"], 2);
    assert_eq!(s["diameter"], 2);
    assert_eq!(s["connected_components"], 1);
    let density = s["density"].as_f64().expect("density");
    assert!((density - 2.0 / 3.0).abs() < 1e-12);
    let aspl = s["average_shortest_path_length"].as_f64().expect("aspl");
    assert!((aspl - 4.0 / 3.0).abs() < 1e-12);
}

#[test]
fn kernel_matches_reference_values_line_by_line() {
    // REFERENCE.md §1: G1 = path a–b–c, G3 = components a–b and b–c (undirected).
    let g1 = r#"{"nodes":[{"id":"0","label":"a"},{"id":"1","label":"b"},{"id":"2","label":"c"}],"edges":[{"source":"0","target":"1","relation":"near"},{"source":"1","target":"2","relation":"near"}]}"#;
    let g3 = r#"{"nodes":[{"id":"0","label":"a"},{"id":"1","label":"b"},{"id":"2","label":"b"},{"id":"3","label":"c"}],"edges":[{"source":"0","target":"1","relation":"near"},{"source":"2","target":"3","relation":"near"}]}"#;
    let input = format!("{{\"a\":{g1},\"b\":{g3}}}\n\n{{\"a\":{g1},\"b\":{g1}}}\n");
    let out = t2g(&["graph", "kernel"], &input);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let values: Vec<f64> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| {
            let v: Value = serde_json::from_str(l).expect("line is JSON");
            v["sp"].as_f64().expect("sp value")
        })
        .collect();
    assert_eq!(values.len(), 2);
    assert!((values[0] - 0.816497).abs() < 1e-6, "{values:?}");
    assert!((values[1] - 1.0).abs() < 1e-12);
}

#[test]
fn errors_are_one_line_with_a_failing_status() {
    let e = one_line_error(&t2g(&["graph", "merge"], "{not json"));
    assert!(e.contains("not valid JSON"), "{e}");
    let e = one_line_error(&t2g(
        &["graph", "stats"],
        r#"{"nodes":[{"id":"1","label":"tree"}],"edges":[{"source":"1","target":"9","relation":"near"}]}"#,
    ));
    assert!(e.contains("unknown node id \"9\""), "{e}");
    let e = one_line_error(&t2g(&["graph", "kernel"], "{\"a\": 1}\n"));
    assert!(e.contains("line 1"), "{e}");
    let e = one_line_error(&t2g(&["graph", "parse"], &"word ".repeat(2000)));
    assert!(e.contains("max_text_bytes"), "{e}");
    let e = one_line_error(&t2g(
        &["graph", "merge"],
        r#"{"frames":[{"description":42}]}"#,
    ));
    assert!(e.contains("frame 0"), "{e}");
}

#[test]
fn kernel_compares_arbitrary_graphs_as_given() {
    // Numeric labels, an edge without a relation and a self-loop: none changes a shortest
    // path, so the pair is compared rather than refused. Labels are not normalised here.
    let a = r#"{"nodes":[{"id":0,"label":0},{"id":1,"label":1},{"id":2,"label":"Trees"}],
               "edges":[{"source":0,"target":1},{"source":1,"target":1},{"source":1,"target":2}]}"#;
    let b = r#"{"nodes":[{"id":"x","label":"0"},{"id":"y","label":"1"},{"id":"z","label":"tree"}],
               "edges":[{"source":"x","target":"y","relation":"near"},{"source":"y","target":"z","relation":"near"}]}"#;
    let line = format!(
        "{{\"a\":{},\"b\":{}}}\n",
        a.replace('\n', " "),
        b.replace('\n', " ")
    );
    let out = t2g(&["graph", "kernel"], &line);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).expect("JSON line");
    // Shared features: (0,1,1) twice; "Trees" ≠ "tree", so 2 of 6 ordered pairs agree.
    assert!(
        (v["sp"].as_f64().expect("sp") - 2.0 / 6.0).abs() < 1e-12,
        "{v}"
    );
    let unlabelled = t2g(&["graph", "kernel", "--unlabelled"], &line);
    let v: Value = serde_json::from_slice(&unlabelled.stdout).expect("JSON line");
    assert!((v["sp"].as_f64().expect("sp") - 1.0).abs() < 1e-12, "{v}");
}

#[test]
fn coverage_reports_kept_words_and_losses() {
    let dir = tempfile::tempdir().expect("tmp");
    let file = dir.path().join("t.jsonl");
    // "cafe" stays as the written head of restaurant; "far" is part of a position-in-image
    // phrase, dropped by the rules (a loss); the car and its colour leave the graph on purpose.
    std::fs::write(
        &file,
        concat!(
            r#"{"place": "a", "location": {"lat": 1, "lon": 2}, "frames": ["#,
            r#"{"description": "A red brick church next to a tall tree and a blue car."},"#,
            r#"{"description": "A cafe with a glorbish awning on the far left."}]}"#,
            "\n"
        ),
    )
    .expect("write");
    let out = json_out(&t2g(
        &[
            "graph",
            "coverage",
            file.to_str().expect("utf-8 path"),
            "--examples",
            "5",
        ],
        "",
    ));
    let frames = &out["frames"];
    assert_eq!(frames["descriptions"], 2, "{out}");
    assert_eq!(frames["transient_object_words"], 1, "blue: {out}");
    let content = frames["content_words"].as_u64().expect("count");
    let kept = frames["kept_words"].as_u64().expect("count");
    assert!(kept < content && kept >= 5, "{out}");
    let pct = frames["kept_percent"].as_f64().expect("percent");
    assert!((pct - 100.0 * kept as f64 / content as f64).abs() < 1e-9);
    let lost: u64 = ["canonicalised", "attribute_dropped", "not_parsed"]
        .iter()
        .map(|k| frames["losses"][k]["words"].as_u64().expect("words"))
        .sum();
    assert_eq!(kept + lost, content, "{out}");
    assert_eq!(out["places"]["descriptions"], 1);
    let examples = out["examples"].as_array().expect("examples");
    assert_eq!(examples.len(), 1, "only the cafe lost words: {out}");
    assert_eq!(examples[0]["frame"], 1);
}

#[test]
fn coverage_of_a_missing_file_is_a_one_line_error() {
    let err = one_line_error(&t2g(&["graph", "coverage", "/nonexistent/x.jsonl"], ""));
    assert!(err.contains("/nonexistent/x.jsonl"), "{err}");
}
