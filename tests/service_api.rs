//! The HTTP service end to end: a real server on port 0 over a temporary SQLite file, real
//! ONNX and GAT inference. Imports, text and frame queries, explanations, the geographic
//! prior, idempotent re-import, restart with data intact, auth and every error status.

mod support;

use serde_json::{Value, json};
use support::app::{TestApp, fixture, place_ids};

fn small_places() -> Vec<Value> {
    fixture("traversal-small.jsonl")
        .lines()
        .map(|l| serde_json::from_str(l).expect("fixture line"))
        .collect()
}

async fn imported_app(dir: &std::path::Path) -> TestApp {
    let app = TestApp::spawn(dir, |_| {}).await;
    let job = app.import(&fixture("traversal-small.jsonl"), None).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    assert_eq!(job["done"], 10);
    assert_eq!(job["failed"], 0);
    app
}

/// The embeddings the service stored on import (the inference path's packed kernels, the
/// first-layer row cache, batches of the import) are the checkpoint's candle forward of the
/// stored graphs within 1e-5 per component: candle sums in an order of its own choosing,
/// which depends on the CPU, so the two agree within rounding, never bit for bit.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stored_embeddings_are_the_checkpoints_forward_within_rounding() {
    let dir = tempfile::tempdir().expect("tmp");
    let app = imported_app(dir.path()).await;
    let service = app.service.clone();
    let model_id = service.loaded().expect("loaded").models.model_id.clone();
    let rows = service
        .store
        .index_rows_as::<t2g::graph::SceneGraph>(&model_id)
        .await
        .expect("index rows");
    assert_eq!(rows.len(), 10);
    let worst = tokio::task::spawn_blocking(move || {
        let models = &service.loaded().expect("loaded").models;
        let graphs: Vec<_> = rows.iter().map(|r| r.graph.clone()).collect();
        let forward = models
            .gat
            .embed(&graphs, &models.features)
            .expect("forward");
        let mut worst = 0f32;
        for (row, want) in rows.iter().zip(&forward) {
            let stored = row.embedding.as_ref().expect("stored embedding");
            assert_eq!(stored.len(), want.len());
            for (a, b) in stored.iter().zip(want) {
                worst = worst.max((a - b).abs());
            }
        }
        worst
    })
    .await
    .expect("blocking");
    assert!(
        worst <= 1e-5,
        "stored vs candle forward: max abs diff {worst:e}"
    );
    println!("stored vs candle forward: max abs diff {worst:e}");
    app.stop().await;
}

