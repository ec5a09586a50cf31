//! The chaos check: rounds of mixed load on a real `t2g serve` (queries, upserts, deletes,
//! an import, image frames through a VLM that misbehaves in some rounds), each ended by
//! SIGKILL at a random moment and a restart. After every round:
//! - SQLite's `PRAGMA integrity_check` on the crashed database is `ok`;
//! - every acknowledged write is as acknowledged: an upsert answered 2xx is there with its
//!   version, a delete answered 2xx is gone, an import answered 202 finishes with every
//!   line; writes without an answer may have happened or not, and the check adopts what it
//!   finds;
//! - no (traversal, key) is stored twice;
//! - import jobs resume and finish;
//! - the index of the restarted server, after the resumed imports, answers as a fresh
//!   rebuild does;
//! - image frames answered during a VLM fault are 502/503 problem JSON, and once the fake
//!   VLM behaves again, they are captioned.
//!
//! `T2G_CHAOS_ROUNDS` (default 3 here; `scripts/chaos.sh` runs 20) and `T2G_CHAOS_SEED`
//! (default 1) make a run reproducible up to the timing of the kills.

mod support;

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::time::{Duration, Instant};

use base64::Engine as _;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{Value, json};
use support::openai_server::{OpenAiServer, Reply};
use support::serve_process::{self, ServeProcess};

const WRITERS: usize = 3;
const KEYS_PER_WRITER: usize = 16;
/// Enough that a kill usually lands in the middle of the import.
const IMPORT_LINES: usize = 400;
const OBJECTS: [&str; 10] = [
    "a red brick church",
    "a gas station with a yellow canopy",
    "a bakery with a striped awning",
    "a glass office tower",
    "a stone bridge",
    "a wooden fence",
    "a tall palm tree",
    "a blue mailbox",
    "a white lighthouse",
    "a parking garage",
];

/// What the check knows of a key.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Expect {
    /// Acknowledged: stored with this version (its latitude says which).
    Present(u32),
    /// Acknowledged: deleted.
    Absent,
    /// A write without an answer: either state.
    Unknown,
}

fn lat_of(version: u32) -> f64 {
    40.0 + f64::from(version) * 1e-4
}

fn place_body(key: &str, version: u32, rng: &mut ChaCha8Rng) -> Value {
    let a = OBJECTS[rng.random_range(0..OBJECTS.len())];
    let b = OBJECTS[rng.random_range(0..OBJECTS.len())];
    json!({
        "key": key,
        "traversal": "chaos",
        "location": {"lat": lat_of(version), "lon": 20.0},
        "frames": [{"description": format!(
            "From left to right: 1. {a}; 2. {b} with a sign reading \"{key} v{version}\".")}]
    })
}

fn import_body(round: usize) -> String {
    (0..IMPORT_LINES)
        .map(|i| {
            let a = OBJECTS[(i + round) % OBJECTS.len()];
            let b = OBJECTS[(i / 3 + 2 * round) % OBJECTS.len()];
            json!({
                "place": format!("imp{round}-{i}"),
                "location": {"lat": 41.0 + i as f64 * 1e-4, "lon": 21.0 + round as f64 * 1e-3},
                "frames": [{"description": format!("{a} next to {b}, sign \"imp {round} {i}\".")}]
            })
            .to_string()
                + "\n"
        })
        .collect()
}

/// Bytes that sniff as JPEG, unique per `n` (so no caption comes from the cache).
fn jpeg(n: u32) -> String {
    let mut bytes = vec![
        0xFF, 0xD8, 0xFF, 0xE0, 0x00, 0x10, b'J', b'F', b'I', b'F', 0x00,
    ];
    bytes.extend_from_slice(&n.to_le_bytes());
    bytes.extend(std::iter::repeat_n(7u8, 32));
    base64::engine::general_purpose::STANDARD.encode(bytes)
}

/// How the fake VLM behaves in a round.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Vlm {
    Healthy,
    Down,
    SlowPastTimeout,
    GarbageJson,
    RateLimited,
}

const VLM_TIMEOUT_MS: u64 = 400;

