//! From what a client sends as frames (images, descriptions, graphs) to parser-ready
//! [`FrameInput`]s, captioning images through the VLM and recording provenance per frame.

use std::time::{Duration, Instant};

use futures_util::{StreamExt as _, TryStreamExt as _};
use sha2::{Digest, Sha256};

use super::Service;
use super::api::FrameIn;
use super::config::ParserBackend;
use super::error::ServiceError;
use crate::caption::{CaptionCache, CaptionKey, ImageInput};
use crate::fetch::{FetchError, FetchLimits};
use crate::graph::SceneGraph;
use crate::place::{FrameInput, PlaceError};
use crate::store::{FrameKind, NewFrame, Store};

/// A frame ready for parsing, with what it came from.
#[derive(Debug, Clone)]
pub struct ResolvedFrame {
    pub input: FrameInput,
    pub kind: FrameKind,
    pub image_sha256: Option<String>,
    pub captioner: Option<String>,
}

/// Per-stage time spent resolving frames.
#[derive(Debug, Default, Clone, Copy)]
pub struct FrameTimings {
    /// Wall time of fetching and captioning the image frames (side by side).
    pub caption: Duration,
}

/// The caption cache table of the store.
pub struct StoreCaptionCache<'a>(pub &'a Store);

#[async_trait::async_trait]
impl CaptionCache for StoreCaptionCache<'_> {
    async fn get(&self, key: &CaptionKey) -> Option<String> {
        match self.0.get_caption(key).await {
            Ok(found) => found,
            Err(e) => {
                tracing::warn!(error = %e, "caption cache read failed");
                None
            }
        }
    }

    async fn put(&self, key: &CaptionKey, caption: &str) {
        if let Err(e) = self.0.put_caption(key, caption).await {
            tracing::warn!(error = %e, "caption cache write failed");
        }
    }
}

/// What a frame merges as: its frame graph, already made, or an input still to accept.
enum Merge {
    Made(Option<String>, SceneGraph),
    Input(FrameInput),
}

fn frame_id(input: &FrameInput) -> Option<String> {
    match input {
        FrameInput::Description { id, .. } | FrameInput::Graph { id, .. } => id.clone(),
    }
}

/// The graphs of one place or query: merged, as stored per frame, and per frame in order.
pub struct BuiltGraphs {
    pub place: SceneGraph,
    pub frames: Vec<NewFrame>,
    /// The frames' own graphs in capture order (view-aligned matching).
    pub frame_graphs: Vec<SceneGraph>,
}

impl Service {
    /// Checks the frame count and each frame's shape, then captions images.
    pub async fn resolve_frames(
        &self,
        frames: &[FrameIn],
        timings: &mut FrameTimings,
    ) -> Result<Vec<ResolvedFrame>, ServiceError> {
        let limits = &self.config.limits;
        if frames.is_empty() {
            return Err(ServiceError::Invalid(
                "frames: at least one frame is needed".into(),
            ));
        }
        if frames.len() > limits.max_frames {
            return Err(ServiceError::TooLarge(format!(
                "frames: {} frames, more than limits.max_frames = {}",
                frames.len(),
                limits.max_frames
            )));
        }
        // Descriptions and graphs are ready at once; images are fetched and captioned
        // below, side by side.
        let mut out: Vec<Option<ResolvedFrame>> = Vec::with_capacity(frames.len());
        let mut images = Vec::new();
        for (index, frame) in frames.iter().enumerate() {
            let given = [
                frame.image.is_some(),
                frame.image_url.is_some(),
                frame.description.is_some(),
                frame.graph.is_some(),
            ]
            .iter()
            .filter(|&&g| g)
            .count();
            if given != 1 {
                return Err(ServiceError::Invalid(format!(
                    "frames[{index}]: give exactly one of image, image_url, description, graph \
                     ({given} given)"
                )));
            }
            let id = frame.id.clone();
            if let Some(text) = &frame.description {
                out.push(Some(ResolvedFrame {
                    input: FrameInput::Description {
                        id,
                        description: text.clone(),
                    },
                    kind: FrameKind::Description,
                    image_sha256: None,
                    captioner: None,
                }));
            } else if let Some(value) = &frame.graph {
                let graph: SceneGraph = serde_json::from_value(value.clone())
                    .map_err(|e| ServiceError::Invalid(format!("frames[{index}].graph: {e}")))?;
                out.push(Some(ResolvedFrame {
                    input: FrameInput::Graph { id, graph },
                    kind: FrameKind::Graph,
                    image_sha256: None,
                    captioner: None,
                }));
            } else {
                if self.captioner.is_none() {
                    return Err(ServiceError::Invalid(format!(
                        "frames[{index}]: image frames need a VLM captioner, and none is \
                         configured: set vlm.base_url and vlm.model (or send descriptions or \
                         graphs)"
                    )));
                }
                images.push(index);
                out.push(None);
            }
        }
        if !images.is_empty() {
            // Up to vlm.max_concurrency at once (the VLM client holds to it as well); the
            // first failure in frame order is the answer, and the rest are dropped.
            let started = Instant::now();
            let concurrency = self.config.vlm.max_concurrency.max(1);
            let captioned: Vec<(usize, ResolvedFrame)> = futures_util::stream::iter(images)
                .map(|index| async move {
                    let frame = &frames[index];
                    let image = match (&frame.image, &frame.image_url) {
                        (Some(b64), _) => self.decode_image(index, b64)?,
                        (_, Some(url)) => self.fetch_image(index, url).await?,
                        (None, None) => {
                            return Err(ServiceError::internal("an image frame without an image"));
                        }
                    };
                    let (text, sha, model) = self.caption(index, &image).await?;
                    Ok((
                        index,
                        ResolvedFrame {
                            input: FrameInput::Description {
                                id: frame.id.clone(),
                                description: text,
                            },
                            kind: FrameKind::Image,
                            image_sha256: Some(sha),
                            captioner: Some(model),
                        },
                    ))
                })
                .buffered(concurrency)
                .try_collect()
                .await?;
            // Fetching and captioning, as the request waited for them.
            timings.caption += started.elapsed();
            for (index, frame) in captioned {
                out[index] = Some(frame);
            }
        }
        Ok(out.into_iter().flatten().collect())
    }

