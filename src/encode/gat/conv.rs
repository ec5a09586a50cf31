//! One `GATConv` layer with edge features (PyTorch Geometric semantics).

use candle_core::{D, DType, Device, Tensor};
use candle_nn::VarBuilder;
use rand::Rng;

use super::{GatError, Result};

/// Message edges of a (batched) graph with one self-loop per node appended.
///
/// Edges `0..E` are the input edges, `E..E+N` the self-loops of nodes `0..N`; a self-loop's
/// attribute is the mean of the node's incoming edge attributes (0 if it has none), PyG's
/// `add_self_loops(fill_value="mean")`.
#[derive(Debug, Clone)]
pub struct Adjacency {
    num_nodes: usize,
    src: Vec<u32>,
    dst: Vec<u32>,
    src_t: Tensor,
    dst_t: Tensor,
    edge_attr: Tensor,
}

impl Adjacency {
    /// `src`/`dst` are the input edges (`src → dst`, no self-loops), `edge_attr` is `[E, edge_dim]`.
    pub fn with_self_loops(
        num_nodes: usize,
        src: &[u32],
        dst: &[u32],
        edge_attr: &Tensor,
    ) -> Result<Self> {
        let e = src.len();
        let (rows, edge_dim) = edge_attr.dims2()?;
        if dst.len() != e || rows != e {
            return Err(GatError::InvalidInput(format!(
                "{e} sources, {} targets, {rows} edge attributes",
                dst.len()
            )));
        }
        if let Some(&i) = src.iter().chain(dst).find(|&&i| i as usize >= num_nodes) {
            return Err(GatError::InvalidInput(format!(
                "edge endpoint {i} out of range ({num_nodes} nodes)"
            )));
        }
        let device = edge_attr.device();
        let dtype = edge_attr.dtype();
        let mut in_degree = vec![0u32; num_nodes];
        for &t in dst {
            in_degree[t as usize] += 1;
        }
        let loop_attr = if e == 0 {
            Tensor::zeros((num_nodes, edge_dim), dtype, device)?
        } else {
            let dst_t = Tensor::from_slice(dst, e, device)?;
            let sums = Tensor::zeros((num_nodes, edge_dim), dtype, device)?
                .index_add(&dst_t, edge_attr, 0)?;
            let inv: Vec<f64> = in_degree
                .iter()
                .map(|&d| 1.0 / f64::from(d.max(1)))
                .collect();
            let inv = Tensor::from_vec(inv, (num_nodes, 1), device)?.to_dtype(dtype)?;
            sums.broadcast_mul(&inv)?
        };
        let mut all_src = src.to_vec();
        let mut all_dst = dst.to_vec();
        let loops = 0..u32::try_from(num_nodes)
            .map_err(|_| GatError::InvalidInput("too many nodes for u32 indices".into()))?;
        all_src.extend(loops.clone());
        all_dst.extend(loops);
        let edge_attr = if e == 0 {
            loop_attr
        } else {
            Tensor::cat(&[edge_attr, &loop_attr], 0)?
        };
        Ok(Self {
            num_nodes,
            src_t: Tensor::from_slice(&all_src, all_src.len(), device)?,
            dst_t: Tensor::from_slice(&all_dst, all_dst.len(), device)?,
            src: all_src,
            dst: all_dst,
            edge_attr,
        })
    }

    pub fn num_nodes(&self) -> usize {
        self.num_nodes
    }
    /// Number of message edges including self-loops.
    pub fn num_edges(&self) -> usize {
        self.src.len()
    }
    pub fn src(&self) -> &[u32] {
        &self.src
    }
    pub fn dst(&self) -> &[u32] {
        &self.dst
    }
    /// `[E + N, edge_dim]`, self-loop attributes last.
    pub fn edge_attr(&self) -> &Tensor {
        &self.edge_attr
    }
}

/// `GATConv(in_dim, hidden, heads, concat, negative_slope, edge_dim)` as in PyTorch Geometric.
///
/// Parameters (names under the layer's prefix, as in PyG's state dict): `lin.weight`
/// `[in, H·C]`, `lin_edge.weight` `[edge_dim, H·C]`, `att_src`/`att_dst`/`att_edge` `[1, H, C]`,
/// `bias` `[H·C]` (concat) or `[C]` (mean). The weight matrices are stored input-major, i.e.
/// **transposed** with respect to PyTorch's `[out, in]`, so `x·W` runs on contiguous memory
/// (transpose them when importing PyG weights).
#[derive(Debug, Clone)]
pub struct GatConv {
    lin: Tensor,
    lin_edge: Tensor,
    att_src: Tensor,
    att_dst: Tensor,
    att_edge: Tensor,
    bias: Tensor,
    heads: usize,
    hidden: usize,
    concat: bool,
    negative_slope: f64,
}

