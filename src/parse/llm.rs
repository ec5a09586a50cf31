//! Text → scene graph with a language model, as an alternative to the [`super::RuleParser`]:
//! the description and `prompts/parse.md` go to an OpenAI-compatible endpoint with the
//! committed scene-graph JSON Schema as strict structured output.
//!
//! The model's graph is untrusted input like any client graph: [`LlmParser::parse`] only
//! checks that it is a graph, and [`LlmParser::parse_validated`] runs it through
//! [`PlaceBuilder::accept_graph`] (validation, then normalisation: transient objects
//! dropped, synonyms and relations canonicalised).

use std::sync::OnceLock;

use serde_json::Value;
use thiserror::Error;

use crate::caption::error::excerpt;
use crate::caption::{ChatClient, ChatError, ChatRequest, ContentPart, ErrorClass, ResponseFormat};
use crate::graph::SceneGraph;
use crate::place::{PlaceBuilder, PlaceError};

/// The committed parse prompt (`prompts/parse.md`); `{description}` marks where the text goes.
pub const PARSE_PROMPT: &str = include_str!("../../prompts/parse.md");

/// The committed scene-graph JSON Schema (`openapi/scene-graph.schema.json`).
pub const SCENE_GRAPH_SCHEMA: &str = include_str!("../../openapi/scene-graph.schema.json");

/// `json_schema.name` of the structured-output request.
pub const SCHEMA_NAME: &str = "scene_graph";

const PLACEHOLDER: &str = "{description}";

/// How much of a bad model answer an error message quotes.
const OUTPUT_EXCERPT_CHARS: usize = 300;

#[derive(Debug, PartialEq, Error)]
pub enum LlmParseError {
    #[error(transparent)]
    Chat(#[from] ChatError),
    #[error("frame {index}: description is {actual} bytes, more than the limit of {limit}")]
    TextTooLong {
        index: usize,
        actual: usize,
        limit: usize,
    },
    #[error("LLM output is not JSON ({detail}): {output}")]
    NotJson { detail: String, output: String },
    #[error("LLM output is JSON but not a scene graph: {detail}")]
    NotAGraph { detail: String },
    #[error("LLM output is not a valid scene graph: {0}")]
    InvalidGraph(PlaceError),
}

impl LlmParseError {
    pub fn class(&self) -> ErrorClass {
        match self {
            LlmParseError::Chat(e) => e.class(),
            LlmParseError::TextTooLong { .. } => ErrorClass::BadInput,
            LlmParseError::NotJson { .. }
            | LlmParseError::NotAGraph { .. }
            | LlmParseError::InvalidGraph(_) => ErrorClass::BadModelOutput,
        }
    }

    /// Whether the LLM is down or unconfigured (503) rather than wrong.
    pub fn is_dependency_down(&self) -> bool {
        self.class() == ErrorClass::DependencyDown
    }
}

/// Parses descriptions into scene graphs with one LLM endpoint.
#[derive(Debug, Clone)]
pub struct LlmParser {
    client: ChatClient,
    prompt: String,
    schema: Value,
}

impl LlmParser {
    /// A parser with the committed prompt and schema.
    pub fn new(client: ChatClient) -> Self {
        Self::with_prompt(client, PARSE_PROMPT)
    }

    /// A parser with another prompt; the description replaces its first `{description}`, or
    /// is appended when there is none.
    pub fn with_prompt(client: ChatClient, prompt: impl Into<String>) -> Self {
        Self {
            client,
            prompt: prompt.into(),
            schema: scene_graph_schema().clone(),
        }
    }

    pub fn client(&self) -> &ChatClient {
        &self.client
    }

    /// The schema sent as structured output (see [`strict_schema`]).
    pub fn schema(&self) -> &Value {
        &self.schema
    }

    /// The prompt with `text` in place.
    pub fn render_prompt(&self, text: &str) -> String {
        let text = text.trim();
        if self.prompt.contains(PLACEHOLDER) {
            // Only the template is scanned: a description containing "{description}" stays.
            self.prompt.replacen(PLACEHOLDER, text, 1)
        } else {
            format!("{}\n\nDescription:\n{text}", self.prompt.trim_end())
        }
    }

