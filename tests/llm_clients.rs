//! The VLM captioner and the LLM parser against a real (scripted) OpenAI-compatible server:
//! request shapes, caching, retries, timeouts, concurrency and error mapping.

#[path = "support/openai_server.rs"]
mod openai_server;

use std::time::{Duration, Instant};

use base64::Engine;
use base64::engine::general_purpose::STANDARD;
use openai_server::{OpenAiServer, RecordedRequest, Reply};
use serde_json::{Value, json};
use t2g::caption::{
    CAPTION_PROMPT, CaptionCache, CaptionError, ChatClient, ChatConfig, ChatError, ErrorClass,
    ImageInput, MemoryCaptionCache, ModelRole, VlmCaptioner,
};
use t2g::graph::{GraphError, SceneGraph};
use t2g::parse::llm::{LlmParseError, LlmParser, scene_graph_schema};
use t2g::place::{PlaceBuilder, PlaceError};

/// A tiny "JPEG": the server never decodes it, the client only sniffs the magic bytes.
fn jpeg(tag: u8) -> ImageInput {
    ImageInput::from_bytes(vec![
        0xFF, 0xD8, 0xFF, 0xE0, 0x00, 0x10, b'J', b'F', b'I', b'F', tag,
    ])
    .expect("jpeg magic")
}

/// Fast retries, and a key variable that is never set (so a real `OPENAI_API_KEY` in the
/// environment cannot leak into the tests).
fn config(base_url: &str, model: &str) -> ChatConfig {
    ChatConfig {
        base_url: base_url.to_string(),
        model: model.to_string(),
        api_key_env: "T2G_TEST_UNSET_KEY_VARIABLE".into(),
        timeout_ms: 5_000,
        max_retries: 2,
        backoff_base_ms: 1,
        backoff_max_ms: 20,
        ..ChatConfig::default()
    }
}

fn captioner(config: ChatConfig) -> VlmCaptioner {
    VlmCaptioner::new(ChatClient::new(ModelRole::Vlm, config).expect("client"))
}

fn parser(config: ChatConfig) -> LlmParser {
    LlmParser::new(ChatClient::new(ModelRole::Llm, config).expect("client"))
}

fn builder() -> PlaceBuilder {
    PlaceBuilder::from_config(&Default::default()).expect("builder")
}

fn chat_error(err: CaptionError) -> ChatError {
    match err {
        CaptionError::Chat(e) => e,
        other => panic!("expected a chat error, got {other:?}"),
    }
}

#[tokio::test]
async fn caption_sends_one_image_part_with_the_exact_bytes_and_auth() {
    let (server, base_url) = OpenAiServer::start().await;
    server.push(Reply::chat(
        "  From left to right, the features are: 1. A red brick church; 2. A gas station.\n",
    ));
    // The key is read from the environment at each call. Setting a variable here would race
    // with the tests running beside this one (`set_var` is unsound with other threads), so
    // the test names one cargo sets for every test process.
    let key_var = "CARGO_PKG_NAME";
    let key = std::env::var(key_var).expect("cargo sets CARGO_PKG_NAME for tests");
    let vlm = captioner(ChatConfig {
        api_key_env: key_var.into(),
        ..config(&base_url, "test-vlm")
    });
    let image = jpeg(7);

    let caption = vlm.caption(&image).await.expect("caption");
    assert_eq!(
        caption.text,
        "From left to right, the features are: 1. A red brick church; 2. A gas station."
    );
    assert_eq!(caption.model, "test-vlm");
    assert!(!caption.cached);

    let requests = server.requests();
    assert_eq!(requests.len(), 1);
    let request = &requests[0];
    assert_eq!(request.path, "/v1/chat/completions");
    assert_eq!(request.model(), Some("test-vlm"));
    assert_eq!(
        request.header("authorization"),
        Some(format!("Bearer {key}").as_str())
    );
    assert_eq!(request.header("content-type"), Some("application/json"));
    assert_eq!(request.body["temperature"], json!(0.0));
    assert_eq!(request.body["stream"], json!(false));
    assert!(
        request.response_format().is_null(),
        "captions are free text"
    );
    assert_eq!(request.messages().len(), 1);
    assert_eq!(request.messages()[0]["role"], "user");
    assert_eq!(request.texts(), vec![CAPTION_PROMPT.to_string()]);
    let urls = request.image_urls();
    assert_eq!(urls.len(), 1, "one image part per frame");
    let expected = format!("data:image/jpeg;base64,{}", STANDARD.encode(&image.bytes));
    assert_eq!(urls[0], expected);
    let decoded = STANDARD
        .decode(urls[0].trim_start_matches("data:image/jpeg;base64,"))
        .expect("base64");
    assert_eq!(decoded, image.bytes);
}

