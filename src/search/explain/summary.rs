//! The one-paragraph summary of an [`Explanation`]: deterministic text a person reads first.

use std::fmt::Write as _;

use super::Explanation;
use crate::graph::{Node, SceneGraph};

/// Joins at most `max` items with ", ", appending "and N more" for the rest.
fn list(items: &[String], max: usize) -> String {
    let max = max.max(1);
    let mut out = items[..items.len().min(max)].join(", ");
    if items.len() > max {
        let _ = write!(out, " and {} more", items.len() - max);
    }
    out
}

pub(super) fn summarise(e: &Explanation, query: &SceneGraph, max: usize) -> String {
    let mut parts: Vec<String> = Vec::new();
    let nq = query.nodes.len();
    if nq == 0 {
        parts.push("The query has no objects.".to_owned());
    } else if e.correspondences.is_empty() {
        parts.push(format!("Matched 0 of {nq} query objects."));
    } else {
        let items: Vec<String> = e
            .correspondences
            .iter()
            .map(|c| {
                format!(
                    "{} ↔ {} ({:.2})",
                    c.query_phrase, c.place_phrase, c.similarity
                )
            })
            .collect();
        parts.push(format!(
            "Matched {} of {nq} query objects: {}.",
            e.correspondences.len(),
            list(&items, max)
        ));
    }

    if !query.edges.is_empty() {
        let phrase_of = |id: &str| {
            query
                .nodes
                .iter()
                .find(|n| n.id == id)
                .map_or_else(|| id.to_owned(), Node::phrase)
        };
        let n = e.matched_edges.len();
        if n == 0 {
            parts.push("No query relations agree.".to_owned());
        } else {
            let items: Vec<String> = e
                .matched_edges
                .iter()
                .map(|m| {
                    format!(
                        "{} {} {}",
                        phrase_of(&m.query_edge.source),
                        m.query_edge.relation,
                        phrase_of(&m.query_edge.target)
                    )
                })
                .collect();
            let verb = if n == 1 {
                "relation agrees"
            } else {
                "relations agree"
            };
            parts.push(format!("{n} {verb} ({}).", list(&items, max)));
        }
    }

    if !e.unmatched_query_nodes.is_empty() {
        let items: Vec<String> = e
            .unmatched_query_nodes
            .iter()
            .map(|n| n.phrase.clone())
            .collect();
        parts.push(format!("Not found at this place: {}.", list(&items, max)));
    }

    let s = &e.score;
    if let Some(v) = &s.views {
        parts.push(format!(
            "Lexical {:.3} = {:.2} × whole place {:.3} + {:.2} × {} views side by side {:.3}.",
            s.lexical,
            1.0 - v.weight,
            v.place,
            v.weight,
            v.views,
            v.mean
        ));
    }
    if s.lexical_weight > 0.0 {
        parts.push(format!(
            "Score {:.3} = {:.2} × semantic {:.3} + {:.2} × lexical {:.3} + {:.2} × structural {:.3}.",
            s.final_score,
            s.alpha * (1.0 - s.lexical_weight),
            s.semantic,
            s.alpha * s.lexical_weight,
            s.lexical,
            1.0 - s.alpha,
            s.structural
        ));
    } else {
        parts.push(format!(
            "Score {:.3} = {:.2} × semantic {:.3} + {:.2} × structural {:.3}.",
            s.final_score,
            s.alpha,
            s.semantic,
            1.0 - s.alpha,
            s.structural
        ));
    }
    parts.join(" ")
}