    fn decode_image(&self, index: usize, text: &str) -> Result<ImageInput, ServiceError> {
        let limit = self.config.limits.max_image_bytes;
        // Base64 carries 3 bytes per 4 characters: refuse before decoding.
        if text.len() / 4 * 3 > limit + 3 {
            return Err(ServiceError::TooLarge(format!(
                "frames[{index}].image: about {} bytes, more than limits.max_image_bytes = {limit}",
                text.len() / 4 * 3
            )));
        }
        let image = ImageInput::from_base64(text)
            .map_err(|e| ServiceError::Invalid(format!("frames[{index}].image: {e}")))?;
        if image.bytes.len() > limit {
            return Err(ServiceError::TooLarge(format!(
                "frames[{index}].image: {} bytes, more than limits.max_image_bytes = {limit}",
                image.bytes.len()
            )));
        }
        Ok(image)
    }

    async fn fetch_image(&self, index: usize, url: &str) -> Result<ImageInput, ServiceError> {
        let limits = &self.config.limits;
        if !limits.allow_image_urls {
            return Err(ServiceError::Invalid(format!(
                "frames[{index}].image_url: fetching images is disabled (limits.allow_image_urls)"
            )));
        }
        if url.starts_with("data:") {
            return self.decode_image(index, url);
        }
        let fetched = self
            .images
            .fetch(
                url,
                FetchLimits {
                    timeout: Duration::from_millis(limits.image_url_timeout_ms),
                    max_bytes: limits.max_image_bytes,
                },
            )
            .await;
        let field = format!("frames[{index}].image_url");
        let bytes = fetched.map_err(|e| match e {
            FetchError::Forbidden { .. } => {
                ServiceError::ImageUrlForbidden(format!("{field}: {e}"))
            }
            FetchError::BadUrl(_) => ServiceError::Invalid(format!("{field}: {e}")),
            FetchError::TooLarge(_) => ServiceError::TooLarge(format!("{field}: {e}")),
            FetchError::Resolve { .. }
            | FetchError::Status(_)
            | FetchError::TooManyRedirects
            | FetchError::Timeout(_)
            | FetchError::Transport(_) => ServiceError::BadGateway(format!("{field}: {e}")),
        })?;
        ImageInput::from_bytes(bytes).map_err(|e| ServiceError::Invalid(format!("{field}: {e}")))
    }

