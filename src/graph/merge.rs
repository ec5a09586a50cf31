//! Frames → one place graph (the paper's "Scene Graph Construction and Aggregation").
//!
//! Nodes of different frames that carry the same label and whose attribute texts (attributes
//! joined by spaces) have a TF-IDF cosine of at least [`MergeOptions::threshold`] are the same
//! object: they become one node with the union of their attributes. Edges are remapped to the
//! merged nodes, self-loops are dropped and duplicate edges (same source, target and relation)
//! become one edge carrying the union of their provenance.
//!
//! The TF-IDF vocabulary is fitted on the attribute texts of all nodes of the frames being merged,
//! with scikit-learn's `TfidfVectorizer()` defaults (see [`crate::graph::tfidf`]).
//!
//! # Canonical output
//! The result depends only on the *set* of frames, never on their order: the same frames in any
//! order give byte-identical `serde_json::to_string` output.
//! - Frames are identified by [`Frame::id`] (never by position) and processed sorted by id. Frames
//!   sharing an id count once (if their graphs differ, the one with the smallest canonical JSON is
//!   kept, so even that choice is order-free).
//! - Merging is decided on the original (pre-merge) nodes: all candidate pairs are scored first,
//!   then linked in a fixed order — higher cosine first, ties broken by (frame id, node position).
//! - Merged nodes are sorted by (label, attributes, provenance, members) and named `n1`, `n2`, ….
//! - Edges are sorted by (source, target, relation), with nodes compared by their number
//!   (`n2` before `n10`).
//! - `frames` on nodes and edges lists the sorted, deduplicated ids of the frames they come from.
//!
//! # Policies
//! - **Same frame**: two nodes of one frame are different objects (the describer listed them
//!   separately), so they never merge, neither directly nor through a node of another frame. This
//!   is single linkage with a cannot-link constraint: a link between two groups is skipped if the
//!   groups share a frame. With "tree (tall palm)" and "tree (short palm)" in one view and
//!   "tree (tall palm)" in the next, the latter joins the more similar of the two, and the two
//!   trees of the first view stay two trees.
//! - **Empty attributes**: a node without attribute terms has the zero TF-IDF vector (cosine 0
//!   with everything, as in scikit-learn), and a pair needs a positive cosine as well as
//!   `cosine >= threshold` — so attribute-less nodes never merge, whatever the threshold. The four
//!   views of a 360° capture look in different directions, so "a utility pole" in view 1 and
//!   "a utility pole" in view 3 are more often two poles than one; merging bare labels would also
//!   collapse every place's generic "building" and "tree" mentions into hubs that make places look
//!   alike. Keeping them apart preserves the counts, and query graphs are built the same way.
//! - **Attribute union order**: by the number of frames that mention the attribute (descending),
//!   then alphabetically — the most corroborated description comes first. Attributes are compared
//!   as exact strings (frames are expected to be normalised).
//! - Edges whose endpoints are not nodes of their frame are ignored.

use std::cmp::Ordering;
use std::collections::{BTreeMap, BTreeSet, HashMap};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::graph::tfidf::{TfidfModel, TfidfOptions, cosine};
use crate::graph::{Edge, Node, SceneGraph};

/// The paper's merge threshold.
pub const DEFAULT_THRESHOLD: f64 = 0.7;

/// One view's scene graph (already normalised), with a stable id used for provenance.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    pub id: String,
    pub graph: SceneGraph,
}

impl Frame {
    /// A frame identified by its content ([`frame_content_id`]).
    pub fn new(graph: SceneGraph) -> Self {
        Self {
            id: frame_content_id(&graph),
            graph,
        }
    }

    pub fn with_id(id: impl Into<String>, graph: SceneGraph) -> Self {
        Self {
            id: id.into(),
            graph,
        }
    }
}