#[tokio::test]
async fn no_authorization_header_without_a_key() {
    let (server, base_url) = OpenAiServer::start().await;
    server.push(Reply::chat("1. A tree."));
    captioner(config(&base_url, "m"))
        .caption(&jpeg(1))
        .await
        .expect("caption");
    assert_eq!(server.requests()[0].header("authorization"), None);
}

#[tokio::test]
async fn cache_hit_makes_no_second_request() {
    let (server, base_url) = OpenAiServer::start().await;
    server.push(Reply::chat("1. A church."));
    server.push(Reply::chat("1. A chapel."));
    let vlm = captioner(config(&base_url, "test-vlm"));
    let cache = MemoryCaptionCache::default();
    let image = jpeg(3);

    let first = vlm.caption_cached(&image, &cache).await.expect("first");
    let second = vlm.caption_cached(&image, &cache).await.expect("second");
    assert_eq!(server.request_count(), 1);
    assert!(!first.cached);
    assert!(second.cached);
    assert_eq!(second.text, "1. A church.");
    assert_eq!(second.model, "test-vlm");
    assert_eq!(
        cache.get(&vlm.key(&image)).await.as_deref(),
        Some("1. A church.")
    );

    // Another prompt is another cache entry.
    let other = VlmCaptioner::with_prompt(vlm.client().clone(), "Describe the image.");
    assert_ne!(other.prompt_hash(), vlm.prompt_hash());
    let third = other.caption_cached(&image, &cache).await.expect("third");
    assert_eq!((third.text.as_str(), third.cached), ("1. A chapel.", false));
    assert_eq!(server.request_count(), 2);
}

#[tokio::test]
async fn caption_many_keeps_order_and_the_concurrency_limit() {
    let (server, base_url) = OpenAiServer::start().await;
    // Answer each frame with its own tag, slowly enough for requests to overlap.
    server.respond_with(|request: &RecordedRequest| {
        let url = request.image_urls().pop().unwrap_or_default();
        let bytes = STANDARD
            .decode(url.trim_start_matches("data:image/jpeg;base64,"))
            .unwrap_or_default();
        let tag = bytes.last().copied().unwrap_or(255);
        Reply::chat(format!("frame {tag}")).with_delay(Duration::from_millis(80))
    });
    let vlm = captioner(ChatConfig {
        max_concurrency: 2,
        ..config(&base_url, "test-vlm")
    });
    let mut images: Vec<ImageInput> = (0..6).map(jpeg).collect();
    images.push(jpeg(0)); // a repeated frame is captioned once
    let cache = MemoryCaptionCache::default();

    let results = vlm.caption_many(&images, &cache).await;
    let texts: Vec<String> = results
        .iter()
        .map(|r| r.as_ref().expect("caption").text.clone())
        .collect();
    assert_eq!(
        texts,
        [
            "frame 0", "frame 1", "frame 2", "frame 3", "frame 4", "frame 5", "frame 0"
        ]
    );
    assert_eq!(server.request_count(), 6);
    assert_eq!(server.max_in_flight(), 2, "limit reached and respected");
    let cached: Vec<bool> = results
        .iter()
        .map(|r| r.as_ref().map(|c| c.cached).unwrap_or(false))
        .collect();
    assert_eq!(cached, [false, false, false, false, false, false, true]);
}

