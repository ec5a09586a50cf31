//! Model-server clients: frames → captions with a vision-language model, over any
//! OpenAI-compatible `/v1/chat/completions` endpoint (OpenAI, vLLM, llama.cpp server,
//! Ollama). The LLM scene-graph parser built on the same client is [`crate::parse::llm`].
//!
//! * [`client`] — the HTTP client ([`ChatClient`], [`ChatConfig`]), retries and metrics.
//! * [`request`] — the chat-completions request shapes (content parts, structured output).
//! * [`error`] — [`ChatError`] and how it maps to the service's statuses ([`ErrorClass`]).
//! * [`image`] — [`ImageInput`], a frame's bytes and media type.
//! * [`cache`] — [`CaptionCache`] and an in-memory implementation.
//! * [`captioner`] — [`VlmCaptioner`].

pub mod cache;
pub mod captioner;
pub mod client;
pub mod error;
pub mod image;
pub mod request;

pub use cache::{CaptionCache, CaptionKey, MemoryCaptionCache};
pub use captioner::{CAPTION_PROMPT, Caption, CaptionError, VlmCaptioner};
pub use client::{ChatClient, ChatConfig, ChatResponse, DEFAULT_API_KEY_ENV, ModelRole};
pub use error::{ChatError, ErrorClass};
pub use image::{ImageError, ImageInput};
pub use request::{ChatRequest, ContentPart, ResponseFormat};
