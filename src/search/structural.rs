//! Inverted index over shortest-path feature keys: fast mode builds its groups' term maxima
//! from these postings (see [`super::groups`]).
//!
//! The normalised SP kernel is the dot product of two unit sparse vectors (REFERENCE.md §1).
//! Weights are kept as `f32` to halve the memory; a kernel accumulated from them is within
//! [`SLACK`] of the exact `f64` one, and fast mode adds that much to its bounds so that it
//! never skips a place it should have scored.

use std::collections::HashMap;

use crate::kernel::SpFeatureMap;

/// Most the `f32` accumulation can fall below the exact kernel (a few hundred products of
/// unit-vector weights, each rounded once, sum to far less).
pub const SLACK: f64 = 1e-5;

#[derive(Debug, Clone, Default)]
pub struct StructuralIndex {
    terms: HashMap<u64, u32>,
    /// Per key: `(slot, weight)` in slot order. Tombstoned slots stay until compaction (the
    /// maxima they enter remain upper bounds).
    postings: Vec<Vec<(u32, f32)>>,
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
        let accumulate = |ix: &StructuralIndex, slots: usize| {
            let mut all = vec![0.0f32; slots];
            for (qw, id) in ix.query_ids(&q) {
                for &(slot, w) in &ix.postings()[id] {
                    all[slot as usize] += qw as f32 * w;
                }
            }
            all
        };
        let all = accumulate(&ix, 3);
        for (slot, m) in maps.iter().enumerate() {
            let exact = q.dot(m);
            assert!((f64::from(all[slot]) - exact).abs() < SLACK, "{slot}");
        }
        assert!(all[0] > 0.0, "shares the tree–house–road chain");
        assert_eq!(all[1], 0.0, "a sign–bench pair is not in the query");
        let compact = ix.compacted(&[2], &maps);
        let all = accumulate(&compact, 1);
        assert!((f64::from(all[0]) - q.dot(&maps[2])).abs() < SLACK);
    }
}