#[tokio::test]
async fn empty_or_malformed_model_output_is_malformed() {
    let (server, base_url) = OpenAiServer::start().await;
    server.push(Reply::chat("   \n "));
    server.push(Reply::raw(200, "<html>oops</html>"));
    server.push(Reply::json(json!({"choices": []})));
    let vlm = captioner(config(&base_url, "m"));
    for expected in ["empty caption", "not a chat completion", "no choices"] {
        let err = chat_error(vlm.caption(&jpeg(1)).await.unwrap_err());
        assert!(
            matches!(&err, ChatError::Malformed { detail } if detail.contains(expected)),
            "{expected}: {err:?}"
        );
        assert_eq!(err.class(), ErrorClass::BadModelOutput);
        assert!(!err.is_dependency_down());
    }
    assert_eq!(
        server.request_count(),
        3,
        "malformed answers are not retried"
    );
}

#[tokio::test]
async fn timeout_after_retries() {
    let (server, base_url) = OpenAiServer::start().await;
    server.push_many(
        Reply::chat("too late").with_delay(Duration::from_secs(3)),
        2,
    );
    let vlm = captioner(ChatConfig {
        timeout_ms: 150,
        max_retries: 1,
        ..config(&base_url, "m")
    });
    let started = Instant::now();
    let err = chat_error(vlm.caption(&jpeg(1)).await.unwrap_err());
    assert!(
        started.elapsed() < Duration::from_secs(2),
        "{:?}",
        started.elapsed()
    );
    match &err {
        ChatError::RetriesExhausted { attempts, last } => {
            assert_eq!(*attempts, 2);
            assert_eq!(**last, ChatError::Timeout { timeout_ms: 150 });
        }
        other => panic!("expected retries exhausted by timeouts, got {other:?}"),
    }
    assert_eq!(err.root(), &ChatError::Timeout { timeout_ms: 150 });
    assert!(err.is_dependency_down());
    assert_eq!(server.request_count(), 2);
}

#[tokio::test]
async fn too_many_requests_then_success_honours_retry_after() {
    let (server, base_url) = OpenAiServer::start().await;
    server.push(Reply::error(429, "slow down").with_retry_after(1));
    server.push(Reply::chat("1. A bakery."));
    let vlm = captioner(ChatConfig {
        backoff_max_ms: 5_000,
        ..config(&base_url, "m")
    });
    let started = Instant::now();
    let caption = vlm
        .caption(&jpeg(1))
        .await
        .expect("second attempt succeeds");
    let elapsed = started.elapsed();
    assert_eq!(caption.text, "1. A bakery.");
    assert_eq!(server.request_count(), 2);
    assert!(
        elapsed >= Duration::from_millis(950),
        "waited {elapsed:?}, Retry-After asked for 1 s (backoff alone is ≤ 1 ms)"
    );
}

#[tokio::test]
async fn retry_after_is_capped_at_backoff_max() {
    let (server, base_url) = OpenAiServer::start().await;
    server.push(Reply::error(503, "overloaded").with_retry_after(60));
    server.push(Reply::chat("1. A bakery."));
    let vlm = captioner(ChatConfig {
        backoff_max_ms: 100,
        ..config(&base_url, "m")
    });
    let started = Instant::now();
    vlm.caption(&jpeg(1)).await.expect("retried");
    let elapsed = started.elapsed();
    assert!(
        elapsed >= Duration::from_millis(90) && elapsed < Duration::from_secs(5),
        "{elapsed:?}"
    );
    assert_eq!(server.request_count(), 2);
}

#[tokio::test]
async fn server_errors_exhaust_the_retries() {
    let (server, base_url) = OpenAiServer::start().await;
    server.push_many(Reply::error(500, "boom"), 3);
    server.push(Reply::chat("never reached"));
    let vlm = captioner(config(&base_url, "m")); // max_retries = 2
    let err = chat_error(vlm.caption(&jpeg(1)).await.unwrap_err());
    match &err {
        ChatError::RetriesExhausted { attempts, last } => {
            assert_eq!(*attempts, 3);
            assert!(
                matches!(&**last, ChatError::Status { status: 500, body } if body.contains("boom")),
                "{last:?}"
            );
        }
        other => panic!("expected retries exhausted, got {other:?}"),
    }
    assert!(err.is_dependency_down());
    assert_eq!(err.class().http_status(), 503);
    assert_eq!(server.request_count(), 3);
    assert_eq!(server.pending(), 1);
}

