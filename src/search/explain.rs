//! Explanations of a retrieval result: why a place matched (or failed to match) a query.
//!
//! For a (query, place) pair, [`explain`] computes
//!
//! - an optimal one-to-one **node correspondence** (Hungarian / Kuhn–Munkres assignment
//!   maximising the total node similarity, kept only where the similarity reaches
//!   [`ExplainOptions::threshold`]),
//! - the query **relations that agree** with the place under that correspondence,
//! - the **unmatched** objects on both sides,
//! - the labelled **shortest-path features** both graphs share
//!   ([`crate::kernel::shared_features`]),
//! - the fused **score breakdown** `final = alpha·[(1 − λ)·semantic + λ·lexical] + (1 − alpha)·structural`,
//! - a deterministic one-paragraph **summary**, and (via [`Explanation::to_dot`]) a Graphviz
//!   rendering of the two graphs side by side.

use std::collections::{BTreeSet, HashMap};

use pathfinding::kuhn_munkres::kuhn_munkres;
use pathfinding::matrix::Matrix;
use serde::{Deserialize, Serialize};

use super::views::ViewEvidence;
use crate::graph::{Node, SceneGraph};
use crate::kernel::{SharedFeature, shared_features};

/// Similarities are scaled by this factor and rounded to integers for the assignment.
const WEIGHT_SCALE: f64 = 1e6;

/// Errors building a [`ScoreBreakdown`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExplainError {
    #[error("alpha must be within [0, 1], got {0}")]
    InvalidAlpha(f64),
    #[error("lexical weight must be within [0, 1], got {0}")]
    InvalidLexicalWeight(f64),
    #[error("{name} score must be finite, got {value}")]
    NonFinite { name: &'static str, value: f64 },
}

/// The fused retrieval score, split into its weighted parts.
///
/// `final = alpha·[(1 − λ)·semantic + λ·lexical] + (1 − alpha)·structural`, where `λ` is
/// `lexical_weight` (0 gives the paper's two-term fusion). `final` (Rust field `final_score`)
/// is computed as `semantic_part + lexical_part + structural_part`, so the breakdown is exactly
/// additive.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScoreBreakdown {
    /// Cosine of the learned graph embeddings.
    pub semantic: f64,
    /// TF-IDF cosine of the node phrases (0 when `lexical_weight` is 0).
    #[serde(default)]
    pub lexical: f64,
    /// Normalised shortest-path kernel.
    pub structural: f64,
    pub alpha: f64,
    /// Share of the `alpha` side given to lexical evidence.
    #[serde(default)]
    pub lexical_weight: f64,
    /// `alpha · (1 − λ) · semantic`.
    pub semantic_part: f64,
    /// `alpha · λ · lexical`.
    #[serde(default)]
    pub lexical_part: f64,
    /// `(1 − alpha) · structural`.
    pub structural_part: f64,
    /// `semantic_part + lexical_part + structural_part`.
    #[serde(rename = "final")]
    pub final_score: f64,
    /// For multi-frame queries: how `lexical` combines the merged graphs and the aligned views.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub views: Option<ViewEvidence>,
}

impl ScoreBreakdown {
    /// Breaks down `alpha·semantic + (1 − alpha)·structural`.
    ///
    /// Fails if either score or `alpha` is not finite, or `alpha` is outside `[0, 1]`.
    pub fn new(semantic: f64, structural: f64, alpha: f64) -> Result<Self, ExplainError> {
        Self::fused(semantic, 0.0, structural, alpha, 0.0)
    }

    /// Breaks down the three-term fusion with lexical weight `lexical_weight` (λ).
    pub fn fused(
        semantic: f64,
        lexical: f64,
        structural: f64,
        alpha: f64,
        lexical_weight: f64,
    ) -> Result<Self, ExplainError> {
        for (name, value) in [
            ("semantic", semantic),
            ("lexical", lexical),
            ("structural", structural),
        ] {
            if !value.is_finite() {
                return Err(ExplainError::NonFinite { name, value });
            }
        }
        if !(0.0..=1.0).contains(&alpha) {
            // Also rejects NaN.
            return Err(ExplainError::InvalidAlpha(alpha));
        }
        if !(0.0..=1.0).contains(&lexical_weight) {
            return Err(ExplainError::InvalidLexicalWeight(lexical_weight));
        }
        let semantic_part = alpha * (1.0 - lexical_weight) * semantic;
        let lexical_part = alpha * lexical_weight * lexical;
        let structural_part = (1.0 - alpha) * structural;
        Ok(Self {
            semantic,
            lexical,
            structural,
            alpha,
            lexical_weight,
            semantic_part,
            lexical_part,
            structural_part,
            final_score: semantic_part + lexical_part + structural_part,
            views: None,
        })
    }
}