/// Query graphs waiting together are embedded in one forward, each to the bits it gets alone;
/// and queries sent all at once (so that they wait together) answer as they do one by one.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn queries_embedded_together_answer_as_alone() {
    use t2g::service::embed_queue::EmbedQueue;
    let dir = tempfile::tempdir().expect("tmp");
    let app = imported_app(dir.path()).await;
    let texts: Vec<String> = small_places()
        .iter()
        .map(|p| {
            p["frames"][0]["description"]
                .as_str()
                .expect("text")
                .to_owned()
        })
        .collect();
    let builder = &app.service.builder;
    let graphs: Vec<t2g::graph::SceneGraph> = texts
        .iter()
        .take(3)
        .map(|t| builder.parse_description(0, t).expect("graph"))
        .collect();
    let service = app.service.clone();
    let (alone, together, stats) = tokio::task::spawn_blocking(move || {
        let models = &service.loaded().expect("loaded").models;
        let alone: Vec<Vec<f32>> = graphs
            .iter()
            .map(|g| {
                models
                    .embed(std::slice::from_ref(g))
                    .expect("embed")
                    .remove(0)
            })
            .collect();
        let queue = EmbedQueue::default();
        let tickets: Vec<_> = graphs.iter().map(|g| queue.submit(g.clone())).collect();
        // The first ticket runs the queue: one forward for all three.
        let together: Vec<Vec<f32>> = tickets
            .into_iter()
            .map(|t| t.embedding(&queue, models).expect("embedding"))
            .collect();
        (alone, together, queue.stats())
    })
    .await
    .expect("blocking");
    assert_eq!((stats.batches, stats.graphs), (1, 3));
    let bits = |v: &[Vec<f32>]| -> Vec<Vec<u32>> {
        v.iter()
            .map(|e| e.iter().map(|x| x.to_bits()).collect())
            .collect()
    };
    assert!(bits(&alone) == bits(&together), "batched embeddings differ");

    let ask = |text: &str| json!({"text": text, "k": 5});
    let mut one_by_one = Vec::new();
    for t in &texts {
        let (status, out) = app.post_json("/queries", &ask(t)).await;
        assert_eq!(status, 200, "{out}");
        one_by_one.push(out);
    }
    let ranked = |out: &Value| -> Vec<(i64, u64)> {
        out["candidates"]
            .as_array()
            .expect("candidates")
            .iter()
            .map(|c| {
                let score = c["score"].as_f64().expect("score");
                (c["place_id"].as_i64().expect("id"), score.to_bits())
            })
            .collect()
    };
    let before = app.service.embed_queue.stats();
    let mut all = tokio::task::JoinSet::new();
    for round in 0..3 {
        for (i, t) in texts.iter().enumerate() {
            let client = reqwest::Client::new();
            let url = app.url("/queries");
            let body = ask(t);
            all.spawn(async move {
                let out: Value = client
                    .post(url)
                    .json(&body)
                    .send()
                    .await
                    .expect("send")
                    .json()
                    .await
                    .expect("json");
                (round, i, out)
            });
        }
    }
    while let Some(done) = all.join_next().await {
        let (round, i, out) = done.expect("task");
        assert_eq!(
            ranked(&out),
            ranked(&one_by_one[i]),
            "query {i} of round {round}: {out}"
        );
    }
    let after = app.service.embed_queue.stats();
    assert_eq!(after.graphs - before.graphs, 3 * texts.len() as u64);
    println!(
        "30 concurrent queries embedded in {} forwards",
        after.batches - before.batches
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn import_query_explain_and_reimport() {
    let dir = tempfile::tempdir().expect("tmp");
    let app = imported_app(dir.path()).await;

    let (status, page) = app.get_json("/places?traversal=fixture&limit=100").await;
    assert_eq!(status, 200);
    assert_eq!(page["places"].as_array().expect("places").len(), 10);

    // Every node phrase of an imported place is in the persistent phrase table, so it is
    // never encoded again by this deployment.
    let id = page["places"][0]["id"].as_i64().expect("id");
    let (_, place) = app.get_json(&format!("/places/{id}")).await;
    let graph: t2g::graph::SceneGraph =
        serde_json::from_value(place["graph"].clone()).expect("graph");
    let phrases: Vec<String> = graph.nodes.iter().map(t2g::graph::Node::phrase).collect();
    let stored = app
        .service
        .store
        .phrase_vectors(t2g::encode::DEFAULT_ENCODER_ID, &phrases)
        .await
        .expect("phrase table");
    assert_eq!(stored.len(), phrases.len(), "{phrases:?}");
    assert!(stored.values().all(|v| v.len() == 384));

    // An operator's description of small-2 (the bakery), worded differently.
    let (status, out) = app
        .post_json(
            "/queries",
            &json!({"text": "a bakery with a striped awning and a sign that says ROSA'S, next to a green street sign MAPLE AVE", "k": 5}),
        )
        .await;
    assert_eq!(status, 200, "{out}");
    let candidates = out["candidates"].as_array().expect("candidates");
    assert_eq!(candidates.len(), 5);
    let top = &candidates[0];
    assert_eq!(top["key"], "small-2", "{out}");
    for c in candidates {
        for field in [
            "place_id",
            "key",
            "traversal",
            "location",
            "score",
            "semantic",
            "structural",
            "alpha",
            "match_id",
        ] {
            assert!(c.get(field).is_some(), "candidate lacks {field}: {c}");
        }
        // The first stage's fused score is the sum of its parts; the learned score, which
        // ranks, is the sum of its named parts.
        let b = &c["breakdown"];
        let parts = b["semantic_part"].as_f64().unwrap()
            + b["lexical_part"].as_f64().unwrap()
            + b["structural_part"].as_f64().unwrap();
        assert!((parts - b["final"].as_f64().unwrap()).abs() < 1e-12);
        let r = &c["ranking"];
        let learned: f64 = r["parts"]
            .as_array()
            .expect("learned parts")
            .iter()
            .map(|p| p["part"].as_f64().unwrap())
            .sum();
        assert!(
            (learned - c["score"].as_f64().unwrap()).abs() < 1e-12,
            "{c}"
        );
        assert_eq!(r["final"], c["score"]);
        assert_eq!(r["shape"], "single", "an operator's text is one frame");
        // The shipped model's second stage re-scored it with its node correspondences.
        let names: Vec<&str> = r["parts"]
            .as_array()
            .expect("learned parts")
            .iter()
            .filter_map(|p| p["name"].as_str())
            .collect();
        assert!(
            names.contains(&"correspondences") && names.contains(&"correspondence_similarity"),
            "{names:?}"
        );
    }
    assert_eq!(out["ranking"], "learned");
    for pair in candidates.windows(2) {
        assert!(pair[0]["score"].as_f64() >= pair[1]["score"].as_f64());
    }
    assert!(!top["matched_nodes"].as_array().expect("matched").is_empty());
    assert!(out["query_graph"]["nodes"].as_array().expect("nodes").len() >= 2);
    assert_eq!(out["alpha"]["strategy"], "constant");
    assert!(out["timings"]["total_ms"].as_f64().expect("timing") > 0.0);

    // The same words from a camera: one frame, the first of the capture order, gets the
    // camera frame's weights, its view compared with the places' first views.
    let (status, camera) = app
        .post_json(
            "/queries",
            &json!({"frames": [{"description": "a bakery with a striped awning and a sign that says ROSA'S, next to a green street sign MAPLE AVE"}], "k": 5}),
        )
        .await;
    assert_eq!(status, 200, "{camera}");
    let first = &camera["candidates"][0];
    assert_eq!(first["ranking"]["shape"], "frame", "{first}");
    assert_eq!(first["key"], "small-2", "{camera}");
    let part = |c: &serde_json::Value, name: &str| {
        c["ranking"]["parts"]
            .as_array()
            .and_then(|p| p.iter().find(|p| p["name"] == name))
            .and_then(|p| p["value"].as_f64())
    };
    assert!(part(first, "views").is_some_and(|v| v > 0.0), "{first}");
    assert_eq!(part(top, "views"), Some(0.0), "a text aligns with no view");

    // The dashboard asks why.
    let match_id = top["match_id"].as_str().expect("match id");
    let (status, explanation) = app.get_json(&format!("/explain/{match_id}")).await;
    assert_eq!(status, 200, "{explanation}");
    let e = &explanation["explanation"];
    let phrases: Vec<&str> = e["correspondences"]
        .as_array()
        .expect("correspondences")
        .iter()
        .map(|c| c["place_phrase"].as_str().unwrap_or_default())
        .collect();
    assert!(
        phrases.iter().any(|p| p.to_lowercase().contains("rosa")),
        "the signage corresponds: {phrases:?}"
    );
    assert_eq!(e["score"]["final"], top["breakdown"]["final"]);
    assert_eq!(explanation["ranking"], top["ranking"]);
    let summary = e["summary"].as_str().expect("summary");
    assert!(
        summary.contains(&format!(
            "Learned score {:.3} =",
            top["score"].as_f64().unwrap()
        )),
        "{summary}"
    );
    let (status, content_type, dot) =
        get_text(&app, &format!("/explain/{match_id}?format=dot")).await;
    assert_eq!(status, 200);
    assert!(
        content_type.starts_with("text/vnd.graphviz"),
        "{content_type}"
    );
    assert!(dot.contains("digraph"));
    let (status, content_type, svg) =
        get_text(&app, &format!("/explain/{match_id}?format=svg")).await;
    assert_eq!(status, 200);
    assert!(content_type.starts_with("image/svg+xml"), "{content_type}");
    assert!(
        svg.contains("<svg") && svg.trim_end().ends_with("</svg>"),
        "{svg}"
    );
    assert!(
        svg.contains("<title>Why place "),
        "the drawing has a title: {svg}"
    );
    let (status, _, _) = get_text(&app, &format!("/explain/{match_id}?format=png")).await;
    assert_eq!(status, 422);

    // Re-importing the same traversal changes nothing and duplicates nothing.
    let job = app.import(&fixture("traversal-small.jsonl"), None).await;
    assert_eq!(job["status"], "succeeded");
    let (_, page) = app.get_json("/places?limit=100").await;
    assert_eq!(page["places"].as_array().expect("places").len(), 10);
    app.stop().await;
}

/// A request names its ranking: the learned one (default), the first stage's fusion, or the
/// paper's `α·cosine + (1−α)·kernel`; anything else is refused, naming the choices.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_request_chooses_its_ranking() {
    let dir = tempfile::tempdir().expect("tmp");
    let app = imported_app(dir.path()).await;
    let text = "a bakery with a striped awning and a sign that says ROSA'S";
    let ask = |ranking: Option<&str>| {
        let mut body = json!({"text": text, "k": 5, "alpha": 0.8});
        if let Some(r) = ranking {
            body["ranking"] = json!(r);
        }
        body
    };
    let (status, learned) = app.post_json("/queries", &ask(None)).await;
    assert_eq!(status, 200, "{learned}");
    assert_eq!(learned["ranking"], "learned");
    let (_, named) = app.post_json("/queries", &ask(Some("learned"))).await;
    let ids = place_ids;
    assert_eq!(ids(&named), ids(&learned));

    let (status, paper) = app.post_json("/queries", &ask(Some("paper"))).await;
    assert_eq!(status, 200, "{paper}");
    assert_eq!(paper["ranking"], "paper");
    for c in paper["candidates"].as_array().expect("candidates") {
        assert!(c.get("ranking").is_none(), "{c}");
        let b = &c["breakdown"];
        assert_eq!(b["lexical_weight"], 0.0);
        assert_eq!(b["alpha"], 0.8);
        let expected =
            0.8 * b["semantic"].as_f64().unwrap() + 0.2 * b["structural"].as_f64().unwrap();
        assert!(
            (c["score"].as_f64().unwrap() - expected).abs() < 1e-12,
            "{c}"
        );
    }
    let (status, fusion) = app.post_json("/queries", &ask(Some("fusion"))).await;
    assert_eq!(status, 200, "{fusion}");
    for c in fusion["candidates"].as_array().expect("candidates") {
        assert_eq!(c["score"], c["breakdown"]["final"]);
        assert!(c["breakdown"]["lexical_weight"].as_f64().unwrap() > 0.0);
    }
    // The explanation of a fused match has no learned parts.
    let id = fusion["candidates"][0]["match_id"].as_str().expect("id");
    let (_, e) = app.get_json(&format!("/explain/{id}")).await;
    assert!(e.get("ranking").is_none(), "{e}");
    assert!(
        e["explanation"]["summary"]
            .as_str()
            .unwrap()
            .contains("Score")
    );

    let (status, problem) = app.post_json("/queries", &ask(Some("magic"))).await;
    assert_eq!(status, 422, "{problem}");
    let detail = problem["detail"].as_str().unwrap_or_default();
    assert!(
        detail.contains("ranking") && detail.contains("learned"),
        "{problem}"
    );
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn answers_carry_a_calibrated_confidence_and_abstain_below_the_minimum() {
    let dir = tempfile::tempdir().expect("tmp");
    let app = imported_app(dir.path()).await;
    let text = "a red brick church with a white steeple next to a small park";
    let (status, out) = app
        .post_json("/queries", &json!({"text": text, "k": 3}))
        .await;
    assert_eq!(status, 200, "{out}");
    let c = out["confidence"].as_f64().expect("a confidence");
    assert!((0.0..=1.0).contains(&c), "{c}");
    assert_eq!(out["in_map"], true, "the default minimum is 0: {out}");
    assert_eq!(out["min_confidence"], 0.0);
    assert!(out.get("abstention").is_none(), "{out}");
    // k does not change the confidence: it reads the first ten candidates whatever k is.
    let (_, wide) = app
        .post_json("/queries", &json!({"text": text, "k": 10}))
        .await;
    assert_eq!(wide["confidence"], out["confidence"]);
    // Each candidate's own (the first's is the answer's); past rank 10 there is none, which
    // the unit tests of `search::confidence` hold (this database has ten places).
    let listed = wide["candidates"].as_array().expect("candidates");
    assert_eq!(listed.len(), 10);
    assert_eq!(listed[0]["confidence"], out["confidence"]);
    for (i, c) in listed.iter().enumerate() {
        let p = c["confidence"].as_f64().unwrap_or(f64::NAN);
        assert!((0.0..=1.0).contains(&p), "rank {}: {c}", i + 1);
    }
    for i in 0..3 {
        assert_eq!(
            wide["candidates"][i]["place_id"],
            out["candidates"][i]["place_id"]
        );
        assert_eq!(
            wide["candidates"][i]["score"],
            out["candidates"][i]["score"]
        );
    }

    // Above the confidence: "not in the map", with reasons and the candidates still listed.
    let (status, strict) = app
        .post_json(
            "/queries",
            &json!({"text": text, "k": 3, "min_confidence": 1.0}),
        )
        .await;
    assert_eq!(status, 200, "{strict}");
    assert_eq!(strict["in_map"], false, "{strict}");
    let why = strict["abstention"].as_array().expect("reasons");
    assert!(
        !why.is_empty()
            && why
                .iter()
                .all(|w| w.as_str().is_some_and(|w| !w.is_empty()))
    );
    assert_eq!(strict["candidates"].as_array().map(Vec::len), Some(3));
    // Every match's explanation shows the answer's confidence, as served, and says why it
    // abstained; after a restart, read back from SQLite, the same.
    let answer = json!({
        "confidence": strict["confidence"],
        "in_map": false,
        "min_confidence": 1.0,
        "abstention": strict["abstention"],
    });
    let mut explained = Vec::new();
    for c in strict["candidates"].as_array().expect("candidates") {
        let (status, e) = app
            .get_json(&format!("/explain/{}", c["match_id"].as_str().expect("id")))
            .await;
        assert_eq!(status, 200, "{e}");
        assert_eq!(e["answer"], answer, "{e}");
        let summary = e["explanation"]["summary"].as_str().unwrap_or_default();
        assert!(
            summary.contains("confidence") && summary.contains("likely not in the map"),
            "{summary}"
        );
        explained.push(e);
    }
    let (_, open) = app
        .get_json(&format!(
            "/explain/{}",
            out["candidates"][0]["match_id"].as_str().expect("id")
        ))
        .await;
    assert_eq!(open["answer"]["in_map"], true, "{open}");
    assert_eq!(open["answer"]["confidence"], out["confidence"]);
    assert!(open["answer"].get("abstention").is_none(), "{open}");

    for bad in [json!(-0.1), json!(1.5), json!("high")] {
        let (status, problem) = app
            .post_json("/queries", &json!({"text": text, "min_confidence": bad}))
            .await;
        assert!(status == 422 || status == 400, "{bad}: {status} {problem}");
        assert!(
            problem["detail"]
                .as_str()
                .unwrap_or_default()
                .contains("min_confidence"),
            "{problem}"
        );
    }
    let (_, _, metrics) = get_text(&app, "/metrics").await;
    assert!(
        metrics.contains("t2g_query_confidence"),
        "the histogram is exported"
    );
    app.stop().await;
    let app = TestApp::spawn(dir.path(), |_| {}).await;
    for before in &explained {
        let (status, e) = app
            .get_json(&format!(
                "/explain/{}",
                before["match_id"].as_str().expect("id")
            ))
            .await;
        assert_eq!(status, 200, "{e}");
        assert_eq!(&e, before);
    }
    app.stop().await;
}

/// `GET path` as (status, content type, body text).
async fn get_text(app: &TestApp, path: &str) -> (u16, String, String) {
    let r = app.client.get(app.url(path)).send().await.expect("GET");
    let status = r.status().as_u16();
    let content_type = r
        .headers()
        .get("content-type")
        .and_then(|v| v.to_str().ok())
        .unwrap_or_default()
        .to_owned();
    (status, content_type, r.text().await.expect("body"))
}

/// The strongest correspondences of an explanation, as a query candidate lists them.
fn top_matched(explanation: &Value) -> Vec<Value> {
    let mut best: Vec<&Value> = explanation["correspondences"]
        .as_array()
        .expect("correspondences")
        .iter()
        .collect();
    best.sort_by(|a, b| {
        b["similarity"]
            .as_f64()
            .unwrap()
            .total_cmp(&a["similarity"].as_f64().unwrap())
    });
    best.into_iter()
        .take(5)
        .map(|c| {
            json!({"query_node": c["query_phrase"], "place_node": c["place_phrase"],
                   "similarity": c["similarity"]})
        })
        .collect()
}

/// Explanations are computed when asked for, from what the query kept: they agree with the
/// candidates exactly, and stay as they were at query time when the place changes, is
/// deleted, or the server restarts (explanations then come from SQLite).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn explanations_on_demand_agree_with_candidates_and_stay_as_of_query_time() {
    let dir = tempfile::tempdir().expect("tmp");
    let app = imported_app(dir.path()).await;
    let (status, out) = app
        .post_json(
            "/queries",
            &json!({"text": "a bakery with a striped awning and a sign that says ROSA'S", "k": 10}),
        )
        .await;
    assert_eq!(status, 200, "{out}");
    let candidates = out["candidates"].as_array().expect("candidates").clone();
    assert_eq!(candidates.len(), 10);
    let mut explanations = Vec::new();
    for (rank, c) in candidates.iter().enumerate() {
        let (status, e) = app
            .get_json(&format!("/explain/{}", c["match_id"].as_str().unwrap()))
            .await;
        assert_eq!(status, 200, "{e}");
        assert_eq!(e["match_id"], c["match_id"]);
        assert_eq!(e["query_id"], out["query_id"]);
        assert_eq!(e["rank"], rank + 1);
        assert_eq!(e["place"]["id"], c["place_id"]);
        assert_eq!(e["place"]["key"], c["key"]);
        assert_eq!(e["alpha"], out["alpha"]);
        assert_eq!(e["query_graph"], out["query_graph"]);
        // The score parts are the candidate's, to the last bit.
        assert_eq!(e["explanation"]["score"], c["breakdown"], "{c}");
        assert_eq!(e["ranking"], c["ranking"], "{c}");
        assert_eq!(e["ranking"]["final"], c["score"]);
        assert_eq!(e["explanation"]["score"]["semantic"], c["semantic"]);
        assert_eq!(e["explanation"]["score"]["lexical"], c["lexical"]);
        assert_eq!(e["explanation"]["score"]["structural"], c["structural"]);
        // The listed matched nodes are the explanation's strongest correspondences.
        assert_eq!(
            c["matched_nodes"].as_array().unwrap(),
            &top_matched(&e["explanation"]),
            "{c}"
        );
        let (_, place) = app.get_json(&format!("/places/{}", c["place_id"])).await;
        assert_eq!(e["place_graph"], place["graph"]);
        // Asked again: the same answer.
        let (_, again) = app
            .get_json(&format!("/explain/{}", c["match_id"].as_str().unwrap()))
            .await;
        assert_eq!(again, e);
        explanations.push(e);
    }
    assert!(
        !candidates[0]["matched_nodes"]
            .as_array()
            .unwrap()
            .is_empty()
    );

    // A place that changes after the query: its match is explained as it was.
    let place = json!({"key": "late-1", "traversal": "extra",
        "location": {"lat": 40.71, "lon": -74.01},
        "frames": [{"description": "A red fire hydrant in front of a blue post office with a flag."}]});
    let (status, created) = app.post_json("/places", &place).await;
    assert_eq!(status, 201, "{created}");
    let id = created["id"].as_i64().expect("id");
    let (_, late) = app
        .post_json(
            "/queries",
            &json!({"text": "a blue post office with a flag and a red hydrant", "k": 1, "traversal": "extra"}),
        )
        .await;
    let late = &late["candidates"][0];
    assert_eq!(late["place_id"], id, "{late}");
    let late_id = late["match_id"].as_str().unwrap().to_owned();
    let mut changed = place.clone();
    changed["frames"][0]["description"] = json!("A stone church with a tall clock tower.");
    let (status, updated) = app.post_json("/places", &changed).await;
    assert_eq!(
        (status, updated["outcome"].as_str()),
        (200, Some("updated"))
    );
    let (status, e) = app.get_json(&format!("/explain/{late_id}")).await;
    assert_eq!(status, 200, "{e}");
    assert_eq!(e["place_graph"], created["graph"], "the graph as queried");
    assert_ne!(e["place_graph"], updated["graph"]);
    assert_eq!(e["explanation"]["score"], late["breakdown"]);
    assert_eq!(
        late["matched_nodes"].as_array().unwrap(),
        &top_matched(&e["explanation"])
    );
    let late_explanation = e;
    assert_eq!(app.delete(&format!("/places/{id}")).await, 204);
    let (status, e) = app.get_json(&format!("/explain/{late_id}")).await;
    assert_eq!(status, 200, "{e}");
    assert_eq!(
        e, late_explanation,
        "a deleted place's match is still explained"
    );

    // A match stored before explanations were computed on demand (its full explanation in
    // the row) is still served as stored.
    let mut legacy = explanations[0].clone();
    legacy["match_id"] = json!("legacy-match");
    legacy["query_id"] = json!("legacy-query");
    let mut row = legacy.clone();
    row.as_object_mut().unwrap().remove("query_graph");
    app.service
        .store
        .put_query_matches(
            &t2g::store::NewQuery {
                id: "legacy-query".into(),
                request_json: json!({"text": "old"}).into(),
                query_graph: legacy["query_graph"].clone().into(),
            },
            &[t2g::store::NewMatch {
                id: "legacy-match".into(),
                place_id: legacy["place"]["id"].as_i64().unwrap(),
                rank: 1,
                explanation: row.into(),
                graph_hash: None,
            }],
        )
        .await
        .expect("legacy match");
    let (status, e) = app.get_json("/explain/legacy-match").await;
    assert_eq!(status, 200, "{e}");
    assert_eq!(e, legacy);

    // After a restart the explanations come from SQLite: the same, to the last bit, also
    // the late place's (changed, then deleted) and one never asked for before.
    let (_, unasked) = app
        .post_json(
            "/queries",
            &json!({"text": "a pizza shop with a neon sign", "k": 3}),
        )
        .await;
    app.stop().await;
    let app = TestApp::spawn(dir.path(), |_| {}).await;
    for (c, before) in candidates.iter().zip(&explanations) {
        let (status, e) = app
            .get_json(&format!("/explain/{}", c["match_id"].as_str().unwrap()))
            .await;
        assert_eq!(status, 200, "{e}");
        assert_eq!(&e, before);
    }
    let (status, e) = app.get_json(&format!("/explain/{late_id}")).await;
    assert_eq!(status, 200, "{e}");
    assert_eq!(e, late_explanation);
    for c in unasked["candidates"].as_array().unwrap() {
        let (status, e) = app
            .get_json(&format!("/explain/{}", c["match_id"].as_str().unwrap()))
            .await;
        assert_eq!(status, 200, "{e}");
        assert_eq!(e["explanation"]["score"], c["breakdown"]);
        assert_eq!(
            c["matched_nodes"].as_array().unwrap(),
            &top_matched(&e["explanation"])
        );
        let dot = app
            .client
            .get(app.url(&format!(
                "/explain/{}?format=dot",
                c["match_id"].as_str().unwrap()
            )))
            .send()
            .await
            .expect("dot");
        assert_eq!(dot.status(), 200);
    }
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_queries_upserts_geo_prior_and_restart() {
    let dir = tempfile::tempdir().expect("tmp");
    let app = imported_app(dir.path()).await;
    let places = small_places();

    // Fleet query: the frames of small-7 as descriptions, in another order.
    let mut frames: Vec<Value> = places[7]["frames"].as_array().expect("frames").clone();
    frames.reverse();
    let (status, out) = app
        .post_json("/queries", &json!({"frames": frames, "k": 3}))
        .await;
    assert_eq!(status, 200, "{out}");
    assert_eq!(out["candidates"][0]["key"], "small-7");

    // A frame given as a graph.
    let graph = json!({"nodes": [
        {"id": "1", "label": "library", "attributes": ["stone", "columns"]},
        {"id": "2", "label": "statue", "attributes": ["bronze"]}],
        "edges": [{"source": "2", "target": "1", "relationship": "in front of"}]});
    let (status, out) = app
        .post_json("/queries", &json!({"frames": [{"graph": graph}], "k": 3}))
        .await;
    assert_eq!(status, 200, "{out}");
    assert_eq!(out["candidates"][0]["key"], "small-9");

    // Geographic prior: within 25 m of small-5 (places are 11 m apart) only small-3..small-7.
    let (status, out) = app
        .post_json(
            "/queries",
            &json!({"text": "a library with stone columns", "k": 10,
                    "geo": {"lat": 40.7005, "lon": -74.0, "radius_m": 25.0}}),
        )
        .await;
    assert_eq!(status, 200, "{out}");
    let keys: Vec<&str> = out["candidates"]
        .as_array()
        .expect("candidates")
        .iter()
        .map(|c| c["key"].as_str().unwrap())
        .collect();
    let mut sorted = keys.clone();
    sorted.sort_unstable();
    assert_eq!(
        sorted,
        ["small-3", "small-4", "small-5", "small-6", "small-7"]
    );
    assert!(!keys.contains(&"small-9"));

    // POST /places: insert, unchanged, updated; GET and DELETE.
    let place = json!({"key": "new-1", "traversal": "extra",
        "location": {"lat": 40.71, "lon": -74.01},
        "frames": [{"description": "A red fire hydrant in front of a blue post office with a flag."}]});
    let (status, created) = app.post_json("/places", &place).await;
    assert_eq!(status, 201, "{created}");
    assert_eq!(created["outcome"], "inserted");
    let id = created["id"].as_i64().expect("id");
    let labels: Vec<&str> = created["graph"]["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n["label"].as_str().unwrap())
        .collect();
    assert!(
        labels.contains(&"hydrant") || labels.contains(&"fire hydrant"),
        "{labels:?}"
    );
    assert_eq!(created["frames"][0]["parser"], "rules");
    let (status, again) = app.post_json("/places", &place).await;
    assert_eq!(
        (status, again["outcome"].as_str()),
        (200, Some("unchanged"))
    );
    assert_eq!(again["id"], id);
    let mut changed = place.clone();
    changed["frames"][0]["description"] = json!("A red fire hydrant next to a stone church.");
    let (status, updated) = app.post_json("/places", &changed).await;
    assert_eq!(
        (status, updated["outcome"].as_str()),
        (200, Some("updated"))
    );
    assert_eq!(updated["id"], id);
    let (status, got) = app.get_json(&format!("/places/{id}")).await;
    assert_eq!(status, 200);
    assert_eq!(got["key"], "new-1");
    let (_, out) = app
        .post_json(
            "/queries",
            &json!({"text": "a stone church and a red fire hydrant", "k": 1, "traversal": "extra"}),
        )
        .await;
    assert_eq!(out["candidates"][0]["place_id"], id, "{out}");
    assert_eq!(app.delete(&format!("/places/{id}")).await, 204);
    let (status, _) = app.get_json(&format!("/places/{id}")).await;
    assert_eq!(status, 404);
    let (_, out) = app
        .post_json(
            "/queries",
            &json!({"text": "a stone church and a red fire hydrant", "k": 10}),
        )
        .await;
    assert!(
        out["candidates"]
            .as_array()
            .unwrap()
            .iter()
            .all(|c| c["place_id"] != id),
        "a deleted place is never returned"
    );

    // Restart on the same data directory: everything is still there.
    let (_, before) = app
        .post_json(
            "/queries",
            &json!({"text": "a pizza shop with a neon sign", "k": 3}),
        )
        .await;
    // A fleet query in capture order compares the views side by side; the views are rebuilt
    // from the stored frames, so the scores survive a restart exactly.
    let in_order = json!({"frames": places[6]["frames"].clone(), "k": 3});
    let (status, views_before) = app.post_json("/queries", &in_order).await;
    assert_eq!(status, 200, "{views_before}");
    assert_eq!(views_before["candidates"][0]["key"], "small-6");
    let match_id = views_before["candidates"][0]["match_id"].as_str().unwrap();
    let (_, explained) = app.get_json(&format!("/explain/{match_id}")).await;
    let score = &explained["explanation"]["score"];
    let views = &score["views"];
    assert_eq!(views["views"], 3, "{score}");
    let combined = (1.0 - views["weight"].as_f64().unwrap()) * views["place"].as_f64().unwrap()
        + views["weight"].as_f64().unwrap() * views["mean"].as_f64().unwrap();
    assert!((combined - score["lexical"].as_f64().unwrap()).abs() < 1e-12);
    assert!(
        views["mean"].as_f64().unwrap() > 0.99,
        "the same views: {views}"
    );
    app.stop().await;
    let app = TestApp::spawn(dir.path(), |_| {}).await;
    let (_, page) = app.get_json("/places?limit=100").await;
    assert_eq!(page["places"].as_array().unwrap().len(), 10);
    let (_, after) = app
        .post_json(
            "/queries",
            &json!({"text": "a pizza shop with a neon sign", "k": 3}),
        )
        .await;
    let ids = |v: &Value| -> Vec<Value> {
        v["candidates"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c["place_id"].clone())
            .collect()
    };
    assert_eq!(ids(&before), ids(&after));
    assert_eq!(after["candidates"][0]["key"], "small-7");
    let (_, views_after) = app.post_json("/queries", &in_order).await;
    assert_eq!(ids(&views_before), ids(&views_after));
    for (b, a) in views_before["candidates"]
        .as_array()
        .unwrap()
        .iter()
        .zip(views_after["candidates"].as_array().unwrap())
    {
        assert_eq!(b["score"], a["score"], "views rebuilt from SQLite");
    }
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_error_is_problem_json_with_the_right_status() {
    let dir = tempfile::tempdir().expect("tmp");
    let app = TestApp::spawn(dir.path(), |c| {
        c.limits.max_frames = 3;
        c.limits.max_body_bytes = 64 * 1024;
        c.limits.max_import_line_bytes = 1024;
    })
    .await;
    let send = |method: reqwest::Method, path: &str, ct: Option<&str>, body: String| {
        let mut r = app.client.request(method, app.url(path)).body(body);
        if let Some(ct) = ct {
            r = r.header("content-type", ct);
        }
        r.send()
    };
    let json = Some("application/json");
    let cases: Vec<(reqwest::Method, &str, Option<&str>, String, u16)> = vec![
        (reqwest::Method::POST, "/queries", json, "{not json".into(), 400),
        (reqwest::Method::POST, "/queries", Some("text/plain"), "{}".into(), 415),
        (reqwest::Method::POST, "/queries", None, r#"{"text":"a tree"}"#.into(), 415),
        (reqwest::Method::POST, "/queries", json, r#"{"text": 5}"#.into(), 422),
        (reqwest::Method::POST, "/queries", json, r#"{"text":"a tree","bogus":1}"#.into(), 422),
        (reqwest::Method::POST, "/queries", json, "{}".into(), 422),
        (reqwest::Method::POST, "/queries", json, r#"{"text":"a tree","alpha_strategy":"magic"}"#.into(), 422),
        (reqwest::Method::POST, "/queries", json, r#"{"text":"a tree","k":0}"#.into(), 422),
        (reqwest::Method::POST, "/queries", json, r#"{"text":"a tree","k":1000}"#.into(), 422),
        (reqwest::Method::POST, "/queries", json, r#"{"text":"a tree","geo":{"lat":99,"lon":0,"radius_m":5}}"#.into(), 422),
        (reqwest::Method::POST, "/queries", json, format!(r#"{{"text":"{}"}}"#, "tree ".repeat(3000)), 413),
        (reqwest::Method::POST, "/queries", json, format!(r#"{{"text":"{}"}}"#, "x".repeat(70_000)), 413),
        (reqwest::Method::POST, "/queries", json, r#"{"frames":[{"description":"a"},{"description":"b"},{"description":"c"},{"description":"d"}]}"#.into(), 413),
        (reqwest::Method::POST, "/queries", json, r#"{"frames":[{"graph":{"nodes":[{"id":"1","label":"tree"}],"edges":[{"source":"1","target":"9","relation":"near"}]}}]}"#.into(), 422),
        (reqwest::Method::POST, "/queries", json, r#"{"frames":[{"description":"a tree","image":"AAAA"}]}"#.into(), 422),
        (reqwest::Method::POST, "/queries", json, r#"{"frames":[{"image":"/9j/4AAQSkZJRgABAQ=="}]}"#.into(), 422),
        (reqwest::Method::POST, "/places", json, r#"{"key":"","location":{"lat":1,"lon":2},"frames":[{"description":"a tree"}]}"#.into(), 422),
        (reqwest::Method::POST, "/places", json, r#"{"key":"a","location":{"lat":100,"lon":2},"frames":[{"description":"a tree"}]}"#.into(), 422),
        (reqwest::Method::POST, "/places", json, r#"{"key":"a","location":{"lat":1,"lon":2},"frames":[{"description":"two cars and a bus"}]}"#.into(), 422),
        (reqwest::Method::GET, "/places/12345", None, String::new(), 404),
        (reqwest::Method::GET, "/places/not-a-number", None, String::new(), 400),
        (reqwest::Method::GET, "/places?limit=0", None, String::new(), 422),
        (reqwest::Method::GET, "/places?near=1,2", None, String::new(), 422),
        (reqwest::Method::GET, "/places?limit=abc", None, String::new(), 400),
        (reqwest::Method::GET, "/explain/nope", None, String::new(), 404),
        (reqwest::Method::GET, "/imports/nope", None, String::new(), 404),
        (reqwest::Method::DELETE, "/imports/nope", None, String::new(), 404),
        (reqwest::Method::POST, "/imports", Some("application/json"), "{}".into(), 415),
        (reqwest::Method::POST, "/imports", Some("application/x-ndjson"), String::new(), 422),
        (reqwest::Method::POST, "/imports", Some("application/x-ndjson"), format!("{{}}\n{}\n", "x".repeat(2000)), 413),
        (reqwest::Method::GET, "/no/such/route", None, String::new(), 404),
        (reqwest::Method::PUT, "/queries", json, "{}".into(), 405),
    ];
    for (method, path, ct, body, expected) in cases {
        let r = send(method.clone(), path, ct, body.clone())
            .await
            .expect("send");
        let status = r.status().as_u16();
        let problem: Value = r.json().await.unwrap_or(Value::Null);
        assert_eq!(
            status,
            expected,
            "{method} {path} {} → {problem}",
            &body[..body.len().min(80)]
        );
        assert_eq!(problem["status"], expected, "{problem}");
        assert!(
            problem["type"]
                .as_str()
                .unwrap_or("")
                .starts_with("/problems/")
        );
        assert!(!problem["detail"].as_str().unwrap_or("").is_empty());
    }
    // The image refusal names the setting to change.
    let (_, problem) = app
        .post_json(
            "/queries",
            &json!({"frames": [{"image": "/9j/4AAQSkZJRgABAQ=="}]}),
        )
        .await;
    assert!(
        problem["detail"].as_str().unwrap().contains("vlm.base_url"),
        "{problem}"
    );
    app.stop().await;
}

/// A request that runs past `server.request_timeout_ms` is answered with problem JSON (503,
/// `/problems/timeout`, `Retry-After`), not an empty body, and the service carries on. The
/// query waits on a loopback VLM that answers only after 60 s, so no machine finishes it
/// within the 1 s limit.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_request_past_the_timeout_gets_problem_json_with_retry_after() {
    use std::time::{Duration, Instant};
    use support::openai_server::{OpenAiServer, Reply};

    let (vlm, base_url) = OpenAiServer::start().await;
    vlm.push(Reply::chat("A red brick church.").with_delay(Duration::from_secs(60)));
    let dir = tempfile::tempdir().expect("tmp");
    let app = TestApp::spawn(dir.path(), |c| {
        c.server.request_timeout_ms = 1_000;
        c.vlm.base_url = base_url.clone();
        c.vlm.model = "fake-vlm".into();
        c.vlm.timeout_ms = 120_000;
        c.vlm.max_retries = 0;
    })
    .await;
    let started = Instant::now();
    let r = app
        .client
        .post(app.url("/queries"))
        .json(&json!({"frames": [{"image": "/9j/4AAQSkZJRgABAQ=="}]}))
        .send()
        .await
        .expect("send");
    let waited = started.elapsed();
    assert_eq!(r.status().as_u16(), 503);
    assert_eq!(
        r.headers().get("retry-after").and_then(|v| v.to_str().ok()),
        Some("1")
    );
    assert!(
        r.headers()
            .get("content-type")
            .and_then(|v| v.to_str().ok())
            .is_some_and(|ct| ct.starts_with("application/json")),
        "{:?}",
        r.headers()
    );
    assert!(r.headers().contains_key("x-request-id"));
    let problem: Value = r.json().await.expect("a problem JSON body");
    assert_eq!(problem["type"], "/problems/timeout", "{problem}");
    assert_eq!(problem["status"], 503);
    let detail = problem["detail"].as_str().unwrap_or_default();
    assert!(
        detail.contains("1000 ms") && detail.contains("server.request_timeout_ms"),
        "{problem}"
    );
    assert_eq!(vlm.request_count(), 1, "the query was waiting on the VLM");
    assert!(
        waited >= Duration::from_secs(1) && waited < Duration::from_secs(60),
        "answered after {waited:?}: by the timeout, not by the VLM"
    );
    let (status, health) = app.get_json("/healthz").await;
    assert_eq!((status, &health["status"]), (200, &json!("ok")));
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_to_every_route_never_crashes_the_service() {
    let dir = tempfile::tempdir().expect("tmp");
    let app = TestApp::spawn(dir.path(), |_| {}).await;
    let garbage: Vec<Vec<u8>> = vec![
        vec![],
        b"null".to_vec(),
        b"[]".to_vec(),
        b"{\"frames\": null}".to_vec(),
        b"{\"frames\": [{}]}".to_vec(),
        b"{\"frames\": [{\"graph\": {\"nodes\": \"x\"}}]}".to_vec(),
        b"{\"text\": \"\\u0000\\u0000\"}".to_vec(),
        b"{\"key\": 1, \"location\": [], \"frames\": 3}".to_vec(),
        (0..=255u8).collect(),
        "ü".repeat(5000).into_bytes(),
        b"{\"text\": \"a\", \"geo\": {\"lat\": 1e400}}".to_vec(),
        b"{\"nodes\":[{\"id\":1,\"label\":2}]}".to_vec(),
    ];
    let routes = [
        (reqwest::Method::POST, "/places"),
        (reqwest::Method::POST, "/queries"),
        (reqwest::Method::POST, "/imports"),
        (reqwest::Method::GET, "/places"),
        (reqwest::Method::GET, "/places/1"),
        (reqwest::Method::DELETE, "/places/1"),
        (reqwest::Method::GET, "/explain/x"),
        (reqwest::Method::GET, "/imports/x"),
        (reqwest::Method::DELETE, "/imports/x"),
        (reqwest::Method::GET, "/healthz"),
        (reqwest::Method::GET, "/readyz"),
        (reqwest::Method::GET, "/metrics"),
    ];
    for (method, path) in routes {
        for body in &garbage {
            for ct in ["application/json", "application/x-ndjson", "text/plain"] {
                let r = app
                    .client
                    .request(method.clone(), app.url(path))
                    .header("content-type", ct)
                    .body(body.clone())
                    .send()
                    .await
                    .expect("the server answers");
                let status = r.status().as_u16();
                assert!(status < 500, "{method} {path} ({ct}) → {status}");
            }
        }
    }
    // Imports of garbage are accepted as jobs whose lines fail one by one.
    let job = app.import("not json\n{\"place\": 1}\n\n", None).await;
    assert_eq!(job["status"], "succeeded");
    assert_eq!(job["failed"], 2);
    assert_eq!(job["errors"].as_array().unwrap().len(), 2);
    assert_eq!(job["errors"][0]["line"], 1);
    let (status, _) = app.get_json("/healthz").await;
    assert_eq!(status, 200);
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn api_keys_guard_reads_and_writes() {
    let dir = tempfile::tempdir().expect("tmp");
    let app = TestApp::spawn(dir.path(), |c| {
        c.auth.read_key = Some("reader-secret".into());
        c.auth.admin_key = Some("admin-secret".into());
    })
    .await;
    let place = json!({"key": "k", "location": {"lat": 1.0, "lon": 2.0},
        "frames": [{"description": "A tall oak tree next to a red barn."}]});
    let post = |key: Option<&str>, path: &str, body: &Value| {
        let mut r = app.client.post(app.url(path)).json(body);
        if let Some(k) = key {
            r = r.bearer_auth(k);
        }
        r.send()
    };
    let query = json!({"text": "a red barn"});
    assert_eq!(post(None, "/places", &place).await.unwrap().status(), 401);
    assert_eq!(
        post(Some("wrong"), "/places", &place)
            .await
            .unwrap()
            .status(),
        401
    );
    assert_eq!(
        post(Some("reader-secret"), "/places", &place)
            .await
            .unwrap()
            .status(),
        403
    );
    assert_eq!(
        post(Some("admin-secret"), "/places", &place)
            .await
            .unwrap()
            .status(),
        201
    );
    assert_eq!(post(None, "/queries", &query).await.unwrap().status(), 401);
    assert_eq!(
        post(Some("reader-secret"), "/queries", &query)
            .await
            .unwrap()
            .status(),
        200
    );
    assert_eq!(
        post(Some("admin-secret"), "/queries", &query)
            .await
            .unwrap()
            .status(),
        200
    );
    let r = app
        .client
        .get(app.url("/places"))
        .header("x-api-key", "reader-secret")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    for open in ["/healthz", "/readyz", "/metrics", "/openapi.json"] {
        let r = app.client.get(app.url(open)).send().await.unwrap();
        assert_eq!(r.status(), 200, "{open} stays open");
    }
    app.stop().await;
}

/// Past `server.max_queued` queries waiting for the CPU pool, a query is answered 503
/// `/problems/overloaded` with `Retry-After` at once, while health, readiness and metrics
/// still answer and writes still wait their turn. The pool's one worker is held busy by the
/// test, so the queue is exactly as the test makes it on any machine.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn overload_is_shed_with_503_and_retry_after() {
    let dir = tempfile::tempdir().expect("tmp");
    let app = TestApp::spawn(dir.path(), |c| {
        c.server.cpu_workers = 1;
        c.server.max_queued = 1;
    })
    .await;
    let job = app.import(&fixture("traversal-small.jsonl"), None).await;
    assert_eq!(job["status"], "succeeded", "{job}");

    let (started_tx, started_rx) = std::sync::mpsc::channel::<()>();
    let (release_tx, release_rx) = std::sync::mpsc::channel::<()>();
    let service = app.service.clone();
    let busy = tokio::spawn(async move {
        service
            .cpu
            .run_in(t2g::service::cpu_pool::Lane::Background, move || {
                let _ = started_tx.send(());
                let _ = release_rx.recv();
            })
            .await
    });
    tokio::task::spawn_blocking(move || started_rx.recv())
        .await
        .expect("blocking")
        .expect("the worker is busy");

    let first = {
        let (client, url) = (app.client.clone(), app.url("/queries"));
        tokio::spawn(async move {
            client
                .post(url)
                .json(&json!({"text": "a red brick church across from a gas station"}))
                .send()
                .await
                .expect("send")
                .status()
        })
    };
    while app.service.cpu.queued() < 1 {
        tokio::time::sleep(std::time::Duration::from_millis(5)).await;
    }
    for body in [
        json!({"text": "a tall oak tree"}),
        json!({"frames": [{"description": "a bank"}]}),
    ] {
        let r = app
            .client
            .post(app.url("/queries"))
            .json(&body)
            .send()
            .await
            .expect("send");
        assert_eq!(r.status(), 503);
        let retry = r.headers().get("retry-after").and_then(|v| v.to_str().ok());
        assert_eq!(retry, Some("1"));
        let problem: Value = r.json().await.expect("problem json");
        assert_eq!(problem["type"], "/problems/overloaded", "{problem}");
        assert!(
            problem["detail"]
                .as_str()
                .unwrap_or_default()
                .contains("server.max_queued = 1"),
            "{problem}"
        );
    }
    for open in ["/healthz", "/readyz", "/metrics"] {
        let (status, _) = app.get_json(open).await;
        assert_eq!(status, 200, "{open} answers while the queue is full");
    }
    // A write is not shed: it waits for the worker.
    let write = {
        let (client, url) = (app.client.clone(), app.url("/places"));
        tokio::spawn(async move {
            client
                .post(url)
                .json(&json!({"key": "w", "location": {"lat": 1.0, "lon": 1.0},
                    "frames": [{"description": "A red barn beside a silo."}]}))
                .send()
                .await
                .expect("send")
                .status()
        })
    };
    release_tx.send(()).expect("release");
    busy.await.expect("task").expect("job");
    assert_eq!(
        first.await.expect("task"),
        200,
        "the queued query is answered"
    );
    assert_eq!(write.await.expect("task"), 201, "the write waited instead");
    let (_, _, metrics) = get_text(&app, "/metrics").await;
    assert!(
        metrics
            .lines()
            .any(|l| l.starts_with("t2g_overloaded_total{work=\"query\"}")),
        "the refusals are counted"
    );
    app.stop().await;
}

/// With a read key alone, not one write succeeds, whatever key is presented, and the
/// refusal says why; reads work with the key.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_read_key_alone_makes_the_api_read_only() {
    let dir = tempfile::tempdir().expect("tmp");
    let app = TestApp::spawn(dir.path(), |c| {
        c.auth.read_key = Some(" reader-secret\n".into());
    })
    .await;
    let place = json!({"key": "k", "location": {"lat": 1.0, "lon": 2.0},
        "frames": [{"description": "A tall oak tree next to a red barn."}]});
    for key in [None, Some("reader-secret"), Some("wrong")] {
        let with_key = |r: reqwest::RequestBuilder| match key {
            Some(k) => r.header("x-api-key", k),
            None => r,
        };
        let writes = [
            with_key(app.client.post(app.url("/places")).json(&place)),
            with_key(app.client.delete(app.url("/places/1"))),
            with_key(
                app.client
                    .post(app.url("/imports"))
                    .header("content-type", "application/x-ndjson")
                    .body(format!("{place}\n")),
            ),
        ];
        for write in writes {
            let r = write.send().await.expect("request");
            assert_eq!(r.status(), 403, "{key:?}");
            let problem: Value = r.json().await.expect("problem json");
            assert_eq!(problem["type"], "/problems/forbidden");
            let detail = problem["detail"].as_str().unwrap_or_default();
            assert!(detail.contains("read-only"), "{detail}");
        }
    }
    let (status, list) = app.get_json("/places").await;
    assert_eq!(status, 401, "{list}");
    let r = app
        .client
        .get(app.url("/places"))
        .bearer_auth("reader-secret")
        .send()
        .await
        .expect("request");
    assert_eq!(r.status(), 200);
    let list: Value = r.json().await.expect("json");
    assert_eq!(list["places"].as_array().map(Vec::len), Some(0), "{list}");
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_docs_and_request_ids() {
    let dir = tempfile::tempdir().expect("tmp");
    let app = imported_app(dir.path()).await;
    let (status, _) = app
        .post_json("/queries", &json!({"text": "a gas station"}))
        .await;
    assert_eq!(status, 200);
    let r = app.client.get(app.url("/healthz")).send().await.unwrap();
    assert!(r.headers().contains_key("x-request-id"));
    let text = app
        .client
        .get(app.url("/metrics"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    for metric in [
        "t2g_http_requests_total",
        "t2g_http_request_duration_seconds",
        "t2g_index_places",
        "t2g_phrase_cache_hit_ratio",
        "t2g_import_lines_total",
        "t2g_cpu_jobs_queued",
        // The import's refreshes: computed beside the queries, put in use in a short hold.
        "t2g_index_refresh_seconds",
        "t2g_index_refresh_hold_seconds",
    ] {
        assert!(text.contains(metric), "{metric} missing from /metrics");
    }
    let workers: Vec<f64> = text
        .lines()
        .filter_map(|l| l.strip_prefix("t2g_cpu_workers "))
        .filter_map(|v| v.trim().parse().ok())
        .collect();
    assert_eq!(workers, vec![app.service.cpu.workers() as f64], "{text}");
    assert!(text.contains("route=\"/queries\""));
    let docs = app.client.get(app.url("/docs/")).send().await.unwrap();
    assert_eq!(docs.status(), 200);
    assert!(
        docs.text()
            .await
            .unwrap()
            .to_lowercase()
            .contains("swagger")
    );
    let (status, spec) = app.get_json("/openapi.json").await;
    assert_eq!(status, 200);
    assert!(spec["paths"]["/queries"].is_object());
    app.stop().await;
}

#[test]
fn committed_openapi_spec_is_current() {
    let committed = std::fs::read_to_string(support::app::project_path("openapi/openapi.json"))
        .unwrap_or_default();
    let current = t2g::http::openapi::spec_json();
    assert!(
        committed == current,
        "openapi/openapi.json is stale: run `cargo run -- openapi > openapi/openapi.json`"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_import_can_be_cancelled_and_reports_progress() {
    let dir = tempfile::tempdir().expect("tmp");
    let app = TestApp::spawn(dir.path(), |_| {}).await;
    let lines: String = (0..400)
        .map(|i| {
            json!({"place": format!("c-{i}"), "location": {"lat": 1.0 + i as f64 * 1e-4, "lon": 1.0},
                   "frames": [{"description": format!("A red brick church with a sign reading \"{i}\".")}]})
            .to_string()
                + "\n"
        })
        .collect();
    let r = app
        .client
        .post(app.url("/imports?traversal=cancel"))
        .header("content-type", "application/x-ndjson")
        .body(lines)
        .send()
        .await
        .expect("import");
    assert_eq!(r.status(), 202);
    let accepted: Value = r.json().await.expect("json");
    assert_eq!(accepted["total"], 400);
    let id = accepted["job_id"].as_str().expect("id").to_owned();
    let r = app
        .client
        .delete(app.url(&format!("/imports/{id}")))
        .send()
        .await
        .expect("cancel");
    assert_eq!(r.status(), 200);
    let status = app.wait_job(&id).await;
    assert_eq!(status["status"], "cancelled", "{status}");
    assert!(status["done"].as_i64().unwrap() < 400, "{status}");
    assert_eq!(status["total"], 400);
    assert!(status["finished_at"].as_i64().is_some());
    // Nothing more happens after the cancellation settles, and a second cancel conflicts.
    tokio::time::sleep(std::time::Duration::from_millis(500)).await;
    let (_, later) = app.get_json(&format!("/imports/{id}")).await;
    assert_eq!(later["done"], status["done"]);
    let r = app
        .client
        .delete(app.url(&format!("/imports/{id}")))
        .send()
        .await
        .expect("cancel again");
    assert_eq!(r.status(), 409);
    let (_, page) = app.get_json("/places?traversal=cancel&limit=1000").await;
    assert_eq!(
        page["places"].as_array().unwrap().len() as i64,
        later["done"].as_i64().unwrap(),
        "the places imported before the cancellation stay"
    );
    app.stop().await;
}

/// Deleting a fifth of the places leaves tombstones in the index (HNSW cannot delete): the
/// index is rebuilt without them in the background, swapped in whole, and queries meanwhile
/// and after rank the same live places.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn deletes_are_compacted_in_the_background() {
    let dir = tempfile::tempdir().expect("tmp");
    let app = TestApp::spawn(dir.path(), |_| {}).await;
    let job = app.import(&fixture("traversal-small.jsonl"), None).await;
    assert_eq!(job["done"], 10, "{job}");
    let query = json!({"text": "a red brick church with a white steeple", "k": 10});
    let ids = place_ids;
    let (_, before) = app.post_json("/queries", &query).await;
    let deleted: Vec<i64> = ids(&before).into_iter().skip(1).step_by(3).collect();
    assert_eq!(deleted.len(), 3);
    for id in &deleted {
        assert_eq!(app.delete(&format!("/places/{id}")).await, 204);
        let (status, out) = app.post_json("/queries", &query).await;
        assert_eq!(status, 200, "{out}");
        assert!(!ids(&out).contains(id), "a deleted place is never returned");
    }
    let metric = |text: &str, name: &str| -> Option<f64> {
        text.lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.rsplit(' ').next())
            .and_then(|v| v.parse().ok())
    };
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    loop {
        let text = app.metrics().await;
        if metric(&text, "t2g_index_tombstones") == Some(0.0)
            && metric(&text, "t2g_index_compactions_total{outcome=\"swapped\"}").is_some()
        {
            break;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "not compacted: {:?}",
            text.lines()
                .filter(|l| l.contains("tombstones") || l.contains("compaction"))
                .collect::<Vec<_>>()
        );
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
    let (_, after) = app.post_json("/queries", &query).await;
    let mut live: Vec<i64> = ids(&after);
    live.sort_unstable();
    let mut want: Vec<i64> = ids(&before)
        .into_iter()
        .filter(|id| !deleted.contains(id))
        .collect();
    want.sort_unstable();
    assert_eq!(live, want, "every live place, and only those");
    let (_, ready) = app.get_json("/readyz").await;
    assert_eq!(ready["places"], 7);
    // The compacted index ranks as one rebuilt from the database at start-up.
    app.stop().await;
    let app = TestApp::spawn(dir.path(), |_| {}).await;
    let (_, rebuilt) = app.post_json("/queries", &query).await;
    assert_eq!(ids(&rebuilt), ids(&after), "{rebuilt}");
    app.stop().await;
}