#[tokio::test]
async fn client_errors_are_not_retried() {
    let (server, base_url) = OpenAiServer::start().await;
    server.push(Reply::error(400, "image too large"));
    server.push(Reply::chat("never reached"));
    let vlm = captioner(config(&base_url, "m"));
    let err = chat_error(vlm.caption(&jpeg(1)).await.unwrap_err());
    assert!(
        matches!(&err, ChatError::Status { status: 400, body } if body.contains("image too large")),
        "{err:?}"
    );
    assert_eq!(err.class(), ErrorClass::BadModelOutput);
    assert_eq!(server.request_count(), 1);
}

#[tokio::test]
async fn unreachable_server_is_a_transport_error_after_retries() {
    // A port that was just free: connections are refused.
    let port = {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
        listener.local_addr().expect("addr").port()
    };
    let vlm = captioner(ChatConfig {
        max_retries: 1,
        ..config(&format!("http://127.0.0.1:{port}/v1"), "m")
    });
    let err = chat_error(vlm.caption(&jpeg(1)).await.unwrap_err());
    assert!(
        matches!(&err, ChatError::RetriesExhausted { attempts: 2, last } if matches!(**last, ChatError::Transport { .. })),
        "{err:?}"
    );
    assert!(err.is_dependency_down());
}

#[tokio::test]
async fn not_configured_names_the_setting() {
    let vlm = captioner(ChatConfig::default());
    assert!(!vlm.client().is_configured());
    let err = vlm.caption(&jpeg(1)).await.unwrap_err();
    assert_eq!(
        chat_error(err.clone()),
        ChatError::NotConfigured {
            setting: "vlm.base_url".into()
        }
    );
    assert_eq!(err.to_string(), "vlm.base_url is not configured");
    assert!(err.is_dependency_down());

    let no_model = captioner(ChatConfig {
        base_url: "http://127.0.0.1:9/v1".into(),
        ..ChatConfig::default()
    });
    let err = no_model.caption(&jpeg(1)).await.unwrap_err();
    assert_eq!(err.to_string(), "vlm.model is not configured");

    let llm = parser(ChatConfig::default());
    let err = llm.parse("a tree").await.unwrap_err();
    assert_eq!(
        err,
        LlmParseError::Chat(ChatError::NotConfigured {
            setting: "llm.base_url".into()
        })
    );
    assert_eq!(err.class().http_status(), 503);
}

/// A graph as an LLM might write it: plural and synonym labels, a car, loose relations.
fn llm_graph() -> Value {
    json!({
        "nodes": [
            {"id": "1", "label": "Lampposts", "attributes": ["tall", "Black"]},
            {"id": "2", "label": "cars", "attributes": ["parked"]},
            {"id": "3", "label": "store", "attributes": ["\"Joe's Pizza\"", "red awning"]}
        ],
        "edges": [
            {"source": "1", "target": "2", "relation": "left of"},
            {"source": "2", "target": "3", "relation": "left of"},
            {"source": "3", "target": "1", "relation": "opposite"}
        ]
    })
}

