//! Pairwise and batch shortest-path kernels.

use super::SpFeatureMap;
use super::table::WeightTable;
use crate::graph::SceneGraph;

/// Normalised SP kernel (cosine) of two scene graphs, undirected view; 0 when either graph
/// has no pair of connected nodes.
pub fn sp_kernel(a: &SceneGraph, b: &SceneGraph, labelled: bool) -> f64 {
    SpFeatureMap::from_scene_graph(a, labelled).dot(&SpFeatureMap::from_scene_graph(b, labelled))
}

/// Unnormalised SP kernel `⟨φ(a), φ(b)⟩` of two scene graphs, undirected view.
pub fn sp_kernel_raw(a: &SceneGraph, b: &SceneGraph, labelled: bool) -> f64 {
    SpFeatureMap::from_scene_graph(a, labelled)
        .raw_dot(&SpFeatureMap::from_scene_graph(b, labelled))
}

/// Normalised kernel of one query against many precomputed candidate maps.
pub fn sp_kernel_batch(query: &SpFeatureMap, candidates: &[SpFeatureMap]) -> Vec<f64> {
    let mut out = Vec::with_capacity(candidates.len());
    sp_kernel_batch_into(query, candidates, &mut out);
    out
}

/// As [`sp_kernel_batch`], writing into `out` (cleared first) so a caller can reuse it.
///
/// The query is loaded once into a small open-addressing table (at most 1/8 full, 32 KiB
/// for a 16-node graph) and each candidate's entries are probed independently.
/// A sorted merge is latency-bound (each step's loads depend on the previous comparison);
/// independent probes pipeline. Candidate entries are visited in key order, the order the
/// merge adds products in, so results are bit-identical to [`SpFeatureMap::dot`].
pub fn sp_kernel_batch_into(query: &SpFeatureMap, candidates: &[SpFeatureMap], out: &mut Vec<f64>) {
    out.clear();
    out.reserve(candidates.len());
    if query.is_empty() {
        out.resize(candidates.len(), 0.0);
        return;
    }
    let table = WeightTable::new(query.entries());
    out.extend(candidates.iter().map(|c| {
        let mut sum = 0.0;
        for &(k, w) in c.entries() {
            sum += table.get(k) * w;
        }
        sum.min(1.0)
    }));
}

/// A query feature map prepared for scoring many candidates one at a time (the ranking
/// engine's rescoring): bit-identical to [`SpFeatureMap::dot`], as in [`sp_kernel_batch`].
#[derive(Debug, Clone)]
pub struct SpQuery {
    table: Option<WeightTable>,
}

impl SpQuery {
    pub fn new(query: &SpFeatureMap) -> Self {
        Self {
            table: (!query.is_empty()).then(|| WeightTable::new(query.entries())),
        }
    }

