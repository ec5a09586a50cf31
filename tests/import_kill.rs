//! Kill the real `t2g serve` process (SIGKILL) in the middle of an import, restart it on the
//! same data directory, and check that the import resumes and finishes with every place
//! exactly once and a database that passes `PRAGMA integrity_check`.

mod support;

use std::path::Path;
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use support::serve_process::{self, ServeProcess};

const PLACES: usize = 320;

fn traversal() -> String {
    let objects = [
        "a red brick church",
        "a gas station with a yellow canopy",
        "a bakery with a striped awning",
        "a glass office tower",
        "a stone bridge",
        "a wooden fence",
        "a tall palm tree",
        "a blue mailbox",
    ];
    (0..PLACES)
        .map(|i| {
            let a = objects[i % objects.len()];
            let b = objects[(i / objects.len()) % objects.len()];
            json!({
                "place": format!("kill-{i:04}"),
                "traversal": "kill",
                "location": {"lat": 10.0 + i as f64 * 1e-4, "lon": 20.0},
                "frames": [
                    {"description": format!("From left to right: 1. {a}; 2. {b} with a sign reading \"No {i}\".")},
                    {"description": format!("{b} next to {a}.")}
                ]
            })
            .to_string()
        })
        .collect::<Vec<_>>()
        .join("\n")
        + "\n"
}

fn start(data_dir: &Path) -> ServeProcess {
    serve_process::start(data_dir, &[])
}

async fn job(client: &reqwest::Client, base: &str, id: &str) -> Value {
    client
        .get(format!("{base}/imports/{id}"))
        .send()
        .await
        .expect("status")
        .json()
        .await
        .expect("json")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_import_resumes_without_loss_or_duplicates() {
    let dir = tempfile::tempdir().expect("tmp");
    let client = reqwest::Client::new();
    let mut server = start(dir.path());
    server.wait_ready(&client).await;
    let accepted: Value = client
        .post(format!("{}/imports", server.base))
        .header("content-type", "application/x-ndjson")
        .body(traversal())
        .send()
        .await
        .expect("import")
        .json()
        .await
        .expect("json");
    let id = accepted["job_id"].as_str().expect("job id").to_owned();
    assert_eq!(accepted["total"], PLACES);

    // Kill it once at least one batch has committed, well before the end.
    let deadline = Instant::now() + Duration::from_secs(120);
    let done_at_kill = loop {
        let j = job(&client, &server.base, &id).await;
        let done = j["done"].as_i64().unwrap_or(0);
        if done > 0 {
            break done;
        }
        assert!(Instant::now() < deadline, "no progress: {j}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    server.child.kill().expect("SIGKILL and reaped");
    assert!(
        (done_at_kill as usize) < PLACES,
        "killed after the import already finished ({done_at_kill})"
    );

    let mut server = start(dir.path());
    server.wait_ready(&client).await;
    let deadline = Instant::now() + Duration::from_secs(300);
    let finished = loop {
        let j = job(&client, &server.base, &id).await;
        if j["status"] == "succeeded" {
            break j;
        }
        assert_ne!(j["status"], "failed", "{j}");
        assert!(Instant::now() < deadline, "import did not resume: {j}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert_eq!(finished["done"], PLACES, "{finished}");
    assert_eq!(finished["failed"], 0);

    // Every place exactly once.
    let mut keys = Vec::new();
    let mut cursor: Option<i64> = None;
    loop {
        let url = match cursor {
            Some(c) => format!("{}/places?traversal=kill&limit=100&cursor={c}", server.base),
            None => format!("{}/places?traversal=kill&limit=100", server.base),
        };
        let page: Value = client.get(url).send().await.unwrap().json().await.unwrap();
        for p in page["places"].as_array().unwrap() {
            keys.push(p["key"].as_str().unwrap().to_owned());
        }
        match page["next_cursor"].as_i64() {
            Some(c) => cursor = Some(c),
            None => break,
        }
    }
    let total = keys.len();
    keys.sort();
    keys.dedup();
    assert_eq!((total, keys.len()), (PLACES, PLACES));

    // A query sees the resumed places.
    let out: Value = client
        .post(format!("{}/queries", server.base))
        .json(&json!({"text": "a stone bridge with a sign reading \"No 300\"", "k": 3}))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(out["candidates"][0]["key"], "kill-0300", "{out}");

    server.child.kill().expect("stopped and reaped");
    let store = t2g::store::Store::open(dir.path(), &Default::default())
        .await
        .expect("reopen");
    assert_eq!(store.integrity_check().await.expect("pragma"), "ok");
}

/// A test that fails while its server runs leaves no process behind: the guard kills and
/// reaps it during the panic's unwinding.
#[cfg(target_os = "linux")]
#[test]
fn a_failing_test_leaves_no_server_running() {
    let dir = tempfile::tempdir().expect("tmp");
    let mut pid = None;
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let server = start(dir.path());
        pid = Some(server.child.id());
        assert!(Path::new(&format!("/proc/{}", server.child.id())).exists());
        panic!("a failing assertion while the server runs");
    }));
    assert!(outcome.is_err());
    let pid = pid.expect("the server started");
    assert!(
        !Path::new(&format!("/proc/{pid}")).exists(),
        "t2g serve (pid {pid}) still exists after the test failed"
    );
}
