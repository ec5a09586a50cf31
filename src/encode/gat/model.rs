//! The GAT encoder: layers, pooling, projection, checkpoints.

use std::collections::BTreeMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::conv::AttnDropout;
use super::{
    Adjacency, GatConfig, GatConv, GatError, GatInference, GraphTensors, PhraseFeatures, Result,
};
use crate::graph::SceneGraph;

/// File names inside a checkpoint directory.
pub const WEIGHTS_FILE: &str = "model.safetensors";
pub const CONFIG_FILE: &str = "config.json";
const FORMAT: &str = "t2g-gat/1";

/// Training provenance stored with a checkpoint (all optional).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainingMeta {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub data_hash: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub epochs: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub steps: Option<usize>,
    /// Validation metrics by name (e.g. `"recall@1"`).
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub validation: BTreeMap<String, f64>,
}

/// Contents of a checkpoint's `config.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointConfig {
    pub format: String,
    /// Id of the phrase encoder whose vectors the model was trained on.
    pub encoder_id: String,
    pub in_dim: usize,
    pub edge_dim: usize,
    pub out_dim: usize,
    pub parameter_count: usize,
    pub model: GatConfig,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub training: Option<TrainingMeta>,
}

/// Scene graph → L2-normalised `out_dim` embedding.
pub struct GatEncoder {
    config: GatConfig,
    encoder_id: String,
    varmap: VarMap,
    convs: Vec<GatConv>,
    proj_weight: Tensor,
    proj_bias: Tensor,
    dtype: DType,
    device: Device,
    training: Option<TrainingMeta>,
}

impl std::fmt::Debug for GatEncoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GatEncoder")
            .field("config", &self.config)
            .field("encoder_id", &self.encoder_id)
            .field("dtype", &self.dtype)
            .finish_non_exhaustive()
    }
}

impl GatEncoder {
    /// A freshly initialised f32 CPU model for features from `encoder_id`, seeded.
    pub fn new(config: GatConfig, encoder_id: impl Into<String>, seed: u64) -> Result<Self> {
        Self::new_with(config, encoder_id, seed, DType::F32, &Device::Cpu)
    }

    /// As [`GatEncoder::new`] with an explicit dtype (F64 for gradient checks) and device.
    pub fn new_with(
        config: GatConfig,
        encoder_id: impl Into<String>,
        seed: u64,
        dtype: DType,
        device: &Device,
    ) -> Result<Self> {
        let model = Self::uninitialised(config, encoder_id.into(), dtype, device)?;
        model.reinit(seed)?;
        Ok(model)
    }

