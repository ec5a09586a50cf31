//! `t2g train` end to end on a small fixture traversal: a real phrase encoder (run
//! scripts/setup-models.sh first), a real GAT, a checkpoint that loads back.

use std::process::Command;

use t2g::encode::DEFAULT_ENCODER_ID;
use t2g::encode::gat::CheckpointConfig;

const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/traversal-small.jsonl"
);

#[test]
fn trains_validates_and_writes_a_loadable_checkpoint() {
    let out = tempfile::tempdir().expect("temp dir");
    let ckpt = out.path().join("gat");
    let report = out.path().join("report.json");
    let status = Command::new(env!("CARGO_BIN_EXE_t2g"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "train",
            "--train",
            FIXTURE,
            "--val-database",
            FIXTURE,
            "--val-queries",
            FIXTURE,
        ])
        .args([
            "--epochs",
            "2",
            "--batch-size",
            "4",
            "--hidden",
            "16",
            "--seed",
            "3",
        ])
        .arg("--out")
        .arg(&ckpt)
        .arg("--report")
        .arg(&report)
        .output()
        .expect("t2g runs");
    assert!(
        status.status.success(),
        "t2g train failed: {}",
        String::from_utf8_lossy(&status.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).expect("report")).expect("JSON");
    assert_eq!(report["places"], 10);
    // 10 places ~11 m apart: 9 neighbour pairs within 15 m, plus one frame split each.
    assert_eq!(report["pairs"], 19);
    assert_eq!(report["epochs"].as_array().expect("epochs").len(), 2);
    let r1 = report["best_recall"]["1"].as_f64().expect("R@1");
    assert!((0.0..=100.0).contains(&r1));

    let config: CheckpointConfig = serde_json::from_str(
        &std::fs::read_to_string(ckpt.join("config.json")).expect("config.json"),
    )
    .expect("checkpoint config");
    assert_eq!(config.encoder_id, DEFAULT_ENCODER_ID);
    let training = config.training.expect("training metadata");
    assert_eq!(training.seed, Some(3));
    assert_eq!(training.data_hash.as_deref().map(str::len), Some(64));
    assert!(training.validation.contains_key("recall@5"));
    t2g::encode::gat::GatEncoder::load(&ckpt, DEFAULT_ENCODER_ID).expect("checkpoint loads");
}

#[test]
fn refuses_a_missing_training_file() {
    let out = Command::new(env!("CARGO_BIN_EXE_t2g"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "train",
            "--train",
            "/nonexistent/train.jsonl",
            "--out",
            "/tmp/t2g-never",
        ])
        .output()
        .expect("t2g runs");
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("/nonexistent/train.jsonl"), "{stderr}");
}

/// `t2g train-ranker` on the fixture (database and queries alike): a model that loads
/// back, with its second stage over node correspondences, and the selection it was chosen by.
#[test]
fn trains_a_ranker_with_its_second_stage() {
    use t2g::search::rerank::{N_REFINED, RankerModel};
    let out = tempfile::tempdir().expect("temp dir");
    let output = Command::new(env!("CARGO_BIN_EXE_t2g"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["train-ranker", "--database", FIXTURE, "--queries", FIXTURE])
        .args(["--select-database", FIXTURE, "--select-queries", FIXTURE])
        .args([
            "--candidates",
            "8",
            "--refine-depth",
            "4",
            "--l2",
            "0.001,0.01",
        ])
        .arg("--out")
        .arg(out.path())
        .output()
        .expect("t2g runs");
    assert!(
        output.status.success(),
        "t2g train-ranker failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let model = RankerModel::load(&out.path().join("ranker.json")).expect("the model loads");
    assert_eq!(model.candidates, 8);
    let refine = model.refine.as_ref().expect("a second stage");
    assert_eq!(refine.depth, 4);
    // One weight vector per query shape: frames, one camera frame, text.
    assert!(model.frame.is_some(), "camera-frame weights");
    let frame = refine.frame.as_ref().expect("camera-frame second stage");
    for w in [&refine.views, frame, &refine.single] {
        assert_eq!(w.weights.len(), N_REFINED);
        assert!(w.scale > 0.0 && w.weights.iter().all(|x| x.is_finite()));
    }
    let selection = &model.training["refine"]["selection"];
    for key in [
        "views l2=0.001",
        "single l2=0.01",
        "frame l2=0.001",
        "views without the second stage",
    ] {
        assert!(
            selection[key]["r1"]
                .as_f64()
                .is_some_and(|r| (0.0..=100.0).contains(&r)),
            "{key}: {selection}"
        );
    }
    assert!(model.training["refine"]["kept"]["views"].is_boolean());
    assert!(model.training["refine"]["kept"]["frame"].is_boolean());
    assert_eq!(
        model.training["training_queries"]["frame"], 10,
        "the fixture's first frames"
    );
    assert!(out.path().join("selection.json").exists());
}
