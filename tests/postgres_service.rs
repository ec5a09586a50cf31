//! The service on PostgreSQL (`store.url`): a real server from Debian's package, a real
//! HTTP server on port 0. The same import, query, explanation and restart as on SQLite; and
//! with the database down, reads go on from memory while writes answer 503 problem JSON
//! with `Retry-After`, until the database is back.

mod support;

use serde_json::json;
use support::app::{TestApp, fixture};
use support::postgres::Postgres;
use t2g::store::DatabaseUrl;

async fn app_on(pg: &Postgres, dir: &std::path::Path) -> TestApp {
    let url = pg.url.clone();
    TestApp::spawn(dir, move |c| c.store.url = Some(DatabaseUrl::new(url))).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_service_keeps_its_places_and_matches_in_postgres() {
    let mut pg = Postgres::start();
    let dir = tempfile::tempdir().expect("tmp");
    let app = app_on(&pg, dir.path()).await;
    let (_, ready) = app.get_json("/readyz").await;
    assert_eq!(ready["store"], "postgres", "{ready}");

    let job = app.import(&fixture("traversal-small.jsonl"), None).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    assert_eq!(job["done"], 10);
    let count = |pg: &Postgres| pg.psql("t2g", "SELECT COUNT(*) FROM places");
    assert_eq!(count(&pg), "10", "the places are in PostgreSQL");
    let (status, out) = app
        .post_json(
            "/queries",
            &json!({"text": "a red brick church with a white steeple", "k": 3}),
        )
        .await;
    assert_eq!(status, 200, "{out}");
    let first = out["candidates"][0].clone();
    let match_id = first["match_id"].as_str().expect("match id").to_owned();
    let (status, before) = app.get_json(&format!("/explain/{match_id}")).await;
    assert_eq!(status, 200, "{before}");

    // Restarted (another data directory: nothing of it lives on the local disk), the
    // service rebuilds its index from PostgreSQL and explains the match from the row the
    // match writer stored there.
    app.stop().await;
    let other = tempfile::tempdir().expect("tmp");
    let app = app_on(&pg, other.path()).await;
    let (_, ready) = app.get_json("/readyz").await;
    assert_eq!(ready["places"], 10, "{ready}");
    let (status, after) = app.get_json(&format!("/explain/{match_id}")).await;
    assert_eq!(status, 200, "{after}");
    assert_eq!(after, before);
    let (_, again) = app
        .post_json(
            "/queries",
            &json!({"text": "a red brick church with a white steeple", "k": 3}),
        )
        .await;
    assert_eq!(again["candidates"][0]["place_id"], first["place_id"]);
    // The same places again as a second traversal, which no query has ranked yet: the
    // queries above read (and cached) the graphs of all ten first ones, since an answer
    // reads its first ten candidates' graphs whatever k is.
    let job = app
        .import(&fixture("traversal-small.jsonl"), Some("second"))
        .await;
    assert_eq!(job["status"], "succeeded", "{job}");
    assert_eq!(job["done"], 10);

    // The database goes down: queries still answer from memory; a write is refused with
    // 503, problem JSON and Retry-After, and nothing is half-written.
    pg.stop();
    let (status, out) = app
        .post_json(
            "/queries",
            &json!({"text": "a red brick church with a white steeple", "k": 3}),
        )
        .await;
    assert_eq!(status, 200, "reads go on from memory: {out}");
    // Candidates no query ranked before have no graph in memory: they are listed without
    // matched objects, the ranking from the index, rather than the query failing or waiting
    // for the database.
    let (status, wide) = app
        .post_json(
            "/queries",
            &json!({"text": "a stone bridge over a canal", "k": 10}),
        )
        .await;
    assert_eq!(status, 200, "{wide}");
    let candidates = wide["candidates"].as_array().expect("candidates");
    assert_eq!(candidates.len(), 10, "{wide}");
    assert!(
        candidates
            .iter()
            .any(|c| c["matched_nodes"].as_array().is_some_and(|m| m.is_empty())),
        "some candidates were not cached: {wide}"
    );
    // Its matches cannot be stored: the writer drops them (counted) instead of holding up
    // the queries behind it, and they are still explained from memory.
    let (status, e) = app
        .get_json(&format!(
            "/explain/{}",
            out["candidates"][0]["match_id"].as_str().expect("id")
        ))
        .await;
    assert_eq!(status, 200, "{e}");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    loop {
        let metrics = app.metrics().await;
        if metrics
            .lines()
            .any(|l| l.starts_with("t2g_match_writes_total{outcome=\"dropped\"}"))
            && metrics
                .lines()
                .any(|l| l.starts_with("t2g_answers_without_graphs_total"))
        {
            break;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "no dropped match writes counted"
        );
        tokio::time::sleep(std::time::Duration::from_millis(200)).await;
    }
    let place = json!({
        "traversal": "t", "key": "new-1", "location": {"lat": 40.0, "lon": -74.0},
        "frames": [{"description": "a small bakery with a green awning"}]
    });
    let r = app
        .client
        .post(app.url("/places"))
        .json(&place)
        .send()
        .await
        .expect("PUT");
    let status = r.status().as_u16();
    let headers = r.headers().clone();
    let problem: serde_json::Value = r.json().await.expect("problem json");
    assert_eq!(status, 503, "{problem}");
    let r = (headers, problem);
    let (headers, problem) = r;
    assert!(headers.get("retry-after").is_some(), "Retry-After");
    assert!(
        problem["detail"]
            .as_str()
            .unwrap_or_default()
            .contains("database"),
        "{problem}"
    );
    assert!(
        !problem.to_string().contains("secret"),
        "no password: {problem}"
    );

    // Back up: the same write succeeds.
    pg.run_server();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
    let status = loop {
        let r = app
            .client
            .post(app.url("/places"))
            .json(&place)
            .send()
            .await
            .expect("PUT");
        let status = r.status().as_u16();
        if status != 503 || std::time::Instant::now() > deadline {
            break status;
        }
        tokio::time::sleep(std::time::Duration::from_millis(200)).await;
    };
    assert!(
        status == 200 || status == 201,
        "after the restart: {status}"
    );
    assert_eq!(count(&pg), "11");
    app.stop().await;
}

/// Two replicas on one database: what is written through one is queryable through the
/// other (it follows the change log), deletes too, and `/readyz` says how far each is.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replica_follows_the_writes_of_another() {
    let pg = Postgres::start();
    let (dir_a, dir_b) = (
        tempfile::tempdir().expect("a"),
        tempfile::tempdir().expect("b"),
    );
    let a = app_on(&pg, dir_a.path()).await;
    let b = app_on(&pg, dir_b.path()).await;
    let job = a.import(&fixture("traversal-small.jsonl"), None).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    let wait_places = |app: &TestApp, n: u64| {
        let app_url = app.url("/readyz");
        let client = app.client.clone();
        async move {
            let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
            loop {
                let ready: serde_json::Value = client
                    .get(&app_url)
                    .send()
                    .await
                    .expect("readyz")
                    .json()
                    .await
                    .expect("json");
                if ready["places"] == n && ready["follow"]["behind"] == 0 {
                    return ready;
                }
                assert!(
                    std::time::Instant::now() < deadline,
                    "never reached {n} places: {ready}"
                );
                tokio::time::sleep(std::time::Duration::from_millis(50)).await;
            }
        }
    };
    let ready = wait_places(&b, 10).await;
    assert!(
        ready["follow"]["applied"].as_i64().unwrap_or(0) >= 10,
        "{ready}"
    );

    // A place written through A is found through B.
    let (status, placed) = a
        .post_json(
            "/places",
            &json!({
                "traversal": "t", "key": "bakery", "location": {"lat": 40.5, "lon": -74.2},
                "frames": [{"description": "a tiny blue bakery with a striped awning and a neon pretzel sign"}]
            }),
        )
        .await;
    assert_eq!(status, 201, "{placed}");
    // `consistent=true` waits for B to follow what was committed before the query: the
    // place is found at once, without polling.
    let (status, out) = b
        .post_json(
            "/queries?consistent=true",
            &json!({"text": "a blue bakery with a neon pretzel sign", "k": 3}),
        )
        .await;
    assert_eq!(status, 200, "{out}");
    assert_eq!(out["candidates"][0]["place_id"], placed["id"], "{out}");
    wait_places(&b, 11).await;
    let (status, problem) = b
        .post_json("/queries?consistant=true", &json!({"text": "a bakery"}))
        .await;
    assert_eq!(status, 400, "a misspelt parameter is refused: {problem}");

    // A match answered by A is explained by B once A's match writer has stored it.
    let (_, on_a) = a
        .post_json("/queries", &json!({"text": "a tiny blue bakery", "k": 2}))
        .await;
    let match_id = on_a["candidates"][0]["match_id"]
        .as_str()
        .expect("match id")
        .to_owned();
    let (_, from_a) = a.get_json(&format!("/explain/{match_id}")).await;
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
    let from_b = loop {
        let (status, e) = b.get_json(&format!("/explain/{match_id}")).await;
        if status == 200 {
            break e;
        }
        assert_eq!(status, 404, "{e}");
        assert!(std::time::Instant::now() < deadline, "never stored: {e}");
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    };
    assert_eq!(from_b, from_a);

    // Deleted through A, gone from B.
    let r = a
        .client
        .delete(a.url(&format!("/places/{}", placed["id"])))
        .send()
        .await
        .expect("DELETE");
    assert!(r.status().is_success(), "{}", r.status());
    wait_places(&b, 10).await;
    let (_, out) = b
        .post_json(
            "/queries",
            &json!({"text": "a blue bakery with a neon pretzel sign", "k": 10}),
        )
        .await;
    assert!(
        out["candidates"]
            .as_array()
            .expect("candidates")
            .iter()
            .all(|c| c["place_id"] != placed["id"]),
        "{out}"
    );
    // A is in step with itself too.
    wait_places(&a, 10).await;
    a.stop().await;
    b.stop().await;
}
