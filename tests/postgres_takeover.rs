//! Imports that survive their replica: two `t2g serve` processes on one real PostgreSQL.
//! Each round uploads a traversal to one replica and SIGKILLs it in the middle of the
//! import; the other takes the job over when the lease runs out and finishes it from the
//! last committed batch. The place counts are exact: none lost, none duplicated, every bad
//! line failed once. An import cancelled through the other replica stops where it was. Then
//! the database itself is killed and restarted under load (queries on both replicas, an
//! import running): reads go on, and the import and the replicas recover.
//!
//! `T2G_TAKEOVER_ROUNDS` (default 3, CI) sets the kill rounds; `scripts/chaos.sh --store
//! postgres` runs 10 and checks the takeover target (lease + 5 s).

mod support;

use std::time::{Duration, Instant};

use serde_json::{Value, json};
use support::postgres::Postgres;
use support::serve_process::{self, ServeProcess};

/// Enough lines that a kill lands well inside the import.
const PLACES: usize = 400;
/// Lines of each upload that are not places, each failing on its own.
const BAD_LINES: usize = 2;
/// `store.job_lease_ms` of the replicas: short, for the test's time; `T2G_TAKEOVER_LEASE_MS`
/// sets another (e.g. the default, 10000).
fn lease_ms() -> u64 {
    std::env::var("T2G_TAKEOVER_LEASE_MS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2_000)
}

fn traversal(round: usize) -> String {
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
    let mut lines: Vec<String> = (0..PLACES)
        .map(|i| {
            let a = objects[(i + round) % objects.len()];
            let b = objects[(i / objects.len()) % objects.len()];
            json!({
                "place": format!("p{i:04}"),
                "location": {"lat": 10.0 + round as f64 + i as f64 * 1e-4, "lon": 20.0},
                "frames": [
                    {"description": format!("From left to right: 1. {a}; 2. {b} with a sign reading \"No {i}\".")},
                    {"description": format!("{b} next to {a}.")}
                ]
            })
            .to_string()
        })
        .collect();
    lines.insert(100, "{\"place\": \"broken".to_owned());
    lines.insert(300, "[1, 2, 3]".to_owned());
    lines.join("\n") + "\n"
}

fn replica(pg: &Postgres, dir: &std::path::Path) -> ServeProcess {
    let lease = lease_ms().to_string();
    serve_process::start(
        dir,
        &[
            ("T2G_STORE__URL", pg.url.as_str()),
            ("T2G_STORE__JOB_LEASE_MS", lease.as_str()),
            // Two servers, PostgreSQL and the test share the cores: a query may wait long
            // for a CPU worker, and must not be shed for it here (what is checked is that no
            // query fails for the database being away, on any machine's speed).
            ("T2G_SERVER__MAX_QUEUE_WAIT_MS", "0"),
        ],
    )
}

async fn get(client: &reqwest::Client, url: String) -> Value {
    client
        .get(url)
        .send()
        .await
        .expect("request")
        .json()
        .await
        .expect("json")
}

/// Uploads round `round`'s traversal (named `round-N`) to `server`; returns the job id.
async fn upload(client: &reqwest::Client, server: &ServeProcess, round: usize) -> String {
    let accepted = client
        .post(server.url(&format!("/imports?traversal=round-{round}")))
        .header("content-type", "application/x-ndjson")
        .body(traversal(round))
        .send()
        .await
        .expect("import");
    assert_eq!(accepted.status(), 202);
    let accepted: Value = accepted.json().await.expect("json");
    assert_eq!(accepted["total"], PLACES + BAD_LINES);
    accepted["job_id"].as_str().expect("job id").to_owned()
}

/// Polls the job on `server` until it finishes; returns it with the first moment its worker
/// was one of `server`'s leases.
async fn finish_on(
    client: &reqwest::Client,
    server: &ServeProcess,
    id: &str,
    replica: &str,
) -> (Value, Option<Instant>) {
    let deadline = Instant::now() + Duration::from_secs(240);
    let mut taken = None;
    loop {
        let job = get(client, server.url(&format!("/imports/{id}"))).await;
        if taken.is_none()
            && job["worker"]
                .as_str()
                .is_some_and(|w| w.starts_with(&format!("{replica}#")))
        {
            taken = Some(Instant::now());
        }
        if ["succeeded", "failed", "cancelled"].contains(&job["status"].as_str().unwrap_or("")) {
            return (job, taken);
        }
        assert!(
            Instant::now() < deadline,
            "the import did not finish: {job}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Waits until `server` has followed every change and holds `places` places.
async fn caught_up(client: &reqwest::Client, server: &ServeProcess, places: usize) {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let ready = get(client, server.url("/readyz")).await;
        if ready["places"] == places && ready["follow"]["behind"] == 0 {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "not caught up to {places}: {ready}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Checks the database holds each place of `traversal` exactly once and its bad lines once.
fn exact(pg: &Postgres, traversal: &str, id: &str) {
    let counts = pg.psql(
        "t2g",
        &format!(
            "SELECT COUNT(*) || ' ' || COUNT(DISTINCT key) FROM places WHERE traversal = '{traversal}'"
        ),
    );
    assert_eq!(
        counts,
        format!("{PLACES} {PLACES}"),
        "{traversal}: places, distinct keys"
    );
    let errors = pg.psql(
        "t2g",
        &format!("SELECT string_agg(line::text, ',' ORDER BY line) FROM import_errors WHERE job_id = '{id}'"),
    );
    assert_eq!(errors, "101,301", "{traversal}: the bad lines, once each");
    let chunks = pg.psql(
        "t2g",
        &format!("SELECT COUNT(*) FROM import_chunks WHERE job_id = '{id}'"),
    );
    assert_eq!(chunks, "0", "a finished job keeps no upload");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_replicas_imports_are_taken_over_without_loss_or_duplicates() {
    let rounds: usize = std::env::var("T2G_TAKEOVER_ROUNDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    let mut pg = Postgres::start();
    let client = reqwest::Client::new();
    let dirs: Vec<_> = (0..2).map(|_| tempfile::tempdir().expect("tmp")).collect();
    let mut servers: Vec<ServeProcess> = dirs.iter().map(|d| replica(&pg, d.path())).collect();
    for s in &servers {
        s.wait_ready(&client).await;
    }
    let mut expected_places = 0;
    let mut takeovers = Vec::new();

    for round in 0..rounds {
        // The victim takes the upload (and with it the job's lease); the other survives.
        let (victim, survivor) = (round % 2, 1 - round % 2);
        let name = format!("round-{round}");
        let id = upload(&client, &servers[victim], round).await;
        // Killed once 1 to 4 batches (of 64 lines) have committed, before the end.
        let kill_at = 64 * (1 + round as u64 % 4);
        let deadline = Instant::now() + Duration::from_secs(120);
        let at_kill = loop {
            let job = get(&client, servers[victim].url(&format!("/imports/{id}"))).await;
            let done = job["done"].as_u64().unwrap_or(0);
            if done >= kill_at {
                break job;
            }
            assert!(Instant::now() < deadline, "no batch committed: {job}");
            tokio::time::sleep(Duration::from_millis(10)).await;
        };
        servers[victim].child.kill().expect("SIGKILL and reaped");
        let killed = Instant::now();
        assert_ne!(
            at_kill["status"], "succeeded",
            "round {round}: the kill came after the end: {at_kill}"
        );

        let survivor_name = get(&client, servers[survivor].url("/readyz")).await["replica"]
            .as_str()
            .expect("replica")
            .to_owned();
        let (job, taken) = finish_on(&client, &servers[survivor], &id, &survivor_name).await;
        let taken = taken.expect("the survivor took the job over");
        let takeover = taken.duration_since(killed);
        takeovers.push(takeover);
        println!(
            "round {round}: killed at done={} of {}, taken over after {} ms (lease {} ms), \
             finished with done={} failed={}",
            at_kill["done"],
            PLACES + BAD_LINES,
            takeover.as_millis(),
            lease_ms(),
            job["done"],
            job["failed"]
        );
        assert_eq!(job["status"], "succeeded", "{job}");
        assert_eq!(
            (job["done"].as_u64(), job["failed"].as_u64()),
            (Some(PLACES as u64), Some(BAD_LINES as u64)),
            "{job}"
        );
        // A hang guard; the target (lease + 5 s) is checked by scripts/chaos.sh.
        assert!(
            takeover < Duration::from_millis(lease_ms()) + Duration::from_secs(30),
            "round {round}: takeover took {takeover:?}"
        );
        exact(&pg, &name, &id);
        expected_places += PLACES;
        caught_up(&client, &servers[survivor], expected_places).await;

        // The victim comes back (its index rebuilt from the database) for the next round.
        servers[victim] = replica(&pg, dirs[victim].path());
        servers[victim].wait_ready(&client).await;
        caught_up(&client, &servers[victim], expected_places).await;
    }
    let worst = takeovers.iter().max().copied().unwrap_or_default();
    println!(
        "takeover: {} rounds, worst {} ms, lease {} ms",
        takeovers.len(),
        worst.as_millis(),
        lease_ms()
    );

    // Cancelled through the other replica: the worker on the first sees it in the database
    // and commits no further batch; the places it committed stay, exactly as counted.
    let id = upload(&client, &servers[0], rounds + 1).await;
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let job = get(&client, servers[1].url(&format!("/imports/{id}"))).await;
        if job["done"].as_u64().unwrap_or(0) >= 64 {
            assert_eq!(job["status"], "running", "{job}");
            break;
        }
        assert!(Instant::now() < deadline, "no batch committed: {job}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let cancel = client
        .delete(servers[1].url(&format!("/imports/{id}")))
        .send()
        .await
        .expect("cancel");
    assert_eq!(cancel.status(), 200);
    tokio::time::sleep(Duration::from_millis(2_000)).await;
    let job = get(&client, servers[0].url(&format!("/imports/{id}"))).await;
    assert_eq!(job["status"], "cancelled", "{job}");
    let done = job["done"].as_u64().expect("done") as usize;
    assert!(done < PLACES, "cancelled before the end: {job}");
    let stored = pg.psql(
        "t2g",
        &format!(
            "SELECT COUNT(*) FROM places WHERE traversal = 'round-{}'",
            rounds + 1
        ),
    );
    assert_eq!(stored, done.to_string(), "no batch after the cancel: {job}");
    expected_places += done;
    for s in &servers {
        caught_up(&client, s, expected_places).await;
    }

    // The database is killed and restarted while both replicas answer queries and one
    // imports: reads go on from memory throughout, and afterwards the import finishes
    // exactly and both replicas hold every place.
    let name = format!("round-{rounds}");
    let id = upload(&client, &servers[0], rounds).await;
    let load: Vec<_> = servers
        .iter()
        .map(|s| {
            let client = client.clone();
            let url = s.url("/queries");
            tokio::spawn(async move {
                let (mut ok, mut other) = (0usize, Vec::new());
                let until = Instant::now() + Duration::from_secs(6);
                while Instant::now() < until {
                    let r = client
                        .post(&url)
                        .json(&json!({"text": "a red brick church next to a stone bridge", "k": 3}))
                        .send()
                        .await
                        .expect("query");
                    match r.status().as_u16() {
                        200 => ok += 1,
                        s => other.push(format!("{s} {}", r.text().await.unwrap_or_default())),
                    }
                }
                (ok, other)
            })
        })
        .collect();
    // Killed once the import has committed a batch, well before its end.
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let job = get(&client, servers[0].url(&format!("/imports/{id}"))).await;
        if job["done"].as_u64().unwrap_or(0) >= 64 {
            assert_ne!(
                job["status"], "succeeded",
                "the kill came after the end: {job}"
            );
            break;
        }
        assert!(Instant::now() < deadline, "no batch committed: {job}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    pg.stop();
    tokio::time::sleep(Duration::from_millis(2_000)).await;
    pg.run_server();
    for (i, l) in load.into_iter().enumerate() {
        let (ok, other) = l.await.expect("load");
        if !other.is_empty() {
            for l in servers[i]
                .log()
                .iter()
                .filter(|l| !l.contains("readyz") && !l.contains("slow threshold"))
                .rev()
                .take(40)
            {
                println!("server {i}: {l}");
            }
        }
        assert!(ok > 0, "queries answered");
        assert!(
            other.is_empty(),
            "every query answered from memory: {other:?}"
        );
    }
    let (job, _) = finish_on(&client, &servers[1], &id, "").await;
    if job["done"] != PLACES {
        for (i, s) in servers.iter().enumerate() {
            for l in s
                .log()
                .iter()
                .filter(|l| l.contains("import") || l.contains("WARN") || l.contains("ERROR"))
            {
                println!("server {i}: {l}");
            }
        }
    }
    assert_eq!(job["status"], "succeeded", "{job}");
    assert_eq!(job["done"], PLACES, "{job}");
    exact(&pg, &name, &id);
    expected_places += PLACES;
    for s in &servers {
        caught_up(&client, s, expected_places).await;
    }
}
