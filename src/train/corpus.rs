//! The graphs a training run needs, built once: every place's full graph, plus the graphs of
//! the frame subsets used as augmentation pairs.

use std::collections::{BTreeSet, HashMap};

use crate::encode::gat::pairs::PlacePair;
use crate::graph::SceneGraph;
use crate::place::{FrameInput, PlaceBuilder};
use crate::traversal::PlaceRecord;

/// Graphs keyed by (place index, frame subset).
pub struct Corpus {
    graphs: Vec<SceneGraph>,
    index: HashMap<(usize, Vec<usize>), usize>,
}

impl Corpus {
    /// Parse every frame once, then merge each subset the pairs ask for.
    pub fn build(
        places: &[PlaceRecord],
        pairs: &[PlacePair],
        builder: &PlaceBuilder,
    ) -> anyhow::Result<Self> {
        let frame_graphs: Vec<Vec<FrameInput>> = places
            .iter()
            .map(|p| {
                p.frames
                    .iter()
                    .enumerate()
                    .map(|(i, f)| {
                        Ok(FrameInput::Graph {
                            id: None,
                            graph: builder.frame_graph(i, f)?,
                        })
                    })
                    .collect::<Result<Vec<_>, crate::place::PlaceError>>()
            })
            .collect::<Result<_, _>>()?;
        let mut wanted: BTreeSet<(usize, Vec<usize>)> = BTreeSet::new();
        for p in pairs {
            wanted.insert((p.anchor, p.anchor_frames.clone()));
            wanted.insert((p.positive, p.positive_frames.clone()));
        }
        let mut graphs = Vec::with_capacity(wanted.len());
        let mut index = HashMap::with_capacity(wanted.len());
        for (place, frames) in wanted {
            let inputs: Vec<FrameInput> = frames
                .iter()
                .filter_map(|&f| frame_graphs[place].get(f).cloned())
                .collect();
            graphs.push(builder.build(&inputs)?);
            index.insert((place, frames), graphs.len() - 1);
        }
        Ok(Self { graphs, index })
    }

    pub fn graphs(&self) -> &[SceneGraph] {
        &self.graphs
    }

    /// The anchor and positive graphs of a pair.
    pub fn pair(&self, pair: &PlacePair) -> Option<(&SceneGraph, &SceneGraph)> {
        let a = self.index.get(&(pair.anchor, pair.anchor_frames.clone()))?;
        let b = self
            .index
            .get(&(pair.positive, pair.positive_frames.clone()))?;
        Some((&self.graphs[*a], &self.graphs[*b]))
    }
}

/// Every distinct phrase the GAT will ask the encoder for: node phrases and relations.
pub fn phrases<'a>(graphs: impl IntoIterator<Item = &'a SceneGraph>) -> Vec<String> {
    let mut set = BTreeSet::new();
    for g in graphs {
        for n in &g.nodes {
            set.insert(n.phrase());
        }
        for e in &g.edges {
            set.insert(e.relation.clone());
        }
    }
    set.into_iter().collect()
}
