//! `ChatClient`: an OpenAI-compatible `/v1/chat/completions` client (OpenAI, vLLM, llama.cpp
//! server, Ollama), with bounded concurrency, retries and metrics.
//!
//! Observability, per client (`client="vlm"` or `"llm"`):
//! * counter `t2g_model_requests_total{client, outcome}`: `retry` for each failed attempt
//!   that is retried, then one `ok` or `error` per call;
//! * histogram `t2g_model_request_seconds{client}`: one sample per HTTP attempt;
//! * a `model_request` tracing span per attempt with `client`, `model` and `attempt`.

use std::fmt;
use std::sync::Arc;
use std::time::{Duration, Instant};

use bytes::Bytes;
use rand::Rng;
use reqwest::header::{AUTHORIZATION, CONTENT_TYPE, HeaderMap, RETRY_AFTER};
use serde::{Deserialize, Serialize};
use tokio::sync::Semaphore;
use tracing::Instrument;

use super::error::{ChatError, excerpt};
use super::request::{ChatMessage, ChatRequest, ResponseFormat};

/// Environment variable read for the API key when `api_key_env` is not set.
///
/// Deliberately not `T2G_*`: the config loader maps every `T2G_*` variable onto a config
/// key and refuses unknown ones, so `T2G_LLM_API_KEY` would break start-up. `OPENAI_API_KEY`
/// is also what the OpenAI SDKs read, so an existing key works as is; local servers (vLLM,
/// llama.cpp, Ollama) ignore the header unless started with an API key.
pub const DEFAULT_API_KEY_ENV: &str = "OPENAI_API_KEY";

/// Longest excerpt of an error body kept in [`ChatError::Status`].
const BODY_EXCERPT_CHARS: usize = 512;

/// Settings of one model endpoint; the `[vlm]` and `[llm]` config sections.
///
/// The API key itself is never part of the configuration (files end up in git and logs):
/// only the name of the environment variable holding it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ChatConfig {
    /// Base URL including the `/v1` suffix, e.g. `http://127.0.0.1:11434/v1`.
    /// Empty = not configured: calls fail with [`ChatError::NotConfigured`].
    pub base_url: String,
    /// Model name sent as `model` (llama.cpp serves one model and ignores the value).
    pub model: String,
    /// Name of the environment variable holding the bearer token; unset or empty variable
    /// = no `Authorization` header.
    pub api_key_env: String,
    /// Budget of one attempt, connection to last byte.
    pub timeout_ms: u64,
    /// Requests in flight at once through this client; further calls wait their turn.
    pub max_concurrency: usize,
    /// Further attempts after a 429, 5xx, timeout or transport failure.
    pub max_retries: u32,
    /// Backoff before retry `n` is uniform in `[0, min(backoff_max_ms, backoff_base_ms·2ⁿ⁻¹)]`
    /// ("full jitter", so that clients throttled together do not retry together).
    pub backoff_base_ms: u64,
    /// Upper bound of any wait, including one asked for by `Retry-After`.
    pub backoff_max_ms: u64,
    /// 0 by default: captions and graphs should be reproducible, not creative.
    pub temperature: f32,
    /// Completion token limit; 0 = the server's default.
    pub max_tokens: u32,
}

impl Default for ChatConfig {
    fn default() -> Self {
        Self {
            base_url: String::new(),
            model: String::new(),
            api_key_env: DEFAULT_API_KEY_ENV.to_string(),
            timeout_ms: 30_000,
            max_concurrency: 4,
            max_retries: 3,
            backoff_base_ms: 250,
            backoff_max_ms: 8_000,
            temperature: 0.0,
            max_tokens: 2048,
        }
    }
}

/// Which of the two model endpoints a client talks to: names its config section in errors
/// and its `client` label in metrics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ModelRole {
    /// The vision-language model writing frame captions (`[vlm]`).
    Vlm,
    /// The language model turning text into scene graphs (`[llm]`).
    Llm,
}

impl ModelRole {
    pub fn as_str(self) -> &'static str {
        match self {
            ModelRole::Vlm => "vlm",
            ModelRole::Llm => "llm",
        }
    }

    fn setting(self, key: &str) -> String {
        format!("{}.{key}", self.as_str())
    }
}