    /// The model's graph for `text`, checked to be a graph but neither validated nor
    /// normalised: use [`Self::parse_validated`] unless you do both yourself.
    pub async fn parse(&self, text: &str) -> Result<SceneGraph, LlmParseError> {
        let request = ChatRequest::user(vec![ContentPart::text(self.render_prompt(text))])
            .with_response_format(ResponseFormat::strict_json_schema(
                SCHEMA_NAME,
                self.schema.clone(),
            ));
        let response = self.client.complete(&request).await?;
        let truncated = response.finish_reason.as_deref() == Some("length");
        graph_from_output(&response.content, truncated)
    }

    /// Parse `text` (frame `index`, for messages) and validate and normalise the graph the
    /// way every graph entering the system is, with `builder`'s limits and vocabulary.
    pub async fn parse_validated(
        &self,
        text: &str,
        builder: &PlaceBuilder,
        index: usize,
    ) -> Result<SceneGraph, LlmParseError> {
        // Checked before the call: an over-long text costs tokens and would be refused anyway.
        if text.len() > builder.max_text_bytes() {
            return Err(LlmParseError::TextTooLong {
                index,
                actual: text.len(),
                limit: builder.max_text_bytes(),
            });
        }
        let graph = self.parse(text).await?;
        builder
            .accept_graph(index, &graph)
            .map_err(LlmParseError::InvalidGraph)
    }
}

/// The committed schema adapted for strict structured output, parsed once.
pub fn scene_graph_schema() -> &'static Value {
    static SCHEMA: OnceLock<Value> = OnceLock::new();
    SCHEMA.get_or_init(|| {
        // The file is compiled in and a unit test parses it, so this cannot fail at run time.
        let committed: Value = serde_json::from_str(SCENE_GRAPH_SCHEMA)
            .expect("openapi/scene-graph.schema.json is valid JSON (checked by tests)");
        strict_schema(&committed)
    })
}

/// `schema` made acceptable to OpenAI strict mode: every object closed
/// (`additionalProperties: false`) with all its properties required, and the root's
/// `$schema`/`$id` removed (OpenAI refuses keywords outside its subset). The committed file
/// already satisfies the first rule; enforcing it here keeps a future edit from silently
/// turning strict mode off.
pub fn strict_schema(schema: &Value) -> Value {
    let mut out = schema.clone();
    if let Value::Object(root) = &mut out {
        root.remove("$schema");
        root.remove("$id");
    }
    close_objects(&mut out);
    out
}

fn close_objects(value: &mut Value) {
    let Value::Object(map) = value else {
        return;
    };
    if let Some(Value::Object(properties)) = map.get_mut("properties") {
        let names: Vec<String> = properties.keys().cloned().collect();
        for property in properties.values_mut() {
            close_objects(property);
        }
        // Keep the listed order (it is the order the model is asked to write fields in)
        // and add whatever is missing.
        let mut required: Vec<Value> = match map.get("required") {
            Some(Value::Array(listed)) => listed
                .iter()
                .filter(|r| r.as_str().is_some_and(|r| names.iter().any(|n| n == r)))
                .cloned()
                .collect(),
            _ => Vec::new(),
        };
        for name in names {
            if !required.iter().any(|r| r.as_str() == Some(name.as_str())) {
                required.push(Value::String(name));
            }
        }
        map.insert("required".into(), Value::Array(required));
        map.insert("additionalProperties".into(), Value::Bool(false));
    }
    for key in ["items", "$defs", "definitions", "anyOf"] {
        match map.get_mut(key) {
            Some(Value::Array(items)) => items.iter_mut().for_each(close_objects),
            Some(Value::Object(defs)) if key != "items" => {
                defs.values_mut().for_each(close_objects)
            }
            Some(item @ Value::Object(_)) => close_objects(item),
            _ => {}
        }
    }
}

/// The scene graph in a model answer: bare JSON, a ```json fenced block, or the outermost
/// `{…}` of an answer with prose around it.
pub fn graph_from_output(content: &str, truncated: bool) -> Result<SceneGraph, LlmParseError> {
    let payload = json_payload(content);
    let value: Value = serde_json::from_str(payload).map_err(|e| LlmParseError::NotJson {
        detail: if truncated {
            format!("{e}; the answer was cut off at max_tokens")
        } else {
            e.to_string()
        },
        output: excerpt(content, OUTPUT_EXCERPT_CHARS),
    })?;
    if !value.is_object() {
        return Err(LlmParseError::NotAGraph {
            detail: format!(
                "expected an object with \"nodes\" and \"edges\", got {}",
                kind(&value)
            ),
        });
    }
    serde_json::from_value(value).map_err(|e| LlmParseError::NotAGraph {
        detail: e.to_string(),
    })
}

