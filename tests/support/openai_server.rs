//! A scripted OpenAI-compatible model server for tests: a real HTTP server on
//! `127.0.0.1:<free port>` serving `POST /v1/chat/completions` (and `GET /v1/models`).
//!
//! Each request takes the next queued [`Reply`] (status, JSON body, optional delay and
//! `Retry-After`); when the queue is empty the [`OpenAiServer::respond_with`] closure answers,
//! else a 500 that names the problem. Every request is recorded (headers and JSON body) so
//! tests can assert what the client sent, and the server tracks the most requests it had in
//! flight at once.
//!
//! Include it from any integration test with
//!
//! ```ignore
//! #[path = "support/openai_server.rs"]
//! mod openai_server;
//! use openai_server::{OpenAiServer, Reply};
//!
//! let (server, base_url) = OpenAiServer::start().await; // base_url ends in "/v1"
//! server.push(Reply::chat("From left to right, the features are: 1. A church."));
//! // ... point a ChatConfig at base_url, make the call ...
//! assert_eq!(server.requests()[0].model(), Some("test-model"));
//! ```
#![allow(dead_code)]

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use axum::Router;
use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, Uri, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use serde_json::{Value, json};
use tokio::task::JoinHandle;

/// One scripted answer.
#[derive(Debug, Clone)]
pub struct Reply {
    pub status: u16,
    pub body: String,
    pub delay: Duration,
    pub retry_after: Option<String>,
}

impl Reply {
    /// 200 with `body` as JSON.
    pub fn json(body: Value) -> Self {
        Self::raw(200, body.to_string())
    }

    /// 200 with a chat completion whose message content is `content`.
    pub fn chat(content: impl Into<String>) -> Self {
        Self::json(completion(&content.into()))
    }

    /// 200 with a chat completion whose content is `graph` serialised (structured output).
    pub fn chat_json(graph: &Value) -> Self {
        Self::chat(graph.to_string())
    }

    /// `status` with an OpenAI-style error body `{"error":{"message":...}}`.
    pub fn error(status: u16, message: &str) -> Self {
        Self::raw(
            status,
            json!({"error": {"message": message, "type": "test_error", "code": status}})
                .to_string(),
        )
    }

    /// `status` with `body` verbatim (sent as `application/json` whatever it is).
    pub fn raw(status: u16, body: impl Into<String>) -> Self {
        Self {
            status,
            body: body.into(),
            delay: Duration::ZERO,
            retry_after: None,
        }
    }

    pub fn with_status(mut self, status: u16) -> Self {
        self.status = status;
        self
    }

    /// Wait this long before answering (the request counts as in flight meanwhile).
    pub fn with_delay(mut self, delay: Duration) -> Self {
        self.delay = delay;
        self
    }

    /// Send `Retry-After: <value>` (seconds, or anything else to test parsing).
    pub fn with_retry_after(mut self, value: impl ToString) -> Self {
        self.retry_after = Some(value.to_string());
        self
    }
}

/// A chat-completion response body with one choice holding `content`.
pub fn completion(content: &str) -> Value {
    json!({
        "id": "chatcmpl-test",
        "object": "chat.completion",
        "created": 0,
        "model": "served-model",
        "choices": [{
            "index": 0,
            "message": {"role": "assistant", "content": content},
            "finish_reason": "stop"
        }],
        "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2}
    })
}

/// One request as the server received it.
#[derive(Debug, Clone)]
pub struct RecordedRequest {
    pub method: String,
    pub path: String,
    /// Header names lower-case, in arrival order.
    pub headers: Vec<(String, String)>,
    /// The body as JSON (`Value::Null` if it was not JSON; see `raw_body`).
    pub body: Value,
    pub raw_body: String,
}

impl RecordedRequest {
    /// The first value of header `name` (case-insensitive).
    pub fn header(&self, name: &str) -> Option<&str> {
        let name = name.to_ascii_lowercase();
        self.headers
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, v)| v.as_str())
    }

    pub fn model(&self) -> Option<&str> {
        self.body["model"].as_str()
    }

    pub fn messages(&self) -> &[Value] {
        self.body["messages"]
            .as_array()
            .map(Vec::as_slice)
            .unwrap_or(&[])
    }

    /// Every content part of every message (a string content counts as one text part).
    pub fn parts(&self) -> Vec<Value> {
        self.messages()
            .iter()
            .flat_map(|m| match &m["content"] {
                Value::String(text) => vec![json!({"type": "text", "text": text})],
                Value::Array(parts) => parts.clone(),
                _ => Vec::new(),
            })
            .collect()
    }

    /// The `image_url.url` of every image part, in order.
    pub fn image_urls(&self) -> Vec<String> {
        self.parts()
            .iter()
            .filter(|p| p["type"] == "image_url")
            .filter_map(|p| p["image_url"]["url"].as_str().map(str::to_string))
            .collect()
    }

    /// The text of every text part, in order.
    pub fn texts(&self) -> Vec<String> {
        self.parts()
            .iter()
            .filter(|p| p["type"] == "text")
            .filter_map(|p| p["text"].as_str().map(str::to_string))
            .collect()
    }

    /// `response_format` (`Value::Null` when absent).
    pub fn response_format(&self) -> &Value {
        &self.body["response_format"]
    }
}