    async fn caption(
        &self,
        index: usize,
        image: &ImageInput,
    ) -> Result<(String, String, String), ServiceError> {
        let sha: String = Sha256::digest(&image.bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        let Some(captioner) = &self.captioner else {
            return Err(ServiceError::Invalid(format!(
                "frames[{index}]: image frames need a VLM captioner, and none is configured: set \
                 vlm.base_url and vlm.model (or send descriptions or graphs)"
            )));
        };
        let caption = captioner
            .caption_cached(image, &StoreCaptionCache(&self.store))
            .await
            .map_err(|e| {
                if e.is_dependency_down() {
                    ServiceError::Unavailable(format!("frames[{index}]: VLM captioner: {e}"))
                } else {
                    ServiceError::BadGateway(format!("frames[{index}]: VLM captioner: {e}"))
                }
            })?;
        Ok((caption.text, sha, caption.model))
    }

    /// The graph of each frame and of the merged place, parsing descriptions with the
    /// configured parser. Returns the frames' provenance for the store.
    pub async fn build_graphs(
        &self,
        frames: &[ResolvedFrame],
    ) -> Result<BuiltGraphs, ServiceError> {
        self.build_graphs_with(frames, true).await
    }

    /// As [`Self::build_graphs`] for a query, which stores no frames: `frames` stays empty
    /// (serialising every frame graph to JSON only to drop it was a visible part of a
    /// query's CPU).
    pub async fn build_query_graphs(
        &self,
        frames: &[ResolvedFrame],
    ) -> Result<BuiltGraphs, ServiceError> {
        self.build_graphs_with(frames, false).await
    }

    async fn build_graphs_with(
        &self,
        frames: &[ResolvedFrame],
        keep_frames: bool,
    ) -> Result<BuiltGraphs, ServiceError> {
        let mut inputs = Vec::with_capacity(frames.len());
        let mut stored = Vec::with_capacity(frames.len());
        let mut frame_graphs = Vec::with_capacity(frames.len());
        for (index, f) in frames.iter().enumerate() {
            // Rule-parsed and client frames merge from their original input, exactly as
            // `t2g eval` builds places; LLM graphs merge as the graphs the LLM gave. The frame
            // graph of the original input is the one just made: it merges as it is, not
            // parsed a second time.
            let (graph, parser, merge_input) =
                match (&f.input, self.config.parse.backend, &self.llm_parser) {
                    (
                        FrameInput::Description { description, id },
                        ParserBackend::Llm,
                        Some(llm),
                    ) => match llm.parse_validated(description, &self.builder, index).await {
                        Ok(g) => {
                            let input = FrameInput::Graph {
                                id: id.clone(),
                                graph: g.clone(),
                            };
                            (
                                g,
                                format!("llm:{}", llm.client().model()),
                                Merge::Input(input),
                            )
                        }
                        Err(e) => {
                            tracing::warn!(error = %e, "LLM parser failed; using the rule parser");
                            let g = self.builder.frame_graph(index, &f.input)?;
                            let merge = Merge::Made(frame_id(&f.input), g.clone());
                            (g, "rules".to_owned(), merge)
                        }
                    },
                    (FrameInput::Description { .. }, _, _) => {
                        let g = self.builder.frame_graph(index, &f.input)?;
                        let merge = Merge::Made(frame_id(&f.input), g.clone());
                        (g, "rules".to_owned(), merge)
                    }
                    (FrameInput::Graph { .. }, _, _) => {
                        let g = self.builder.frame_graph(index, &f.input)?;
                        let merge = Merge::Made(frame_id(&f.input), g.clone());
                        (g, "client".to_owned(), merge)
                    }
                };
            if keep_frames {
                stored.push(NewFrame {
                    kind: f.kind,
                    image_sha256: f.image_sha256.clone(),
                    description: match &f.input {
                        FrameInput::Description { description, .. } => Some(description.clone()),
                        FrameInput::Graph { .. } => None,
                    },
                    graph: serde_json::to_value(&graph).map_err(ServiceError::internal)?,
                    captioner: f.captioner.clone(),
                    parser,
                });
            }
            frame_graphs.push(graph);
            inputs.push(merge_input);
        }
        // LLM graphs are accepted (validated, normalised) here, after every frame was parsed,
        // as `build` did.
        let merge = inputs
            .into_iter()
            .enumerate()
            .map(|(index, m)| match m {
                Merge::Made(id, graph) => Ok((id, graph)),
                Merge::Input(input) => {
                    Ok((frame_id(&input), self.builder.frame_graph(index, &input)?))
                }
            })
            .collect::<Result<Vec<_>, PlaceError>>()?;
        let (place, _) = self.builder.merge(merge)?;
        if place.nodes.is_empty() {
            return Err(ServiceError::Invalid(
                "no static object was recognised in the frames (vehicles, people and weather \
                 are ignored)"
                    .into(),
            ));
        }
        Ok(BuiltGraphs {
            place,
            frames: stored,
            frame_graphs,
        })
    }
}
