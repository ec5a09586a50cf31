//! An evaluation split: database and query places, read and turned into place graphs once.

use std::path::Path;

use crate::geo::Location;
use crate::graph::SceneGraph;
use crate::place::{FrameInput, PlaceBuilder};
use crate::traversal::{PlaceRecord, read_file};

/// One side of a split (database or queries), with its place graphs.
#[derive(Debug, Clone)]
pub struct Side {
    pub records: Vec<PlaceRecord>,
    pub graphs: Vec<SceneGraph>,
    /// Each place's frame graphs in input order (view-aligned matching).
    pub frame_graphs: Vec<Vec<SceneGraph>>,
    /// The frames are camera frames from the first position of the capture order on, so
    /// that frame `i` compares with the places' view `i`: false for texts, and for a single
    /// frame taken from a later position.
    pub positioned: bool,
}

impl Side {
    pub fn load(path: &Path, builder: &PlaceBuilder) -> anyhow::Result<Self> {
        let records = read_file(path)?;
        Self::from_records(records, builder)
    }

    pub fn from_records(records: Vec<PlaceRecord>, builder: &PlaceBuilder) -> anyhow::Result<Self> {
        let (graphs, frame_graphs) = records
            .iter()
            .map(|r| builder.build_with_frames(&r.frames))
            .collect::<Result<Vec<_>, _>>()?
            .into_iter()
            .unzip();
        Ok(Self {
            records,
            graphs,
            frame_graphs,
            positioned: true,
        })
    }

    /// `query` as this side's queries are sent: positioned frames, or a text.
    pub fn query(&self, query: crate::search::EngineQuery) -> crate::search::EngineQuery {
        if self.positioned {
            query
        } else {
            query.as_text()
        }
    }

    fn unpositioned(mut self) -> Self {
        self.positioned = false;
        self
    }

    pub fn locations(&self) -> Vec<Location> {
        self.records.iter().map(|r| r.location).collect()
    }

    /// The raw descriptions of each place, concatenated (what the TF-IDF baseline reads).
    pub fn raw_texts(&self) -> Vec<String> {
        self.records.iter().map(raw_text).collect()
    }

    /// The same places seen through only some of their frames (partial observation).
    pub fn with_frames(&self, keep: usize, builder: &PlaceBuilder) -> anyhow::Result<Self> {
        let records = self
            .records
            .iter()
            .map(|r| PlaceRecord {
                frames: r.frames.iter().take(keep.max(1)).cloned().collect(),
                ..r.clone()
            })
            .collect();
        Self::from_records(records, builder)
    }

    /// The same places seen through one frame: frame `index` (or the last, for a place with
    /// fewer). Only the first frame keeps its position: a later one is sent as a description
    /// of unknown position.
    pub fn frame(&self, index: usize, builder: &PlaceBuilder) -> anyhow::Result<Self> {
        let records = self
            .records
            .iter()
            .map(|r| PlaceRecord {
                frames: r
                    .frames
                    .get(index.min(r.frames.len().saturating_sub(1)))
                    .cloned()
                    .into_iter()
                    .collect(),
                ..r.clone()
            })
            .collect();
        let side = Self::from_records(records, builder)?;
        Ok(if index == 0 {
            side
        } else {
            side.unpositioned()
        })
    }

    /// The same places as one text each: every frame's description joined (what an operator
    /// pastes), parsed as one description.
    pub fn joined_text(&self, builder: &PlaceBuilder) -> anyhow::Result<Self> {
        self.as_text(builder, raw_text)
    }

    /// The same places as a short sentence each, a stand-in for an operator's: the first two
    /// enumerated items of the first frame (the first frame itself if it is not a list).
    pub fn short_text(&self, builder: &PlaceBuilder) -> anyhow::Result<Self> {
        self.as_text(builder, |r| {
            let first = r.frames.iter().find_map(|f| match f {
                FrameInput::Description { description, .. } => Some(description.as_str()),
                FrameInput::Graph { .. } => None,
            });
            let Some(first) = first else {
                return String::new();
            };
            let items = enumerated_items(first);
            if items.is_empty() {
                first.to_owned()
            } else {
                items.iter().take(2).copied().collect::<Vec<_>>().join("; ")
            }
        })
    }