/// Dropout of attention coefficients during training: probability and the RNG drawing the mask.
pub(crate) type AttnDropout<'a> = Option<(f64, &'a mut rand_chacha::ChaCha8Rng)>;

impl GatConv {
    /// Creates (or fetches) the layer's variables from `vb`; a fresh `VarMap` initialises them to 0
    /// (the encoder re-initialises them from its seed).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        vb: VarBuilder,
        in_dim: usize,
        edge_dim: usize,
        heads: usize,
        hidden: usize,
        concat: bool,
        negative_slope: f64,
    ) -> Result<Self> {
        let hc = heads * hidden;
        Ok(Self {
            lin: vb.get((in_dim, hc), "lin.weight")?,
            lin_edge: vb.get((edge_dim, hc), "lin_edge.weight")?,
            att_src: vb.get((1, heads, hidden), "att_src")?,
            att_dst: vb.get((1, heads, hidden), "att_dst")?,
            att_edge: vb.get((1, heads, hidden), "att_edge")?,
            bias: vb.get(if concat { hc } else { hidden }, "bias")?,
            heads,
            hidden,
            concat,
            negative_slope,
        })
    }

    /// Output width: `heads·hidden` (concat) or `hidden` (mean).
    pub fn out_dim(&self) -> usize {
        if self.concat {
            self.heads * self.hidden
        } else {
            self.hidden
        }
    }

    /// `[N, in] → [N, out_dim]`.
    pub fn forward(&self, x: &Tensor, adj: &Adjacency) -> Result<Tensor> {
        Ok(self.forward_impl(x, adj, None)?.0)
    }

    /// Forward pass also returning the attention coefficients `α` `[E + N, heads]`, aligned with
    /// [`Adjacency::src`]/[`Adjacency::dst`] (useful for explanations).
    pub fn forward_with_attention(&self, x: &Tensor, adj: &Adjacency) -> Result<(Tensor, Tensor)> {
        self.forward_impl(x, adj, None)
    }

    pub(crate) fn forward_impl(
        &self,
        x: &Tensor,
        adj: &Adjacency,
        dropout: AttnDropout<'_>,
    ) -> Result<(Tensor, Tensor)> {
        let (n, _) = x.dims2()?;
        if n != adj.num_nodes {
            return Err(GatError::InvalidInput(format!(
                "{n} node rows for an adjacency of {} nodes",
                adj.num_nodes
            )));
        }
        let (h, c) = (self.heads, self.hidden);
        let hc = h * c;
        let xp = x.matmul(&self.lin)?; // x' = lin(x), [N, H·C]
        // Per-head dot products with the attention vectors as one matmul each: a block-diagonal
        // [H·C, H] matrix holds att[h, :] in column h.
        let mask = head_mask(h, c, x.dtype(), x.device())?;
        let block = |att: &Tensor| att.reshape((hc, 1))?.broadcast_mul(&mask);
        let a_node = xp.matmul(&Tensor::cat(
            &[block(&self.att_src)?, block(&self.att_dst)?],
            1,
        )?)?; // [N, 2H]
        // a_edge·lin_edge(e) = e·(W_edge·A_edge): fold the attention vector into the edge
        // projection first (same value and gradient, far fewer flops than projecting every edge).
        let w_edge = self.lin_edge.matmul(&block(&self.att_edge)?)?; // [edge_dim, H]
        let a_edge = adj.edge_attr.matmul(&w_edge)?; // [E', H]
        let xp = xp.reshape((n, h, c))?;

        let a_src = a_node.index_select(&adj.src_t, 0)?.narrow(1, 0, h)?;
        let a_dst = a_node.index_select(&adj.dst_t, 0)?.narrow(1, h, h)?;
        let logits = (a_src + a_dst)?;
        let logits = (logits + a_edge)?;
        let logits = leaky_relu(&logits, self.negative_slope)?;

        // Softmax over the incoming edges of every target; the per-target max is a constant
        // (no gradient needed: the softmax is shift-invariant).
        let max = target_max(&logits, &adj.dst, n, h)?;
        let ex = (logits - max.index_select(&adj.dst_t, 0)?)?.exp()?;
        let denom =
            Tensor::zeros((n, h), ex.dtype(), ex.device())?.index_add(&adj.dst_t, &ex, 0)?;
        let alpha = ex.div(&(denom.index_select(&adj.dst_t, 0)? + 1e-16)?)?; // [E', H]
        let alpha_used = match dropout {
            Some((p, rng)) if p > 0.0 => {
                let keep = 1.0 - p;
                let mask: Vec<f64> = (0..alpha.elem_count())
                    .map(|_| {
                        if rng.random::<f64>() < keep {
                            1.0 / keep
                        } else {
                            0.0
                        }
                    })
                    .collect();
                let mask = Tensor::from_vec(mask, alpha.dims2()?, alpha.device())?
                    .to_dtype(alpha.dtype())?;
                (&alpha * mask)?
            }
            _ => alpha.clone(),
        };

        let messages = xp
            .index_select(&adj.src_t, 0)?
            .broadcast_mul(&alpha_used.unsqueeze(D::Minus1)?)?; // [E', H, C]
        let out = Tensor::zeros((n, h, c), messages.dtype(), messages.device())?
            .index_add(&adj.dst_t, &messages, 0)?;
        let out = if self.concat {
            out.reshape((n, hc))?
        } else {
            // Mean over heads as a sum of slices (a middle-axis reduction is slow on CPU).
            let mut acc = out.narrow(1, 0, 1)?.squeeze(1)?;
            for k in 1..h {
                acc = (acc + out.narrow(1, k, 1)?.squeeze(1)?)?;
            }
            (acc / h as f64)?
        };
        Ok((out.broadcast_add(&self.bias)?, alpha))
    }
}