    /// Builds the layers over a fresh `VarMap` (all variables 0).
    fn uninitialised(
        config: GatConfig,
        encoder_id: String,
        dtype: DType,
        device: &Device,
    ) -> Result<Self> {
        config.validate()?;
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, dtype, device);
        let convs = (0..config.layers)
            .map(|l| {
                GatConv::new(
                    vb.pp(format!("conv{l}")),
                    config.layer_in_dim(l),
                    config.edge_dim,
                    config.heads,
                    config.hidden,
                    config.layer_concat(l),
                    config.negative_slope,
                )
            })
            .collect::<Result<Vec<_>>>()?;
        let proj = vb.pp("proj");
        // Input-major `[pooled, out]` (transposed w.r.t. PyTorch), like the GAT weights.
        let proj_weight = proj.get((config.pooled_dim(), config.out_dim), "weight")?;
        let proj_bias = proj.get(config.out_dim, "bias")?;
        Ok(Self {
            config,
            encoder_id,
            varmap,
            convs,
            proj_weight,
            proj_bias,
            dtype,
            device: device.clone(),
            training: None,
        })
    }

    /// Re-initialises every parameter from `seed`, visiting them in name order: weight matrices
    /// and attention vectors Glorot-uniform (as PyG's `GATConv.reset_parameters`), biases 0.
    pub fn reinit(&self, seed: u64) -> Result<()> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for (name, var) in self.named_vars() {
            let dims = var.dims().to_vec();
            let count: usize = dims.iter().product();
            let values: Vec<f64> = if name.ends_with("bias") {
                vec![0.0; count]
            } else {
                // [out, in] for matrices, [1, H, C] for attention vectors: the last two dims.
                let (a, b) = (dims[dims.len() - 2], dims[dims.len() - 1]);
                let bound = (6.0 / (a + b) as f64).sqrt();
                (0..count)
                    .map(|_| rng.random_range(-bound..bound))
                    .collect()
            };
            let t = Tensor::from_vec(values, dims, &self.device)?.to_dtype(self.dtype)?;
            var.set(&t)?;
        }
        Ok(())
    }

    pub fn config(&self) -> &GatConfig {
        &self.config
    }

    /// Id of the phrase encoder this model expects its features from.
    pub fn encoder_id(&self) -> &str {
        &self.encoder_id
    }

    pub fn dtype(&self) -> DType {
        self.dtype
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The variable store (for optimisers).
    pub fn varmap(&self) -> &VarMap {
        &self.varmap
    }

    /// All variables, sorted by name (`conv0.att_dst`, …, `proj.weight`).
    pub fn named_vars(&self) -> Vec<(String, Var)> {
        let data = self.varmap.data().lock().expect("varmap lock poisoned");
        let mut vars: Vec<(String, Var)> =
            data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        vars
    }

    /// Number of trainable scalars (equals [`GatConfig::parameter_count`]).
    pub fn parameter_count(&self) -> usize {
        self.named_vars().iter().map(|(_, v)| v.elem_count()).sum()
    }

    /// The GAT layers, in order.
    pub fn layers(&self) -> &[GatConv] {
        &self.convs
    }

    pub fn training_meta(&self) -> Option<&TrainingMeta> {
        self.training.as_ref()
    }

    pub fn set_training_meta(&mut self, meta: Option<TrainingMeta>) {
        self.training = meta;
    }

    /// Packs `graphs` for this model, after checking the features' encoder id and dimension.
    pub fn tensors<'a, I, F>(&self, graphs: I, features: &F) -> Result<GraphTensors>
    where
        I: IntoIterator<Item = &'a SceneGraph>,
        F: PhraseFeatures + ?Sized,
    {
        self.check_features(features)?;
        GraphTensors::from_graphs(
            graphs,
            features,
            self.config.bidirectional,
            self.dtype,
            &self.device,
        )
    }

    fn check_features<F: PhraseFeatures + ?Sized>(&self, features: &F) -> Result<()> {
        check_features(&self.config, &self.encoder_id, features)
    }

    /// A snapshot of the current weights for fast inference ([`GatInference`]: same math,
    /// equal output up to f32 rounding). Take it once after loading (a few milliseconds for the
    /// default size) and again after any training step that should count.
    pub fn inference(&self) -> Result<GatInference> {
        let layers = self
            .convs
            .iter()
            .map(GatConv::fold)
            .collect::<Result<Vec<_>>>()?;
        GatInference::from_parts(
            self.config.clone(),
            self.encoder_id.clone(),
            layers,
            &self.proj_weight,
            &self.proj_bias,
        )
    }

    /// Graph embeddings `[num_graphs, out_dim]`, L2-normalised; rows of graphs without nodes are 0.
    ///
    /// This is the model's definition (training differentiates it); to embed many graphs with
    /// fixed weights, [`GatEncoder::inference`] gives the same vectors about 4× faster.
    pub fn forward(&self, batch: &GraphTensors) -> Result<Tensor> {
        Ok(self.forward_impl(batch, None, false)?.0)
    }

    /// As [`GatEncoder::forward`], also returning every layer's attention coefficients
    /// `[E + N, heads]` (for explanations). Row `k < E` belongs to message edge
    /// `batch.edge_index.0[k] → batch.edge_index.1[k]`, row `E + n` to node `n`'s self-loop; the
    /// coefficients of the messages into one node sum to 1 per head. No layers' output when the
    /// batch has no nodes.
    pub fn forward_with_attention(&self, batch: &GraphTensors) -> Result<(Tensor, Vec<Tensor>)> {
        self.forward_impl(batch, None, true)
    }

    /// Forward pass with attention dropout (training).
    pub(crate) fn forward_train(
        &self,
        batch: &GraphTensors,
        rng: &mut ChaCha8Rng,
    ) -> Result<Tensor> {
        Ok(self
            .forward_impl(batch, Some((self.config.dropout, rng)), false)?
            .0)
    }

    fn forward_impl(
        &self,
        batch: &GraphTensors,
        mut dropout: AttnDropout<'_>,
        keep_attention: bool,
    ) -> Result<(Tensor, Vec<Tensor>)> {
        batch.check(self.config.in_dim, self.config.edge_dim)?;
        let g = batch.num_graphs;
        let n = batch.num_nodes();
        if n == 0 {
            let zeros = Tensor::zeros((g, self.config.out_dim), self.dtype, &self.device)?;
            return Ok((zeros, Vec::new()));
        }
        let adj = Adjacency::with_self_loops(
            n,
            &batch.edge_index.0,
            &batch.edge_index.1,
            &batch.edge_features.to_dtype(self.dtype)?,
        )?;
        let mut h = batch.node_features.to_dtype(self.dtype)?;
        let mut attention = Vec::new();
        for (l, conv) in self.convs.iter().enumerate() {
            let drop = dropout.as_mut().map(|(p, rng)| (*p, &mut **rng));
            let (out, alpha) = conv.forward_impl(&h, &adj, drop)?;
            h = out;
            if keep_attention {
                attention.push(alpha.detach());
            }
            if l + 1 < self.convs.len() {
                h = h.elu(1.0)?;
            }
        }
        // Global mean pool.
        let counts = batch.node_counts();
        let graph_index = Tensor::from_slice(&batch.graph_index, n, &self.device)?;
        let sums = Tensor::zeros((g, h.dim(1)?), self.dtype, &self.device)?.index_add(
            &graph_index,
            &h,
            0,
        )?;
        let inv: Vec<f64> = counts.iter().map(|&c| 1.0 / c.max(1) as f64).collect();
        let inv = Tensor::from_vec(inv, (g, 1), &self.device)?.to_dtype(self.dtype)?;
        let pooled = sums.broadcast_mul(&inv)?;
        let z = pooled
            .matmul(&self.proj_weight)?
            .broadcast_add(&self.proj_bias)?;
        let norm = z.sqr()?.sum_keepdim(1)?.sqrt()?.maximum(1e-12)?;
        let z = z.broadcast_div(&norm)?;
        if counts.contains(&0) {
            let mask: Vec<f64> = counts.iter().map(|&c| f64::from(u8::from(c > 0))).collect();
            let mask = Tensor::from_vec(mask, (g, 1), &self.device)?.to_dtype(self.dtype)?;
            Ok((z.broadcast_mul(&mask)?, attention))
        } else {
            Ok((z, attention))
        }
    }

    /// Embeds scene graphs: one L2-normalised `out_dim` vector per graph; a graph without nodes
    /// gets the zero vector (cosine 0 to everything).
    pub fn embed<F: PhraseFeatures + ?Sized>(
        &self,
        graphs: &[SceneGraph],
        features: &F,
    ) -> Result<Vec<Vec<f32>>> {
        if graphs.is_empty() {
            return Ok(Vec::new());
        }
        let batch = self.tensors(graphs, features)?;
        Ok(self
            .forward(&batch)?
            .to_dtype(DType::F32)?
            .to_vec2::<f32>()?)
    }

    /// Writes `model.safetensors` and `config.json` into `dir` (created if missing).
    pub fn save(&self, dir: impl AsRef<Path>) -> Result<()> {
        self.save_with_meta(dir, self.training.as_ref())
    }

    /// [`GatEncoder::save`] recording `training` as the checkpoint's training metadata (usable
    /// while a [`super::Trainer`] borrows the model).
    pub fn save_with_meta(
        &self,
        dir: impl AsRef<Path>,
        training: Option<&TrainingMeta>,
    ) -> Result<()> {
        let dir = dir.as_ref();
        std::fs::create_dir_all(dir)?;
        self.varmap.save(dir.join(WEIGHTS_FILE))?;
        let config = CheckpointConfig {
            format: FORMAT.to_string(),
            encoder_id: self.encoder_id.clone(),
            in_dim: self.config.in_dim,
            edge_dim: self.config.edge_dim,
            out_dim: self.config.out_dim,
            parameter_count: self.parameter_count(),
            model: self.config.clone(),
            training: training.cloned(),
        };
        std::fs::write(
            dir.join(CONFIG_FILE),
            serde_json::to_string_pretty(&config)? + "\n",
        )?;
        Ok(())
    }

    /// [`GatEncoder::load`] for the encoder behind `features`, also refusing a checkpoint whose
    /// node/edge dimensions differ from `features.dim()`.
    pub fn load_for<F: PhraseFeatures + ?Sized>(
        dir: impl AsRef<Path>,
        features: &F,
    ) -> Result<Self> {
        let model = Self::load(dir, features.id())?;
        model.check_features(features)?;
        Ok(model)
    }

    /// Loads a checkpoint written by [`GatEncoder::save`] as an f32 CPU model, refusing it unless
    /// it was trained on features from `expected_encoder_id` and its dimensions are consistent.
    pub fn load(dir: impl AsRef<Path>, expected_encoder_id: &str) -> Result<Self> {
        let dir = dir.as_ref();
        let config_path = dir.join(CONFIG_FILE);
        let fail = |path: &Path, message: String| GatError::Checkpoint {
            path: path.to_path_buf(),
            message,
        };
        let text = std::fs::read_to_string(&config_path)
            .map_err(|e| fail(&config_path, format!("cannot read: {e}")))?;
        let ck: CheckpointConfig = serde_json::from_str(&text)
            .map_err(|e| fail(&config_path, format!("invalid config: {e}")))?;
        if ck.format != FORMAT {
            return Err(fail(
                &config_path,
                format!("unsupported format `{}` (expected `{FORMAT}`)", ck.format),
            ));
        }
        if ck.encoder_id != expected_encoder_id {
            return Err(GatError::EncoderMismatch {
                expected: ck.encoder_id,
                found: expected_encoder_id.to_string(),
            });
        }
        for (what, top, inner) in [
            ("in_dim", ck.in_dim, ck.model.in_dim),
            ("edge_dim", ck.edge_dim, ck.model.edge_dim),
            ("out_dim", ck.out_dim, ck.model.out_dim),
        ] {
            if top != inner {
                return Err(fail(
                    &config_path,
                    format!("{what} is {top} but the model config says {inner}"),
                ));
            }
        }
        let mut model = Self::uninitialised(ck.model, ck.encoder_id, DType::F32, &Device::Cpu)?;
        if model.parameter_count() != ck.parameter_count {
            return Err(fail(
                &config_path,
                format!(
                    "parameter_count {} does not match the configured architecture ({})",
                    ck.parameter_count,
                    model.parameter_count()
                ),
            ));
        }
        let weights_path = dir.join(WEIGHTS_FILE);
        let mut tensors = candle_core::safetensors::load(&weights_path, &model.device)
            .map_err(|e| fail(&weights_path, format!("cannot read weights: {e}")))?;
        for (name, var) in model.named_vars() {
            let t = tensors
                .remove(&name)
                .ok_or_else(|| fail(&weights_path, format!("missing tensor `{name}`")))?;
            if t.dims() != var.dims() {
                return Err(fail(
                    &weights_path,
                    format!(
                        "tensor `{name}` has shape {:?}, the config implies {:?}",
                        t.dims(),
                        var.dims()
                    ),
                ));
            }
            var.set(&t.to_dtype(model.dtype)?)?;
        }
        if let Some(extra) = tensors.keys().min() {
            return Err(fail(
                &weights_path,
                format!("unexpected tensor `{extra}` for this architecture"),
            ));
        }
        model.training = ck.training;
        Ok(model)
    }
}

/// Refuses features from another encoder than `encoder_id` or of the wrong width.
pub(crate) fn check_features<F: PhraseFeatures + ?Sized>(
    config: &GatConfig,
    encoder_id: &str,
    features: &F,
) -> Result<()> {
    if features.id() != encoder_id {
        return Err(GatError::EncoderMismatch {
            expected: encoder_id.to_string(),
            found: features.id().to_string(),
        });
    }
    let dims = [
        ("node features", config.in_dim),
        ("edge features", config.edge_dim),
    ];
    for (what, expected) in dims {
        if features.dim() != expected {
            return Err(GatError::DimMismatch {
                what: format!("{what} from `{}`", features.id()),
                expected,
                found: features.dim(),
            });
        }
    }
    Ok(())
}
