//! Human-readable shared shortest-path features, for explanations.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::{KernelGraph, paths};
use crate::graph::SceneGraph;

/// A labelled shortest-path feature present in both graphs.
///
/// Scene graphs are undirected, so `(u, v, d)` and `(v, u, d)` always occur together; they
/// are reported once, with `label_u <= label_v`, and the counts are numbers of **unordered**
/// node pairs ("2 tree–sign pairs at distance 1"). `contribution` is this feature's exact
/// share of the normalised kernel (both orientations), so the contributions of all shared
/// features sum to [`sp_kernel`](super::sp_kernel)`(a, b, true)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SharedFeature {
    pub label_u: String,
    pub label_v: String,
    pub distance: u32,
    pub count_a: u32,
    pub count_b: u32,
    pub contribution: f64,
}

/// Ordered-pair counts of labelled features, keyed by `(label_u, label_v, d)`.
fn labelled_counts(g: &SceneGraph) -> BTreeMap<(String, String, u32), u32> {
    let kg = KernelGraph::from_scene_graph(g);
    let mut counts: BTreeMap<(&str, &str, u32), u32> = BTreeMap::new();
    paths::for_each_pair(&kg, |u, v, d| {
        *counts.entry((kg.label(u), kg.label(v), d)).or_default() += 1;
    });
    counts
        .into_iter()
        .map(|((a, b, d), c)| ((a.to_owned(), b.to_owned(), d), c))
        .collect()
}

/// Labelled features shared by `a` and `b`, largest contribution first (ties by labels,
/// then distance).
pub fn shared_features(a: &SceneGraph, b: &SceneGraph) -> Vec<SharedFeature> {
    let ca = labelled_counts(a);
    let cb = labelled_counts(b);
    let norm = |c: &BTreeMap<_, u32>| c.values().map(|&x| f64::from(x).powi(2)).sum::<f64>();
    let denom = (norm(&ca) * norm(&cb)).sqrt();
    let mut shared: Vec<SharedFeature> = ca
        .iter()
        .filter(|((lu, lv, _), _)| lu <= lv)
        .filter_map(|(key, &na)| {
            let nb = *cb.get(key)?;
            let (lu, lv, d) = key;
            let mut product = f64::from(na) * f64::from(nb);
            let (count_a, count_b) = if lu == lv {
                // Both orientations are in the one ordered count.
                (na / 2, nb / 2)
            } else {
                // The mirrored feature (v, u, d) has the same counts and contributes the same.
                product *= 2.0;
                (na, nb)
            };
            Some(SharedFeature {
                label_u: lu.clone(),
                label_v: lv.clone(),
                distance: *d,
                count_a,
                count_b,
                contribution: product / denom,
            })
        })
        .collect();
    shared.sort_by(|x, y| {
        y.contribution
            .total_cmp(&x.contribution)
            .then_with(|| x.label_u.cmp(&y.label_u))
            .then_with(|| x.label_v.cmp(&y.label_v))
            .then_with(|| x.distance.cmp(&y.distance))
    });
    shared
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::{Edge, Node};
    use crate::kernel::sp_kernel;

    fn scene(nodes: &[(&str, &str)], edges: &[(&str, &str)]) -> SceneGraph {
        SceneGraph {
            nodes: nodes
                .iter()
                .map(|&(id, label)| Node::new(id, label, vec![]))
                .collect(),
            edges: edges
                .iter()
                .map(|&(s, t)| Edge::new(s, t, "near"))
                .collect(),
        }
    }

    #[test]
    fn contributions_sum_to_kernel() {
        let a = scene(
            &[("1", "tree"), ("2", "sign"), ("3", "tree"), ("4", "car")],
            &[("1", "2"), ("2", "3"), ("3", "4")],
        );
        let b = scene(
            &[("1", "tree"), ("2", "sign"), ("3", "tree")],
            &[("1", "2"), ("2", "3")],
        );
        let shared = shared_features(&a, &b);
        let total: f64 = shared.iter().map(|f| f.contribution).sum();
        assert!((total - sp_kernel(&a, &b, true)).abs() < 1e-12);

        let sign_tree = shared
            .iter()
            .find(|f| f.label_u == "sign" && f.label_v == "tree" && f.distance == 1)
            .expect("sign–tree at distance 1 is shared");
        assert_eq!((sign_tree.count_a, sign_tree.count_b), (2, 2));
        let tree_tree = shared
            .iter()
            .find(|f| f.label_u == "tree" && f.label_v == "tree")
            .expect("tree–tree at distance 2 is shared");
        assert_eq!(
            (tree_tree.distance, tree_tree.count_a, tree_tree.count_b),
            (2, 1, 1)
        );
        assert!(
            shared
                .iter()
                .all(|f| f.label_u != "car" && f.label_v != "car")
        );
        assert!(
            shared
                .windows(2)
                .all(|w| w[0].contribution >= w[1].contribution)
        );
    }

    #[test]
    fn nothing_shared_with_empty_graph() {
        let a = scene(&[("1", "tree"), ("2", "sign")], &[("1", "2")]);
        assert!(shared_features(&a, &SceneGraph::default()).is_empty());
    }
}