/// Options of [`explain`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExplainOptions {
    /// Minimum node similarity for an assigned pair to count as a correspondence.
    pub threshold: f64,
    /// Maximum number of items listed per category in the summary ("and N more").
    pub max_summary_items: usize,
}

impl Default for ExplainOptions {
    fn default() -> Self {
        Self {
            threshold: 0.5,
            max_summary_items: 5,
        }
    }
}

/// A query node matched to a place node.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Correspondence {
    pub query_node: String,
    pub place_node: String,
    pub query_label: String,
    pub place_label: String,
    pub query_phrase: String,
    pub place_phrase: String,
    pub similarity: f64,
}

/// A node by id, with its label and phrase.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct NodeRef {
    pub id: String,
    pub label: String,
    pub phrase: String,
}

/// An edge by endpoint ids and relation.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EdgeRef {
    pub source: String,
    pub target: String,
    pub relation: String,
}

/// A query relation that holds at the place under the node correspondence.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EdgeMatch {
    pub query_edge: EdgeRef,
    pub place_edge: EdgeRef,
    /// `true` when the place states the same fact the other way round (`a left of b` in
    /// the query, `b right of a` at the place).
    pub inverse: bool,
}

/// Why a place scored as it did against a query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Explanation {
    /// Matched node pairs, in query node order.
    pub correspondences: Vec<Correspondence>,
    /// Agreeing relations, in query edge order.
    pub matched_edges: Vec<EdgeMatch>,
    /// Query nodes without a correspondence, in query order.
    pub unmatched_query_nodes: Vec<NodeRef>,
    /// Place nodes without a correspondence, in place order.
    pub unmatched_place_nodes: Vec<NodeRef>,
    /// Labelled shortest-path features of both graphs, largest contribution first.
    pub shared_sp_features: Vec<SharedFeature>,
    pub score: ScoreBreakdown,
    /// One human-readable paragraph.
    pub summary: String,
}

/// Default lexical node similarity, in `[0, 1]`:
///
/// `0.6 · [labels equal] + 0.4 · attribute similarity`, where
///
/// - labels are compared trimmed and case-insensitively;
/// - attribute similarity is the Jaccard index of the lower-cased attribute **word** sets
///   (attributes split on whitespace, surrounding punctuation such as quotes stripped; two
///   empty sets count as identical, 1.0);
/// - **signage bonus**: if both nodes carry quoted signage text (attributes containing `"`)
///   and the sets of quoted texts are equal (case-insensitively), the attribute similarity is
///   1.0 regardless of the other attributes: readable text is the strongest cue there is.
pub fn lexical_similarity(a: &Node, b: &Node) -> f64 {
    let label = if a.label.trim().to_lowercase() == b.label.trim().to_lowercase() {
        1.0
    } else {
        0.0
    };
    let signs_a = signage(a);
    let signs_b = signage(b);
    let attributes = if !signs_a.is_empty() && signs_a == signs_b {
        1.0
    } else {
        jaccard(&attribute_words(a), &attribute_words(b))
    };
    0.6 * label + 0.4 * attributes
}

fn attribute_words(n: &Node) -> BTreeSet<String> {
    n.attributes
        .iter()
        .flat_map(|a| a.split_whitespace())
        .map(|w| {
            w.trim_matches(|c: char| !c.is_alphanumeric())
                .to_lowercase()
        })
        .filter(|w| !w.is_empty())
        .collect()
}

/// Quoted texts of a node's signage attributes (`"joe's diner"` → `joe's diner`).
fn signage(n: &Node) -> BTreeSet<String> {
    n.attributes
        .iter()
        .filter(|a| a.contains('"'))
        .map(|a| {
            a.split_whitespace()
                .collect::<Vec<_>>()
                .join(" ")
                .trim_matches(|c: char| c == '"' || c.is_whitespace())
                .to_lowercase()
        })
        .collect()
}

