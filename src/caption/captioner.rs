//! `VlmCaptioner`: one camera frame → one text description, by a vision-language model.

use std::collections::HashMap;

use futures_util::future::join_all;
use sha2::{Digest, Sha256};
use thiserror::Error;

use super::cache::{CaptionCache, CaptionKey};
use super::client::ChatClient;
use super::error::{ChatError, ErrorClass};
use super::image::{ImageError, ImageInput, hex};
use super::request::{ChatRequest, ContentPart};

/// The committed caption prompt (`prompts/caption.md`).
pub const CAPTION_PROMPT: &str = include_str!("../../prompts/caption.md");

/// A frame's description.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Caption {
    /// The model's answer, trimmed.
    pub text: String,
    /// The configured model name (the one captions are cached under).
    pub model: String,
    /// Whether the caption came from the cache rather than the model.
    pub cached: bool,
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum CaptionError {
    #[error(transparent)]
    Chat(#[from] ChatError),
    #[error(transparent)]
    Image(#[from] ImageError),
}

impl CaptionError {
    pub fn class(&self) -> ErrorClass {
        match self {
            CaptionError::Chat(e) => e.class(),
            CaptionError::Image(_) => ErrorClass::BadInput,
        }
    }

    /// Whether the VLM is down or unconfigured (503) rather than wrong.
    pub fn is_dependency_down(&self) -> bool {
        self.class() == ErrorClass::DependencyDown
    }
}

/// Captions frames with one VLM endpoint and one prompt.
#[derive(Debug, Clone)]
pub struct VlmCaptioner {
    client: ChatClient,
    prompt: String,
    prompt_hash: String,
}

impl VlmCaptioner {
    /// A captioner with the committed prompt.
    pub fn new(client: ChatClient) -> Self {
        Self::with_prompt(client, CAPTION_PROMPT)
    }

    /// A captioner with another prompt (cache entries of other prompts stay separate).
    pub fn with_prompt(client: ChatClient, prompt: impl Into<String>) -> Self {
        let prompt = prompt.into();
        let prompt_hash = hex(&Sha256::digest(prompt.as_bytes()));
        Self {
            client,
            prompt,
            prompt_hash,
        }
    }

    pub fn client(&self) -> &ChatClient {
        &self.client
    }

    pub fn prompt(&self) -> &str {
        &self.prompt
    }

    /// Lower-case hex SHA-256 of the prompt.
    pub fn prompt_hash(&self) -> &str {
        &self.prompt_hash
    }

    /// The cache key of `image` under this model and prompt.
    pub fn key(&self, image: &ImageInput) -> CaptionKey {
        CaptionKey {
            image_sha256: image.sha256_hex(),
            model: self.client.model().to_string(),
            prompt_hash: self.prompt_hash.clone(),
        }
    }

    /// Caption one frame: one request with the prompt and the image as a data URI. Frames
    /// are never batched into one request: per-frame answers are what the cache stores, and
    /// servers differ in how many images one prompt may carry.
    pub async fn caption(&self, image: &ImageInput) -> Result<Caption, CaptionError> {
        if image.bytes.is_empty() {
            return Err(ImageError::Empty.into());
        }
        let request = ChatRequest::user(vec![
            ContentPart::text(self.prompt.clone()),
            ContentPart::image_url(image.data_uri()),
        ]);
        let response = self.client.complete(&request).await?;
        let text = response.content.trim();
        if text.is_empty() {
            let reason = response
                .finish_reason
                .map(|r| format!(" (finish_reason: {r})"))
                .unwrap_or_default();
            return Err(ChatError::Malformed {
                detail: format!("the VLM returned an empty caption{reason}"),
            }
            .into());
        }
        Ok(Caption {
            text: text.to_string(),
            model: self.client.model().to_string(),
            cached: false,
        })
    }

    /// Caption one frame, from `cache` when it holds the caption, storing a new one.
    pub async fn caption_cached(
        &self,
        image: &ImageInput,
        cache: &dyn CaptionCache,
    ) -> Result<Caption, CaptionError> {
        let key = self.key(image);
        if let Some(text) = cache.get(&key).await {
            return Ok(Caption {
                text,
                model: key.model,
                cached: true,
            });
        }
        let caption = self.caption(image).await?;
        cache.put(&key, &caption.text).await;
        Ok(caption)
    }

    /// Caption the frames of one place concurrently (at most the client's
    /// `max_concurrency` requests in flight), results in the order of `images`. A frame
    /// repeated in the batch is sent once; its copies report `cached: true`.
    pub async fn caption_many(
        &self,
        images: &[ImageInput],
        cache: &dyn CaptionCache,
    ) -> Vec<Result<Caption, CaptionError>> {
        let mut first_of: HashMap<String, usize> = HashMap::new();
        let mut source = Vec::with_capacity(images.len());
        let mut unique = Vec::new();
        for (index, image) in images.iter().enumerate() {
            let slot = *first_of.entry(image.sha256_hex()).or_insert_with(|| {
                unique.push(index);
                unique.len() - 1
            });
            source.push(slot);
        }
        let results = join_all(
            unique
                .iter()
                .map(|&index| self.caption_cached(&images[index], cache)),
        )
        .await;
        let mut handed_out = vec![false; results.len()];
        source
            .into_iter()
            .map(|slot| {
                let mut result = results[slot].clone();
                if std::mem::replace(&mut handed_out[slot], true)
                    && let Ok(caption) = &mut result
                {
                    caption.cached = true;
                }
                result
            })
            .collect()
    }
}