#[tokio::test]
async fn parse_returns_the_normalised_graph() {
    let (server, base_url) = OpenAiServer::start().await;
    server.push(Reply::chat_json(&llm_graph()));
    let llm = parser(config(&base_url, "test-llm"));
    let description = "A tall black lamppost, a parked car and Joe's Pizza with a red awning.";

    let graph = llm
        .parse_validated(description, &builder(), 0)
        .await
        .expect("graph");
    let expected = SceneGraph::from_parts(
        &[
            ("1", "street light", &["tall", "black"]),
            ("3", "shop", &["\"Joe's Pizza\"", "red awning"]),
        ],
        &[("3", "1", "across from"), ("1", "3", "left of")],
    );
    assert_eq!(
        graph, expected,
        "car dropped (its chain bridged), synonyms mapped"
    );

    let requests = server.requests();
    assert_eq!(requests.len(), 1);
    let request = &requests[0];
    assert_eq!(request.model(), Some("test-llm"));
    assert!(request.image_urls().is_empty());
    let texts = request.texts();
    assert_eq!(texts.len(), 1);
    assert!(texts[0].starts_with("You turn a street-scene description into a scene graph"));
    assert!(
        texts[0].ends_with(&format!("Description:\n{description}\n")),
        "{}",
        texts[0]
    );
    assert_eq!(
        request.response_format(),
        &json!({
            "type": "json_schema",
            "json_schema": {"name": "scene_graph", "schema": scene_graph_schema(), "strict": true}
        })
    );
    let schema = &request.response_format()["json_schema"]["schema"];
    assert_eq!(schema["additionalProperties"], false);
    assert_eq!(
        schema["properties"]["nodes"]["items"]["additionalProperties"],
        false
    );
}

#[tokio::test]
async fn parse_tolerates_a_fenced_block() {
    let (server, base_url) = OpenAiServer::start().await;
    server.push(Reply::chat(format!(
        "```json\n{}\n```",
        serde_json::to_string_pretty(&llm_graph()).expect("json")
    )));
    let graph = parser(config(&base_url, "m"))
        .parse("anything")
        .await
        .expect("fenced graph");
    // `parse` alone neither validates nor normalises.
    assert_eq!(graph.nodes.len(), 3);
    assert_eq!(graph.nodes[1].label, "cars");
}

#[tokio::test]
async fn malformed_graphs_name_the_problem() {
    let (server, base_url) = OpenAiServer::start().await;
    server.push(Reply::chat("Sorry, I cannot help with that."));
    server.push(Reply::chat(r#"{"objects": [{"name": "tree"}]}"#));
    server.push(Reply::chat_json(&json!({
        "nodes": [{"id": "1", "label": "tree", "attributes": []}],
        "edges": [{"source": "1", "target": "9", "relation": "near"}]
    })));
    let llm = parser(config(&base_url, "m"));
    let builder = builder();

    let err = llm
        .parse_validated("a tree", &builder, 0)
        .await
        .unwrap_err();
    assert!(matches!(err, LlmParseError::NotJson { .. }), "{err:?}");
    assert!(err.to_string().contains("Sorry, I cannot help"), "{err}");
    assert_eq!(err.class(), ErrorClass::BadModelOutput);

    let err = llm
        .parse_validated("a tree", &builder, 0)
        .await
        .unwrap_err();
    assert!(matches!(err, LlmParseError::NotAGraph { .. }), "{err:?}");
    assert!(err.to_string().contains("objects"), "{err}");

    let err = llm
        .parse_validated("a tree", &builder, 3)
        .await
        .unwrap_err();
    match &err {
        LlmParseError::InvalidGraph(PlaceError::InvalidGraph {
            index: 3,
            source: GraphError::DanglingEdge { missing, .. },
        }) => assert_eq!(missing, "9"),
        other => panic!("expected a dangling edge, got {other:?}"),
    }
    assert!(err.to_string().contains("unknown node id \"9\""), "{err}");
    assert_eq!(err.class().http_status(), 502);
    assert_eq!(server.request_count(), 3, "bad output is not retried");
}

#[tokio::test]
async fn over_long_descriptions_are_refused_before_the_call() {
    let (server, base_url) = OpenAiServer::start().await;
    let builder = builder();
    let text = "a".repeat(builder.max_text_bytes() + 1);
    let err = parser(config(&base_url, "m"))
        .parse_validated(&text, &builder, 2)
        .await
        .unwrap_err();
    assert!(
        matches!(err, LlmParseError::TextTooLong { index: 2, .. }),
        "{err:?}"
    );
    assert_eq!(err.class(), ErrorClass::BadInput);
    assert_eq!(server.request_count(), 0);
}
