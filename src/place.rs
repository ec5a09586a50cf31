//! From what a client sends for one place (frame descriptions or frame graphs) to the
//! canonical merged place graph: parse → validate → normalise → merge.

use serde::{Deserialize, Serialize};
use serde_json::Value;
use thiserror::Error;

use std::path::PathBuf;

use crate::graph::merge::{Frame, MergeOptions, merge_frames};
use crate::graph::{
    GraphError, GraphLimits, NormalizeOptions, SceneGraph, Vocabulary, normalize, validate,
};
use crate::parse::RuleParser;

/// `[graph]`: how descriptions become graphs and frames merge into places.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GraphConfig {
    /// A vocabulary file replacing the built-in `config/vocabulary.toml`; unset = built-in.
    pub vocabulary: Option<PathBuf>,
    /// Drop vehicles, people, animals, weather and light from every graph.
    pub drop_transient: bool,
    /// TF-IDF cosine of attribute texts at or above which same-label nodes merge.
    pub merge_threshold: f64,
    /// Longest description accepted, in bytes.
    pub max_text_bytes: usize,
    pub limits: GraphLimits,
    /// Word lists of `t2g graph coverage` (what counts as a static content word).
    pub coverage: crate::parse::coverage::CoverageConfig,
}

impl Default for GraphConfig {
    fn default() -> Self {
        Self {
            vocabulary: None,
            drop_transient: true,
            merge_threshold: 0.7,
            max_text_bytes: 8 * 1024,
            limits: GraphLimits::default(),
            coverage: Default::default(),
        }
    }
}

impl GraphConfig {
    pub fn vocabulary(&self) -> Result<Vocabulary, GraphError> {
        match &self.vocabulary {
            Some(path) => Vocabulary::from_path(path),
            None => Ok(Vocabulary::builtin().clone()),
        }
    }

    pub fn normalize_options(&self) -> NormalizeOptions {
        NormalizeOptions {
            drop_transient: self.drop_transient,
        }
    }

    pub fn merge_options(&self) -> MergeOptions {
        MergeOptions {
            threshold: self.merge_threshold,
        }
    }
}

/// One frame as a client sends it: a description to parse, or a graph already built.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum FrameInput {
    Description {
        #[serde(default, skip_serializing_if = "Option::is_none")]
        id: Option<String>,
        description: String,
    },
    Graph {
        #[serde(default, skip_serializing_if = "Option::is_none")]
        id: Option<String>,
        graph: SceneGraph,
    },
}

#[derive(Debug, Error, PartialEq)]
pub enum PlaceError {
    #[error("frame {index}: {source}")]
    InvalidGraph { index: usize, source: GraphError },
    #[error("frame {index}: description is {actual} bytes, more than the limit of {limit}")]
    TextTooLong {
        index: usize,
        actual: usize,
        limit: usize,
    },
    #[error("frame {index}: {detail}")]
    MalformedFrame { index: usize, detail: String },
    #[error("a place needs at least one frame")]
    NoFrames,
    #[error("merged place graph: {0}")]
    InvalidPlace(GraphError),
}

/// Turns frames into place graphs with one vocabulary, parser and set of limits.
#[derive(Debug, Clone)]
pub struct PlaceBuilder {
    vocabulary: Vocabulary,
    parser: RuleParser,
    normalize: NormalizeOptions,
    merge: MergeOptions,
    limits: GraphLimits,
    max_text_bytes: usize,
}

impl PlaceBuilder {
    /// The builder of `[graph]` (all it needs of the configuration).
    pub fn from_config(config: &GraphConfig) -> Result<Self, GraphError> {
        let vocabulary = config.vocabulary()?;
        Ok(Self {
            parser: RuleParser::new(vocabulary.clone()),
            vocabulary,
            normalize: config.normalize_options(),
            merge: config.merge_options(),
            limits: config.limits,
            max_text_bytes: config.max_text_bytes,
        })
    }

    pub fn parser(&self) -> &RuleParser {
        &self.parser
    }

    /// Longest description accepted, in bytes (`graph.max_text_bytes`).
    pub fn max_text_bytes(&self) -> usize {
        self.max_text_bytes
    }