    fn as_text(
        &self,
        builder: &PlaceBuilder,
        text: impl Fn(&PlaceRecord) -> String,
    ) -> anyhow::Result<Self> {
        let records = self
            .records
            .iter()
            .map(|r| PlaceRecord {
                frames: vec![FrameInput::Description {
                    id: None,
                    description: truncate(&text(r), builder.max_text_bytes()),
                }],
                ..r.clone()
            })
            .collect();
        Ok(Self::from_records(records, builder)?.unpositioned())
    }

    /// The same places with their frames in reverse order.
    pub fn reversed(&self, builder: &PlaceBuilder) -> anyhow::Result<Self> {
        let records = self
            .records
            .iter()
            .map(|r| PlaceRecord {
                frames: r.frames.iter().rev().cloned().collect(),
                ..r.clone()
            })
            .collect();
        Self::from_records(records, builder)
    }
}

/// The raw descriptions of one place's frames, joined by spaces (frames given as graphs have
/// no text and are skipped).
pub fn raw_text(record: &PlaceRecord) -> String {
    record
        .frames
        .iter()
        .filter_map(|f| match f {
            FrameInput::Description { description, .. } => Some(description.as_str()),
            FrameInput::Graph { .. } => None,
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// At most `limit` bytes of `text`, cut at a character boundary.
fn truncate(text: &str, limit: usize) -> String {
    let mut end = text.len().min(limit);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    text[..end].to_owned()
}

/// The numbered items of a VLM enumeration ("1. A tree, 2) A sign ..."), in order, without
/// their markers and trailing punctuation; empty if the text has fewer than two.
pub fn enumerated_items(text: &str) -> Vec<&str> {
    static MARKER: std::sync::OnceLock<regex::Regex> = std::sync::OnceLock::new();
    let marker =
        MARKER.get_or_init(|| regex::Regex::new(r"(\d{1,2})[.)]\s*").expect("valid item regex"));
    let mut starts: Vec<(usize, usize)> = Vec::new();
    let mut expected = 1u32;
    for c in marker.captures_iter(text) {
        let (Some(whole), Some(n)) = (c.get(0), c.get(1)) else {
            continue;
        };
        // A marker starts the text or follows a space or punctuation ("features: 1."), and is
        // not a decimal ("2.5 m") or part of a longer number.
        let before = text[..n.start()].chars().next_back();
        let after = text[whole.end()..].chars().next();
        let starts_item = before.is_none_or(|c| c.is_whitespace() || ".;,:".contains(c))
            && !(whole.as_str().ends_with('.') && after.is_some_and(|c| c.is_ascii_digit()));
        if starts_item && n.as_str().parse::<u32>().ok() == Some(expected) {
            starts.push((n.start(), whole.end()));
            expected += 1;
        }
    }
    if starts.len() < 2 {
        return Vec::new();
    }
    starts
        .iter()
        .enumerate()
        .filter_map(|(k, &(_, begin))| {
            let end = starts.get(k + 1).map_or(text.len(), |&(next, _)| next);
            let item = text[begin..end.max(begin)]
                .trim()
                .trim_end_matches(['.', ',', ';'])
                .trim();
            let item = item
                .strip_suffix(" and")
                .unwrap_or(item)
                .trim_end_matches(',')
                .trim();
            (!item.is_empty()).then_some(item)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn enumerated_items_of_every_marker_style() {
        assert_eq!(
            enumerated_items(
                "From left to right, the features are: 1. A red building with a black roof, \
                 2. A utility pole, 3. A parking lot, and 4. Tall buildings."
            ),
            [
                "A red building with a black roof",
                "A utility pole",
                "A parking lot",
                "Tall buildings"
            ]
        );
        assert_eq!(
            enumerated_items("1) Tall trees, 2) A fence;3) A door.4) A roof"),
            ["Tall trees", "A fence", "A door", "A roof"]
        );
        assert_eq!(
            enumerated_items("features are: 1. A sign reading 12. 2. A tree 2.5 m tall"),
            ["A sign reading 12", "A tree 2.5 m tall"]
        );
        assert!(enumerated_items("A church next to a park.").is_empty());
        assert!(enumerated_items("1. Only one item").is_empty());
    }
}
