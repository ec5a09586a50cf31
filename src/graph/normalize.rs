//! Normalisation: canonical labels and relations, and removal of transient objects.

use std::collections::HashSet;

use crate::graph::{Edge, SceneGraph, Vocabulary};

/// Relation used for phrasings the vocabulary does not know: the relation set is closed so
/// that the kernel and the encoder see a fixed alphabet.
pub const FALLBACK_RELATION: &str = "near";

/// Relations that chain: if a transient object sat between two others in a left-to-right
/// enumeration, its neighbours stay linked once it is dropped.
const TRANSITIVE: [&str; 6] = [
    "left of",
    "right of",
    "in front of",
    "behind",
    "above",
    "below",
];

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NormalizeOptions {
    /// Drop vehicles, people, animals, weather and light (and attributes mentioning them).
    pub drop_transient: bool,
}

impl Default for NormalizeOptions {
    fn default() -> Self {
        Self {
            drop_transient: true,
        }
    }
}

/// Canonicalise labels, attributes and relations; drop transient nodes and duplicate edges.
/// The input is expected to be valid (see [`crate::graph::validate`]).
pub fn normalize(graph: &SceneGraph, vocab: &Vocabulary, options: NormalizeOptions) -> SceneGraph {
    let mut nodes = Vec::with_capacity(graph.nodes.len());
    let mut dropped = Vec::new();
    for node in &graph.nodes {
        let label = vocab.canonical_label(&node.label);
        if options.drop_transient && vocab.is_transient_label(&label) {
            dropped.push(node.id.clone());
            continue;
        }
        let mut seen = HashSet::new();
        let attributes = node
            .attributes
            .iter()
            .map(|a| normalize_attribute(a))
            .filter(|a| !a.is_empty() && *a != label)
            .filter(|a| !(options.drop_transient && vocab.mentions_transient(a)))
            .filter(|a| seen.insert(a.clone()))
            .collect();
        let mut out = node.clone();
        out.label = label;
        out.attributes = attributes;
        nodes.push(out);
    }

    let mut edges: Vec<Edge> = graph
        .edges
        .iter()
        .map(|e| {
            let mut e = e.clone();
            e.relation = vocab
                .canonical_relation(&e.relation)
                .unwrap_or(FALLBACK_RELATION)
                .to_string();
            e
        })
        .collect();
    for gone in &dropped {
        edges = bridge_over(edges, gone);
    }

    let mut seen = HashSet::new();
    edges.retain(|e| {
        e.source != e.target
            && seen.insert((e.source.clone(), e.target.clone(), e.relation.clone()))
    });
    SceneGraph { nodes, edges }
}

/// Remove every edge touching `gone`, linking its neighbours through transitive relations.
fn bridge_over(edges: Vec<Edge>, gone: &str) -> Vec<Edge> {
    let (touching, mut kept): (Vec<Edge>, Vec<Edge>) = edges
        .into_iter()
        .partition(|e| e.source == gone || e.target == gone);
    for incoming in touching.iter().filter(|e| e.target == gone) {
        if !TRANSITIVE.contains(&incoming.relation.as_str()) {
            continue;
        }
        for outgoing in touching
            .iter()
            .filter(|e| e.source == gone && e.relation == incoming.relation)
        {
            if incoming.source != outgoing.target {
                let mut bridged = Edge::new(&incoming.source, &outgoing.target, &incoming.relation);
                bridged.frames = incoming.frames.clone();
                kept.push(bridged);
            }
        }
    }
    kept
}

/// Lower-case and collapse whitespace, but keep quoted signage text as written: "GOTHAM" is
/// what a person reads on the sign.
pub fn normalize_attribute(raw: &str) -> String {
    let collapsed = raw.split_whitespace().collect::<Vec<_>>().join(" ");
    let mut out = String::with_capacity(collapsed.len());
    for (i, part) in collapsed.split('"').enumerate() {
        if i > 0 {
            out.push('"');
        }
        if i % 2 == 1 {
            out.push_str(part);
        } else {
            out.push_str(&part.to_lowercase());
        }
    }
    out.trim_matches(|c: char| c.is_whitespace() || matches!(c, ',' | ';' | '.'))
        .to_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::Node;

    fn node(id: &str, label: &str, attrs: &[&str]) -> Node {
        Node::new(id, label, attrs.iter().map(|s| s.to_string()).collect())
    }

    #[test]
    fn canonicalises_labels_attributes_and_relations() {
        let g = SceneGraph {
            nodes: vec![
                node("1", "Lampposts", &["Tall ", "tall", "BLACK"]),
                node("2", "Trees", &["with green foliage"]),
            ],
            edges: vec![
                Edge::new("1", "2", "To the left of"),
                Edge::new("1", "2", "left of"),
            ],
        };
        let n = normalize(&g, Vocabulary::builtin(), NormalizeOptions::default());
        assert_eq!(n.nodes[0].label, "street light");
        assert_eq!(n.nodes[0].attributes, vec!["tall", "black"]);
        assert_eq!(n.nodes[1].label, "tree");
        assert_eq!(n.edges, vec![Edge::new("1", "2", "left of")]);
    }

    #[test]
    fn unknown_relations_fall_back() {
        let g = SceneGraph {
            nodes: vec![node("1", "tree", &[]), node("2", "sign", &[])],
            edges: vec![Edge::new("1", "2", "vaguely associated with")],
        };
        let n = normalize(&g, Vocabulary::builtin(), NormalizeOptions::default());
        assert_eq!(n.edges[0].relation, FALLBACK_RELATION);
    }

    #[test]
    fn drops_transient_nodes_and_bridges_chains() {
        let g = SceneGraph {
            nodes: vec![
                node("1", "tree", &[]),
                node("2", "taxi", &["yellow"]),
                node("3", "cyclists", &[]),
                node("4", "parking lot", &["filled with cars", "large"]),
            ],
            edges: vec![
                Edge::new("1", "2", "left of"),
                Edge::new("2", "3", "left of"),
                Edge::new("3", "4", "left of"),
                Edge::new("2", "4", "next to"),
            ],
        };
        let n = normalize(&g, Vocabulary::builtin(), NormalizeOptions::default());
        let labels: Vec<_> = n.nodes.iter().map(|n| n.label.as_str()).collect();
        assert_eq!(labels, vec!["tree", "parking lot"]);
        assert_eq!(n.nodes[1].attributes, vec!["large"]);
        assert_eq!(n.edges, vec![Edge::new("1", "4", "left of")]);

        let kept = normalize(
            &g,
            Vocabulary::builtin(),
            NormalizeOptions {
                drop_transient: false,
            },
        );
        assert_eq!(kept.nodes.len(), 4);
    }

    #[test]
    fn keeps_quoted_signage_case() {
        assert_eq!(
            normalize_attribute("  Text \"GOTHAM\" in White "),
            "text \"GOTHAM\" in white"
        );
    }
}
