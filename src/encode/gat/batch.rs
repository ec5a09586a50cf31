//! Packing scene graphs into one disjoint graph of tensors.

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor};

use super::{GatError, PhraseFeatures, Result};
use crate::graph::SceneGraph;

/// A batch of scene graphs as one disjoint graph.
///
/// Nodes of graph `g` follow those of graph `g-1` (node offset per graph); `graph_index[n]` is the
/// graph of node `n`. `edge_index` lists message edges `src → dst` in global node indices: every
/// scene-graph edge `source → target`, followed (when built with `bidirectional`) by its reverse
/// `target → source` with the same relation feature. Self-loops are *not* included: each GAT layer
/// adds its own. Edges whose endpoints are unknown node ids, and input self-loops, are dropped.
#[derive(Debug, Clone)]
pub struct GraphTensors {
    /// `[N, in_dim]`: the phrase vector of each node (`Node::phrase()`).
    pub node_features: Tensor,
    /// `(src, dst)`, each of length `E`.
    pub edge_index: (Vec<u32>, Vec<u32>),
    /// `[E, edge_dim]`: the phrase vector of each edge's relation.
    pub edge_features: Tensor,
    /// Graph of every node, length `N`, non-decreasing.
    pub graph_index: Vec<u32>,
    /// Number of graphs (some may have no nodes).
    pub num_graphs: usize,
}

impl GraphTensors {
    /// Builds the batch, encoding every distinct phrase (node phrases and relations) once.
    pub fn from_graphs<'a, I, F>(
        graphs: I,
        features: &F,
        bidirectional: bool,
        dtype: DType,
        device: &Device,
    ) -> Result<Self>
    where
        I: IntoIterator<Item = &'a SceneGraph>,
        F: PhraseFeatures + ?Sized,
    {
        let mut phrases: Vec<String> = Vec::new();
        let mut phrase_ids: HashMap<String, usize> = HashMap::new();
        let mut intern = |p: String| -> usize {
            if let Some(&i) = phrase_ids.get(&p) {
                return i;
            }
            phrases.push(p.clone());
            phrase_ids.insert(p, phrases.len() - 1);
            phrases.len() - 1
        };

        let mut node_phrase = Vec::new();
        let mut graph_index = Vec::new();
        let (mut src, mut dst, mut edge_phrase) = (Vec::new(), Vec::new(), Vec::new());
        let mut num_graphs = 0usize;
        for (g, graph) in graphs.into_iter().enumerate() {
            num_graphs += 1;
            let offset = node_phrase.len();
            let mut local: HashMap<&str, usize> = HashMap::with_capacity(graph.nodes.len());
            for (i, node) in graph.nodes.iter().enumerate() {
                local.entry(node.id.as_str()).or_insert(offset + i);
                node_phrase.push(intern(node.phrase()));
                graph_index.push(u32::try_from(g).map_err(too_big)?);
            }
            let (mut rsrc, mut rdst, mut rphrase) = (Vec::new(), Vec::new(), Vec::new());
            for edge in &graph.edges {
                let (Some(&s), Some(&t)) = (
                    local.get(edge.source.as_str()),
                    local.get(edge.target.as_str()),
                ) else {
                    continue;
                };
                if s == t {
                    continue;
                }
                let p = intern(edge.relation.clone());
                let (s, t) = (
                    u32::try_from(s).map_err(too_big)?,
                    u32::try_from(t).map_err(too_big)?,
                );
                src.push(s);
                dst.push(t);
                edge_phrase.push(p);
                if bidirectional {
                    rsrc.push(t);
                    rdst.push(s);
                    rphrase.push(p);
                }
            }
            src.extend(rsrc);
            dst.extend(rdst);
            edge_phrase.extend(rphrase);
        }

        let dim = features.dim();
        let vectors = if phrases.is_empty() {
            Vec::new()
        } else {
            let refs: Vec<&str> = phrases.iter().map(String::as_str).collect();
            features.features(&refs).map_err(GatError::Features)?
        };
        if vectors.len() != phrases.len() {
            return Err(GatError::InvalidInput(format!(
                "phrase features returned {} vectors for {} phrases",
                vectors.len(),
                phrases.len()
            )));
        }
        if let Some(v) = vectors.iter().find(|v| v.len() != dim) {
            return Err(GatError::DimMismatch {
                what: format!("a phrase vector from `{}`", features.id()),
                expected: dim,
                found: v.len(),
            });
        }
        let gather = |ids: &[usize]| -> Result<Tensor> {
            let mut flat = Vec::with_capacity(ids.len() * dim);
            for &i in ids {
                flat.extend_from_slice(&vectors[i]);
            }
            Ok(Tensor::from_vec(flat, (ids.len(), dim), device)?.to_dtype(dtype)?)
        };
        Ok(Self {
            node_features: gather(&node_phrase)?,
            edge_index: (src, dst),
            edge_features: gather(&edge_phrase)?,
            graph_index,
            num_graphs,
        })
    }

    pub fn num_nodes(&self) -> usize {
        self.graph_index.len()
    }

    pub fn num_edges(&self) -> usize {
        self.edge_index.0.len()
    }

    /// Number of nodes of every graph.
    pub fn node_counts(&self) -> Vec<usize> {
        let mut counts = vec![0usize; self.num_graphs];
        for &g in &self.graph_index {
            counts[g as usize] += 1;
        }
        counts
    }

    /// Checks shapes and index ranges (useful for hand-built batches).
    pub fn check(&self, in_dim: usize, edge_dim: usize) -> Result<()> {
        let n = self.num_nodes();
        let e = self.num_edges();
        let bad = |m: String| Err(GatError::InvalidInput(m));
        if self.node_features.dims() != [n, in_dim] {
            return bad(format!(
                "node_features has shape {:?}, expected [{n}, {in_dim}]",
                self.node_features.dims()
            ));
        }
        if self.edge_features.dims() != [e, edge_dim] || self.edge_index.1.len() != e {
            return bad(format!(
                "edge_features has shape {:?} for {e} edges, expected [{e}, {edge_dim}]",
                self.edge_features.dims()
            ));
        }
        if let Some(&i) = self
            .edge_index
            .0
            .iter()
            .chain(&self.edge_index.1)
            .find(|&&i| i as usize >= n)
        {
            return bad(format!("edge endpoint {i} out of range ({n} nodes)"));
        }
        if self.graph_index.windows(2).any(|w| w[0] > w[1])
            || self
                .graph_index
                .last()
                .is_some_and(|&g| g as usize >= self.num_graphs)
        {
            return bad("graph_index must be non-decreasing and < num_graphs".into());
        }
        Ok(())
    }
}

