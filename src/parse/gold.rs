//! Scoring a parser against hand-written gold graphs.
//!
//! Nodes are matched one-to-one between predicted and expected graphs: same label required,
//! ties broken by attribute overlap (greedy, largest overlap first). Node precision/recall
//! count label matches; attribute precision/recall are computed over matched nodes
//! (case-insensitive); an edge is correct if its mapped source, target and relation all match.
//! All scores are micro-averaged over the set.

use std::collections::{BTreeMap, HashMap, HashSet};

use serde::{Deserialize, Serialize};

use crate::graph::SceneGraph;

/// One line of `tests/fixtures/parser-gold.jsonl`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct GoldCase {
    pub style: String,
    pub description: String,
    pub expected: SceneGraph,
}

/// Parse a JSONL gold file (blank lines skipped).
pub fn load(text: &str) -> Result<Vec<GoldCase>, serde_json::Error> {
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(serde_json::from_str)
        .collect()
}

/// Raw counts behind the scores.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct GoldCounts {
    pub graphs: usize,
    pub predicted_nodes: usize,
    pub expected_nodes: usize,
    pub matched_nodes: usize,
    pub predicted_attributes: usize,
    pub expected_attributes: usize,
    pub matched_attributes: usize,
    pub predicted_edges: usize,
    pub expected_edges: usize,
    pub matched_edges: usize,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct GoldScore {
    pub node_precision: f64,
    pub node_recall: f64,
    pub attribute_precision: f64,
    pub attribute_recall: f64,
    pub edge_precision: f64,
    pub edge_recall: f64,
    pub counts: GoldCounts,
}

fn ratio(num: usize, den: usize) -> f64 {
    if den == 0 {
        1.0
    } else {
        num as f64 / den as f64
    }
}

impl GoldCounts {
    pub fn add(&mut self, other: &GoldCounts) {
        self.graphs += other.graphs;
        self.predicted_nodes += other.predicted_nodes;
        self.expected_nodes += other.expected_nodes;
        self.matched_nodes += other.matched_nodes;
        self.predicted_attributes += other.predicted_attributes;
        self.expected_attributes += other.expected_attributes;
        self.matched_attributes += other.matched_attributes;
        self.predicted_edges += other.predicted_edges;
        self.expected_edges += other.expected_edges;
        self.matched_edges += other.matched_edges;
    }

    pub fn score(&self) -> GoldScore {
        GoldScore {
            node_precision: ratio(self.matched_nodes, self.predicted_nodes),
            node_recall: ratio(self.matched_nodes, self.expected_nodes),
            attribute_precision: ratio(self.matched_attributes, self.predicted_attributes),
            attribute_recall: ratio(self.matched_attributes, self.expected_attributes),
            edge_precision: ratio(self.matched_edges, self.predicted_edges),
            edge_recall: ratio(self.matched_edges, self.expected_edges),
            counts: *self,
        }
    }
}

impl std::fmt::Display for GoldScore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "graphs {:>3}  node P/R {:.3}/{:.3}  attribute P/R {:.3}/{:.3}  edge P/R {:.3}/{:.3}",
            self.counts.graphs,
            self.node_precision,
            self.node_recall,
            self.attribute_precision,
            self.attribute_recall,
            self.edge_precision,
            self.edge_recall
        )
    }
}

fn attribute_set(attrs: &[String]) -> HashSet<String> {
    attrs.iter().map(|a| a.trim().to_lowercase()).collect()
}

