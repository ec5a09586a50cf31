//! The adjacency the shortest-path kernel runs on.

use std::collections::HashMap;

use crate::graph::SceneGraph;

/// A node-labelled graph with (possibly directed) out-adjacency lists.
///
/// Adjacency lists are sorted and free of duplicates and self-loops (neither changes hop
/// distances between distinct nodes).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct KernelGraph {
    labels: Vec<String>,
    out: Vec<Vec<usize>>,
}

impl KernelGraph {
    /// A directed graph: each `(source, target)` is one arc. Arcs naming a node index
    /// outside `labels` are ignored.
    pub fn directed(labels: Vec<String>, edges: impl IntoIterator<Item = (usize, usize)>) -> Self {
        let n = labels.len();
        let mut out = vec![Vec::new(); n];
        for (s, t) in edges {
            if s < n && t < n && s != t {
                out[s].push(t);
            }
        }
        Self::finish(labels, out)
    }

    /// An undirected graph: each `(a, b)` is added in both directions. Out-of-range
    /// endpoints are ignored.
    pub fn undirected(
        labels: Vec<String>,
        edges: impl IntoIterator<Item = (usize, usize)>,
    ) -> Self {
        Self::directed(
            labels,
            edges.into_iter().flat_map(|(a, b)| [(a, b), (b, a)]),
        )
    }

    /// The undirected view of a scene graph: every edge in both directions (so `left of`
    /// and `right of` give the same adjacency), relations ignored, edges naming an unknown
    /// node id ignored. If several nodes share an id, edges attach to the first one (as
    /// [`SceneGraph::index_of`] does).
    pub fn from_scene_graph(g: &SceneGraph) -> Self {
        let mut index: HashMap<&str, usize> = HashMap::with_capacity(g.nodes.len());
        for (i, node) in g.nodes.iter().enumerate() {
            index.entry(node.id.as_str()).or_insert(i);
        }
        let labels = g.nodes.iter().map(|n| n.label.clone()).collect();
        let edges = g.edges.iter().filter_map(|e| {
            Some((
                *index.get(e.source.as_str())?,
                *index.get(e.target.as_str())?,
            ))
        });
        Self::undirected(labels, edges.collect::<Vec<_>>())
    }

    fn finish(labels: Vec<String>, mut out: Vec<Vec<usize>>) -> Self {
        for adj in &mut out {
            adj.sort_unstable();
            adj.dedup();
        }
        Self { labels, out }
    }

    pub fn len(&self) -> usize {
        self.labels.len()
    }

    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }

    pub fn labels(&self) -> &[String] {
        &self.labels
    }

    pub fn label(&self, node: usize) -> &str {
        &self.labels[node]
    }

    /// Out-neighbours of `node`, sorted.
    pub fn out(&self, node: usize) -> &[usize] {
        &self.out[node]
    }

    /// Number of arcs (an undirected edge counts twice).
    pub fn arc_count(&self) -> usize {
        self.out.iter().map(Vec::len).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::{Edge, Node};

    #[test]
    fn scene_graph_is_undirected_and_skips_unknown_ids() {
        let g = SceneGraph {
            nodes: vec![
                Node::new("1", "tree", vec![]),
                Node::new("2", "sign", vec![]),
            ],
            edges: vec![
                Edge::new("1", "2", "left of"),
                Edge::new("2", "1", "right of"),
                Edge::new("1", "9", "near"),
            ],
        };
        let k = KernelGraph::from_scene_graph(&g);
        assert_eq!(k.out(0), &[1]);
        assert_eq!(k.out(1), &[0]);
        assert_eq!(k.arc_count(), 2);
        assert_eq!(k.label(1), "sign");
    }

    #[test]
    fn directed_ignores_out_of_range_and_self_loops() {
        let k = KernelGraph::directed(vec!["a".into(), "b".into()], [(0, 1), (1, 1), (0, 5)]);
        assert_eq!(k.out(0), &[1]);
        assert!(k.out(1).is_empty());
    }
}
