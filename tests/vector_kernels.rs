//! `T2G_SIMD` as an operator uses it on a real `t2g serve`: `off` switches the process to the
//! portable kernels (logged and in `/metrics`), an unknown value is reported and ignored, and
//! the portable process ranks the same places with the same scores within rounding.

mod support;

use std::time::Duration;

use serde_json::{Value, json};
use support::app::fixture;
use support::serve_process::{self, ServeProcess};

async fn import(client: &reqwest::Client, server: &ServeProcess) {
    let r = client
        .post(server.url("/imports"))
        .header("content-type", "application/x-ndjson")
        .body(fixture("traversal-small.jsonl"))
        .send()
        .await
        .expect("import");
    assert_eq!(r.status(), 202);
    let id = r.json::<Value>().await.expect("json")["job_id"]
        .as_str()
        .expect("job id")
        .to_owned();
    let deadline = std::time::Instant::now() + Duration::from_secs(300);
    loop {
        let job: Value = client
            .get(server.url(&format!("/imports/{id}")))
            .send()
            .await
            .expect("status")
            .json()
            .await
            .expect("json");
        if job["status"] == "succeeded" {
            assert_eq!(job["done"], 10, "{job}");
            return;
        }
        assert!(
            job["status"] == "running" || job["status"] == "queued",
            "{job}"
        );
        assert!(std::time::Instant::now() < deadline, "{job}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

async fn metrics(client: &reqwest::Client, server: &ServeProcess) -> String {
    client
        .get(server.url("/metrics"))
        .send()
        .await
        .expect("metrics")
        .text()
        .await
        .expect("text")
}

async fn ask(client: &reqwest::Client, server: &ServeProcess, text: &str) -> Vec<(String, f64)> {
    let out: Value = client
        .post(server.url("/queries"))
        .json(&json!({"text": text, "k": 10}))
        .send()
        .await
        .expect("query")
        .json()
        .await
        .expect("json");
    out["candidates"]
        .as_array()
        .unwrap_or_else(|| panic!("candidates: {out}"))
        .iter()
        .map(|c| {
            (
                c["key"].as_str().expect("key").to_owned(),
                c["score"].as_f64().expect("score"),
            )
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn simd_off_serves_on_the_portable_kernels_with_the_same_ranking() {
    let client = reqwest::Client::new();
    let (dir_auto, dir_off) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let auto = serve_process::start(dir_auto.path(), &[("T2G_SIMD", "auto")]);
    let off = serve_process::start(dir_off.path(), &[("T2G_SIMD", "off")]);
    let line = off
        .wait_log("vector kernels", Duration::from_secs(60))
        .expect("the kernels are logged");
    assert!(line.contains("kernels=portable"), "{line}");
    assert!(line.contains("T2G_SIMD=off"), "{line}");
    let line = auto
        .wait_log("vector kernels", Duration::from_secs(60))
        .expect("the kernels are logged");
    assert!(line.contains("reason=detected"), "{line}");

    auto.wait_ready(&client).await;
    off.wait_ready(&client).await;
    assert!(
        metrics(&client, &off)
            .await
            .contains(r#"t2g_vector_kernels{kernels="portable"} 1"#)
    );
    import(&client, &auto).await;
    import(&client, &off).await;
    let texts: Vec<String> = fixture("traversal-small.jsonl")
        .lines()
        .take(4)
        .map(|l| {
            let v: Value = serde_json::from_str(l).expect("line");
            v["frames"][0]["description"]
                .as_str()
                .expect("text")
                .to_owned()
        })
        .collect();
    let mut worst = 0f64;
    for text in &texts {
        let (a, b) = (
            ask(&client, &auto, text).await,
            ask(&client, &off, text).await,
        );
        assert_eq!(a.len(), b.len(), "{text}");
        // Scores in rank order agree within rounding (the two kernels round differently);
        // places may only trade ranks where their scores tie within that.
        for (i, ((ka, sa), (kb, sb))) in a.iter().zip(&b).enumerate() {
            assert!((sa - sb).abs() <= 1e-5, "{text}: rank {i}: {sa} vs {sb}");
            worst = worst.max((sa - sb).abs());
            if ka != kb {
                let tied = a
                    .iter()
                    .chain(&b)
                    .any(|(k, s)| k == kb && (s - sa).abs() <= 1e-5);
                assert!(
                    tied,
                    "{text}: rank {i}: {ka} vs {kb} without a tie: {a:?} / {b:?}"
                );
            }
        }
    }
    println!("scores, CPU's kernels vs portable: max abs diff {worst:e}");
}

#[test]
fn an_unknown_simd_value_is_reported_and_the_cpus_kernels_kept() {
    let dir = tempfile::tempdir().unwrap();
    let server = serve_process::start(dir.path(), &[("T2G_SIMD", "avx9000")]);
    let warning = server
        .wait_log("is neither auto nor off", Duration::from_secs(60))
        .expect("a warning");
    assert!(
        warning.contains("WARN") && warning.contains("avx9000"),
        "{warning}"
    );
    let line = server
        .wait_log("vector kernels", Duration::from_secs(60))
        .expect("the kernels are logged");
    let cpu = line
        .split("cpu=")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .expect("cpu=");
    assert!(line.contains(&format!("kernels={cpu}")), "{line}");
}
