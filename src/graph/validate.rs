//! Structural checks on incoming graphs, with errors that name the offending element.

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

use crate::graph::{GraphError, SceneGraph};

/// Size limits for one graph (configurable under `[graph.limits]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GraphLimits {
    pub max_nodes: usize,
    pub max_edges: usize,
    pub max_label_chars: usize,
    pub max_attributes: usize,
    pub max_attribute_chars: usize,
}

impl Default for GraphLimits {
    fn default() -> Self {
        Self {
            max_nodes: 256,
            max_edges: 1024,
            max_label_chars: 64,
            max_attributes: 16,
            max_attribute_chars: 256,
        }
    }
}

/// Check ids, labels, edges and limits; the first problem found is returned.
pub fn validate(graph: &SceneGraph, limits: &GraphLimits) -> Result<(), GraphError> {
    if graph.nodes.len() > limits.max_nodes {
        return Err(GraphError::TooManyNodes {
            actual: graph.nodes.len(),
            limit: limits.max_nodes,
        });
    }
    if graph.edges.len() > limits.max_edges {
        return Err(GraphError::TooManyEdges {
            actual: graph.edges.len(),
            limit: limits.max_edges,
        });
    }
    let mut seen: HashMap<&str, usize> = HashMap::with_capacity(graph.nodes.len());
    for (index, node) in graph.nodes.iter().enumerate() {
        if node.id.trim().is_empty() {
            return Err(GraphError::EmptyId { index });
        }
        if let Some(&first) = seen.get(node.id.as_str()) {
            return Err(GraphError::DuplicateNodeId {
                id: node.id.clone(),
                first,
                second: index,
            });
        }
        seen.insert(&node.id, index);
        if node.label.trim().is_empty() {
            return Err(GraphError::EmptyLabel {
                index,
                id: node.id.clone(),
            });
        }
        let label_chars = node.label.chars().count();
        if label_chars > limits.max_label_chars {
            return Err(GraphError::TooLong {
                index,
                id: node.id.clone(),
                field: "label",
                actual: label_chars,
                limit: limits.max_label_chars,
            });
        }
        if node.attributes.len() > limits.max_attributes {
            return Err(GraphError::TooManyAttributes {
                index,
                id: node.id.clone(),
                actual: node.attributes.len(),
                limit: limits.max_attributes,
            });
        }
        if let Some(long) = node
            .attributes
            .iter()
            .map(|a| a.chars().count())
            .find(|&n| n > limits.max_attribute_chars)
        {
            return Err(GraphError::TooLong {
                index,
                id: node.id.clone(),
                field: "attribute",
                actual: long,
                limit: limits.max_attribute_chars,
            });
        }
    }
    for (index, edge) in graph.edges.iter().enumerate() {
        for end in [&edge.source, &edge.target] {
            if !seen.contains_key(end.as_str()) {
                return Err(GraphError::DanglingEdge {
                    index,
                    source_id: edge.source.clone(),
                    target_id: edge.target.clone(),
                    missing: end.clone(),
                });
            }
        }
        if edge.source == edge.target {
            return Err(GraphError::SelfLoop {
                index,
                id: edge.source.clone(),
            });
        }
        if edge.relation.trim().is_empty() {
            return Err(GraphError::EmptyRelation { index });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    fn graph(nodes: &[(&str, &str)], edges: &[(&str, &str, &str)]) -> SceneGraph {
        let nodes: Vec<(&str, &str, &[&str])> =
            nodes.iter().map(|(i, l)| (*i, *l, &[][..])).collect();
        SceneGraph::from_parts(&nodes, edges)
    }

    #[test]
    fn accepts_a_valid_graph() {
        let g = graph(&[("1", "tree"), ("2", "sign")], &[("1", "2", "left of")]);
        assert_eq!(validate(&g, &GraphLimits::default()), Ok(()));
    }

    #[test]
    fn names_the_dangling_edge() {
        let g = graph(&[("1", "tree")], &[("1", "7", "left of")]);
        let err = validate(&g, &GraphLimits::default()).unwrap_err();
        assert!(
            matches!(&err, GraphError::DanglingEdge { index: 0, missing, .. } if missing == "7")
        );
        assert!(err.to_string().contains("unknown node id \"7\""));
    }

    #[test]
    fn rejects_duplicates_empty_labels_and_self_loops() {
        let dup = graph(&[("1", "tree"), ("1", "sign")], &[]);
        assert!(matches!(
            validate(&dup, &GraphLimits::default()),
            Err(GraphError::DuplicateNodeId {
                first: 0,
                second: 1,
                ..
            })
        ));
        let empty = graph(&[("1", " ")], &[]);
        assert!(matches!(
            validate(&empty, &GraphLimits::default()),
            Err(GraphError::EmptyLabel { index: 0, .. })
        ));
        let looped = graph(&[("1", "tree")], &[("1", "1", "near")]);
        assert!(matches!(
            validate(&looped, &GraphLimits::default()),
            Err(GraphError::SelfLoop { index: 0, .. })
        ));
    }

    #[test]
    fn enforces_limits() {
        let limits = GraphLimits {
            max_nodes: 1,
            ..GraphLimits::default()
        };
        let g = graph(&[("1", "tree"), ("2", "sign")], &[]);
        assert_eq!(
            validate(&g, &limits),
            Err(GraphError::TooManyNodes {
                actual: 2,
                limit: 1
            })
        );
        let long = graph(&[("1", &"x".repeat(65))], &[]);
        assert!(matches!(
            validate(&long, &GraphLimits::default()),
            Err(GraphError::TooLong {
                field: "label",
                actual: 65,
                limit: 64,
                ..
            })
        ));
    }
}
