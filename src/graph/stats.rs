//! Graph statistics (the structural properties compared across datasets in the paper).
//!
//! Everything except `edges` is computed on the **undirected simple view**: two distinct
//! nodes are adjacent when at least one edge joins them, whatever its relation or direction;
//! self-loops and edges naming an unknown node id are ignored.

use petgraph::graph::UnGraph;
use serde::{Deserialize, Serialize};

use crate::graph::SceneGraph;
use crate::kernel::{KernelGraph, paths};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub struct GraphStats {
    /// Number of nodes `N`.
    pub nodes: usize,
    /// Number of edges (relations) as given in the scene graph, `g.edges.len()`.
    pub edges: usize,
    /// Number of edges `E_u` of the undirected simple view.
    pub undirected_edges: usize,
    /// `2·E_u / N` (0 for an empty graph).
    pub average_degree: f64,
    /// `2·E_u / (N·(N−1))` (0 for `N < 2`).
    pub density: f64,
    /// Mean hop distance over connected unordered node pairs (0 if there are none).
    pub average_shortest_path_length: f64,
    /// Largest finite hop distance (0 if no pair is connected).
    pub diameter: u32,
    /// Number of connected components (an isolated node is one; 0 for an empty graph).
    pub connected_components: usize,
}

pub fn stats(g: &SceneGraph) -> GraphStats {
    let kg = KernelGraph::from_scene_graph(g);
    let n = kg.len();
    // `from_scene_graph` stores both directions, deduplicated, without self-loops.
    let undirected_edges = kg.arc_count() / 2;

    let mut ug: UnGraph<(), ()> = UnGraph::with_capacity(n, undirected_edges);
    let ids: Vec<_> = (0..n).map(|_| ug.add_node(())).collect();
    for u in 0..n {
        for &v in kg.out(u).iter().filter(|&&v| v > u) {
            ug.add_edge(ids[u], ids[v], ());
        }
    }
    let connected_components = petgraph::algo::connected_components(&ug);

    // Every unordered pair appears twice among ordered pairs; the mean is unchanged.
    let (mut pairs, mut total, mut diameter) = (0u64, 0u64, 0u32);
    paths::for_each_pair(&kg, |_, _, d| {
        pairs += 1;
        total += u64::from(d);
        diameter = diameter.max(d);
    });

    let e = undirected_edges as f64;
    let nf = n as f64;
    GraphStats {
        nodes: n,
        edges: g.edges.len(),
        undirected_edges,
        average_degree: if n == 0 { 0.0 } else { 2.0 * e / nf },
        density: if n < 2 {
            0.0
        } else {
            2.0 * e / (nf * (nf - 1.0))
        },
        average_shortest_path_length: if pairs == 0 {
            0.0
        } else {
            total as f64 / pairs as f64
        },
        diameter,
        connected_components,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::{Edge, Node};

    fn graph(n: usize, edges: &[(usize, usize)]) -> SceneGraph {
        SceneGraph {
            nodes: (0..n)
                .map(|i| Node::new(i.to_string(), "x", vec![]))
                .collect(),
            edges: edges
                .iter()
                .map(|&(s, t)| Edge::new(s.to_string(), t.to_string(), "near"))
                .collect(),
        }
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn path_of_four() {
        let s = stats(&graph(4, &[(0, 1), (1, 2), (2, 3)]));
        assert_eq!((s.nodes, s.edges, s.undirected_edges), (4, 3, 3));
        assert!(close(s.average_degree, 1.5));
        assert!(close(s.density, 0.5));
        // Pairs: 3 at distance 1, 2 at 2, 1 at 3 → 10 / 6.
        assert!(close(s.average_shortest_path_length, 10.0 / 6.0));
        assert_eq!(s.diameter, 3);
        assert_eq!(s.connected_components, 1);
    }

    #[test]
    fn triangle_with_duplicate_and_reverse_relations() {
        // 0–1 twice (both directions) and a self-loop: still a simple triangle.
        let s = stats(&graph(3, &[(0, 1), (1, 0), (1, 2), (2, 0), (2, 2)]));
        assert_eq!((s.edges, s.undirected_edges), (5, 3));
        assert!(close(s.average_degree, 2.0));
        assert!(close(s.density, 1.0));
        assert!(close(s.average_shortest_path_length, 1.0));
        assert_eq!(s.diameter, 1);
        assert_eq!(s.connected_components, 1);
    }

    #[test]
    fn two_components_and_an_isolated_node() {
        // 0–1–2 and 3–4, node 5 isolated.
        let s = stats(&graph(6, &[(0, 1), (1, 2), (3, 4)]));
        assert_eq!(s.undirected_edges, 3);
        assert!(close(s.average_degree, 1.0));
        assert!(close(s.density, 6.0 / 30.0));
        // Connected pairs: (0,1)=1, (1,2)=1, (0,2)=2, (3,4)=1 → 5 / 4.
        assert!(close(s.average_shortest_path_length, 1.25));
        assert_eq!(s.diameter, 2);
        assert_eq!(s.connected_components, 3);
    }

    #[test]
    fn empty_graph() {
        let s = stats(&SceneGraph::default());
        assert_eq!(
            s,
            GraphStats {
                nodes: 0,
                edges: 0,
                undirected_edges: 0,
                average_degree: 0.0,
                density: 0.0,
                average_shortest_path_length: 0.0,
                diameter: 0,
                connected_components: 0,
            }
        );
    }

    #[test]
    fn single_node() {
        let s = stats(&graph(1, &[]));
        assert_eq!((s.nodes, s.undirected_edges), (1, 0));
        assert_eq!((s.average_degree, s.density), (0.0, 0.0));
        assert_eq!((s.average_shortest_path_length, s.diameter), (0.0, 0));
        assert_eq!(s.connected_components, 1);
    }

    #[test]
    fn unknown_ids_are_ignored_but_counted_as_given() {
        let s = stats(&graph(2, &[(0, 1), (0, 7)]));
        assert_eq!((s.edges, s.undirected_edges), (2, 1));
    }

    #[test]
    fn serialises_snake_case() {
        let json = serde_json::to_value(stats(&graph(2, &[(0, 1)]))).expect("serialise");
        for field in [
            "nodes",
            "edges",
            "undirected_edges",
            "average_degree",
            "density",
            "average_shortest_path_length",
            "diameter",
            "connected_components",
        ] {
            assert!(json.get(field).is_some(), "{field}");
        }
    }
}