/// A [`GatConv`]'s parameters with its attention vectors folded into the projections, in f32
/// on the CPU, for [`super::GatInference`].
///
/// Per head `h`, `a_src·lin(x) = x·(lin·A_src)` and `a_edge·lin_edge(e) = e·(lin_edge·A_edge)`
/// with `A` the block-diagonal `[H·C, H]` matrix of an attention vector: the same products the
/// training forward computes, associated differently (folded in f64, then rounded to f32).
pub(crate) struct FoldedConv {
    /// `lin.weight`, `[in, H·C]`.
    pub lin: Tensor,
    /// `[in, 2H]`: `lin·A_src` in columns `0..H`, `lin·A_dst` in `H..2H`.
    pub att_node: Tensor,
    /// `[edge_dim, H]`: `lin_edge·A_edge`.
    pub att_edge: Tensor,
    pub bias: Vec<f32>,
    pub heads: usize,
    pub hidden: usize,
    pub concat: bool,
    pub negative_slope: f32,
}

impl GatConv {
    /// Folds the attention vectors into the projections (see [`FoldedConv`]).
    pub(crate) fn fold(&self) -> Result<FoldedConv> {
        let (h, c) = (self.heads, self.hidden);
        let f64 = |t: &Tensor| t.to_device(&Device::Cpu)?.to_dtype(DType::F64);
        let mask = head_mask(h, c, DType::F64, &Device::Cpu)?;
        let block = |att: &Tensor| f64(att)?.reshape((h * c, 1))?.broadcast_mul(&mask);
        let lin = f64(&self.lin)?;
        let att_node = lin.matmul(&Tensor::cat(
            &[block(&self.att_src)?, block(&self.att_dst)?],
            1,
        )?)?;
        let att_edge = f64(&self.lin_edge)?.matmul(&block(&self.att_edge)?)?;
        let f32 = |t: Tensor| t.to_dtype(DType::F32);
        Ok(FoldedConv {
            lin: f32(lin)?,
            att_node: f32(att_node)?,
            att_edge: f32(att_edge)?,
            bias: self.bias.to_dtype(DType::F32)?.to_vec1::<f32>()?,
            heads: h,
            hidden: c,
            concat: self.concat,
            negative_slope: self.negative_slope as f32,
        })
    }
}

/// `[H·C, H]` with 1 where row `h·C + c` meets column `h`.
fn head_mask(h: usize, c: usize, dtype: DType, device: &Device) -> Result<Tensor> {
    let mut m = vec![0f64; h * c * h];
    for k in 0..h * c {
        m[k * h + k / c] = 1.0;
    }
    Ok(Tensor::from_vec(m, (h * c, h), device)?.to_dtype(dtype)?)
}

fn leaky_relu(x: &Tensor, slope: f64) -> candle_core::Result<Tensor> {
    x.maximum(0.0)? + (x.minimum(0.0)? * slope)?
}

/// Per-(target, head) maximum of `logits` `[E, H]`, computed outside the autograd graph.
fn target_max(logits: &Tensor, dst: &[u32], n: usize, h: usize) -> Result<Tensor> {
    let values = logits.detach().to_dtype(DType::F64)?.to_vec2::<f64>()?;
    let mut max = vec![f64::NEG_INFINITY; n * h];
    for (row, &t) in values.iter().zip(dst) {
        for (k, &v) in row.iter().enumerate() {
            let m = &mut max[t as usize * h + k];
            if v > *m {
                *m = v;
            }
        }
    }
    // Every node has a self-loop, so every maximum is finite; guard anyway.
    max.iter_mut()
        .filter(|m| !m.is_finite())
        .for_each(|m| *m = 0.0);
    Ok(Tensor::from_vec(max, (n, h), &Device::Cpu)?
        .to_device(logits.device())?
        .to_dtype(logits.dtype())?)
}
