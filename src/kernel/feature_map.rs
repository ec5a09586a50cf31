//! The sparse shortest-path feature map of one graph.

use std::collections::HashMap;

use super::key::{labelled_key, unlabelled_key};
use super::{KernelGraph, paths};
use crate::graph::SceneGraph;

/// Sparse shortest-path feature map: entries sorted by key, with raw counts and
/// L2-normalised `f64` weights.
///
/// Weights are stored as `f64` (16 bytes per entry) so that [`SpFeatureMap::dot`] matches the
/// exact cosine to ~1e-15; a realistic 16-node scene graph has at most 240 entries, so the
/// memory cost is small. Raw counts are kept for the unnormalised kernel, which is exact
/// integer arithmetic.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SpFeatureMap {
    /// `(key, count / ‖counts‖₂)`, sorted by key, keys unique.
    entries: Vec<(u64, f64)>,
    /// Raw counts, parallel to `entries`.
    counts: Vec<u32>,
    /// `Σ count²` = the unnormalised self-kernel k(G, G).
    squared_norm: u64,
    labelled: bool,
}

impl SpFeatureMap {
    /// The feature map of `g`: labelled features `(label(u), label(v), d)` or unlabelled `d`.
    pub fn from_graph(g: &KernelGraph, labelled: bool) -> Self {
        let mut counts: Vec<(u64, u32)> = Vec::new();
        if labelled {
            // Intern labels so that each distinct (label_u, label_v, d) is hashed once:
            // collect (label id u, label id v, d) for every pair, sort, run-length count,
            // then hash each run's labels.
            let mut ids: HashMap<&str, u32> = HashMap::with_capacity(g.len());
            let mut names: Vec<&str> = Vec::with_capacity(g.len());
            let label_ids: Vec<u32> = g
                .labels()
                .iter()
                .map(|l| {
                    *ids.entry(l.as_str()).or_insert_with(|| {
                        names.push(l.as_str());
                        (names.len() - 1) as u32
                    })
                })
                .collect();
            let mut triples: Vec<(u32, u32, u32)> = Vec::new();
            paths::for_each_pair(g, |u, v, d| triples.push((label_ids[u], label_ids[v], d)));
            triples.sort_unstable();
            for chunk in triples.chunk_by(|x, y| x == y) {
                let (lu, lv, d) = chunk[0];
                let key = labelled_key(names[lu as usize], names[lv as usize], d);
                counts.push((key, chunk.len() as u32));
            }
        } else {
            let mut by_distance: Vec<u32> = Vec::new();
            paths::for_each_pair(g, |_, _, d| {
                let d = d as usize;
                if by_distance.len() <= d {
                    by_distance.resize(d + 1, 0);
                }
                by_distance[d] += 1;
            });
            counts.extend(
                by_distance
                    .iter()
                    .enumerate()
                    .filter(|&(_, &c)| c > 0)
                    .map(|(d, &c)| (unlabelled_key(d as u32), c)),
            );
        }
        Self::from_counts(counts, labelled)
    }

    /// The feature map of the undirected view of a scene graph
    /// ([`KernelGraph::from_scene_graph`]).
    pub fn from_scene_graph(g: &SceneGraph, labelled: bool) -> Self {
        Self::from_graph(&KernelGraph::from_scene_graph(g), labelled)
    }

    /// Builds a map from `(key, count)` pairs (e.g. loaded from storage). Zero counts are
    /// dropped; repeated keys are summed.
    pub fn from_counts(counts: impl IntoIterator<Item = (u64, u32)>, labelled: bool) -> Self {
        let mut raw: Vec<(u64, u32)> = counts.into_iter().filter(|&(_, c)| c > 0).collect();
        raw.sort_unstable_by_key(|&(k, _)| k);
        raw.dedup_by(|next, kept| {
            if next.0 == kept.0 {
                kept.1 += next.1;
                true
            } else {
                false
            }
        });
        let squared_norm: u64 = raw.iter().map(|&(_, c)| u64::from(c) * u64::from(c)).sum();
        let norm = (squared_norm as f64).sqrt();
        let entries = raw.iter().map(|&(k, c)| (k, f64::from(c) / norm)).collect();
        let counts = raw.into_iter().map(|(_, c)| c).collect();
        Self {
            entries,
            counts,
            squared_norm,
            labelled,
        }
    }

    /// Normalised kernel: the cosine of the two count vectors, in `[0, 1]`; 0 if either
    /// map is empty.
    pub fn dot(&self, other: &Self) -> f64 {
        self.debug_check_kind(other);
        sparse_dot(&self.entries, &other.entries).min(1.0)
    }

    /// Unnormalised kernel `⟨φ(G), φ(H)⟩` (exact: integer arithmetic, returned as f64).
    pub fn raw_dot(&self, other: &Self) -> f64 {
        self.debug_check_kind(other);
        let mut sum: u64 = 0;
        merge_indices(&self.entries, &other.entries, |i, j| {
            sum += u64::from(self.counts[i]) * u64::from(other.counts[j]);
        });
        sum as f64
    }

    /// `(key, normalised weight)` pairs sorted by key: a unit sparse vector for an
    /// inverted index.
    pub fn entries(&self) -> &[(u64, f64)] {
        &self.entries
    }

    /// `(key, raw count)` pairs sorted by key (what to persist).
    pub fn counts(&self) -> impl ExactSizeIterator<Item = (u64, u32)> + '_ {
        self.entries
            .iter()
            .zip(&self.counts)
            .map(|(&(k, _), &c)| (k, c))
    }

    /// `Σ count²`, the unnormalised self-kernel.
    pub fn squared_norm(&self) -> u64 {
        self.squared_norm
    }

    /// Whether the map holds labelled features.
    pub fn is_labelled(&self) -> bool {
        self.labelled
    }

    /// Labelled and unlabelled maps have disjoint keys; comparing them is a bug (an empty
    /// map, e.g. `Default`, is compatible with both).
    fn debug_check_kind(&self, other: &Self) {
        debug_assert!(
            self.labelled == other.labelled || self.is_empty() || other.is_empty(),
            "mixing labelled and unlabelled feature maps"
        );
    }

    /// Number of distinct features.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// True when the graph has no ordered pair at finite distance.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }
}

/// Sparse dot product of two key-sorted vectors by sorted merge.
///
/// Branch-free inner loop: keys are hashes, so "which side advances" is unpredictable and
/// a branchy merge pays a misprediction per step. Both products are always computed and
/// masked; the indices advance by comparison results.
#[inline]
pub(crate) fn sparse_dot(a: &[(u64, f64)], b: &[(u64, f64)]) -> f64 {
    let (mut i, mut j) = (0, 0);
    let mut sum = 0.0;
    while i < a.len() && j < b.len() {
        let (ka, wa) = a[i];
        let (kb, wb) = b[j];
        sum += if ka == kb { wa * wb } else { 0.0 };
        i += usize::from(ka <= kb);
        j += usize::from(kb <= ka);
    }
    sum
}

/// Sorted-merge yielding the index pair `(i, j)` of each shared key.
fn merge_indices(a: &[(u64, f64)], b: &[(u64, f64)], mut f: impl FnMut(usize, usize)) {
    let (mut i, mut j) = (0, 0);
    while i < a.len() && j < b.len() {
        let (ka, kb) = (a[i].0, b[j].0);
        if ka == kb {
            f(i, j);
            i += 1;
            j += 1;
        } else if ka < kb {
            i += 1;
        } else {
            j += 1;
        }
    }
}