impl fmt::Display for ModelRole {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The assistant's answer to one completion.
#[derive(Debug, Clone, PartialEq)]
pub struct ChatResponse {
    /// The message text, with a leading `<think>…</think>` block (reasoning models served
    /// by Ollama or vLLM) removed.
    pub content: String,
    /// The model that answered, as the server names it (falls back to the configured one).
    pub model: String,
    /// `stop`, `length`, ... when the server says.
    pub finish_reason: Option<String>,
}

/// An OpenAI-compatible chat-completions client. Cheap to clone; clones share the HTTP
/// connection pool and the concurrency limit.
#[derive(Debug, Clone)]
pub struct ChatClient {
    role: ModelRole,
    config: ChatConfig,
    /// `{base_url}/chat/completions`, or why there is none (returned by every call).
    endpoint: Result<reqwest::Url, ChatError>,
    http: reqwest::Client,
    permits: Arc<Semaphore>,
}

impl ChatClient {
    /// A client for `role` with `config`. Never fails for a missing or bad setting: the
    /// service starts without a model server and reports [`ChatError::NotConfigured`] or
    /// [`ChatError::InvalidConfig`] (both 503) on use. Fails only if no HTTP client can be
    /// built (TLS initialisation).
    pub fn new(role: ModelRole, config: ChatConfig) -> Result<Self, ChatError> {
        let http = reqwest::Client::builder()
            .timeout(Duration::from_millis(config.timeout_ms.max(1)))
            .user_agent(concat!("text2graph-vpr/", env!("CARGO_PKG_VERSION")))
            .build()
            .map_err(|e| ChatError::Transport {
                detail: format!("cannot build HTTP client: {e}"),
            })?;
        Ok(Self {
            role,
            endpoint: endpoint(role, &config),
            permits: Arc::new(Semaphore::new(config.max_concurrency.max(1))),
            config,
            http,
        })
    }

    pub fn role(&self) -> ModelRole {
        self.role
    }

    pub fn config(&self) -> &ChatConfig {
        &self.config
    }

    /// The configured model name.
    pub fn model(&self) -> &str {
        &self.config.model
    }

    /// Whether calls can be attempted at all (base URL and model set and valid).
    pub fn is_configured(&self) -> bool {
        self.endpoint.is_ok()
    }

    /// Run one chat completion, retrying 429, 5xx, timeouts and transport failures with
    /// exponential backoff and full jitter (or the server's `Retry-After`, capped at
    /// `backoff_max_ms`). Other 4xx and malformed answers are returned at once.
    pub async fn complete(&self, request: &ChatRequest) -> Result<ChatResponse, ChatError> {
        let endpoint = self.endpoint.clone()?;
        let body = self.body(request)?;
        let attempts = self.config.max_retries.saturating_add(1);
        let mut attempt = 0;
        loop {
            attempt += 1;
            let span = tracing::info_span!(
                "model_request",
                client = self.role.as_str(),
                model = %self.config.model,
                attempt
            );
            let result = self
                .attempt(endpoint.clone(), body.clone())
                .instrument(span)
                .await;
            let failure = match result {
                Ok(response) => {
                    self.count("ok");
                    return Ok(response);
                }
                Err(failure) => failure,
            };
            if !failure.error.is_retryable() || attempt >= attempts {
                self.count("error");
                tracing::warn!(
                    client = self.role.as_str(),
                    model = %self.config.model,
                    attempt,
                    error = %failure.error,
                    "model request failed"
                );
                return Err(if attempt > 1 && failure.error.is_retryable() {
                    ChatError::RetriesExhausted {
                        attempts: attempt,
                        last: Box::new(failure.error),
                    }
                } else {
                    failure.error
                });
            }
            self.count("retry");
            let wait = retry_delay(&self.config, attempt, failure.retry_after);
            tracing::info!(
                client = self.role.as_str(),
                attempt,
                wait_ms = wait.as_millis() as u64,
                error = %failure.error,
                "retrying model request"
            );
            tokio::time::sleep(wait).await;
        }
    }