fn too_big<E>(_: E) -> GatError {
    GatError::InvalidInput("batch too large for u32 indices".into())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encode::gat::HashedBagOfWords;
    use crate::graph::{Edge, Node};

    fn graph(n: usize, edges: &[(usize, usize, &str)]) -> SceneGraph {
        SceneGraph {
            nodes: (0..n)
                .map(|i| Node::new(format!("n{i}"), format!("thing{i}"), vec![]))
                .collect(),
            edges: edges
                .iter()
                .map(|&(s, t, r)| Edge::new(format!("n{s}"), format!("n{t}"), r))
                .collect(),
        }
    }

    #[test]
    fn packs_graphs_with_offsets_and_reverse_edges() {
        let f = HashedBagOfWords::new(8);
        let a = graph(2, &[(0, 1, "left of"), (1, 1, "self"), (0, 9, "dangling")]);
        let empty = SceneGraph::default();
        let b = graph(3, &[(2, 0, "behind")]);
        let t = GraphTensors::from_graphs([&a, &empty, &b], &f, true, DType::F32, &Device::Cpu)
            .unwrap();
        assert_eq!(t.num_graphs, 3);
        assert_eq!(t.graph_index, vec![0, 0, 2, 2, 2]);
        assert_eq!(t.edge_index.0, vec![0, 1, 4, 2]);
        assert_eq!(t.edge_index.1, vec![1, 0, 2, 4]);
        assert_eq!(t.edge_features.dims(), &[4, 8]);
        assert_eq!(t.node_counts(), vec![2, 0, 3]);
        t.check(8, 8).unwrap();
        let ef = t.edge_features.to_vec2::<f32>().unwrap();
        assert_eq!(ef[0], ef[1]);
        assert_eq!(ef[0], f.vector("left of"));

        let directed =
            GraphTensors::from_graphs([&a, &b], &f, false, DType::F32, &Device::Cpu).unwrap();
        assert_eq!(directed.edge_index, (vec![0, 4], vec![1, 2]));
    }
}