fn json_payload(content: &str) -> &str {
    let text = content.trim();
    if text.starts_with('{') {
        return text;
    }
    if let Some(start) = text.find("```") {
        // Skip the fence and its language tag ("```json").
        let body = text[start + 3..].trim_start_matches(|c: char| c.is_ascii_alphanumeric());
        let end = body.find("```").unwrap_or(body.len());
        return body[..end].trim();
    }
    match (text.find('{'), text.rfind('}')) {
        (Some(open), Some(close)) if open < close => &text[open..=close],
        _ => text,
    }
}

fn kind(value: &Value) -> &'static str {
    match value {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn committed_schema_is_already_strict() {
        let committed: Value = serde_json::from_str(SCENE_GRAPH_SCHEMA).expect("schema is JSON");
        let mut expected = committed.clone();
        let root = expected.as_object_mut().expect("object");
        root.remove("$schema");
        root.remove("$id");
        let strict = scene_graph_schema();
        assert_eq!(strict, &expected, "only $schema/$id differ");
        assert!(strict.get("$schema").is_none() && strict.get("$id").is_none());
    }

    #[test]
    fn strict_schema_closes_every_object() {
        let loose = json!({
            "type": "object",
            "properties": {
                "a": {"type": "array", "items": {"type": "object", "properties": {"x": {"type": "string"}, "y": {"type": "string"}}, "required": ["x"]}},
                "b": {"anyOf": [{"type": "object", "properties": {"z": {"type": "number"}}}, {"type": "null"}]}
            }
        });
        let strict = strict_schema(&loose);
        assert_eq!(strict["additionalProperties"], false);
        assert_eq!(strict["required"], json!(["a", "b"]));
        let item = &strict["properties"]["a"]["items"];
        assert_eq!(item["required"], json!(["x", "y"]));
        assert_eq!(item["additionalProperties"], false);
        assert_eq!(
            strict["properties"]["b"]["anyOf"][0]["additionalProperties"],
            false
        );
        assert_eq!(strict_schema(&strict), strict, "idempotent");
    }

    #[test]
    fn finds_json_in_fences_and_prose() {
        let graph = r#"{"nodes":[{"id":"1","label":"tree","attributes":[]}],"edges":[]}"#;
        for answer in [
            graph.to_string(),
            format!("```json\n{graph}\n```"),
            format!("```\n{graph}\n```"),
            format!("Here is the scene graph:\n```json\n{graph}\n```\nHope this helps."),
            format!("Sure! {graph} That's it."),
            format!("```json{graph}```"),
        ] {
            let parsed =
                graph_from_output(&answer, false).unwrap_or_else(|e| panic!("{answer}: {e}"));
            assert_eq!(parsed.nodes[0].label, "tree", "{answer}");
        }
    }

    #[test]
    fn names_what_is_wrong() {
        let err = graph_from_output("I cannot do that.", false).unwrap_err();
        assert!(matches!(err, LlmParseError::NotJson { .. }), "{err}");
        assert!(err.to_string().contains("I cannot do that."), "{err}");
        let cut = graph_from_output(r#"{"nodes":[{"id":"1","#, true).unwrap_err();
        assert!(cut.to_string().contains("max_tokens"), "{cut}");
        let err = graph_from_output(r#"{"objects":[]}"#, false).unwrap_err();
        assert!(matches!(err, LlmParseError::NotAGraph { .. }), "{err}");
        assert!(err.to_string().contains("objects"), "{err}");
        let err = graph_from_output("[1, 2]", false).unwrap_err();
        assert!(err.to_string().contains("an array"), "{err}");
        assert_eq!(err.class(), ErrorClass::BadModelOutput);
    }

    #[test]
    fn prompt_substitution_is_literal() {
        let client =
            ChatClient::new(crate::caption::ModelRole::Llm, Default::default()).expect("client");
        let parser = LlmParser::new(client.clone());
        let prompt = parser.render_prompt("  A tree {description} here. ");
        assert!(
            prompt.ends_with("Description:\nA tree {description} here.\n"),
            "{prompt}"
        );
        let custom = LlmParser::with_prompt(client, "Make a graph.");
        assert_eq!(
            custom.render_prompt("a sign"),
            "Make a graph.\n\nDescription:\na sign"
        );
    }
}