/// `"f"` + the first 12 hex digits of the SHA-256 of the graph's canonical JSON (nodes sorted by
/// id, edges by (source, target, relation)): stable across runs and across the order in which
/// nodes and edges are listed.
pub fn frame_content_id(graph: &SceneGraph) -> String {
    let digest = Sha256::digest(canonical_json(graph).as_bytes());
    let mut id = String::with_capacity(13);
    id.push('f');
    for byte in &digest[..6] {
        id.push_str(&format!("{byte:02x}"));
    }
    id
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MergeOptions {
    /// Minimum TF-IDF cosine of the attribute texts for two same-label nodes to merge.
    pub threshold: f64,
}

impl Default for MergeOptions {
    fn default() -> Self {
        Self {
            threshold: DEFAULT_THRESHOLD,
        }
    }
}

/// A node of one input frame. Mentions are listed by (frame id, node position), so their index
/// is a canonical key.
struct Mention<'a> {
    frame: usize,
    node: &'a Node,
}

/// Merge the frames of one place into a single canonical place graph (see the module docs).
pub fn merge_frames(frames: &[Frame], options: &MergeOptions) -> SceneGraph {
    let frames = unique_frames(frames);
    let mentions: Vec<Mention> = frames
        .iter()
        .enumerate()
        .flat_map(|(frame, f)| {
            f.graph
                .nodes
                .iter()
                .map(move |node| Mention { frame, node })
        })
        .collect();

    let groups = link(&mentions, options.threshold);
    let mut merged: Vec<MergedNode> = groups
        .into_iter()
        .map(|members| MergedNode::new(&mentions, members))
        .collect();
    merged.sort_by(MergedNode::canonical_cmp);

    // (frame, node id) → output node number.
    let mut output_of: Vec<HashMap<&str, usize>> = vec![HashMap::new(); frames.len()];
    for (out, node) in merged.iter().enumerate() {
        for &m in &node.members {
            output_of[mentions[m].frame]
                .entry(mentions[m].node.id.as_str())
                .or_insert(out);
        }
    }

    let mut edges: BTreeMap<(usize, usize, &str), BTreeSet<usize>> = BTreeMap::new();
    for (frame, f) in frames.iter().enumerate() {
        for edge in &f.graph.edges {
            let ids = &output_of[frame];
            let (Some(&source), Some(&target)) =
                (ids.get(edge.source.as_str()), ids.get(edge.target.as_str()))
            else {
                continue;
            };
            if source != target {
                edges
                    .entry((source, target, edge.relation.as_str()))
                    .or_default()
                    .insert(frame);
            }
        }
    }

    let frame_ids = |set: &BTreeSet<usize>| -> Vec<String> {
        set.iter().map(|&f| frames[f].id.clone()).collect()
    };
    SceneGraph {
        nodes: merged
            .iter()
            .enumerate()
            .map(|(out, node)| Node {
                id: node_id(out),
                label: node.label.to_string(),
                attributes: node.attributes.iter().map(|a| a.to_string()).collect(),
                frames: frame_ids(&node.frames),
            })
            .collect(),
        edges: edges
            .into_iter()
            .map(|((source, target, relation), in_frames)| Edge {
                source: node_id(source),
                target: node_id(target),
                relation: relation.to_string(),
                frames: frame_ids(&in_frames),
            })
            .collect(),
    }
}

fn node_id(index: usize) -> String {
    format!("n{}", index + 1)
}

/// Frames sorted by id, one per id.
fn unique_frames(frames: &[Frame]) -> Vec<&Frame> {
    let mut sorted: Vec<&Frame> = frames.iter().collect();
    sorted.sort_by(|a, b| a.id.cmp(&b.id));
    sorted
        .chunk_by(|a, b| a.id == b.id)
        .map(|same_id| match same_id {
            [only] => *only,
            _ => same_id
                .iter()
                .copied()
                .min_by_key(|f| canonical_json(&f.graph))
                .expect("chunks are non-empty"),
        })
        .collect()
}