    /// The normalised kernel of the query and `candidate`.
    pub fn dot(&self, candidate: &SpFeatureMap) -> f64 {
        let Some(table) = &self.table else {
            return 0.0;
        };
        let mut sum = 0.0;
        for &(k, w) in candidate.entries() {
            sum += table.get(k) * w;
        }
        sum.min(1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::{Edge, Node};
    use crate::kernel::KernelGraph;

    fn labels(s: &[&str]) -> Vec<String> {
        s.iter().map(|l| l.to_string()).collect()
    }

    /// REFERENCE.md §1: G1 = path a–b–c; G2 = triangle a–b–a plus arc 2→3 (c);
    /// G3 = components a–b and b–c.
    fn reference_graphs() -> [KernelGraph; 3] {
        let g1 = KernelGraph::undirected(labels(&["a", "b", "c"]), [(0, 1), (1, 2)]);
        let triangle = [(0, 1), (1, 0), (1, 2), (2, 1), (0, 2), (2, 0)];
        let g2 = KernelGraph::directed(
            labels(&["a", "b", "a", "c"]),
            triangle.into_iter().chain([(2, 3)]),
        );
        let g3 = KernelGraph::undirected(labels(&["a", "b", "b", "c"]), [(0, 1), (2, 3)]);
        [g1, g2, g3]
    }

    fn matrix(labelled: bool, normalised: bool) -> [[f64; 3]; 3] {
        let maps = reference_graphs().map(|g| SpFeatureMap::from_graph(&g, labelled));
        let mut m = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] = if normalised {
                    maps[i].dot(&maps[j])
                } else {
                    maps[i].raw_dot(&maps[j])
                };
            }
        }
        m
    }

    fn assert_close(got: [[f64; 3]; 3], want: [[f64; 3]; 3], tol: f64) {
        for i in 0..3 {
            for j in 0..3 {
                assert!(
                    (got[i][j] - want[i][j]).abs() < tol,
                    "[{i}][{j}]: got {}, want {}",
                    got[i][j],
                    want[i][j]
                );
            }
        }
    }

    #[test]
    fn reference_labelled_unnormalised() {
        let want = [[6.0, 5.0, 4.0], [5.0, 15.0, 4.0], [4.0, 4.0, 4.0]];
        assert_eq!(matrix(true, false), want);
    }

    #[test]
    fn reference_labelled_normalised() {
        let want = [
            [1.0, 0.527046, 0.816497],
            [0.527046, 1.0, 0.516398],
            [0.816497, 0.516398, 1.0],
        ];
        // Printed to 6 decimals.
        assert_close(matrix(true, true), want, 1e-6);
        // And exactly k / sqrt(k_ii k_jj) from the integer matrix.
        let raw = matrix(true, false);
        let mut exact = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                exact[i][j] = raw[i][j] / (raw[i][i] * raw[j][j]).sqrt();
            }
        }
        assert_close(matrix(true, true), exact, 1e-12);
    }

    #[test]
    fn reference_unlabelled_unnormalised() {
        let want = [[20.0, 32.0, 16.0], [32.0, 53.0, 28.0], [16.0, 28.0, 16.0]];
        assert_eq!(matrix(false, false), want);
    }

    fn scene(nodes: &[(&str, &str)], edges: &[(&str, &str, &str)]) -> SceneGraph {
        SceneGraph {
            nodes: nodes
                .iter()
                .map(|&(id, label)| Node::new(id, label, vec![]))
                .collect(),
            edges: edges.iter().map(|&(s, t, r)| Edge::new(s, t, r)).collect(),
        }
    }

    #[test]
    fn empty_graphs_score_zero_not_nan() {
        let empty = SceneGraph::default();
        let lonely = scene(&[("1", "tree"), ("2", "sign")], &[]);
        let pair = scene(&[("1", "tree"), ("2", "sign")], &[("1", "2", "near")]);
        for labelled in [true, false] {
            assert_eq!(sp_kernel(&empty, &empty, labelled), 0.0);
            assert_eq!(sp_kernel(&empty, &pair, labelled), 0.0);
            assert_eq!(sp_kernel(&lonely, &pair, labelled), 0.0);
            assert_eq!(sp_kernel_raw(&lonely, &pair, labelled), 0.0);
            assert!(SpFeatureMap::from_scene_graph(&lonely, labelled).is_empty());
        }
    }

    #[test]
    fn isolated_nodes_contribute_nothing() {
        let pair = scene(&[("1", "tree"), ("2", "sign")], &[("1", "2", "near")]);
        let with_isolated = scene(
            &[("1", "tree"), ("2", "sign"), ("3", "car"), ("4", "tree")],
            &[("1", "2", "near")],
        );
        for labelled in [true, false] {
            let a = SpFeatureMap::from_scene_graph(&pair, labelled);
            let b = SpFeatureMap::from_scene_graph(&with_isolated, labelled);
            assert_eq!(a, b);
        }
    }

    #[test]
    fn direction_and_relation_are_ignored_for_scene_graphs() {
        let a = scene(&[("1", "tree"), ("2", "sign")], &[("1", "2", "left of")]);
        let b = scene(&[("1", "tree"), ("2", "sign")], &[("2", "1", "right of")]);
        assert_eq!(
            SpFeatureMap::from_scene_graph(&a, true),
            SpFeatureMap::from_scene_graph(&b, true)
        );
        assert!((sp_kernel(&a, &b, true) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn symmetric_and_self_similarity_one() {
        let a = scene(
            &[("1", "tree"), ("2", "sign"), ("3", "car"), ("4", "tree")],
            &[("1", "2", "near"), ("2", "3", "behind"), ("3", "4", "near")],
        );
        let b = scene(
            &[("1", "tree"), ("2", "car"), ("3", "sign")],
            &[("1", "2", "near"), ("1", "3", "left of")],
        );
        for labelled in [true, false] {
            let ab = sp_kernel(&a, &b, labelled);
            let ba = sp_kernel(&b, &a, labelled);
            assert!(ab > 0.0 && ab < 1.0, "{ab}");
            assert_eq!(ab, ba);
            assert!((sp_kernel(&a, &a, labelled) - 1.0).abs() < 1e-12);
            assert_eq!(
                sp_kernel_raw(&a, &b, labelled),
                sp_kernel_raw(&b, &a, labelled)
            );
        }
    }

    #[test]
    fn batch_matches_pairwise() {
        let graphs = reference_graphs();
        let maps: Vec<_> = graphs
            .iter()
            .map(|g| SpFeatureMap::from_graph(g, true))
            .chain([SpFeatureMap::default()])
            .collect();
        let batch = sp_kernel_batch(&maps[0], &maps);
        let pairwise: Vec<f64> = maps.iter().map(|m| maps[0].dot(m)).collect();
        assert_eq!(batch, pairwise);
        assert_eq!(batch[3], 0.0);
    }

    #[test]
    fn batch_table_is_bit_identical_to_merge() {
        // Dense small keys (including 0) and large strided keys force probe chains.
        let keyset = |seed: u64, n: u64| -> Vec<(u64, u32)> {
            (0..n)
                .map(|i| {
                    let k = if i % 2 == 0 {
                        i
                    } else {
                        i.wrapping_mul(1 << 58) ^ seed
                    };
                    (k, 1 + ((i * 7 + seed) % 5) as u32)
                })
                .collect()
        };
        let query = SpFeatureMap::from_counts(keyset(3, 300), true);
        let candidates: Vec<_> = (0..50)
            .map(|s| SpFeatureMap::from_counts(keyset(s % 4, 10 + 7 * s), true))
            .collect();
        let batch = sp_kernel_batch(&query, &candidates);
        for (c, b) in candidates.iter().zip(&batch) {
            assert_eq!(query.dot(c), *b);
        }
        assert!(batch.iter().any(|&b| b > 0.5));
        let empty = SpFeatureMap::default();
        assert_eq!(sp_kernel_batch(&empty, &candidates), vec![0.0; 50]);
    }

    #[test]
    fn counts_roundtrip() {
        let [_, g2, _] = reference_graphs();
        let map = SpFeatureMap::from_graph(&g2, true);
        let restored = SpFeatureMap::from_counts(map.counts().collect::<Vec<_>>(), true);
        assert_eq!(map, restored);
        assert_eq!(map.squared_norm(), 15);
    }
}
