//! The service with an OpenAI-compatible VLM and LLM: a real HTTP server on loopback speaks
//! `/v1/chat/completions`. Image frames are captioned (once per image: the caption cache),
//! the LLM parser builds graphs, and a VLM that is down gives 503.

mod support;

use base64::Engine as _;
use serde_json::json;
use support::app::TestApp;
use support::openai_server::{OpenAiServer, Reply};

/// Bytes that sniff as JPEG (the captioner checks the magic number, not the pixels).
fn jpeg(seed: u8) -> String {
    let mut bytes = vec![
        0xFF, 0xD8, 0xFF, 0xE0, 0x00, 0x10, b'J', b'F', b'I', b'F', 0x00,
    ];
    bytes.extend(std::iter::repeat_n(seed, 64));
    base64::engine::general_purpose::STANDARD.encode(bytes)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn image_frames_are_captioned_once_and_indexed() {
    let (vlm, base_url) = OpenAiServer::start().await;
    vlm.respond_with(|_| {
        Reply::chat(
            "From left to right, the features are: 1. A red brick church with a white steeple; \
             2. A black lamppost next to a wooden bench.",
        )
    });
    let dir = tempfile::tempdir().expect("tmp");
    let app = TestApp::spawn(dir.path(), |c| {
        c.vlm.base_url = base_url.clone();
        c.vlm.model = "test-vlm".into();
        c.vlm.max_retries = 0;
    })
    .await;
    let image = jpeg(7);
    let (status, place) = app
        .post_json(
            "/places",
            &json!({"key": "img-1", "location": {"lat": 10.0, "lon": 10.0},
                    "frames": [{"image": image}, {"description": "A small park with tall oak trees."}]}),
        )
        .await;
    assert_eq!(status, 201, "{place}");
    assert_eq!(vlm.request_count(), 1);
    let frame = &place["frames"][0];
    assert_eq!(frame["kind"], "image");
    assert_eq!(frame["captioner"], "test-vlm");
    assert_eq!(frame["image_sha256"].as_str().map(str::len), Some(64));
    assert!(frame["description"].as_str().unwrap().contains("church"));
    let labels: Vec<&str> = place["graph"]["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n["label"].as_str().unwrap())
        .collect();
    assert!(
        labels.contains(&"church") && labels.contains(&"tree"),
        "{labels:?}"
    );
    // The request carried the image as a data URI of exactly these bytes.
    let sent = &vlm.requests()[0];
    assert_eq!(sent.model(), Some("test-vlm"));
    assert_eq!(
        sent.image_urls(),
        vec![format!("data:image/jpeg;base64,{image}")]
    );

    // The same image as a fleet query: answered from the caption cache, finds the place.
    let (status, out) = app
        .post_json("/queries", &json!({"frames": [{"image": image}], "k": 1}))
        .await;
    assert_eq!(status, 200, "{out}");
    assert_eq!(vlm.request_count(), 1, "the caption came from the cache");
    assert_eq!(out["candidates"][0]["key"], "img-1");
    app.stop().await;
}

/// The image frames of one request are captioned side by side, up to
/// `vlm.max_concurrency`, and their captions keep the frames' order.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn image_frames_are_captioned_side_by_side_in_order() {
    const COLOURS: [&str; 6] = ["red", "blue", "green", "yellow", "white", "black"];
    let (vlm, base_url) = OpenAiServer::start().await;
    vlm.respond_with(|request| {
        // The seed byte of `jpeg(seed)` picks the caption.
        let url = request.image_urls().pop().unwrap_or_default();
        let data = url.rsplit(',').next().unwrap_or_default();
        let bytes = base64::engine::general_purpose::STANDARD
            .decode(data)
            .unwrap_or_default();
        let seed = bytes.get(11).copied().unwrap_or(0) as usize;
        Reply::chat(format!(
            "A {} brick church with a tall steeple.",
            COLOURS[seed % COLOURS.len()]
        ))
        // Long enough that every caption of the request starts before the first ends.
        .with_delay(std::time::Duration::from_millis(400))
    });
    let dir = tempfile::tempdir().expect("tmp");
    let app = TestApp::spawn(dir.path(), |c| {
        c.vlm.base_url = base_url.clone();
        c.vlm.model = "test-vlm".into();
        c.vlm.max_retries = 0;
        c.vlm.max_concurrency = 3;
    })
    .await;
    let frames: Vec<_> = (0..6u8).map(|seed| json!({"image": jpeg(seed)})).collect();
    let (status, place) = app
        .post_json(
            "/places",
            &json!({"key": "six", "location": {"lat": 1.0, "lon": 1.0}, "frames": frames}),
        )
        .await;
    assert_eq!(status, 201, "{place}");
    assert_eq!(vlm.request_count(), 6);
    assert_eq!(vlm.max_in_flight(), 3, "three at a time, never more");
    for (i, colour) in COLOURS.iter().enumerate() {
        let description = place["frames"][i]["description"]
            .as_str()
            .unwrap_or_default();
        assert!(description.contains(colour), "frame {i}: {description}");
    }
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_vlm_that_is_down_is_a_503_and_bad_output_a_502() {
    let (vlm, base_url) = OpenAiServer::start().await;
    vlm.push_many(Reply::error(500, "overloaded"), 10);
    let dir = tempfile::tempdir().expect("tmp");
    let app = TestApp::spawn(dir.path(), |c| {
        c.vlm.base_url = base_url.clone();
        c.vlm.model = "test-vlm".into();
        c.vlm.max_retries = 1;
        c.vlm.backoff_base_ms = 1;
    })
    .await;
    let (status, problem) = app
        .post_json("/queries", &json!({"frames": [{"image": jpeg(1)}]}))
        .await;
    assert_eq!(status, 503, "{problem}");
    assert!(problem["detail"].as_str().unwrap().contains("VLM"));
    assert_eq!(vlm.request_count(), 2, "one retry");
    while vlm.pending() > 0 {
        // Drain the scripted 500s.
        let _ = app
            .post_json("/queries", &json!({"frames": [{"image": jpeg(2)}]}))
            .await;
    }
    vlm.push(Reply::chat("   "));
    let (status, problem) = app
        .post_json("/queries", &json!({"frames": [{"image": jpeg(3)}]}))
        .await;
    assert_eq!(status, 502, "{problem}");
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_llm_parser_builds_graphs_by_configuration() {
    let (llm, base_url) = OpenAiServer::start().await;
    let graph = json!({"nodes": [
            {"id": "1", "label": "lighthouse", "attributes": ["striped", "red"]},
            {"id": "2", "label": "pier", "attributes": ["wooden"]},
            {"id": "3", "label": "car", "attributes": ["blue"]}],
        "edges": [{"source": "1", "target": "2", "relation": "behind"},
                  {"source": "3", "target": "2", "relation": "on"}]});
    llm.respond_with(move |_| Reply::chat_json(&graph));
    let dir = tempfile::tempdir().expect("tmp");
    let app = TestApp::spawn(dir.path(), |c| {
        c.llm.base_url = base_url.clone();
        c.llm.model = "test-llm".into();
        c.parse.backend = t2g::service::config::ParserBackend::Llm;
    })
    .await;
    let (status, place) = app
        .post_json(
            "/places",
            &json!({"key": "coast", "location": {"lat": 1.0, "lon": 1.0},
                    "frames": [{"description": "A red striped lighthouse behind a wooden pier."}]}),
        )
        .await;
    assert_eq!(status, 201, "{place}");
    assert_eq!(place["frames"][0]["parser"], "llm:test-llm");
    let labels: Vec<&str> = place["graph"]["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n["label"].as_str().unwrap())
        .collect();
    assert_eq!(
        labels.len(),
        2,
        "the LLM's car is transient and dropped: {labels:?}"
    );
    assert!(labels.contains(&"lighthouse"));
    let body = &llm.requests()[0];
    assert_eq!(body.response_format()["type"], "json_schema");
    assert_eq!(body.response_format()["json_schema"]["strict"], true);
    app.stop().await;
}