fn behave(vlm: &OpenAiServer, mode: Vlm) {
    vlm.respond_with(move |_| match mode {
        Vlm::Healthy => Reply::chat("A red brick church with a white steeple next to a bank."),
        Vlm::Down => Reply::error(503, "the model is down"),
        Vlm::SlowPastTimeout => {
            Reply::chat("too late").with_delay(Duration::from_millis(VLM_TIMEOUT_MS * 3))
        }
        Vlm::GarbageJson => Reply::raw(200, "{\"choices\": [{\"message\": {\"cont"),
        Vlm::RateLimited => Reply::error(429, "slow down").with_retry_after(1),
    });
}

fn start(dir: &Path, vlm_base: &str) -> ServeProcess {
    let timeout = VLM_TIMEOUT_MS.to_string();
    serve_process::start(
        dir,
        &[
            ("T2G_VLM__BASE_URL", vlm_base),
            ("T2G_VLM__MODEL", "chaos-vlm"),
            ("T2G_VLM__TIMEOUT_MS", &timeout),
            ("T2G_VLM__MAX_RETRIES", "0"),
        ],
    )
}

/// One writer's keys and what it knows of them.
struct Writer {
    keys: BTreeMap<String, Expect>,
    ids: HashMap<String, i64>,
    acked: usize,
    unanswered: usize,
}

async fn write_load(
    client: reqwest::Client,
    base: String,
    mut writer: Writer,
    versions: Arc<AtomicU32>,
    stop: Arc<AtomicBool>,
    mut rng: ChaCha8Rng,
) -> Writer {
    let keys: Vec<String> = writer.keys.keys().cloned().collect();
    while !stop.load(Ordering::SeqCst) {
        let key = keys[rng.random_range(0..keys.len())].clone();
        let delete = rng.random_bool(0.3);
        let id = writer.ids.get(&key).copied();
        if delete && let Some(id) = id {
            match client.delete(format!("{base}/places/{id}")).send().await {
                Ok(r) if r.status().as_u16() == 204 || r.status().as_u16() == 404 => {
                    writer.keys.insert(key.clone(), Expect::Absent);
                    writer.ids.remove(&key);
                    writer.acked += 1;
                }
                Ok(r) => panic!("DELETE /places/{id}: {}", r.status()),
                Err(_) => {
                    writer.keys.insert(key, Expect::Unknown);
                    writer.unanswered += 1;
                }
            }
            continue;
        }
        let version = versions.fetch_add(1, Ordering::SeqCst);
        let body = place_body(&key, version, &mut rng);
        match client
            .post(format!("{base}/places"))
            .json(&body)
            .send()
            .await
        {
            Ok(r) if r.status().is_success() => match r.json::<Value>().await {
                Ok(place) => {
                    writer.keys.insert(key.clone(), Expect::Present(version));
                    if let Some(id) = place["id"].as_i64() {
                        writer.ids.insert(key, id);
                    }
                    writer.acked += 1;
                }
                // The status came, the body did not: acknowledged all the same.
                Err(_) => {
                    writer.keys.insert(key, Expect::Present(version));
                    writer.acked += 1;
                }
            },
            Ok(r) if r.status().as_u16() == 503 => {
                writer.keys.insert(key, Expect::Unknown);
                writer.unanswered += 1;
            }
            Ok(r) => panic!("POST /places: {} {:?}", r.status(), r.text().await),
            Err(_) => {
                writer.keys.insert(key, Expect::Unknown);
                writer.unanswered += 1;
            }
        }
    }
    writer
}

/// Text and image queries until stopped; returns (answered, image faults seen). Every
/// answer is 200 or problem JSON of an allowed kind.
async fn query_load(
    client: reqwest::Client,
    base: String,
    mode: Vlm,
    images: Arc<AtomicU32>,
    stop: Arc<AtomicBool>,
    mut rng: ChaCha8Rng,
) -> (usize, usize) {
    let (mut answered, mut faults) = (0, 0);
    while !stop.load(Ordering::SeqCst) {
        let image = rng.random_bool(0.3);
        let body = if image {
            json!({"frames": [{"image": jpeg(images.fetch_add(1, Ordering::SeqCst))}], "k": 5})
        } else {
            let a = OBJECTS[rng.random_range(0..OBJECTS.len())];
            let b = OBJECTS[rng.random_range(0..OBJECTS.len())];
            json!({"text": format!("{a} across from {b}"), "k": 5})
        };
        let Ok(r) = client
            .post(format!("{base}/queries"))
            .json(&body)
            .send()
            .await
        else {
            continue;
        };
        let status = r.status().as_u16();
        let Ok(out) = r.json::<Value>().await else {
            continue;
        };
        answered += 1;
        match status {
            200 => {
                assert!(
                    !(image && mode != Vlm::Healthy),
                    "an image frame was answered 200 while the VLM is {mode:?}: {out}"
                );
            }
            502 | 503 => {
                let kind = out["type"].as_str().unwrap_or_default();
                assert!(
                    kind.starts_with("/problems/"),
                    "{status} without problem JSON: {out}"
                );
                if image && mode != Vlm::Healthy {
                    faults += 1;
                } else {
                    assert_eq!(kind, "/problems/overloaded", "{out}");
                }
            }
            _ => panic!("POST /queries answered {status}: {out}"),
        }
    }
    (answered, faults)
}