    /// The JSON body, serialised once: image data URIs can be megabytes and every retry
    /// sends the same bytes.
    fn body(&self, request: &ChatRequest) -> Result<Bytes, ChatError> {
        #[derive(Serialize)]
        struct Body<'a> {
            model: &'a str,
            messages: &'a [ChatMessage],
            temperature: f32,
            #[serde(skip_serializing_if = "Option::is_none")]
            max_tokens: Option<u32>,
            #[serde(skip_serializing_if = "Option::is_none")]
            response_format: Option<&'a ResponseFormat>,
            stream: bool,
        }
        let body = Body {
            model: &self.config.model,
            messages: &request.messages,
            temperature: self.config.temperature,
            max_tokens: (self.config.max_tokens > 0).then_some(self.config.max_tokens),
            response_format: request.response_format.as_ref(),
            stream: false,
        };
        serde_json::to_vec(&body)
            .map(Bytes::from)
            .map_err(|e| ChatError::Malformed {
                detail: format!("cannot serialise request: {e}"),
            })
    }

    /// One HTTP exchange, holding a concurrency permit only while on the wire (not while
    /// backing off, so a throttled call does not block others).
    async fn attempt(&self, endpoint: reqwest::Url, body: Bytes) -> Result<ChatResponse, Failure> {
        let _permit = self.permits.acquire().await.map_err(|_| Failure {
            error: ChatError::Transport {
                detail: "client is shut down".into(),
            },
            retry_after: None,
        })?;
        let started = Instant::now();
        let result = self.exchange(endpoint, body).await;
        metrics::histogram!("t2g_model_request_seconds", "client" => self.role.as_str())
            .record(started.elapsed().as_secs_f64());
        result
    }

    async fn exchange(&self, endpoint: reqwest::Url, body: Bytes) -> Result<ChatResponse, Failure> {
        let mut request = self
            .http
            .post(endpoint)
            .header(CONTENT_TYPE, "application/json")
            .body(body);
        if let Some(key) = self.api_key() {
            request = request.header(AUTHORIZATION, format!("Bearer {key}"));
        }
        let response = request.send().await.map_err(|e| self.transport(e))?;
        let status = response.status();
        let retry_after = retry_after(response.headers());
        let text = response.text().await.map_err(|e| self.transport(e))?;
        if !status.is_success() {
            return Err(Failure {
                error: ChatError::Status {
                    status: status.as_u16(),
                    body: excerpt(&text, BODY_EXCERPT_CHARS),
                },
                retry_after,
            });
        }
        parse_completion(&text, &self.config.model).map_err(|error| Failure {
            error,
            retry_after: None,
        })
    }

    /// The bearer token, read at each call so that a rotated key needs no restart.
    fn api_key(&self) -> Option<String> {
        if self.config.api_key_env.is_empty() {
            return None;
        }
        std::env::var(&self.config.api_key_env)
            .ok()
            .map(|k| k.trim().to_string())
            .filter(|k| !k.is_empty())
    }

    fn transport(&self, e: reqwest::Error) -> Failure {
        let error = if e.is_timeout() {
            ChatError::Timeout {
                timeout_ms: self.config.timeout_ms,
            }
        } else {
            // reqwest's Display omits the cause ("error sending request"); the chain says
            // what happened (connection refused, reset, DNS).
            let mut detail = e.to_string();
            let mut source = std::error::Error::source(&e);
            while let Some(cause) = source {
                detail.push_str(": ");
                detail.push_str(&cause.to_string());
                source = cause.source();
            }
            ChatError::Transport { detail }
        };
        Failure {
            error,
            retry_after: None,
        }
    }

    fn count(&self, outcome: &'static str) {
        metrics::counter!(
            "t2g_model_requests_total",
            "client" => self.role.as_str(),
            "outcome" => outcome
        )
        .increment(1);
    }
}

/// A failed attempt and the wait the server asked for, if any.
struct Failure {
    error: ChatError,
    retry_after: Option<Duration>,
}

/// `{base_url}/chat/completions`, or why there is none.
fn endpoint(role: ModelRole, config: &ChatConfig) -> Result<reqwest::Url, ChatError> {
    let base = config.base_url.trim();
    if base.is_empty() {
        return Err(ChatError::NotConfigured {
            setting: role.setting("base_url"),
        });
    }
    if config.model.trim().is_empty() {
        return Err(ChatError::NotConfigured {
            setting: role.setting("model"),
        });
    }
    let invalid = |detail: String| ChatError::InvalidConfig {
        setting: role.setting("base_url"),
        detail,
    };
    let url = reqwest::Url::parse(&format!("{}/chat/completions", base.trim_end_matches('/')))
        .map_err(|e| invalid(format!("{base:?}: {e}")))?;
    if !matches!(url.scheme(), "http" | "https") {
        return Err(invalid(format!("{base:?}: scheme must be http or https")));
    }
    Ok(url)
}

