//! Graphviz DOT of an [`Explanation`]: the query and the place graph side by side, with
//! their correspondences.

use std::fmt::Write as _;

use petgraph::visit::EdgeRef as _;

use super::Explanation;
use super::drawing::{DrawEdge, DrawNode, Side};
use crate::graph::SceneGraph;

/// Escapes a string for a double-quoted DOT identifier.
fn dot_escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '\\' => out.push_str("\\\\"),
            '"' => out.push_str("\\\""),
            '\n' => out.push_str("\\n"),
            '\r' => {}
            c => out.push(c),
        }
    }
    out
}

impl Explanation {
    /// Graphviz DOT of the two graphs side by side: a `cluster_query` and a `cluster_place`
    /// subgraph (node labels = phrases, edge labels = relations, agreeing query relations in
    /// bold), with dashed, undirected edges labelled with the similarity linking
    /// corresponding nodes.
    ///
    /// `query` and `place` must be the graphs this explanation was built from.
    pub fn to_dot(&self, query: &SceneGraph, place: &SceneGraph) -> String {
        let g = self.side_by_side(query, place);
        let name = |n: &DrawNode| match n.side {
            Side::Query => format!("q{}", n.index),
            Side::Place => format!("p{}", n.index),
        };
        let mut out = String::from("digraph explanation {\n");
        out.push_str("  rankdir=LR;\n  node [shape=box];\n");
        for (side, cluster, title) in [
            (Side::Query, "cluster_query", "query"),
            (Side::Place, "cluster_place", "place"),
        ] {
            let _ = writeln!(out, "  subgraph {cluster} {{");
            let _ = writeln!(out, "    label=\"{title}\";");
            for ix in g.node_indices().filter(|&ix| g[ix].side == side) {
                let n = &g[ix];
                let _ = writeln!(out, "    {} [label=\"{}\"];", name(n), dot_escape(&n.label));
            }
            for e in g.edge_references() {
                if let DrawEdge::Relation { label, matched } = e.weight()
                    && g[e.source()].side == side
                {
                    let bold = if *matched { ", style=bold" } else { "" };
                    let _ = writeln!(
                        out,
                        "    {} -> {} [label=\"{}\"{bold}];",
                        name(&g[e.source()]),
                        name(&g[e.target()]),
                        dot_escape(label)
                    );
                }
            }
            out.push_str("  }\n");
        }
        for e in g.edge_references() {
            if let DrawEdge::Correspondence(s) = e.weight() {
                let _ = writeln!(
                    out,
                    "  {} -> {} [style=dashed, dir=none, constraint=false, label=\"{s:.2}\"];",
                    name(&g[e.source()]),
                    name(&g[e.target()])
                );
            }
        }
        out.push_str("}\n");
        out
    }
}
