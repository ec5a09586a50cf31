//! A dedicated inference path: the same parameters and the same math as
//! [`GatEncoder::forward`], with fewer operations.
//!
//! [`GatEncoder::forward`] stays the single definition of the model (training takes its
//! gradients through it). [`GatInference`] is a snapshot of a model's weights, rearranged once
//! by [`GatEncoder::inference`], whose output equals the training forward's up to f32 rounding
//! (max abs diff ≤ 1e-5, tested on random graphs and on the shipped checkpoint). Where the
//! training forward spends its time on a 16-node graph, and what this path does instead:
//!
//! 1. **Attention vectors folded into the weights once.** The training forward recomputes
//!    `lin_edge·A_edge` on every call (a 384×1024×4 product and a 1.5 MB weight read per
//!    layer); here `a_src·lin(x) = x·(lin·A_src)` (likewise `a_dst`) and
//!    `a_edge·lin_edge(e) = e·(lin_edge·A_edge)` use matrices folded at snapshot time, and a
//!    hidden layer gets `x'` and its attention logits from one matmul.
//! 2. **Self-loop logits: project, then mean.** A self-loop's attribute is the mean of the
//!    node's incoming edge attributes and the projection is linear, so its edge logit is the mean
//!    of the incoming edges' logits.
//! 3. **The last layer is reduced through the pooling.** Nothing non-linear sits between the
//!    last GAT layer and the global mean pool, so with `β_jh = Σ_i α_ijh` (the attention node `j`
//!    sends on head `h`) a graph's pooled vector is
//!    `bias + Σ_h (Σ_j β_jh x_j)·W_h / (N·H)` (mean over heads; per head without `/H` when
//!    concatenating): one vector–matrix product per head and graph instead of the
//!    `[N, 1024] × [1024, 1024]` node projection (1.0 M instead of 16.8 M multiply-adds for a
//!    16-node graph with the default size).
//! 4. **Softmax and message passing in plain loops** over the `E + N` messages, instead of
//!    gathered `[E + N, H, C]` tensors and scatter-adds.
//! 5. **Weights packed once** ([`PackedMatrix`]): products take the weights in a panel
//!    layout instead of candle copying them on every call; each output is one chain over
//!    its own row in a fixed order, so a graph embeds to the same bits in any batch, and on
//!    every CPU that runs the same kernel (AVX2 + FMA, or the portable one; within rounding
//!    of each other and of candle's products, whose order depends on the CPU).
//!
//! The snapshot does not follow later changes of the model's variables (training): take a new
//! one after training. It computes in f32 on the CPU whatever the model's dtype and device.

use std::sync::Arc;

use candle_core::{DType, Device, Tensor};

use super::conv::FoldedConv;
use super::model::check_features;
use super::packed::PackedMatrix;
use super::{FirstLayerCache, GatConfig, GatError, GraphTensors, PhraseFeatures, Result};
use crate::graph::SceneGraph;

/// A read-only, inference-only form of a [`super::GatEncoder`] (see the module docs); made by
/// [`super::GatEncoder::inference`].
pub struct GatInference {
    config: GatConfig,
    encoder_id: String,
    /// Every layer but the last: node projection and attention logits.
    hidden: Vec<HiddenLayer>,
    last: LastLayer,
    /// `[edge_dim, layers·H]`: the edge-attention matrices of all layers side by side, so every
    /// edge's logits for every layer come from one matmul.
    att_edge: PackedMatrix,
    heads: usize,
    negative_slope: f32,
    /// `[pooled, out]`.
    proj_weight: PackedMatrix,
    proj_bias: Vec<f32>,
}

struct HiddenLayer {
    /// `[in, H·C + 2H]`: `lin.weight`, then the folded source and target attention columns.
    weight: PackedMatrix,
    bias: Vec<f32>,
    hidden: usize,
}

struct LastLayer {
    /// `[in, 2H]`: folded source and target attention columns. Packed like the others, so
    /// that every product of the path is row by row and a graph embeds to the same bits alone
    /// or in any batch (candle's product, used before, summed a few rows in another order).
    att_node: PackedMatrix,
    /// `[in, C]` per head: head `h`'s columns of `lin.weight`.
    lin_heads: Vec<PackedMatrix>,
    bias: Vec<f32>,
    hidden: usize,
    concat: bool,
}