/// Group the mentions into objects: single linkage over the same-label pairs with a positive
/// cosine of at least `threshold`, strongest pairs first, never joining two groups that share a
/// frame. Returns the groups (mention indices, ascending).
fn link(mentions: &[Mention], threshold: f64) -> Vec<Vec<usize>> {
    let texts: Vec<String> = mentions
        .iter()
        .map(|m| m.node.attributes.join(" "))
        .collect();
    let (_, vectors) = TfidfModel::fit_transform(&texts, TfidfOptions::default());

    let mut by_label: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    for (i, m) in mentions.iter().enumerate() {
        by_label.entry(m.node.label.as_str()).or_default().push(i);
    }
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for same_label in by_label.values() {
        for (k, &i) in same_label.iter().enumerate() {
            for &j in &same_label[k + 1..] {
                if mentions[i].frame == mentions[j].frame {
                    continue;
                }
                let sim = cosine(&vectors[i], &vectors[j]);
                if sim > 0.0 && sim >= threshold {
                    pairs.push((sim, i, j));
                }
            }
        }
    }
    // Mention indices follow (frame id, node position), so this order is canonical.
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0).then((a.1, a.2).cmp(&(b.1, b.2))));

    let mut group_of: Vec<usize> = (0..mentions.len()).collect();
    let mut groups: Vec<Vec<usize>> = (0..mentions.len()).map(|i| vec![i]).collect();
    for (_, i, j) in pairs {
        let (gi, gj) = (group_of[i], group_of[j]);
        if gi == gj {
            continue;
        }
        let shares_frame = groups[gi].iter().any(|&a| {
            groups[gj]
                .iter()
                .any(|&b| mentions[a].frame == mentions[b].frame)
        });
        if shares_frame {
            continue;
        }
        let (keep, absorb) = if groups[gi].len() >= groups[gj].len() {
            (gi, gj)
        } else {
            (gj, gi)
        };
        let moved = std::mem::take(&mut groups[absorb]);
        for &m in &moved {
            group_of[m] = keep;
        }
        groups[keep].extend(moved);
    }
    groups
        .into_iter()
        .filter(|g| !g.is_empty())
        .map(|mut g| {
            g.sort_unstable();
            g
        })
        .collect()
}

/// One object of the place graph, before it gets its id.
struct MergedNode<'a> {
    label: &'a str,
    attributes: Vec<&'a str>,
    /// Frame indices (frames are sorted by id, so this is the id order).
    frames: BTreeSet<usize>,
    /// Mention indices, ascending: (frame id, node position) order.
    members: Vec<usize>,
}

impl<'a> MergedNode<'a> {
    fn new(mentions: &[Mention<'a>], members: Vec<usize>) -> Self {
        let mut seen_in: BTreeMap<&'a str, BTreeSet<usize>> = BTreeMap::new();
        for &m in &members {
            for attribute in &mentions[m].node.attributes {
                seen_in
                    .entry(attribute.as_str())
                    .or_default()
                    .insert(mentions[m].frame);
            }
        }
        let mut counted: Vec<(&str, usize)> =
            seen_in.into_iter().map(|(a, f)| (a, f.len())).collect();
        counted.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(b.0)));
        Self {
            label: mentions[members[0]].node.label.as_str(),
            attributes: counted.into_iter().map(|(a, _)| a).collect(),
            frames: members.iter().map(|&m| mentions[m].frame).collect(),
            members,
        }
    }

    /// Label, attributes, provenance, then members: members are unique to a node, so this is a
    /// total order and the numbering does not depend on the input order.
    fn canonical_cmp(a: &Self, b: &Self) -> Ordering {
        (a.label, &a.attributes, &a.frames, &a.members).cmp(&(
            b.label,
            &b.attributes,
            &b.frames,
            &b.members,
        ))
    }
}

