//! Inverted index over shortest-path feature keys: every place's structural score for a query
//! at once, as an upper bound for fast mode.
//!
//! The normalised SP kernel is the dot product of two unit sparse vectors (REFERENCE.md §1),
//! so accumulating the query's weights over the postings of its keys gives each place's kernel
//! without touching places that share no feature. Weights are kept as `f32` to halve the
//! memory; the accumulated value is then within [`SLACK`] of the exact `f64` kernel, and fast
//! mode adds that much to its bounds so that it never prunes a place it should have scored.

use std::collections::HashMap;

use crate::kernel::SpFeatureMap;

/// Most the `f32` accumulation can fall below the exact kernel (a few hundred products of
/// unit-vector weights, each rounded once, sum to far less).
pub const SLACK: f64 = 1e-5;

#[derive(Debug, Clone, Default)]
pub struct StructuralIndex {
    terms: HashMap<u64, u32>,
    /// Per key: `(slot, weight)` in slot order. Tombstoned slots stay until compaction; the
    /// engine never reads their bounds.
    postings: Vec<Vec<(u32, f32)>>,
    slots: usize,
}

impl StructuralIndex {
    /// Adds the feature map of `slot` (slots are appended in order by the engine).
    pub fn insert(&mut self, slot: usize, map: &SpFeatureMap) {
        for &(key, w) in map.entries() {
            let next = self.terms.len() as u32;
            let id = *self.terms.entry(key).or_insert(next);
            if id as usize == self.postings.len() {
                self.postings.push(Vec::new());
            }
            self.postings[id as usize].push((slot as u32, w as f32));
        }
        self.slots = self.slots.max(slot + 1);
    }

    /// The kernel of `query` with every slot (`slots` long, 0 where nothing is shared), each
    /// within [`SLACK`] of [`SpFeatureMap::dot`].
    pub fn score_all(&self, query: &SpFeatureMap, slots: usize, out: &mut Vec<f32>) {
        out.clear();
        out.resize(slots.max(self.slots), 0.0);
        for &(key, qw) in query.entries() {
            let Some(&id) = self.terms.get(&key) else {
                continue;
            };
            let qw = qw as f32;
            for &(slot, w) in &self.postings[id as usize] {
                out[slot as usize] += qw * w;
            }
        }
    }

    /// Per query key present in the index: the query weight and the key's id.
    pub fn query_ids<'a>(
        &'a self,
        query: &'a SpFeatureMap,
    ) -> impl Iterator<Item = (f64, usize)> + 'a {
        query
            .entries()
            .iter()
            .filter_map(|&(key, qw)| Some((qw, *self.terms.get(&key)? as usize)))
    }

    /// Per key id: `(slot, weight)` in slot order.
    pub fn postings(&self) -> &[Vec<(u32, f32)>] {
        &self.postings
    }

    /// A copy holding only the slots of `keep`, renumbered in that order.
    pub fn compacted(&self, keep: &[usize], maps: &[SpFeatureMap]) -> Self {
        let mut out = Self::default();
        for (new_slot, &old) in keep.iter().enumerate() {
            if let Some(m) = maps.get(old) {
                out.insert(new_slot, m);
            }
        }
        out.slots = keep.len();
        out
    }

    pub fn bytes(&self) -> usize {
        let postings: usize = self.postings.iter().map(|p| p.capacity() * 8 + 24).sum();
        postings + self.terms.len() * 20
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::{Edge, Node, SceneGraph};

    fn graph(labels: &[&str]) -> SceneGraph {
        SceneGraph {
            nodes: labels
                .iter()
                .enumerate()
                .map(|(i, l)| Node::new(i.to_string(), *l, vec![]))
                .collect(),
            edges: (1..labels.len())
                .map(|i| Edge {
                    source: (i - 1).to_string(),
                    target: i.to_string(),
                    relation: "near".into(),
                    frames: vec![],
                })
                .collect(),
        }
    }

    #[test]
    fn accumulated_kernel_matches_the_exact_one() {
        let places = [
            graph(&["tree", "house", "road"]),
            graph(&["sign", "bench"]),
            graph(&["tree", "house", "sign", "road"]),
        ];
        let maps: Vec<SpFeatureMap> = places
            .iter()
            .map(|g| SpFeatureMap::from_scene_graph(g, true))
            .collect();
        let mut ix = StructuralIndex::default();
        for (slot, m) in maps.iter().enumerate() {
            ix.insert(slot, m);
        }
        let q = SpFeatureMap::from_scene_graph(&graph(&["tree", "house", "road", "sign"]), true);
        let mut all = Vec::new();
        ix.score_all(&q, 3, &mut all);
        for (slot, m) in maps.iter().enumerate() {
            let exact = q.dot(m);
            assert!((f64::from(all[slot]) - exact).abs() < SLACK, "{slot}");
        }
        assert!(all[0] > 0.0, "shares the tree–house–road chain");
        assert_eq!(all[1], 0.0, "a sign–bench pair is not in the query");
        let compact = ix.compacted(&[2], &maps);
        compact.score_all(&q, 1, &mut all);
        assert!((f64::from(all[0]) - q.dot(&maps[2])).abs() < SLACK);
    }
}