/// Every stored place, by (traversal, key): (id, latitude); panics on a duplicate.
async fn stored(client: &reqwest::Client, base: &str) -> HashMap<(String, String), (i64, f64)> {
    let mut all = HashMap::new();
    let mut cursor: Option<i64> = None;
    loop {
        let url = match cursor {
            Some(c) => format!("{base}/places?limit=500&cursor={c}"),
            None => format!("{base}/places?limit=500"),
        };
        let page: Value = client
            .get(url)
            .send()
            .await
            .expect("list")
            .json()
            .await
            .expect("json");
        for p in page["places"].as_array().expect("places") {
            let id = (
                p["traversal"].as_str().expect("traversal").to_owned(),
                p["key"].as_str().expect("key").to_owned(),
            );
            let value = (
                p["id"].as_i64().expect("id"),
                p["location"]["lat"].as_f64().expect("lat"),
            );
            assert!(
                all.insert(id.clone(), value).is_none(),
                "{id:?} is stored twice"
            );
        }
        match page["next_cursor"].as_i64() {
            Some(c) => cursor = Some(c),
            None => break,
        }
    }
    all
}

async fn job_status(client: &reqwest::Client, base: &str, id: &str) -> Value {
    client
        .get(format!("{base}/imports/{id}"))
        .send()
        .await
        .expect("job")
        .json()
        .await
        .expect("json")
}