type Responder = Arc<dyn Fn(&RecordedRequest) -> Reply + Send + Sync>;

#[derive(Default)]
struct Shared {
    queue: Mutex<VecDeque<Reply>>,
    responder: Mutex<Option<Responder>>,
    requests: Mutex<Vec<RecordedRequest>>,
    in_flight: AtomicUsize,
    max_in_flight: AtomicUsize,
}

/// Test mutexes hold plain data; a panicking test thread must not hide the real failure
/// behind a poisoned lock.
fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(|p| p.into_inner())
}

/// The running server; stops when dropped.
pub struct OpenAiServer {
    shared: Arc<Shared>,
    addr: SocketAddr,
    task: JoinHandle<()>,
}

impl OpenAiServer {
    /// Start on a free port; returns the server and its base URL (`http://127.0.0.1:N/v1`).
    pub async fn start() -> (Self, String) {
        let shared = Arc::new(Shared::default());
        let app = Router::new()
            .route("/v1/chat/completions", post(chat))
            .route("/v1/models", get(models))
            .fallback(chat)
            // Frames are megabytes of base64; axum's 2 MB default would refuse them.
            .layer(DefaultBodyLimit::disable())
            .with_state(shared.clone());
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind 127.0.0.1:0");
        let addr = listener.local_addr().expect("local address");
        let task = tokio::spawn(async move {
            let _ = axum::serve(listener, app).await;
        });
        let server = Self { shared, addr, task };
        let base_url = server.base_url();
        (server, base_url)
    }

    /// `http://127.0.0.1:N/v1`.
    pub fn base_url(&self) -> String {
        format!("http://{}/v1", self.addr)
    }

    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Queue `reply` for the next unanswered request.
    pub fn push(&self, reply: Reply) {
        lock(&self.shared.queue).push_back(reply);
    }

    /// Queue `count` copies of `reply`.
    pub fn push_many(&self, reply: Reply, count: usize) {
        let mut queue = lock(&self.shared.queue);
        queue.extend(std::iter::repeat_n(reply, count));
    }

    /// Answer requests with `f` once the queue is empty (e.g. to echo the request).
    pub fn respond_with(&self, f: impl Fn(&RecordedRequest) -> Reply + Send + Sync + 'static) {
        *lock(&self.shared.responder) = Some(Arc::new(f));
    }

    /// Every request received so far, in arrival order.
    pub fn requests(&self) -> Vec<RecordedRequest> {
        lock(&self.shared.requests).clone()
    }

    pub fn request_count(&self) -> usize {
        lock(&self.shared.requests).len()
    }

    /// Queued replies not used yet.
    pub fn pending(&self) -> usize {
        lock(&self.shared.queue).len()
    }

    /// The most requests that were being answered at the same time.
    pub fn max_in_flight(&self) -> usize {
        self.shared.max_in_flight.load(Ordering::SeqCst)
    }
}

impl Drop for OpenAiServer {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// Counts a request as in flight until dropped (also when the client gives up and the
/// handler is cancelled).
struct InFlight(Arc<Shared>);

impl InFlight {
    fn enter(shared: &Arc<Shared>) -> Self {
        let now = shared.in_flight.fetch_add(1, Ordering::SeqCst) + 1;
        shared.max_in_flight.fetch_max(now, Ordering::SeqCst);
        Self(shared.clone())
    }
}

impl Drop for InFlight {
    fn drop(&mut self) {
        self.0.in_flight.fetch_sub(1, Ordering::SeqCst);
    }
}

async fn chat(
    State(shared): State<Arc<Shared>>,
    method: Method,
    uri: Uri,
    headers: HeaderMap,
    body: Bytes,
) -> Response {
    let _in_flight = InFlight::enter(&shared);
    let raw_body = String::from_utf8_lossy(&body).into_owned();
    let request = RecordedRequest {
        method: method.to_string(),
        path: uri.path().to_string(),
        headers: headers
            .iter()
            .map(|(n, v)| {
                (
                    n.as_str().to_string(),
                    String::from_utf8_lossy(v.as_bytes()).into_owned(),
                )
            })
            .collect(),
        body: serde_json::from_str(&raw_body).unwrap_or(Value::Null),
        raw_body,
    };
    lock(&shared.requests).push(request.clone());

    let reply = if request.path != "/v1/chat/completions" || request.method != "POST" {
        Reply::error(
            404,
            &format!("no route {} {}", request.method, request.path),
        )
    } else {
        let queued = lock(&shared.queue).pop_front();
        match queued {
            Some(reply) => reply,
            None => match lock(&shared.responder).clone() {
                Some(responder) => responder(&request),
                None => Reply::error(500, "openai test server: no scripted reply left"),
            },
        }
    };
    if !reply.delay.is_zero() {
        tokio::time::sleep(reply.delay).await;
    }
    let status = StatusCode::from_u16(reply.status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
    let mut response = (status, reply.body).into_response();
    response.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/json"),
    );
    if let Some(value) = reply
        .retry_after
        .and_then(|v| HeaderValue::from_str(&v).ok())
    {
        response.headers_mut().insert(header::RETRY_AFTER, value);
    }
    response
}

async fn models() -> Response {
    axum::Json(json!({
        "object": "list",
        "data": [{"id": "test-model", "object": "model", "owned_by": "test"}]
    }))
    .into_response()
}
