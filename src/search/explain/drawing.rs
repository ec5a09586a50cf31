//! The drawing model of an [`Explanation`], shared by its DOT and SVG renderings: the query
//! and the place graph side by side, with the correspondences linking them.

use petgraph::graph::{DiGraph, NodeIndex};

use super::Explanation;
use crate::graph::SceneGraph;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Side {
    Query,
    Place,
}

pub(super) struct DrawNode {
    pub side: Side,
    /// Position in its own graph's node list.
    pub index: usize,
    /// The node's phrase (label with its attributes).
    pub label: String,
    /// Whether a correspondence links it to the other side.
    pub matched: bool,
}

pub(super) enum DrawEdge {
    /// A relation of one graph; `matched` = an agreeing query relation.
    Relation { label: String, matched: bool },
    /// A query node's correspondence, with its similarity.
    Correspondence(f64),
}

pub(super) type SideBySide = DiGraph<DrawNode, DrawEdge>;

impl Explanation {
    /// `query` and `place` must be the graphs this explanation was built from. Edges whose
    /// endpoints are not nodes of their graph are skipped.
    pub(super) fn side_by_side(&self, query: &SceneGraph, place: &SceneGraph) -> SideBySide {
        let mut g = SideBySide::new();
        let add_side = |g: &mut SideBySide, side: Side, sg: &SceneGraph| {
            let ids: Vec<NodeIndex> = sg
                .nodes
                .iter()
                .enumerate()
                .map(|(index, n)| {
                    let matched = self.correspondences.iter().any(|c| match side {
                        Side::Query => c.query_node == n.id,
                        Side::Place => c.place_node == n.id,
                    });
                    g.add_node(DrawNode {
                        side,
                        index,
                        label: n.phrase(),
                        matched,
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
                        DrawEdge::Relation {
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
                g.add_edge(q_ids[qi], p_ids[pi], DrawEdge::Correspondence(c.similarity));
            }
        }
        g
    }
}