    /// Parse a description (frame `index` for error messages) into a normalised graph.
    pub fn parse_description(&self, index: usize, text: &str) -> Result<SceneGraph, PlaceError> {
        if text.len() > self.max_text_bytes {
            return Err(PlaceError::TextTooLong {
                index,
                actual: text.len(),
                limit: self.max_text_bytes,
            });
        }
        Ok(self.parser.parse_with(text, self.normalize))
    }

    /// Validate then normalise a client-supplied graph; the normalised graph is within the
    /// limits too (lower-casing can lengthen text: "İ" becomes "i̇", two chars).
    pub fn accept_graph(&self, index: usize, graph: &SceneGraph) -> Result<SceneGraph, PlaceError> {
        let invalid = |source| PlaceError::InvalidGraph { index, source };
        validate(graph, &self.limits).map_err(invalid)?;
        let normalised = normalize(graph, &self.vocabulary, self.normalize);
        validate(&normalised, &self.limits).map_err(invalid)?;
        Ok(normalised)
    }

    /// The normalised graph of one frame.
    pub fn frame_graph(&self, index: usize, frame: &FrameInput) -> Result<SceneGraph, PlaceError> {
        match frame {
            FrameInput::Description { description, .. } => {
                self.parse_description(index, description)
            }
            FrameInput::Graph { graph, .. } => self.accept_graph(index, graph),
        }
    }

    /// Merge the frames of one place into its canonical place graph.
    pub fn build(&self, frames: &[FrameInput]) -> Result<SceneGraph, PlaceError> {
        self.build_with_frames(frames).map(|(place, _)| place)
    }

    /// [`build`](Self::build), also returning each frame's own graph in input order.
    pub fn build_with_frames(
        &self,
        frames: &[FrameInput],
    ) -> Result<(SceneGraph, Vec<SceneGraph>), PlaceError> {
        let mut built = Vec::with_capacity(frames.len());
        for (index, input) in frames.iter().enumerate() {
            let graph = self.frame_graph(index, input)?;
            let id = match input {
                FrameInput::Description { id, .. } | FrameInput::Graph { id, .. } => id.clone(),
            };
            built.push((id, graph));
        }
        self.merge(built)
    }

    /// [`build_with_frames`](Self::build_with_frames) from frame graphs already made by
    /// [`frame_graph`](Self::frame_graph), with each frame's id: for callers that needed the
    /// frame graphs anyway (parsing a description again only to merge it cost as much as the
    /// first parse).
    pub fn merge(
        &self,
        frames: Vec<(Option<String>, SceneGraph)>,
    ) -> Result<(SceneGraph, Vec<SceneGraph>), PlaceError> {
        if frames.is_empty() {
            return Err(PlaceError::NoFrames);
        }
        let built: Vec<Frame> = frames
            .into_iter()
            .map(|(id, graph)| match id {
                Some(id) => Frame::with_id(id, graph),
                None => Frame::new(graph),
            })
            .collect();
        let place = merge_frames(&built, &self.merge);
        let place_limits = GraphLimits {
            max_attributes: usize::MAX,
            ..self.limits
        };
        validate(&place, &place_limits).map_err(PlaceError::InvalidPlace)?;
        Ok((place, built.into_iter().map(|f| f.graph).collect()))
    }
}

/// Read frames from JSON in any of the shapes clients use: an array of graphs, an array of
/// frames, or an object with a `frames` array (a traversal line: extra fields are ignored).
pub fn frames_from_json(value: Value) -> Result<Vec<FrameInput>, PlaceError> {
    let items = match value {
        Value::Array(items) => items,
        Value::Object(mut map) => match map.remove("frames") {
            Some(Value::Array(items)) => items,
            Some(_) => {
                return Err(PlaceError::MalformedFrame {
                    index: 0,
                    detail: "\"frames\" must be an array".into(),
                });
            }
            None => {
                return Err(PlaceError::MalformedFrame {
                    index: 0,
                    detail: "expected an array of frames or an object with a \"frames\" array"
                        .into(),
                });
            }
        },
        _ => {
            return Err(PlaceError::MalformedFrame {
                index: 0,
                detail: "expected an array of frames or an object with a \"frames\" array".into(),
            });
        }
    };
    items
        .into_iter()
        .enumerate()
        .map(|(index, item)| frame_from_json(index, item))
        .collect()
}

