//! Graphviz DOT of an [`Explanation`]: the query and the place graph side by side, with
//! their correspondences.

use std::fmt::Write as _;

use petgraph::graph::{DiGraph, NodeIndex};
use petgraph::visit::EdgeRef as _;

use super::Explanation;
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

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    Query,
    Place,
}

struct DotNode {
    side: Side,
    index: usize,
    label: String,
}

enum DotEdge {
    Relation { label: String, matched: bool },
    Correspondence(f64),
}

impl Explanation {
    /// Graphviz DOT of the two graphs side by side: a `cluster_query` and a `cluster_place`
    /// subgraph (node labels = phrases, edge labels = relations, agreeing query relations in
    /// bold), with dashed, undirected edges labelled with the similarity linking
    /// corresponding nodes.
    ///
    /// `query` and `place` must be the graphs this explanation was built from. Edges whose
    /// endpoints are not nodes of their graph are skipped.
    pub fn to_dot(&self, query: &SceneGraph, place: &SceneGraph) -> String {
        let mut g: DiGraph<DotNode, DotEdge> = DiGraph::new();
        let add_side = |g: &mut DiGraph<DotNode, DotEdge>, side: Side, sg: &SceneGraph| {
            let ids: Vec<NodeIndex> = sg
                .nodes
                .iter()
                .enumerate()
                .map(|(index, n)| {
                    g.add_node(DotNode {
                        side,
                        index,
                        label: n.phrase(),
                    })
                })
                .collect();
            let by_id = |id: &str| sg.index_of(id).map(|i| ids[i]);
            for e in &sg.edges {
                if let (Some(s), Some(t)) = (by_id(&e.source), by_id(&e.target)) {
                    let matched = side == Side::Query
                        && self.matched_edges.iter().any(|m| {
                            m.query_edge.source == e.source
                                && m.query_edge.target == e.target
                                && m.query_edge.relation == e.relation
                        });
                    g.add_edge(
                        s,
                        t,
                        DotEdge::Relation {
                            label: e.relation.clone(),
                            matched,
                        },
                    );
                }
            }
            ids
        };
        let q_ids = add_side(&mut g, Side::Query, query);
        let p_ids = add_side(&mut g, Side::Place, place);
        for c in &self.correspondences {
            if let (Some(qi), Some(pi)) =
                (query.index_of(&c.query_node), place.index_of(&c.place_node))
            {
                g.add_edge(q_ids[qi], p_ids[pi], DotEdge::Correspondence(c.similarity));
            }
        }

        let name = |n: &DotNode| match n.side {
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
                if let DotEdge::Relation { label, matched } = e.weight()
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
            if let DotEdge::Correspondence(s) = e.weight() {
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
