//! `t2g eval --json --report` end to end on the small fixture traversal, used as both database
//! and queries: a real phrase encoder (run scripts/setup-models.sh first) and the trained GAT
//! in models/gat.

use std::process::Command;

const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/traversal-small.jsonl"
);

fn t2g_eval(extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_t2g"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["eval", "--database", FIXTURE, "--queries", FIXTURE])
        .args(["--radius-m", "25", "--k", "1,5,10,20"])
        .args(extra)
        .output()
        .expect("t2g runs")
}

#[test]
fn writes_json_and_a_report_with_self_retrieval_at_100() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let json = tmp.path().join("out.json");
    let report = tmp.path().join("report/nested");
    let run = t2g_eval(&[
        "--alpha-strategy",
        "constant",
        "--alpha-strategy",
        "logistic,constant",
        "--exhaustive",
        "--json",
        json.to_str().expect("utf-8 path"),
        "--report",
        report.to_str().expect("utf-8 path"),
    ]);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "t2g eval failed: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(stdout.contains("R@1"), "{stdout}");
    assert!(stdout.contains("timings"), "{stdout}");

    let out: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("--json file")).expect("JSON");
    assert_eq!(out["queries"], 10);
    assert_eq!(out["queries_without_positive"], 0);
    assert_eq!(out["exhaustive"], true);
    assert_eq!(
        out["alpha_strategies"],
        serde_json::json!(["constant", "logistic"])
    );
    let rows = out["rows"].as_array().expect("rows");
    for row in rows {
        for k in ["1", "5", "10", "20"] {
            let r = row["recall"][k].as_f64().expect("recall value");
            assert!((0.0..=100.0).contains(&r), "{row}");
        }
    }
    let row = |name: &str| rows.iter().find(|r| r["name"] == name);
    // The queries are the database: raw-text TF-IDF finds each place itself first.
    let bigram = row("tfidf-raw-bigram").expect("tfidf-raw-bigram row");
    assert_eq!(bigram["recall"]["1"], 100.0);
    // Only the strategies asked for, each once; the α grid is always there.
    assert!(row("gat+sp constant").is_some() && row("gat+sp logistic").is_some());
    assert!(row("gat+sp threshold").is_none());
    let grid = rows.iter().filter(|r| r["kind"] == "alpha_grid").count();
    assert_eq!(grid, 11);

    let timings = &out["timings"];
    assert_eq!(timings["queries"], 10);
    for field in [
        "build_ms_per_query",
        "encode_ms_per_query",
        "search_ms_per_query",
        "rerank_ms_per_query",
    ] {
        let ms = timings[field].as_f64().expect(field);
        assert!(ms.is_finite() && ms >= 0.0, "{field} = {ms}");
    }
    let profile = timings["profile"].as_str().expect("profile");
    assert!(profile == "debug" || profile == "release");
    assert_eq!(out["graph_stats"]["database"]["places"], 10);

    // The report: results.json is the --json output, plus Markdown and figures.
    let results: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(report.join("results.json")).expect("results.json"),
    )
    .expect("results JSON");
    assert_eq!(results["rows"], out["rows"]);
    let md = std::fs::read_to_string(report.join("report.md")).expect("report.md");
    assert!(md.contains("| tfidf-raw-bigram | - | 100.0 |"), "{md}");
    assert!(md.contains("## Timings") && md.contains("## Graph statistics"));
    assert!(md.contains("--exhaustive"), "the command line is recorded");
    for stem in ["graph-stats", "recall-vs-alpha"] {
        let png = std::fs::read(report.join(format!("{stem}.png"))).expect("png");
        assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"), "{stem}.png");
        let svg = std::fs::read_to_string(report.join(format!("{stem}.svg"))).expect("svg");
        assert!(svg.contains("<svg"), "{stem}.svg");
    }
}

#[test]
fn an_unknown_alpha_strategy_lists_the_choices() {
    let run = t2g_eval(&["--alpha-strategy", "magic"]);
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("magic"), "{stderr}");
    for choice in ["constant", "threshold", "logistic"] {
        assert!(stderr.contains(choice), "{stderr}");
    }
}

#[test]
fn absent_share_adds_the_confidence_block_and_its_figure() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let json = tmp.path().join("out.json");
    let report = tmp.path().join("report");
    let run = t2g_eval(&[
        "--alpha-strategy",
        "constant",
        "--absent-share",
        "0.5",
        "--json",
        json.to_str().expect("utf-8 path"),
        "--report",
        report.to_str().expect("utf-8 path"),
    ]);
    assert!(
        run.status.success(),
        "t2g eval failed: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(stdout.contains("| confidence |"), "{stdout}");
    let out: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("--json file")).expect("JSON");
    let c = &out["confidence"];
    assert_eq!(c["queries"], 10);
    let absent = c["absent"].as_u64().expect("absent count");
    assert!(
        (1..10).contains(&absent),
        "a share of the queries is absent: {c}"
    );
    // Absent queries are never right: their places were hidden from them.
    assert!(
        c["correct"].as_u64().expect("correct") <= 10 - absent,
        "{c}"
    );
    let methods = c["methods"].as_array().expect("methods");
    assert_eq!(methods.len(), 3, "the model and two baselines");
    for m in methods {
        let ap = m["average_precision"].as_f64().expect("AP");
        let ece = m["ece"].as_f64().expect("ECE");
        assert!(
            (0.0..=1.0).contains(&ap) && (0.0..=1.0).contains(&ece),
            "{m}"
        );
        assert_eq!(m["reliability"].as_array().map(Vec::len), Some(10), "{m}");
        assert_eq!(
            m["operating_points"].as_array().map(Vec::len),
            Some(3),
            "{m}"
        );
    }
    for f in ["confidence.svg", "confidence.png"] {
        assert!(report.join(f).is_file(), "{f} written");
    }
    let md = std::fs::read_to_string(report.join("report.md")).expect("report.md");
    assert!(
        md.contains("not in the map") && md.contains("confidence.svg"),
        "{md}"
    );
}