/// The graph's JSON with nodes sorted by id and edges by (source, target, relation).
fn canonical_json(graph: &SceneGraph) -> String {
    let mut graph = graph.clone();
    graph.nodes.sort_by(|a, b| {
        (&a.id, &a.label, &a.attributes, &a.frames).cmp(&(
            &b.id,
            &b.label,
            &b.attributes,
            &b.frames,
        ))
    });
    graph.edges.sort_by(|a, b| {
        (&a.source, &a.target, &a.relation, &a.frames).cmp(&(
            &b.source,
            &b.target,
            &b.relation,
            &b.frames,
        ))
    });
    serde_json::to_string(&graph).expect("scene graphs serialise")
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn node(id: &str, label: &str, attrs: &[&str]) -> Node {
        Node::new(id, label, attrs.iter().map(|s| s.to_string()).collect())
    }

    fn frame(id: &str, nodes: Vec<Node>, edges: Vec<Edge>) -> Frame {
        Frame::with_id(id, SceneGraph { nodes, edges })
    }

    fn summary(g: &SceneGraph) -> Vec<(String, Vec<String>, Vec<String>)> {
        g.nodes
            .iter()
            .map(|n| (n.label.clone(), n.attributes.clone(), n.frames.clone()))
            .collect()
    }

    fn strings(items: &[&str]) -> Vec<String> {
        items.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn merges_similar_attributes_and_unions_them() {
        let frames = [
            frame(
                "a",
                vec![node("1", "building", &["tall", "red brick"])],
                vec![],
            ),
            frame(
                "b",
                vec![node("1", "building", &["red brick", "tall", "old"])],
                vec![],
            ),
        ];
        // Vocabulary {brick, old, red, tall}, n = 2: idf = 1 for the shared terms and
        // ln(3/2) + 1 = 1.405465 for "old": cosine = 3 / sqrt(3 * (3 + 1.405465²)) = 0.776.
        let g = merge_frames(&frames, &MergeOptions::default());
        assert_eq!(
            summary(&g),
            vec![(
                "building".into(),
                strings(&["red brick", "tall", "old"]),
                strings(&["a", "b"])
            )]
        );
        assert_eq!(g.nodes[0].id, "n1");
    }

    #[test]
    fn threshold_decides() {
        // "red brick" vs "red glass": idf(red) = 1, idf(brick) = idf(glass) = ln(3/2) + 1,
        // cosine = 1 / (1 + 1.405465²) = 0.336097.
        let frames = [
            frame("a", vec![node("1", "building", &["red brick"])], vec![]),
            frame("b", vec![node("1", "building", &["red glass"])], vec![]),
        ];
        let below = merge_frames(&frames, &MergeOptions::default());
        assert_eq!(below.nodes.len(), 2);
        let idf = (1.5f64).ln() + 1.0;
        let cos = 1.0 / (1.0 + idf * idf);
        assert!((cos - 0.336097).abs() < 1e-6);
        let at = merge_frames(
            &frames,
            &MergeOptions {
                threshold: cos - 1e-12,
            },
        );
        assert_eq!(
            summary(&at),
            vec![(
                "building".into(),
                strings(&["red brick", "red glass"]),
                strings(&["a", "b"])
            )]
        );
        let above = merge_frames(
            &frames,
            &MergeOptions {
                threshold: cos + 1e-9,
            },
        );
        assert_eq!(above.nodes.len(), 2);
    }

    #[test]
    fn different_labels_never_merge() {
        let frames = [
            frame("a", vec![node("1", "building", &["white"])], vec![]),
            frame("b", vec![node("1", "house", &["white"])], vec![]),
        ];
        let g = merge_frames(&frames, &MergeOptions { threshold: 0.0 });
        assert_eq!(g.nodes.len(), 2);
        assert_eq!(g.nodes[0].label, "building");
        assert_eq!(g.nodes[1].label, "house");
    }

    #[test]
    fn nodes_of_one_frame_never_merge() {
        let one = frame(
            "a",
            vec![
                node("1", "tree", &["tall palm"]),
                node("2", "tree", &["tall palm"]),
            ],
            vec![Edge::new("1", "2", "left of")],
        );
        let g = merge_frames(std::slice::from_ref(&one), &MergeOptions::default());
        assert_eq!(g.nodes.len(), 2);
        assert_eq!(g.edges, vec![edge("n1", "n2", "left of", &["a"])]);

        // Nor through a node of another frame: it joins the more similar one only.
        let frames = [
            frame(
                "a",
                vec![
                    node("1", "tree", &["short palm"]),
                    node("2", "tree", &["tall palm"]),
                ],
                vec![],
            ),
            frame("b", vec![node("1", "tree", &["tall palm"])], vec![]),
        ];
        let g = merge_frames(&frames, &MergeOptions { threshold: 0.1 });
        assert_eq!(
            summary(&g),
            vec![
                ("tree".into(), strings(&["short palm"]), strings(&["a"])),
                ("tree".into(), strings(&["tall palm"]), strings(&["a", "b"])),
            ]
        );
    }

    #[test]
    fn attribute_less_nodes_never_merge() {
        let frames = [
            frame("a", vec![node("1", "utility pole", &[])], vec![]),
            frame("b", vec![node("1", "utility pole", &[])], vec![]),
            // Only one-character tokens: the zero vector too.
            frame("c", vec![node("1", "utility pole", &["a"])], vec![]),
            frame("d", vec![node("1", "utility pole", &["a"])], vec![]),
        ];
        for threshold in [0.7, 0.0, -1.0] {
            let g = merge_frames(&frames, &MergeOptions { threshold });
            assert_eq!(g.nodes.len(), 4, "threshold {threshold}");
        }
    }

    fn edge(s: &str, t: &str, r: &str, frames: &[&str]) -> Edge {
        let mut e = Edge::new(s, t, r);
        e.frames = strings(frames);
        e
    }

    #[test]
    fn edges_are_remapped_deduplicated_and_sorted() {
        let frames = [
            frame(
                "b",
                vec![
                    node("7", "tree", &["palm"]),
                    node("8", "building", &["glass tower"]),
                    node("9", "sign", &["verizon"]),
                ],
                vec![
                    Edge::new("8", "7", "left of"),
                    Edge::new("9", "7", "near"),
                    Edge::new("7", "7", "near"),  // self-loop: dropped
                    Edge::new("7", "99", "near"), // dangling: ignored
                ],
            ),
            frame(
                "a",
                vec![
                    node("1", "building", &["glass tower"]),
                    node("2", "tree", &["palm"]),
                ],
                vec![
                    Edge::new("1", "2", "left of"),
                    Edge::new("2", "1", "right of"),
                ],
            ),
        ];
        let g = merge_frames(&frames, &MergeOptions::default());
        assert_eq!(
            summary(&g),
            vec![
                (
                    "building".into(),
                    strings(&["glass tower"]),
                    strings(&["a", "b"])
                ),
                ("sign".into(), strings(&["verizon"]), strings(&["b"])),
                ("tree".into(), strings(&["palm"]), strings(&["a", "b"])),
            ]
        );
        assert_eq!(
            g.edges,
            vec![
                edge("n1", "n3", "left of", &["a", "b"]),
                edge("n2", "n3", "near", &["b"]),
                edge("n3", "n1", "right of", &["a"]),
            ]
        );
    }

    #[test]
    fn attributes_ordered_by_frame_count_then_alphabetically() {
        let frames = [
            frame(
                "a",
                vec![node("1", "building", &["tall", "brick", "red"])],
                vec![],
            ),
            frame(
                "b",
                vec![node("1", "building", &["tall", "brick", "arched"])],
                vec![],
            ),
            frame(
                "c",
                vec![node("1", "building", &["tall", "brick", "red"])],
                vec![],
            ),
        ];
        // cosine(a, b) = cosine(b, c) = 0.474 (idf 1 for tall/brick, 1.288 red, 1.693 arched).
        let g = merge_frames(&frames, &MergeOptions { threshold: 0.45 });
        assert_eq!(g.nodes.len(), 1);
        assert_eq!(
            g.nodes[0].attributes,
            strings(&["brick", "tall", "red", "arched"])
        );
    }

    #[test]
    fn duplicate_frames_count_once() {
        let a = frame(
            "a",
            vec![
                node("1", "tree", &["palm"]),
                node("2", "sign", &["verizon"]),
            ],
            vec![Edge::new("1", "2", "left of")],
        );
        let once = merge_frames(std::slice::from_ref(&a), &MergeOptions::default());
        let twice = merge_frames(&[a.clone(), a.clone()], &MergeOptions::default());
        assert_eq!(once, twice);
        assert_eq!(twice.nodes[0].frames, strings(&["a"]));

        // Same id, different content: the choice does not depend on the order.
        let other = frame("a", vec![node("1", "tree", &["oak"])], vec![]);
        let ab = merge_frames(&[a.clone(), other.clone()], &MergeOptions::default());
        let ba = merge_frames(&[other, a], &MergeOptions::default());
        assert_eq!(ab, ba);
        assert_eq!(ab.nodes.len(), 1);
    }

    #[test]
    fn content_ids_are_stable() {
        let g = SceneGraph {
            nodes: vec![node("1", "tree", &["palm"]), node("2", "sign", &[])],
            edges: vec![
                Edge::new("1", "2", "left of"),
                Edge::new("2", "1", "right of"),
            ],
        };
        let id = frame_content_id(&g);
        assert_eq!(id.len(), 13);
        assert!(id.starts_with('f') && id[1..].chars().all(|c| c.is_ascii_hexdigit()));
        let mut reordered = g.clone();
        reordered.nodes.reverse();
        reordered.edges.reverse();
        assert_eq!(frame_content_id(&reordered), id);
        let mut changed = g.clone();
        changed.nodes[0].attributes.push("tall".into());
        assert_ne!(frame_content_id(&changed), id);
        assert_eq!(Frame::new(g.clone()).id, id);
    }

    #[test]
    fn empty_input_gives_empty_graph() {
        let g = merge_frames(&[], &MergeOptions::default());
        assert_eq!(
            serde_json::to_string(&g).unwrap(),
            r#"{"nodes":[],"edges":[]}"#
        );
    }

    const LABELS: [&str; 3] = ["tree", "building", "sign"];
    const ATTRIBUTES: [&str; 6] = ["red", "tall", "brick", "glass", "old palm", "a"];
    const RELATIONS: [&str; 3] = ["left of", "right of", "near"];

    fn arb_frame() -> impl Strategy<Value = Frame> {
        let nodes = prop::collection::vec(
            (
                0..LABELS.len(),
                prop::collection::vec(0..ATTRIBUTES.len(), 0..4),
            ),
            0..6,
        );
        let edges = prop::collection::vec((0..6usize, 0..6usize, 0..RELATIONS.len()), 0..6);
        (nodes, edges, prop::option::of(0..3u8)).prop_map(|(nodes, edges, id)| {
            let n = nodes.len();
            let graph = SceneGraph {
                nodes: nodes
                    .into_iter()
                    .enumerate()
                    .map(|(i, (label, attrs))| {
                        let mut attributes: Vec<String> = Vec::new();
                        for a in attrs {
                            if !attributes.iter().any(|x| x == ATTRIBUTES[a]) {
                                attributes.push(ATTRIBUTES[a].to_string());
                            }
                        }
                        Node::new(i.to_string(), LABELS[label], attributes)
                    })
                    .collect(),
                edges: edges
                    .into_iter()
                    .filter(|&(s, t, _)| s < n && t < n)
                    .map(|(s, t, r)| Edge::new(s.to_string(), t.to_string(), RELATIONS[r]))
                    .collect(),
            };
            match id {
                // Some frames share an explicit id, to exercise deduplication.
                Some(k) => Frame::with_id(format!("v{k}"), graph),
                None => Frame::new(graph),
            }
        })
    }

    proptest! {
        #[test]
        fn frame_order_does_not_matter(
            (frames, shuffled) in prop::collection::vec(arb_frame(), 0..6)
                .prop_flat_map(|f| (Just(f.clone()), Just(f).prop_shuffle())),
            threshold in prop::sample::select(vec![0.0, 0.3, 0.5, 0.7, 1.0]),
        ) {
            let options = MergeOptions { threshold };
            let a = serde_json::to_string(&merge_frames(&frames, &options)).unwrap();
            let b = serde_json::to_string(&merge_frames(&shuffled, &options)).unwrap();
            prop_assert_eq!(a, b);
        }
    }
}