fn jaccard(a: &BTreeSet<String>, b: &BTreeSet<String>) -> f64 {
    let union = a.union(b).count();
    if union == 0 {
        return 1.0;
    }
    a.intersection(b).count() as f64 / union as f64
}

/// Normalises a relation for comparison (trimmed, lower-cased, single spaces).
fn norm_relation(r: &str) -> String {
    r.split_whitespace()
        .collect::<Vec<_>>()
        .join(" ")
        .to_lowercase()
}

/// The relation stating the same fact with source and target swapped, if known.
///
/// `left of` ↔ `right of`, `in front of` ↔ `behind`, `above` ↔ `below`; the symmetric
/// relations `next to`, `near`, `beside` and `adjacent to` are their own inverse.
fn inverse_relation(r: &str) -> Option<&'static str> {
    Some(match r {
        "left of" => "right of",
        "right of" => "left of",
        "in front of" => "behind",
        "behind" => "in front of",
        "above" => "below",
        "below" => "above",
        "next to" => "next to",
        "near" => "near",
        "beside" => "beside",
        "adjacent to" => "adjacent to",
        _ => return None,
    })
}

/// Optimal assignment: `(query index, place index)` pairs maximising total similarity.
fn assign(sim: &[Vec<f64>], rows: usize, cols: usize) -> Vec<(usize, usize)> {
    assign_by(rows, cols, |i, j| sim[i][j])
}

/// Optimal assignment of `rows` query nodes to `cols` place nodes maximising the total of
/// `at(query, place)` (Kuhn–Munkres on integer weights; non-finite similarities count as 0),
/// as `(query index, place index)` pairs in query order.
pub fn assign_by(
    rows: usize,
    cols: usize,
    at: impl Fn(usize, usize) -> f64,
) -> Vec<(usize, usize)> {
    if rows == 0 || cols == 0 {
        return Vec::new();
    }
    let weight = |i: usize, j: usize| -> i64 {
        let s = at(i, j);
        let s = if s.is_finite() {
            s.clamp(-1.0, 1.0)
        } else {
            0.0
        };
        (s * WEIGHT_SCALE).round() as i64
    };
    if rows <= cols {
        let m = Matrix::from_fn(rows, cols, |(i, j)| weight(i, j));
        let (_, assignment) = kuhn_munkres(&m);
        assignment.into_iter().enumerate().collect()
    } else {
        // kuhn_munkres needs rows ≤ columns: assign place nodes to query nodes instead.
        let m = Matrix::from_fn(cols, rows, |(j, i)| weight(i, j));
        let (_, assignment) = kuhn_munkres(&m);
        let mut pairs: Vec<(usize, usize)> = assignment
            .into_iter()
            .enumerate()
            .map(|(j, i)| (i, j))
            .collect();
        pairs.sort_unstable();
        pairs
    }
}

fn node_ref(n: &Node) -> NodeRef {
    NodeRef {
        id: n.id.clone(),
        label: n.label.clone(),
        phrase: n.phrase(),
    }
}

fn edge_ref(e: &crate::graph::Edge) -> EdgeRef {
    EdgeRef {
        source: e.source.clone(),
        target: e.target.clone(),
        relation: e.relation.clone(),
    }
}