fn frame_from_json(index: usize, item: Value) -> Result<FrameInput, PlaceError> {
    let malformed = |detail: String| PlaceError::MalformedFrame { index, detail };
    let Value::Object(mut map) = item else {
        return Err(malformed("a frame must be a JSON object".into()));
    };
    let id = match map.remove("id") {
        None | Some(Value::Null) => None,
        Some(Value::String(s)) => Some(s),
        Some(Value::Number(n)) => Some(n.to_string()),
        Some(_) => return Err(malformed("\"id\" must be a string or a number".into())),
    };
    if let Some(description) = map.remove("description") {
        let Value::String(description) = description else {
            return Err(malformed("\"description\" must be a string".into()));
        };
        return Ok(FrameInput::Description { id, description });
    }
    let graph_value = match map.remove("graph") {
        Some(g) => g,
        // A bare scene graph: the object itself.
        None if map.contains_key("nodes") => Value::Object(map),
        None => {
            return Err(malformed(
                "expected a \"description\" string, a \"graph\" object or a bare scene graph"
                    .into(),
            ));
        }
    };
    let graph: SceneGraph = serde_json::from_value(graph_value)
        .map_err(|e| malformed(format!("invalid scene graph: {e}")))?;
    Ok(FrameInput::Graph { id, graph })
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn reads_every_frame_shape() {
        let frames = frames_from_json(json!({
            "place": "p1",
            "frames": [
                {"description": "A tree."},
                {"id": 7, "graph": {"nodes": [{"id": "1", "label": "tree"}]}},
                {"nodes": [{"id": "1", "label": "sign"}], "edges": []}
            ]
        }))
        .expect("frames parse");
        assert!(
            matches!(&frames[0], FrameInput::Description { description, id: None } if description == "A tree.")
        );
        assert!(matches!(&frames[1], FrameInput::Graph { id: Some(id), .. } if id == "7"));
        assert!(
            matches!(&frames[2], FrameInput::Graph { graph, .. } if graph.nodes[0].label == "sign")
        );
    }

    #[test]
    fn names_the_malformed_frame() {
        let err = frames_from_json(json!([{"description": "ok"}, {"description": 3}])).unwrap_err();
        assert_eq!(err.to_string(), "frame 1: \"description\" must be a string");
        let err = frames_from_json(json!({"frames": [{"graph": {"nodes": "x"}}]})).unwrap_err();
        assert!(err.to_string().starts_with("frame 0: invalid scene graph"));
        assert!(frames_from_json(json!("text")).is_err());
    }

    #[test]
    fn refuses_invalid_graphs_and_long_text() {
        let builder = PlaceBuilder::from_config(&GraphConfig::default()).expect("builder");
        let bad = frames_from_json(json!([
            {"graph": {"nodes": [{"id": "1", "label": "tree"}], "edges": [{"source": "1", "target": "2", "relation": "near"}]}}
        ]))
        .expect("shape ok");
        let err = builder.build(&bad).unwrap_err();
        assert!(matches!(err, PlaceError::InvalidGraph { index: 0, .. }));
        let long = vec![FrameInput::Description {
            id: None,
            description: "a".repeat(9000),
        }];
        assert!(matches!(
            builder.build(&long),
            Err(PlaceError::TextTooLong { limit: 8192, .. })
        ));
        assert_eq!(builder.build(&[]), Err(PlaceError::NoFrames));
    }

    /// Found by `tests/fuzz_graph_json.rs`: a 64-char label "İİ…" is valid, but lower-cases
    /// to 128 chars; the frame used to be accepted and the merge then failed as
    /// `InvalidPlace`. The frame is now refused, naming it.
    #[test]
    fn refuses_a_graph_whose_normalised_form_is_over_the_limits() {
        let builder = PlaceBuilder::from_config(&GraphConfig::default()).expect("builder");
        let label = "İ".repeat(64);
        let graph = SceneGraph::from_parts(&[("1", &label, &[])], &[]);
        assert_eq!(validate(&graph, &GraphLimits::default()), Ok(()));
        let err = builder.accept_graph(0, &graph).unwrap_err();
        assert!(matches!(
            err,
            PlaceError::InvalidGraph {
                index: 0,
                source: GraphError::TooLong {
                    field: "label",
                    actual: 128,
                    ..
                }
            }
        ));
        let frames = [FrameInput::Graph { id: None, graph }];
        assert!(matches!(
            builder.build(&frames),
            Err(PlaceError::InvalidGraph { index: 0, .. })
        ));
    }
}