async fn wait_jobs(client: &reqwest::Client, base: &str, ids: &[String]) {
    let deadline = Instant::now() + Duration::from_secs(300);
    for id in ids {
        loop {
            let job = job_status(client, base, id).await;
            match job["status"].as_str() {
                Some("succeeded") => {
                    assert_eq!(job["done"], IMPORT_LINES, "{job}");
                    assert_eq!(job["failed"], 0, "{job}");
                    break;
                }
                Some("queued" | "running") => {}
                _ => panic!("import {id} did not finish: {job}"),
            }
            assert!(
                Instant::now() < deadline,
                "import {id} did not resume: {job}"
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }
}

/// The ranked (place id, score) lists of a fixed set of queries.
async fn answers(client: &reqwest::Client, base: &str) -> Vec<Vec<(i64, f64)>> {
    let mut all = Vec::new();
    for (i, a) in OBJECTS.iter().enumerate() {
        let b = OBJECTS[(i + 3) % OBJECTS.len()];
        let out: Value = client
            .post(format!("{base}/queries"))
            .json(&json!({"text": format!("{a} next to {b}"), "k": 10}))
            .send()
            .await
            .expect("query")
            .json()
            .await
            .expect("json");
        let ranked = out["candidates"]
            .as_array()
            .unwrap_or_else(|| panic!("no candidates: {out}"))
            .iter()
            .map(|c| {
                (
                    c["place_id"].as_i64().expect("id"),
                    c["score"].as_f64().expect("score"),
                )
            })
            .collect();
        all.push(ranked);
    }
    all
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn chaos_rounds_lose_no_acknowledged_write() {
    let rounds: usize = std::env::var("T2G_CHAOS_ROUNDS")
        .ok()
        .map(|v| v.parse().expect("T2G_CHAOS_ROUNDS is a number"))
        .unwrap_or(3);
    let seed: u64 = std::env::var("T2G_CHAOS_SEED")
        .ok()
        .map(|v| v.parse().expect("T2G_CHAOS_SEED is a number"))
        .unwrap_or(1);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let dir = tempfile::tempdir().expect("tmp");
    let (vlm, vlm_base) = OpenAiServer::start().await;
    behave(&vlm, Vlm::Healthy);
    let client = reqwest::Client::builder()
        .timeout(Duration::from_secs(60))
        .build()
        .expect("client");
    let mut server = start(dir.path(), &vlm_base);
    server.wait_ready(&client).await;

    let mut ledger: BTreeMap<String, Expect> = BTreeMap::new();
    let mut ids: Vec<HashMap<String, i64>> = vec![HashMap::new(); WRITERS];
    let mut imports: BTreeMap<usize, Option<String>> = BTreeMap::new();
    let versions = Arc::new(AtomicU32::new(1));
    let images = Arc::new(AtomicU32::new(1));
    let modes = [
        Vlm::Healthy,
        Vlm::Down,
        Vlm::SlowPastTimeout,
        Vlm::GarbageJson,
        Vlm::RateLimited,
    ];
    let mut totals = (0usize, 0usize, 0usize, 0usize);
    let mut resumed_imports = 0;
    let started = Instant::now();

    for round in 0..rounds {
        let mode = modes[round % modes.len()];
        behave(&vlm, mode);
        let stop = Arc::new(AtomicBool::new(false));
        let mut writers = Vec::new();
        for (w, known) in ids.iter().enumerate() {
            let keys = (0..KEYS_PER_WRITER)
                .map(|k| {
                    let key = format!("w{w}-k{k}");
                    let expect = ledger.get(&key).copied().unwrap_or(Expect::Absent);
                    (key, expect)
                })
                .collect();
            let writer = Writer {
                keys,
                ids: known.clone(),
                acked: 0,
                unanswered: 0,
            };
            writers.push(tokio::spawn(write_load(
                client.clone(),
                server.base.clone(),
                writer,
                versions.clone(),
                stop.clone(),
                ChaCha8Rng::seed_from_u64(rng.random()),
            )));
        }
        let readers: Vec<_> = (0..2)
            .map(|_| {
                tokio::spawn(query_load(
                    client.clone(),
                    server.base.clone(),
                    mode,
                    images.clone(),
                    stop.clone(),
                    ChaCha8Rng::seed_from_u64(rng.random()),
                ))
            })
            .collect();
        let import = client
            .post(format!("{}/imports?traversal=imp-{round}", server.base))
            .header("content-type", "application/x-ndjson")
            .body(import_body(round))
            .send()
            .await;
        let job = match import {
            Ok(r) if r.status().as_u16() == 202 => {
                let accepted: Value = r.json().await.expect("json");
                Some(accepted["job_id"].as_str().expect("job id").to_owned())
            }
            Ok(r) => panic!("POST /imports: {}", r.status()),
            Err(_) => None,
        };
        imports.insert(round, job);

        // SIGKILL at a random moment of the load.
        let after = Duration::from_millis(rng.random_range(300..3_000));
        tokio::time::sleep(after).await;
        // No new request from here; those in flight meet the kill, unanswered.
        stop.store(true, Ordering::SeqCst);
        server.child.kill().expect("SIGKILL and reaped");
        let (mut acked, mut unanswered) = (0, 0);
        for (w, handle) in writers.into_iter().enumerate() {
            let writer = handle.await.expect("writer");
            acked += writer.acked;
            unanswered += writer.unanswered;
            ledger.extend(writer.keys);
            ids[w] = writer.ids;
        }
        let mut faults = 0;
        for handle in readers {
            match handle.await {
                Ok((_, f)) => faults += f,
                // A server-side panic is logged with its place in the code: show it.
                Err(e) => panic!(
                    "reader: {e:?}; the server logged: {:?}",
                    server
                        .log()
                        .into_iter()
                        .filter(|l| l.contains("panicked") || l.contains("ERROR"))
                        .collect::<Vec<_>>()
                ),
            }
        }

        // The crashed database is sound.
        let store = t2g::store::Store::open(dir.path(), &Default::default())
            .await
            .expect("open the crashed database");
        assert_eq!(
            store.integrity_check().await.expect("pragma"),
            "ok",
            "round {round}"
        );
        store.close().await;

        behave(&vlm, Vlm::Healthy);
        server = start(dir.path(), &vlm_base);
        server.wait_ready(&client).await;
        let resumed = match &imports[&round] {
            Some(id) => job_status(&client, &server.base, id).await["status"] != "succeeded",
            None => false,
        };
        let acked_jobs: Vec<String> = imports.values().flatten().cloned().collect();
        wait_jobs(&client, &server.base, &acked_jobs).await;

        // Every acknowledged write is as acknowledged; nothing is stored twice.
        let all = stored(&client, &server.base).await;
        for (key, expect) in ledger.iter_mut() {
            let found = all.get(&("chaos".to_owned(), key.clone()));
            match (*expect, found) {
                (Expect::Present(v), Some(&(_, lat))) => assert!(
                    (lat - lat_of(v)).abs() < 1e-9,
                    "round {round}: {key} was acknowledged at version {v}, found lat {lat}"
                ),
                (Expect::Present(v), None) => {
                    panic!("round {round}: {key} (version {v}) was acknowledged, and is lost")
                }
                (Expect::Absent, Some(found)) => {
                    panic!(
                        "round {round}: {key} was deleted (acknowledged), and is back: {found:?}"
                    )
                }
                (Expect::Absent, None) => {}
                // Adopt what the unanswered write left.
                (Expect::Unknown, Some(&(_, lat))) => {
                    *expect = Expect::Present(((lat - 40.0) / 1e-4).round() as u32);
                }
                (Expect::Unknown, None) => *expect = Expect::Absent,
            }
        }
        for (w, known) in ids.iter_mut().enumerate() {
            known.clear();
            for k in 0..KEYS_PER_WRITER {
                let key = format!("w{w}-k{k}");
                if let Some(&(id, _)) = all.get(&("chaos".to_owned(), key.clone())) {
                    known.insert(key, id);
                }
            }
        }
        for (r, job) in &imports {
            let lines = all.keys().filter(|(t, _)| *t == format!("imp-{r}")).count();
            match job {
                Some(_) => assert_eq!(lines, IMPORT_LINES, "round {r}'s acknowledged import"),
                None => assert!(lines <= IMPORT_LINES),
            }
        }

        // The VLM behaves again: image frames are captioned.
        let (status, out) = {
            let r = client
                .post(format!("{}/queries", server.base))
                .json(&json!({"frames": [{"image": jpeg(images.fetch_add(1, Ordering::SeqCst))}]}))
                .send()
                .await
                .expect("query");
            (r.status().as_u16(), r.json::<Value>().await.expect("json"))
        };
        assert_eq!(
            status, 200,
            "round {round}: the service recovers with the VLM: {out}"
        );

        // The index after restart and resumed imports answers as a fresh rebuild does.
        let live = answers(&client, &server.base).await;
        server.child.kill().expect("stop");
        server = start(dir.path(), &vlm_base);
        server.wait_ready(&client).await;
        let rebuilt = answers(&client, &server.base).await;
        for (q, (a, b)) in live.iter().zip(&rebuilt).enumerate() {
            let ids_a: Vec<i64> = a.iter().map(|c| c.0).collect();
            let ids_b: Vec<i64> = b.iter().map(|c| c.0).collect();
            assert_eq!(
                ids_a, ids_b,
                "round {round}, query {q}: live index ≠ rebuild"
            );
            for (x, y) in a.iter().zip(b) {
                assert!(
                    (x.1 - y.1).abs() < 1e-6,
                    "round {round}, query {q}: {x:?} vs {y:?}"
                );
            }
        }
        totals.0 += acked;
        totals.1 += unanswered;
        totals.2 += faults;
        totals.3 += 1;
        resumed_imports += usize::from(resumed);
        println!(
            "round {round}: VLM {mode:?}, killed after {} ms; writes acknowledged {acked}, \
             unanswered {unanswered}; VLM faults answered as problems {faults}; import {}; \
             {} places; integrity ok, 0 lost, 0 duplicated, rebuild identical",
            after.as_millis(),
            match (&imports[&round], resumed) {
                (Some(_), true) => "acknowledged, cut off, resumed and finished",
                (Some(_), false) => "acknowledged, finished before the kill",
                (None, _) => "unanswered",
            },
            all.len()
        );
    }
    println!(
        "chaos: {} rounds in {:.0} s (seed {seed}): {} writes acknowledged, {} unanswered, \
         {} VLM faults answered as problems, {resumed_imports} imports cut off and resumed; \
         0 acknowledged writes lost, 0 duplicates, integrity ok in every round",
        totals.3,
        started.elapsed().as_secs_f64(),
        totals.0,
        totals.1,
        totals.2
    );
}
