//! The request side of the OpenAI chat-completions wire format, as far as this service
//! uses it: text and image content parts, and strict JSON-schema structured output.

use serde::Serialize;
use serde_json::Value;

/// One chat completion to run: the messages and, optionally, a structured-output schema.
/// Model, temperature and token limit come from the client's [`super::ChatConfig`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChatRequest {
    pub messages: Vec<ChatMessage>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub response_format: Option<ResponseFormat>,
}

impl ChatRequest {
    /// A request of one user message made of `parts`.
    ///
    /// Everything goes into a single user turn on purpose: several chat templates served by
    /// vLLM, llama.cpp and Ollama (Gemma, some Mistral variants) reject or drop a system
    /// role, while every vision model accepts text and images in a user turn.
    pub fn user(parts: Vec<ContentPart>) -> Self {
        Self {
            messages: vec![ChatMessage {
                role: Role::User,
                content: MessageContent::Parts(parts),
            }],
            response_format: None,
        }
    }

    pub fn with_response_format(mut self, format: ResponseFormat) -> Self {
        self.response_format = Some(format);
        self
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChatMessage {
    pub role: Role,
    pub content: MessageContent,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    System,
    User,
    Assistant,
}

/// A message's content: plain text, or a list of parts (needed for images).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum MessageContent {
    Text(String),
    Parts(Vec<ContentPart>),
}

/// `{"type":"text","text":...}` or `{"type":"image_url","image_url":{"url":...}}`.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ContentPart {
    Text { text: String },
    ImageUrl { image_url: ImageUrl },
}

impl ContentPart {
    pub fn text(text: impl Into<String>) -> Self {
        ContentPart::Text { text: text.into() }
    }

    /// An image part; `url` is usually a `data:image/...;base64,` URI.
    pub fn image_url(url: impl Into<String>) -> Self {
        ContentPart::ImageUrl {
            image_url: ImageUrl { url: url.into() },
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ImageUrl {
    pub url: String,
}

/// Structured output. Only the nested `json_schema` form exists here because it is the one
/// every server honours: llama.cpp silently ignores the flat `{"type":"json_schema",
/// "schema":...}` variant and returns free text.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ResponseFormat {
    JsonSchema { json_schema: JsonSchemaFormat },
}

impl ResponseFormat {
    /// `{"type":"json_schema","json_schema":{"name":name,"schema":schema,"strict":true}}`.
    pub fn strict_json_schema(name: impl Into<String>, schema: Value) -> Self {
        ResponseFormat::JsonSchema {
            json_schema: JsonSchemaFormat {
                name: name.into(),
                schema,
                strict: true,
            },
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JsonSchemaFormat {
    /// `^[a-zA-Z0-9_-]+$` for OpenAI.
    pub name: String,
    pub schema: Value,
    pub strict: bool,
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn serialises_the_openai_shapes() {
        let request = ChatRequest::user(vec![
            ContentPart::text("describe"),
            ContentPart::image_url("data:image/jpeg;base64,AAAA"),
        ])
        .with_response_format(ResponseFormat::strict_json_schema(
            "g",
            json!({"type": "object"}),
        ));
        assert_eq!(
            serde_json::to_value(&request).expect("serialise"),
            json!({
                "messages": [{"role": "user", "content": [
                    {"type": "text", "text": "describe"},
                    {"type": "image_url", "image_url": {"url": "data:image/jpeg;base64,AAAA"}}
                ]}],
                "response_format": {"type": "json_schema", "json_schema": {
                    "name": "g", "schema": {"type": "object"}, "strict": true
                }}
            })
        );
        let plain = ChatRequest::user(vec![]);
        assert!(
            serde_json::to_value(&plain).expect("serialise")["response_format"].is_null(),
            "no response_format key without a schema"
        );
    }
}
