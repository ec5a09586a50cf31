//! The scene-graph data model shared by every stage of the pipeline.

use serde::{Deserialize, Deserializer, Serialize};

/// A scene graph: static objects (nodes) and spatial relations between them (edges).
///
/// The same type carries per-frame graphs and merged place graphs; merged graphs fill in
/// `frames` (provenance) on nodes and edges, which per-frame graphs leave empty.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneGraph {
    pub nodes: Vec<Node>,
    #[serde(default)]
    pub edges: Vec<Edge>,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Node {
    #[serde(deserialize_with = "string_or_number")]
    pub id: String,
    #[serde(deserialize_with = "string_or_number")]
    pub label: String,
    #[serde(default)]
    pub attributes: Vec<String>,
    /// Ids of the frames this node was seen in (merged graphs only).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub frames: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Edge {
    #[serde(deserialize_with = "string_or_number")]
    pub source: String,
    #[serde(deserialize_with = "string_or_number")]
    pub target: String,
    /// Peers (whereami-text2sgm, GOTPR) call this field `relationship`.
    #[serde(alias = "relationship", default)]
    pub relation: String,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub frames: Vec<String>,
}

impl Node {
    pub fn new(id: impl Into<String>, label: impl Into<String>, attributes: Vec<String>) -> Self {
        Self {
            id: id.into(),
            label: label.into(),
            attributes,
            frames: Vec::new(),
        }
    }

    /// The node's phrase as the encoder sees it: attributes then label ("red metal mailbox").
    pub fn phrase(&self) -> String {
        let mut phrase = self.attributes.join(" ");
        if !phrase.is_empty() {
            phrase.push(' ');
        }
        phrase.push_str(&self.label);
        phrase
    }
}

impl Edge {
    pub fn new(
        source: impl Into<String>,
        target: impl Into<String>,
        relation: impl Into<String>,
    ) -> Self {
        Self {
            source: source.into(),
            target: target.into(),
            relation: relation.into(),
            frames: Vec::new(),
        }
    }
}

impl SceneGraph {
    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    /// A graph from `(id, label, attributes)` and `(source, target, relation)` tuples, for
    /// fixtures and examples.
    pub fn from_parts(nodes: &[(&str, &str, &[&str])], edges: &[(&str, &str, &str)]) -> Self {
        Self {
            nodes: nodes
                .iter()
                .map(|(id, label, attrs)| {
                    Node::new(*id, *label, attrs.iter().map(|a| a.to_string()).collect())
                })
                .collect(),
            edges: edges
                .iter()
                .map(|(s, t, r)| Edge::new(*s, *t, *r))
                .collect(),
        }
    }

    /// Position of the node with `id`, if any.
    pub fn index_of(&self, id: &str) -> Option<usize> {
        self.nodes.iter().position(|n| n.id == id)
    }
}

/// Peers write node ids (and sometimes labels) as numbers or strings; both become strings.
fn string_or_number<'de, D: Deserializer<'de>>(deserializer: D) -> Result<String, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Id {
        Text(String),
        Int(i64),
    }
    Ok(match Id::deserialize(deserializer)? {
        Id::Text(s) => s,
        Id::Int(i) => i.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_relationship_alias_and_numeric_ids() {
        let g: SceneGraph = serde_json::from_str(
            r#"{"nodes":[{"id":1,"label":"tree"},{"id":"2","label":"sign","attributes":["red"]}],
                "edges":[{"source":1,"target":"2","relationship":"left of"}]}"#,
        )
        .expect("valid graph JSON");
        assert_eq!(g.nodes[0].id, "1");
        assert_eq!(g.nodes[1].attributes, vec!["red"]);
        assert_eq!(g.edges[0].relation, "left of");
        assert_eq!(g.edges[0].source, "1");
    }

    #[test]
    fn serialises_without_empty_provenance() {
        let g = SceneGraph {
            nodes: vec![Node::new("n1", "tree", vec![])],
            edges: vec![],
        };
        let json = serde_json::to_string(&g).expect("serialise");
        assert_eq!(
            json,
            r#"{"nodes":[{"id":"n1","label":"tree","attributes":[]}],"edges":[]}"#
        );
    }

    #[test]
    fn phrase_puts_attributes_before_label() {
        let n = Node::new("1", "mailbox", vec!["red".into(), "metal".into()]);
        assert_eq!(n.phrase(), "red metal mailbox");
    }
}
