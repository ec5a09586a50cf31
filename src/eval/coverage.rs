//! `t2g graph coverage` and the `coverage` block of `t2g eval --json`: how much of a
//! traversal's descriptions reaches the frame graphs and the merged place graphs (see
//! [`crate::parse::coverage`] for what is counted).

use serde::Serialize;

use crate::graph::SceneGraph;
use crate::parse::coverage::{Coverage, CoverageConfig, CoverageReport, LossKind};
use crate::place::{FrameInput, PlaceBuilder};
use crate::traversal::PlaceRecord;

/// Coverage of one traversal.
#[derive(Debug, Clone, Serialize)]
pub struct TraversalCoverage {
    /// Each description against its own frame graph (what view matching reads).
    pub frames: CoverageReport,
    /// Each place's descriptions together against its merged place graph.
    pub places: CoverageReport,
    /// Descriptions that lost words, with the words (as many as asked for).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub examples: Vec<CoverageExample>,
}

#[derive(Debug, Clone, Serialize)]
pub struct CoverageExample {
    pub place: String,
    pub frame: usize,
    pub description: String,
    pub lost: Vec<(String, LossKind)>,
    pub graph: SceneGraph,
}

/// Measures every description of `records` (frames given as graphs have no text and are
/// skipped). Uses the rule parser, whatever `parse.backend` says.
pub fn measure(
    builder: &PlaceBuilder,
    config: &CoverageConfig,
    records: &[PlaceRecord],
    examples: usize,
) -> anyhow::Result<TraversalCoverage> {
    let parser = builder.parser();
    let coverage = Coverage::new(parser, config);
    let mut frames = Vec::new();
    let mut places = Vec::new();
    let mut shown = Vec::new();
    for record in records {
        let mut texts = Vec::new();
        let mut raw = SceneGraph::default();
        for (index, frame) in record.frames.iter().enumerate() {
            let FrameInput::Description { description, .. } = frame else {
                continue;
            };
            let frame_raw = parser.parse_raw(description);
            let graph = builder.parse_description(index, description)?;
            let c = coverage.compare(description, &frame_raw, &graph);
            if shown.len() < examples && !c.lost.is_empty() {
                shown.push(CoverageExample {
                    place: record.key.clone(),
                    frame: index,
                    description: description.clone(),
                    lost: c.lost.clone(),
                    graph,
                });
            }
            frames.push(c);
            texts.push(description.as_str());
            raw.nodes.extend(frame_raw.nodes);
        }
        if texts.is_empty() {
            continue;
        }
        let place = builder.build(&record.frames)?;
        places.push(coverage.compare(&texts.join(" "), &raw, &place));
    }
    Ok(TraversalCoverage {
        frames: CoverageReport::from_descriptions(&frames),
        places: CoverageReport::from_descriptions(&places),
        examples: shown,
    })
}