/// The wait before retry number `attempt` (1 = the first retry).
fn retry_delay(config: &ChatConfig, attempt: u32, retry_after: Option<Duration>) -> Duration {
    let cap = Duration::from_millis(config.backoff_max_ms);
    if let Some(asked) = retry_after {
        return asked.min(cap);
    }
    let exponent = attempt.saturating_sub(1).min(32);
    let ceiling = config
        .backoff_base_ms
        .saturating_mul(1u64 << exponent)
        .min(config.backoff_max_ms);
    Duration::from_millis(rand::rng().random_range(0..=ceiling))
}

/// `Retry-After` in seconds (fractions accepted). The HTTP-date form is ignored: model
/// servers send seconds, and the backoff schedule is a fine fallback.
fn retry_after(headers: &HeaderMap) -> Option<Duration> {
    let value = headers.get(RETRY_AFTER)?.to_str().ok()?.trim();
    let seconds: f64 = value.parse().ok()?;
    (seconds.is_finite() && seconds >= 0.0).then(|| Duration::from_secs_f64(seconds.min(86_400.0)))
}

/// The first choice of a completion body.
fn parse_completion(text: &str, requested_model: &str) -> Result<ChatResponse, ChatError> {
    #[derive(Deserialize)]
    struct Completion {
        #[serde(default)]
        model: Option<String>,
        #[serde(default)]
        choices: Vec<Choice>,
    }
    #[derive(Deserialize)]
    struct Choice {
        message: Message,
        #[serde(default)]
        finish_reason: Option<String>,
    }
    #[derive(Deserialize)]
    struct Message {
        #[serde(default)]
        content: Option<Content>,
        #[serde(default)]
        refusal: Option<String>,
    }
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Content {
        Text(String),
        Parts(Vec<Part>),
    }
    #[derive(Deserialize)]
    struct Part {
        #[serde(default)]
        text: Option<String>,
    }

    let malformed = |detail: String| ChatError::Malformed { detail };
    let completion: Completion = serde_json::from_str(text).map_err(|e| {
        malformed(format!(
            "not a chat completion ({e}): {}",
            excerpt(text, BODY_EXCERPT_CHARS)
        ))
    })?;
    let Some(choice) = completion.choices.into_iter().next() else {
        return Err(malformed("completion has no choices".into()));
    };
    let content = match choice.message.content {
        Some(Content::Text(text)) => text,
        Some(Content::Parts(parts)) => parts.into_iter().filter_map(|p| p.text).collect(),
        None => String::new(),
    };
    if content.trim().is_empty()
        && let Some(refusal) = choice.message.refusal.filter(|r| !r.trim().is_empty())
    {
        return Err(malformed(format!(
            "model refused: {}",
            excerpt(&refusal, BODY_EXCERPT_CHARS)
        )));
    }
    Ok(ChatResponse {
        content: strip_think(&content).to_string(),
        model: completion
            .model
            .filter(|m| !m.is_empty())
            .unwrap_or_else(|| requested_model.to_string()),
        finish_reason: choice.finish_reason,
    })
}

/// `content` without a leading `<think>…</think>` block.
fn strip_think(content: &str) -> &str {
    let trimmed = content.trim_start();
    if let Some(rest) = trimmed.strip_prefix("<think>")
        && let Some(end) = rest.find("</think>")
    {
        return rest[end + "</think>".len()..].trim_start();
    }
    content
}

#[cfg(test)]
mod tests {
    use super::*;
    use reqwest::header::HeaderValue;

    fn config(base_url: &str, model: &str) -> ChatConfig {
        ChatConfig {
            base_url: base_url.into(),
            model: model.into(),
            ..ChatConfig::default()
        }
    }

    #[test]
    fn config_defaults_and_unknown_keys() {
        let parsed: ChatConfig =
            toml::from_str("base_url = \"http://127.0.0.1:11434/v1\"\nmodel = \"qwen2.5vl\"\n")
                .expect("partial section parses");
        assert_eq!(parsed.timeout_ms, 30_000);
        assert_eq!(parsed.max_concurrency, 4);
        assert_eq!(parsed.max_retries, 3);
        assert_eq!(parsed.api_key_env, DEFAULT_API_KEY_ENV);
        let err = toml::from_str::<ChatConfig>("api_key = \"sk-...\"\n").unwrap_err();
        assert!(err.to_string().contains("api_key"), "{err}");
    }

