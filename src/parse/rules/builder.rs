//! Accumulates raw nodes and edges in order of mention, within the output size limits.

use crate::graph::{Edge, Node, SceneGraph};

/// Output caps (the defaults of [`crate::graph::GraphLimits`]).
pub const MAX_NODES: usize = 256;
pub const MAX_EDGES: usize = 1024;
pub const MAX_ATTRIBUTES: usize = 16;
pub const MAX_LABEL_CHARS: usize = 64;

#[derive(Debug, Clone)]
pub struct RawNode {
    pub label: String,
    pub attributes: Vec<String>,
    pub transient: bool,
}

#[derive(Debug, Default)]
pub struct Builder {
    pub nodes: Vec<RawNode>,
    edges: Vec<(usize, usize, String)>,
}

impl Builder {
    pub fn add_node(
        &mut self,
        label: &str,
        attributes: Vec<String>,
        transient: bool,
    ) -> Option<usize> {
        if self.nodes.len() >= MAX_NODES || label.trim().is_empty() {
            return None;
        }
        let label: String = label.chars().take(MAX_LABEL_CHARS).collect();
        let mut node = RawNode {
            label,
            attributes: Vec::new(),
            transient,
        };
        for a in attributes {
            push_attribute(&mut node, a);
        }
        self.nodes.push(node);
        Some(self.nodes.len() - 1)
    }

    pub fn add_attribute(&mut self, node: usize, attribute: String) {
        if let Some(n) = self.nodes.get_mut(node) {
            push_attribute(n, attribute);
        }
    }

    pub fn add_edge(&mut self, source: usize, target: usize, relation: &str) {
        if source != target && self.edges.len() < MAX_EDGES {
            self.edges.push((source, target, relation.to_string()));
        }
    }

    pub fn is_transient(&self, node: usize) -> bool {
        self.nodes.get(node).is_some_and(|n| n.transient)
    }

    pub fn label(&self, node: usize) -> &str {
        self.nodes.get(node).map_or("", |n| n.label.as_str())
    }

    /// The raw (not yet normalised) graph, ids "1", "2", ... in order of mention.
    pub fn into_graph(self) -> SceneGraph {
        SceneGraph {
            nodes: self
                .nodes
                .into_iter()
                .enumerate()
                .map(|(i, n)| Node::new((i + 1).to_string(), n.label, n.attributes))
                .collect(),
            edges: self
                .edges
                .into_iter()
                .map(|(s, t, r)| Edge::new((s + 1).to_string(), (t + 1).to_string(), r))
                .collect(),
        }
    }
}

fn push_attribute(node: &mut RawNode, attribute: String) {
    let a = attribute.trim();
    if a.is_empty()
        || node.attributes.len() >= MAX_ATTRIBUTES
        || node.attributes.iter().any(|x| x == a)
    {
        return;
    }
    node.attributes.push(a.chars().take(200).collect());
}
