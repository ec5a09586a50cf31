//! An evaluation split: database and query places, read and turned into place graphs once.

use std::path::Path;

use crate::graph::SceneGraph;
use crate::place::{FrameInput, PlaceBuilder};
use crate::traversal::{Location, PlaceRecord, read_file};

/// One side of a split (database or queries), with its place graphs.
#[derive(Debug, Clone)]
pub struct Side {
    pub records: Vec<PlaceRecord>,
    pub graphs: Vec<SceneGraph>,
    /// Each place's frame graphs in input order (view-aligned matching).
    pub frame_graphs: Vec<Vec<SceneGraph>>,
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
        })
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