    #[test]
    fn endpoints_and_missing_settings() {
        let url = endpoint(ModelRole::Vlm, &config("http://h:1/v1/", "m")).expect("valid");
        assert_eq!(url.as_str(), "http://h:1/v1/chat/completions");
        assert_eq!(
            endpoint(ModelRole::Vlm, &config("", "m")).unwrap_err(),
            ChatError::NotConfigured {
                setting: "vlm.base_url".into()
            }
        );
        assert_eq!(
            endpoint(ModelRole::Llm, &config("http://h/v1", " ")).unwrap_err(),
            ChatError::NotConfigured {
                setting: "llm.model".into()
            }
        );
        assert!(matches!(
            endpoint(ModelRole::Llm, &config("ftp://h/v1", "m")),
            Err(ChatError::InvalidConfig { setting, .. }) if setting == "llm.base_url"
        ));
        assert!(matches!(
            endpoint(ModelRole::Llm, &config("not a url", "m")),
            Err(ChatError::InvalidConfig { .. })
        ));
    }

    #[test]
    fn backoff_is_capped_full_jitter() {
        let config = ChatConfig {
            backoff_base_ms: 100,
            backoff_max_ms: 1_000,
            ..ChatConfig::default()
        };
        for attempt in 1..40 {
            let ceiling = (100u64 << (attempt - 1).min(32)).min(1_000);
            let wait = retry_delay(&config, attempt, None);
            assert!(
                wait <= Duration::from_millis(ceiling),
                "{attempt}: {wait:?}"
            );
        }
        assert_eq!(
            retry_delay(&config, 1, Some(Duration::from_secs(30))),
            Duration::from_millis(1_000),
            "Retry-After is capped at backoff_max_ms"
        );
        assert_eq!(
            retry_delay(&config, 1, Some(Duration::from_millis(200))),
            Duration::from_millis(200)
        );
    }

    #[test]
    fn retry_after_seconds() {
        let mut headers = HeaderMap::new();
        assert_eq!(retry_after(&headers), None);
        headers.insert(RETRY_AFTER, HeaderValue::from_static("2"));
        assert_eq!(retry_after(&headers), Some(Duration::from_secs(2)));
        headers.insert(RETRY_AFTER, HeaderValue::from_static("0.5"));
        assert_eq!(retry_after(&headers), Some(Duration::from_millis(500)));
        headers.insert(
            RETRY_AFTER,
            HeaderValue::from_static("Wed, 21 Oct 2015 07:28:00 GMT"),
        );
        assert_eq!(retry_after(&headers), None);
        headers.insert(RETRY_AFTER, HeaderValue::from_static("-1"));
        assert_eq!(retry_after(&headers), None);
    }

    #[test]
    fn completions_are_read_leniently() {
        let r = parse_completion(
            r#"{"model":"gpt-4o-2024-08-06","choices":[{"message":{"role":"assistant","content":"hi"},"finish_reason":"stop"}]}"#,
            "gpt-4o",
        )
        .expect("valid");
        assert_eq!(r.content, "hi");
        assert_eq!(r.model, "gpt-4o-2024-08-06");
        assert_eq!(r.finish_reason.as_deref(), Some("stop"));

        let parts = parse_completion(
            r#"{"choices":[{"message":{"content":[{"type":"text","text":"a"},{"type":"text","text":"b"}]}}]}"#,
            "m",
        )
        .expect("content parts");
        assert_eq!((parts.content.as_str(), parts.model.as_str()), ("ab", "m"));

        let think = parse_completion(
            r#"{"choices":[{"message":{"content":"<think>hmm</think>\n\nanswer"}}]}"#,
            "m",
        )
        .expect("think block");
        assert_eq!(think.content, "answer");

        let refused = parse_completion(
            r#"{"choices":[{"message":{"content":null,"refusal":"I can't"}}]}"#,
            "m",
        )
        .unwrap_err();
        assert!(refused.to_string().contains("refused"), "{refused}");
        assert!(matches!(
            parse_completion("<html>", "m"),
            Err(ChatError::Malformed { .. })
        ));
        assert!(matches!(
            parse_completion(r#"{"choices":[]}"#, "m"),
            Err(ChatError::Malformed { .. })
        ));
    }
}