/// Match nodes and count one pair.
pub fn count_pair(predicted: &SceneGraph, expected: &SceneGraph) -> GoldCounts {
    let p_attrs: Vec<HashSet<String>> = predicted
        .nodes
        .iter()
        .map(|n| attribute_set(&n.attributes))
        .collect();
    let e_attrs: Vec<HashSet<String>> = expected
        .nodes
        .iter()
        .map(|n| attribute_set(&n.attributes))
        .collect();
    // Candidate pairs with the same label, best attribute overlap first (then mention order).
    let mut candidates = Vec::new();
    for (i, p) in predicted.nodes.iter().enumerate() {
        for (j, e) in expected.nodes.iter().enumerate() {
            if p.label.trim().eq_ignore_ascii_case(e.label.trim()) {
                let overlap = p_attrs[i].intersection(&e_attrs[j]).count();
                let distance = i.abs_diff(j);
                candidates.push((std::cmp::Reverse(overlap), distance, i, j));
            }
        }
    }
    candidates.sort();
    let mut p_to_e: HashMap<usize, usize> = HashMap::new();
    let mut e_used = HashSet::new();
    let mut c = GoldCounts {
        graphs: 1,
        predicted_nodes: predicted.nodes.len(),
        expected_nodes: expected.nodes.len(),
        predicted_edges: predicted.edges.len(),
        expected_edges: expected.edges.len(),
        ..GoldCounts::default()
    };
    for (std::cmp::Reverse(overlap), _, i, j) in candidates {
        if p_to_e.contains_key(&i) || e_used.contains(&j) {
            continue;
        }
        p_to_e.insert(i, j);
        e_used.insert(j);
        c.matched_nodes += 1;
        c.matched_attributes += overlap;
        c.predicted_attributes += p_attrs[i].len();
        c.expected_attributes += e_attrs[j].len();
    }
    let p_index: HashMap<&str, usize> = predicted
        .nodes
        .iter()
        .enumerate()
        .map(|(i, n)| (n.id.as_str(), i))
        .collect();
    let e_id = |j: usize| expected.nodes[j].id.as_str();
    let expected_edges: HashSet<(&str, &str, String)> = expected
        .edges
        .iter()
        .map(|e| {
            (
                e.source.as_str(),
                e.target.as_str(),
                e.relation.trim().to_lowercase(),
            )
        })
        .collect();
    let mut seen = HashSet::new();
    for e in &predicted.edges {
        let mapped = p_index
            .get(e.source.as_str())
            .and_then(|s| p_to_e.get(s))
            .zip(p_index.get(e.target.as_str()).and_then(|t| p_to_e.get(t)));
        if let Some((&s, &t)) = mapped {
            let key = (e_id(s), e_id(t), e.relation.trim().to_lowercase());
            if expected_edges.contains(&key) && seen.insert(key) {
                c.matched_edges += 1;
            }
        }
    }
    c
}

/// Micro-averaged scores over (predicted, expected) pairs.
pub fn score(pairs: impl Iterator<Item = (SceneGraph, SceneGraph)>) -> GoldScore {
    let mut total = GoldCounts::default();
    for (p, e) in pairs {
        total.add(&count_pair(&p, &e));
    }
    total.score()
}

/// Scores per style and overall (key "overall") over (style, predicted, expected) triples.
pub fn score_by_style(
    items: impl Iterator<Item = (String, SceneGraph, SceneGraph)>,
) -> BTreeMap<String, GoldScore> {
    let mut by: BTreeMap<String, GoldCounts> = BTreeMap::new();
    let mut total = GoldCounts::default();
    for (style, p, e) in items {
        let c = count_pair(&p, &e);
        by.entry(style).or_default().add(&c);
        total.add(&c);
    }
    let mut out: BTreeMap<String, GoldScore> =
        by.into_iter().map(|(k, v)| (k, v.score())).collect();
    out.insert("overall".to_string(), total.score());
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn g(nodes: &[(&str, &str, &[&str])], edges: &[(&str, &str, &str)]) -> SceneGraph {
        SceneGraph::from_parts(nodes, edges)
    }

    #[test]
    fn perfect_and_partial_matches() {
        let e = g(
            &[("1", "tree", &["green"]), ("2", "sign", &["\"GOTHAM\""])],
            &[("1", "2", "left of")],
        );
        let s = score([(e.clone(), e.clone())].into_iter());
        assert_eq!(
            (
                s.node_precision,
                s.node_recall,
                s.edge_precision,
                s.attribute_recall
            ),
            (1.0, 1.0, 1.0, 1.0)
        );

        // Predicted ids differ, one extra node, one attribute wrong, case ignored.
        let p = g(
            &[
                ("a", "sign", &["\"gotham\"", "blue"]),
                ("b", "tree", &[]),
                ("c", "bench", &[]),
            ],
            &[("b", "a", "left of"), ("a", "c", "near")],
        );
        let s = score([(p, e)].into_iter());
        assert!((s.node_precision - 2.0 / 3.0).abs() < 1e-9);
        assert_eq!(s.node_recall, 1.0);
        assert_eq!(s.attribute_precision, 0.5);
        assert_eq!(s.attribute_recall, 0.5);
        assert_eq!(s.edge_precision, 0.5);
        assert_eq!(s.edge_recall, 1.0);
    }

    #[test]
    fn ties_between_same_label_nodes_use_attributes() {
        let e = g(
            &[("1", "building", &["brick"]), ("2", "building", &["glass"])],
            &[("1", "2", "left of")],
        );
        let p = g(
            &[("1", "building", &["glass"]), ("2", "building", &["brick"])],
            &[("2", "1", "left of")],
        );
        let s = score([(p, e)].into_iter());
        assert_eq!((s.attribute_precision, s.edge_recall), (1.0, 1.0));
    }
}