impl std::fmt::Debug for GatInference {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GatInference")
            .field("config", &self.config)
            .field("encoder_id", &self.encoder_id)
            .finish_non_exhaustive()
    }
}

impl GatInference {
    /// Builds the snapshot from a model's folded layers and its output projection.
    pub(crate) fn from_parts(
        config: GatConfig,
        encoder_id: String,
        layers: Vec<FoldedConv>,
        proj_weight: &Tensor,
        proj_bias: &Tensor,
    ) -> Result<Self> {
        let f32_cpu = |t: &Tensor| t.to_device(&Device::Cpu)?.to_dtype(DType::F32);
        let att_edge = PackedMatrix::new(&Tensor::cat(
            &layers.iter().map(|l| &l.att_edge).collect::<Vec<_>>(),
            1,
        )?)?;
        let mut layers = layers;
        let last = layers
            .pop()
            .ok_or_else(|| GatError::InvalidConfig("a GAT needs at least one layer".into()))?;
        let heads = last.heads;
        let negative_slope = last.negative_slope;
        let hidden = layers
            .into_iter()
            .map(|l| {
                Ok(HiddenLayer {
                    weight: PackedMatrix::new(&Tensor::cat(&[&l.lin, &l.att_node], 1)?)?,
                    bias: l.bias,
                    hidden: l.hidden,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let lin_heads = (0..heads)
            .map(|h| PackedMatrix::new(&last.lin.narrow(1, h * last.hidden, last.hidden)?))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            config,
            encoder_id,
            hidden,
            last: LastLayer {
                att_node: PackedMatrix::new(&last.att_node)?,
                lin_heads,
                bias: last.bias,
                hidden: last.hidden,
                concat: last.concat,
            },
            att_edge,
            heads,
            negative_slope,
            proj_weight: PackedMatrix::new(proj_weight)?,
            proj_bias: f32_cpu(proj_bias)?.to_vec1::<f32>()?,
        })
    }

    pub fn config(&self) -> &GatConfig {
        &self.config
    }

    /// Id of the phrase encoder the model expects its features from.
    pub fn encoder_id(&self) -> &str {
        &self.encoder_id
    }

    /// Packs `graphs` (as [`super::GatEncoder::tensors`], in f32 on the CPU), after checking
    /// the features' encoder id and dimension.
    pub fn tensors<'a, I, F>(&self, graphs: I, features: &F) -> Result<GraphTensors>
    where
        I: IntoIterator<Item = &'a SceneGraph>,
        F: PhraseFeatures + ?Sized,
    {
        check_features(&self.config, &self.encoder_id, features)?;
        GraphTensors::from_graphs(
            graphs,
            features,
            self.config.bidirectional,
            DType::F32,
            &Device::Cpu,
        )
    }

    /// Embeds scene graphs as [`super::GatEncoder::embed`] does: one L2-normalised vector per
    /// graph, the zero vector for a graph without nodes.
    pub fn embed<F: PhraseFeatures + ?Sized>(
        &self,
        graphs: &[SceneGraph],
        features: &F,
    ) -> Result<Vec<Vec<f32>>> {
        if graphs.is_empty() {
            return Ok(Vec::new());
        }
        self.forward(&self.tensors(graphs, features)?)
    }

    /// [`Self::embed`] with the first layer's rows taken from `cache` where it has them (and
    /// kept there where it had not): the same embeddings, bit for bit (see
    /// [`FirstLayerCache`]).
    pub fn embed_cached<F: PhraseFeatures + ?Sized>(
        &self,
        graphs: &[SceneGraph],
        features: &F,
        cache: &FirstLayerCache,
    ) -> Result<Vec<Vec<f32>>> {
        if graphs.is_empty() {
            return Ok(Vec::new());
        }
        let batch = self.tensors(graphs, features)?;
        let Some(layer) = self.hidden.first() else {
            return self.forward(&batch);
        };
        if !cache.is_enabled() {
            return self.forward(&batch);
        }
        // Nodes in the order `GraphTensors` packs them.
        let phrases: Vec<String> = graphs
            .iter()
            .flat_map(|g| g.nodes.iter().map(|n| n.phrase()))
            .collect();
        let n = batch.num_nodes();
        if phrases.len() != n {
            return Err(GatError::InvalidInput(format!(
                "{} node phrases for {n} packed nodes",
                phrases.len()
            )));
        }
        let width = layer.weight.n();
        let refs: Vec<&str> = phrases.iter().map(String::as_str).collect();
        let held = cache.get(&refs);
        let mut first = vec![0f32; n * width];
        // Each missing phrase once, in order of first appearance.
        let mut missing: Vec<usize> = Vec::new();
        let mut seen: std::collections::HashMap<&str, usize> = std::collections::HashMap::new();
        // Node `j`'s row in the product of the missing phrases, if its phrase was missing.
        let mut computed_at: Vec<Option<usize>> = vec![None; n];
        for (j, row) in held.iter().enumerate() {
            match row {
                Some(row) => first[j * width..(j + 1) * width].copy_from_slice(row),
                None => {
                    computed_at[j] = Some(*seen.entry(refs[j]).or_insert_with(|| {
                        missing.push(j);
                        missing.len() - 1
                    }));
                }
            }
        }
        if !missing.is_empty() {
            let x = f32_values(&batch.node_features)?;
            let in_dim = x.len() / n;
            let mut rows = Vec::with_capacity(missing.len() * in_dim);
            for &j in &missing {
                rows.extend_from_slice(&x[j * in_dim..(j + 1) * in_dim]);
            }
            let computed = layer.weight.matmul(&rows, missing.len())?;
            for (j, at) in computed_at.iter().enumerate() {
                if let Some(at) = *at {
                    first[j * width..(j + 1) * width]
                        .copy_from_slice(&computed[at * width..(at + 1) * width]);
                }
            }
            cache.put(missing.iter().enumerate().map(|(at, &j)| {
                (
                    phrases[j].clone(),
                    Arc::from(&computed[at * width..(at + 1) * width]),
                )
            }));
        }
        self.forward_from(&batch, Some(first))
    }

    /// Graph embeddings of a packed batch (`[num_graphs][out_dim]`), equal to
    /// [`super::GatEncoder::forward`] up to f32 rounding.
    pub fn forward(&self, batch: &GraphTensors) -> Result<Vec<Vec<f32>>> {
        self.forward_from(batch, None)
    }

    /// [`Self::forward`] with the first layer's product given (`[N, H·C + 2H]`), if it is.
    fn forward_from(&self, batch: &GraphTensors, first: Option<Vec<f32>>) -> Result<Vec<Vec<f32>>> {
        batch.check(self.config.in_dim, self.config.edge_dim)?;
        let graphs = batch.num_graphs;
        let n = batch.num_nodes();
        let out_dim = self.config.out_dim;
        if n == 0 {
            return Ok(vec![vec![0.0; out_dim]; graphs]);
        }
        let messages = Messages::new(batch);
        let edge_logits = self.edge_logits(batch, &messages)?;

        let mut first = first;
        let mut x = if first.is_some() {
            Vec::new()
        } else {
            f32_values(&batch.node_features)?
        };
        for (l, layer) in self.hidden.iter().enumerate() {
            let y = match first.take() {
                Some(y) => y,
                None => layer.weight.matmul(&x, n)?,
            };
            x = self.hidden_layer(l, layer, &y, &messages, &edge_logits)?;
        }
        let pooled = self.last_layer_pooled(&x, batch, &messages, &edge_logits)?;

        let z = self.proj_weight.matmul(&pooled, graphs)?;
        let counts = batch.node_counts();
        Ok(z.chunks_exact(self.proj_weight.n())
            .zip(counts)
            .map(|(row, count)| {
                if count == 0 {
                    return vec![0.0; out_dim];
                }
                let mut row = row.to_vec();
                row.iter_mut()
                    .zip(&self.proj_bias)
                    .for_each(|(v, b)| *v += b);
                let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
                row.iter_mut().for_each(|v| *v /= norm);
                row
            })
            .collect())
    }

    /// Edge logits of every layer for every message, `[E + N][layers·H]`: input edges from one
    /// matmul, then each node's self-loop as the mean over its incoming edges (0 without any).
    fn edge_logits(&self, batch: &GraphTensors, messages: &Messages) -> Result<Vec<f32>> {
        let width = self.config.layers * self.heads;
        let (e, n) = (messages.edges, messages.nodes);
        let mut logits = vec![0f32; (e + n) * width];
        if e == 0 {
            return Ok(logits);
        }
        let projected = self
            .att_edge
            .matmul(&f32_values(&batch.edge_features)?, e)?;
        let (edge_rows, loop_rows) = logits.split_at_mut(e * width);
        edge_rows.copy_from_slice(&projected);
        let mut in_degree = vec![0u32; n];
        for (row, &t) in projected.chunks_exact(width).zip(&messages.dst[..e]) {
            in_degree[t] += 1;
            let target = &mut loop_rows[t * width..(t + 1) * width];
            target.iter_mut().zip(row).for_each(|(acc, v)| *acc += v);
        }
        for (row, &d) in loop_rows.chunks_exact_mut(width).zip(&in_degree) {
            if d > 1 {
                let inv = 1.0 / d as f32;
                row.iter_mut().for_each(|v| *v *= inv);
            }
        }
        Ok(logits)
    }

    /// Attention coefficients α `[E + N][H]` of layer `layer`, PyG's softmax over each target's
    /// incoming messages. `node` holds each node's source logits at `node[j·stride + offset..]`
    /// and target logits right after them (`H` each).
    fn attention(
        &self,
        layer: usize,
        node: &[f32],
        stride: usize,
        offset: usize,
        messages: &Messages,
        edge_logits: &[f32],
    ) -> Vec<f32> {
        let h = self.heads;
        let width = self.config.layers * h;
        let slope = self.negative_slope;
        let mut alpha = vec![0f32; messages.len() * h];
        let mut max = vec![f32::NEG_INFINITY; messages.nodes * h];
        for (m, (&s, &t)) in messages.src.iter().zip(&messages.dst).enumerate() {
            let a_src = &node[s * stride + offset..s * stride + offset + h];
            let a_dst = &node[t * stride + offset + h..t * stride + offset + 2 * h];
            let a_edge = &edge_logits[m * width + layer * h..m * width + (layer + 1) * h];
            for k in 0..h {
                let z = a_src[k] + a_dst[k] + a_edge[k];
                let z = if z > 0.0 { z } else { z * slope };
                alpha[m * h + k] = z;
                max[t * h + k] = max[t * h + k].max(z);
            }
        }
        let mut denom = vec![0f32; messages.nodes * h];
        for (row, &t) in alpha.chunks_exact_mut(h).zip(&messages.dst) {
            for (k, v) in row.iter_mut().enumerate() {
                *v = (*v - max[t * h + k]).exp();
                denom[t * h + k] += *v;
            }
        }
        for (row, &t) in alpha.chunks_exact_mut(h).zip(&messages.dst) {
            for (k, v) in row.iter_mut().enumerate() {
                *v /= denom[t * h + k] + 1e-16;
            }
        }
        alpha
    }

    /// A concatenating hidden layer followed by ELU, from its input's product `y` with
    /// `layer.weight` (`[N, H·C + 2H]`): `[N, H·C]` (row-major).
    fn hidden_layer(
        &self,
        l: usize,
        layer: &HiddenLayer,
        y: &[f32],
        messages: &Messages,
        edge_logits: &[f32],
    ) -> Result<Vec<f32>> {
        let (h, c) = (self.heads, layer.hidden);
        let hc = h * c;
        let stride = hc + 2 * h;
        if y.len() != messages.nodes * stride {
            return Err(GatError::InvalidInput(format!(
                "layer {l}: {} values for a [{}, {stride}] product",
                y.len(),
                messages.nodes
            )));
        }
        let alpha = self.attention(l, y, stride, hc, messages, edge_logits);
        let n = messages.nodes;
        let mut out = vec![0f32; n * hc];
        for (m, (&s, &t)) in messages.src.iter().zip(&messages.dst).enumerate() {
            for k in 0..h {
                let a = alpha[m * h + k];
                let from = &y[s * stride + k * c..s * stride + (k + 1) * c];
                let to = &mut out[t * hc + k * c..t * hc + (k + 1) * c];
                to.iter_mut().zip(from).for_each(|(o, v)| *o += a * v);
            }
        }
        for row in out.chunks_exact_mut(hc) {
            for (v, b) in row.iter_mut().zip(&layer.bias) {
                let z = *v + b;
                // ELU(α = 1), as candle's `elu`.
                *v = if z.is_sign_positive() {
                    z
                } else {
                    z.exp() - 1.0
                };
            }
        }
        Ok(out)
    }

    /// The last layer followed by global mean pooling, `[N, in] → [graphs][pooled]` flattened,
    /// through `β` (module docs, point 3).
    fn last_layer_pooled(
        &self,
        x: &[f32],
        batch: &GraphTensors,
        messages: &Messages,
        edge_logits: &[f32],
    ) -> Result<Vec<f32>> {
        let last = &self.last;
        let (h, c) = (self.heads, last.hidden);
        let layer = self.config.layers - 1;
        let n = messages.nodes;
        let in_dim = x.len() / n;
        let node_logits = last.att_node.matmul(x, n)?;
        let alpha = self.attention(layer, &node_logits, 2 * h, 0, messages, edge_logits);
        let mut beta = vec![0f32; n * h];
        for (row, &s) in alpha.chunks_exact(h).zip(&messages.src) {
            beta[s * h..(s + 1) * h]
                .iter_mut()
                .zip(row)
                .for_each(|(b, a)| *b += a);
        }
        // v[h][g] = Σ_{j in g} β_jh x_j / (N_g · H or N_g).
        let graphs = batch.num_graphs;
        let counts = batch.node_counts();
        let head_div = if last.concat { 1.0 } else { h as f32 };
        let mut v = vec![0f32; h * graphs * in_dim];
        for (j, (row, &g)) in x.chunks_exact(in_dim).zip(&batch.graph_index).enumerate() {
            let g = g as usize;
            let scale = 1.0 / (counts[g] as f32 * head_div);
            for k in 0..h {
                let coef = beta[j * h + k] * scale;
                let acc = &mut v[(k * graphs + g) * in_dim..(k * graphs + g + 1) * in_dim];
                acc.iter_mut().zip(row).for_each(|(a, xv)| *a += coef * xv);
            }
        }
        // [H, graphs, C]
        let mut per_head = Vec::with_capacity(h * graphs * c);
        for (k, weights) in last.lin_heads.iter().enumerate() {
            let rows = &v[k * graphs * in_dim..(k + 1) * graphs * in_dim];
            per_head.extend(weights.matmul(rows, graphs)?);
        }
        let width = last.out_dim();
        let mut pooled = vec![0f32; graphs * width];
        for (g, out) in pooled.chunks_exact_mut(width).enumerate() {
            for k in 0..h {
                let r = &per_head[(k * graphs + g) * c..(k * graphs + g + 1) * c];
                let dst = if last.concat {
                    &mut out[k * c..(k + 1) * c]
                } else {
                    &mut out[..]
                };
                dst.iter_mut().zip(r).for_each(|(o, v)| *o += v);
            }
            out.iter_mut().zip(&last.bias).for_each(|(o, b)| *o += b);
        }
        Ok(pooled)
    }
}

impl LastLayer {
    fn out_dim(&self) -> usize {
        self.bias.len()
    }
}

/// Message edges of a batch: its edges `0..E`, then one self-loop per node `E..E+N`.
struct Messages {
    src: Vec<usize>,
    dst: Vec<usize>,
    edges: usize,
    nodes: usize,
}

impl Messages {
    fn new(batch: &GraphTensors) -> Self {
        let n = batch.num_nodes();
        let (src, dst) = &batch.edge_index;
        Self {
            src: src.iter().map(|&s| s as usize).chain(0..n).collect(),
            dst: dst.iter().map(|&t| t as usize).chain(0..n).collect(),
            edges: src.len(),
            nodes: n,
        }
    }

    fn len(&self) -> usize {
        self.src.len()
    }
}

/// A tensor's values in f32, row-major.
fn f32_values(t: &Tensor) -> Result<Vec<f32>> {
    Ok(t.to_device(&Device::Cpu)?
        .to_dtype(DType::F32)?
        .flatten_all()?
        .to_vec1::<f32>()?)
}