/// Explains the match between `query` and `place`.
///
/// `similarity` scores a (query node, place node) pair, expected in `[-1, 1]` (the service
/// passes phrase-embedding cosine; [`lexical_similarity`] is a model-free default).
pub fn explain(
    query: &SceneGraph,
    place: &SceneGraph,
    score: ScoreBreakdown,
    similarity: &dyn Fn(&Node, &Node) -> f64,
    options: &ExplainOptions,
) -> Explanation {
    let (nq, np) = (query.nodes.len(), place.nodes.len());
    let sim: Vec<Vec<f64>> = query
        .nodes
        .iter()
        .map(|q| place.nodes.iter().map(|p| similarity(q, p)).collect())
        .collect();

    let mut q_matched = vec![false; nq];
    let mut p_matched = vec![false; np];
    let mut correspondences = Vec::new();
    // Query node id → place node id (first occurrence of an id wins).
    let mut mapping: HashMap<&str, &str> = HashMap::new();
    for (i, j) in assign(&sim, nq, np) {
        let s = sim[i][j];
        if !(s.is_finite() && s >= options.threshold) {
            continue;
        }
        let (q, p) = (&query.nodes[i], &place.nodes[j]);
        q_matched[i] = true;
        p_matched[j] = true;
        mapping.entry(q.id.as_str()).or_insert(p.id.as_str());
        correspondences.push(Correspondence {
            query_node: q.id.clone(),
            place_node: p.id.clone(),
            query_label: q.label.clone(),
            place_label: p.label.clone(),
            query_phrase: q.phrase(),
            place_phrase: p.phrase(),
            similarity: s,
        });
    }

    let mut matched_edges = Vec::new();
    for qe in &query.edges {
        let (Some(&s), Some(&t)) = (
            mapping.get(qe.source.as_str()),
            mapping.get(qe.target.as_str()),
        ) else {
            continue;
        };
        let rel = norm_relation(&qe.relation);
        let direct = place
            .edges
            .iter()
            .find(|pe| pe.source == s && pe.target == t && norm_relation(&pe.relation) == rel);
        let found = match direct {
            Some(pe) => Some((pe, false)),
            None => inverse_relation(&rel).and_then(|inv| {
                place
                    .edges
                    .iter()
                    .find(|pe| {
                        pe.source == t && pe.target == s && norm_relation(&pe.relation) == inv
                    })
                    .map(|pe| (pe, true))
            }),
        };
        if let Some((pe, inverse)) = found {
            matched_edges.push(EdgeMatch {
                query_edge: edge_ref(qe),
                place_edge: edge_ref(pe),
                inverse,
            });
        }
    }

    let unmatched = |g: &SceneGraph, matched: &[bool]| -> Vec<NodeRef> {
        g.nodes
            .iter()
            .zip(matched)
            .filter(|(_, m)| !**m)
            .map(|(n, _)| node_ref(n))
            .collect()
    };
    let mut explanation = Explanation {
        correspondences,
        matched_edges,
        unmatched_query_nodes: unmatched(query, &q_matched),
        unmatched_place_nodes: unmatched(place, &p_matched),
        shared_sp_features: shared_features(query, place),
        score,
        summary: String::new(),
    };
    explanation.summary = summarise(&explanation, query, options.max_summary_items);
    explanation
}

/// The correspondences `(query node, place node, similarity)` of the optimal one-to-one
/// assignment, exactly as [`explain`] finds them
/// (the same integer weights, orientation and threshold), strongest first (ties in query
/// order). An empty vector scores 0 with everything.
pub fn correspondences(
    query: &[&[f32]],
    place: &[&[f32]],
    threshold: f64,
) -> Vec<(usize, usize, f64)> {
    let (rows, cols) = (query.len(), place.len());
    if rows == 0 || cols == 0 {
        return Vec::new();
    }
    // A query node's similarities to every place node at once (`dot_each`: the bits of
    // `dot`, three at a time); an empty vector is similar to nothing.
    let mut row = Vec::with_capacity(cols);
    let mut sim: Vec<f64> = Vec::with_capacity(rows * cols);
    for q in query {
        row.clear();
        super::dense::dot_each(q, place, &mut row);
        sim.extend(row.iter().zip(place).map(|(&s, p)| {
            if q.is_empty() || p.is_empty() {
                0.0
            } else {
                f64::from(s)
            }
        }));
    }
    let at = |i: usize, j: usize| sim[i * cols + j];
    let pairs = assign_by(rows, cols, at);
    let mut found: Vec<(usize, usize, f64)> = pairs
        .into_iter()
        .map(|(i, j)| (i, j, at(i, j)))
        .filter(|&(_, _, s)| s.is_finite() && s >= threshold)
        .collect();
    // Stable: equal similarities stay in query order, as the response always listed them.
    found.sort_by(|a, b| b.2.total_cmp(&a.2));
    found
}

mod dot;
mod drawing;
mod summary;
mod svg;

use summary::summarise;

#[cfg(test)]
mod tests;
