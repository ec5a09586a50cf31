//! all-MiniLM-L6-v2 through ONNX Runtime (`ort`, loaded at run time) and `tokenizers`.
//!
//! # What the vectors are
//!
//! The vectors match `SentenceTransformer("all-MiniLM-L6-v2").encode(phrases)`: the model's
//! `modules.json` is Transformer → Pooling (mean over the attention mask) → **Normalize**, so
//! each vector is the mask-weighted mean of `last_hidden_state` divided by its L2 norm
//! (`max(norm, 1e-12)`, as `torch.nn.functional.normalize`). Cosine similarity is therefore
//! a dot product. One difference from sentence-transformers: inputs are truncated at 128
//! tokens (the `tokenizer.json` setting) rather than its `max_seq_length` of 256, which only
//! matters for phrases longer than ~100 words.
//!
//! # Batching
//!
//! Phrases are tokenised one by one (no padding; truncation at 128 tokens), sorted by length,
//! and cut into chunks of at most [`OnnxOptions::batch_size`] (32) that minimise padded tokens
//! plus a per-call overhead; each chunk is padded to its own longest sequence (not to 128).
//! Padded positions have attention mask 0 and are left out of the mean, so a phrase's vector
//! does not depend on the batch it is in (< 1e-5, tested), and results come back in input
//! order.
//!
//! # Speed
//!
//! `model.onnx` stores its weights as int8 and rebuilds them with `Cast * scale` in the graph.
//! With graph optimisation disabled ONNX Runtime redoes that on every run (measured: ~30 ms for
//! one phrase, 3.1 vs 1.3 ms per phrase in batches of 32); from optimisation `Level1` up its
//! constant folding evaluates it once when the session is built, so the per-call cost
//! disappears. This encoder always uses [`GraphOptimizationLevel::All`]. The compute itself is
//! fp32 either way. `scripts/setup-models.sh --fp32` writes the folded model
//! (`model-fp32.onnx`, bit-identical outputs) which only shortens session load (~0.3 → ~0.2 s);
//! `manifest.json` then names it.
//!
//! Where a batch of 32 short phrases (147 tokens) goes, on one thread: about two thirds in the
//! fp32 weight matmuls (≈ 21 MFLOP per token, run by MLAS at ~100 GFLOP/s, close to its peak
//! here), a tenth in attention, the rest in element-wise ops; one run costs about as much as a
//! dozen tokens whatever its size (streaming the 42 MB of transformer weights), hence the
//! length-sorted chunks above. Measured and kept: leaving out `SkipLayerNormFusion`
//! ([`DEFAULT_DISABLED_OPTIMIZERS`], ~8% less CPU time). Measured and not kept (< 4%, or worse):
//! a saved ONNX Runtime-optimised model (load time only), memory pattern or arena off, fusing
//! attention into `com.microsoft.Attention`, `BiasGelu` fusion, packing all phrases of a batch
//! into one sequence with a block-diagonal mask, two single-threaded sessions in parallel instead
//! of two intra-op threads.
//!
//! # The served model: int8 matmuls
//!
//! All of the above is the reference path (`model.onnx`, [`OnnxPhraseEncoder::load_reference`]),
//! which the Python parity fixture pins. What the service runs is the manifest's `model`,
//! `model-dq8.onnx` (`scripts/quantize_onnx.py`, made by `scripts/setup-models.sh`): the
//! weight matmuls become `MatMulInteger` on int8 weights quantised per output channel, with
//! the activations quantised per call, so ONNX Runtime runs integer dot products (VNNI, or
//! AVX2 `vpmaddubsw`) on a quarter of the weight bytes. Weights keep 7 bits, so that no
//! AVX2 16-bit pair sum can saturate: the integer sums are exact on every CPU.
//!
//! - **One phrase per run.** A call's activations share one quantisation scale, so in a batch
//!   a phrase's vector would depend on its neighbours (cosine down to 0.978 to the same phrase
//!   alone). The manifest's `one_phrase_per_run` lists the model, and each phrase runs alone:
//!   its vector depends on nothing else (tested).
//! - **Cost** (one thread, Intel Xeon 2 cores, contended): 6 novel phrases 9.2 ms in 6 runs,
//!   against 21.2 ms for the reference in one batch; 2.2 ms for one phrase.
//! - **Quality**: cosine to the reference 0.967 at worst, 0.989 on average over the parity
//!   fixture's phrases; ranking validation places by mean phrase vectors gives R@1/R@5
//!   29.2/60.6 against the reference's 29.0/59.4 (`tests/phrase_encoder.rs`). The GAT is
//!   trained on these vectors (its checkpoint names `all-MiniLM-L6-v2-dq8`).
//!
//! Measured before and not kept: quantising per tensor (cosine 0.97 on average, 0.93 at
//! worst), which is what an earlier trial of dynamic int8 used (cosine 0.87 there).
//! Quantising each *token's* activations on its own scale (max |x| / 127, zero point 128:
//! ONNX Runtime's `MatMulInteger` takes only a scalar zero point), so that a phrase's vector is
//! the same alone or in a batch and a query's phrases could share one run: exactly
//! batch-independent and closer to the reference (cosine 0.9955 on average, 0.9915 at worst,
//! over 400 validation phrases, against 0.9926 / 0.9854), but no faster, because the int8
//! model's cost grows with the tokens rather than per run: 6 phrases in one run 17.8 ms
//! against 16.9 ms one per run for this model (one thread, AMD EPYC, 2026-12-18, medians of
//! 30). It also needs `MatMulIntegerToFloatFusion` disabled, which assumes one activation
//! scale and otherwise silently gives cosine ~0.73.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use ort::environment::Environment;
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::Tensor;
use tokenizers::{Encoding, Tokenizer, TruncationParams};

use super::{EncodeError, PhraseEncoder};

/// Where `scripts/setup-models.sh` installs the encoder, relative to the repository.
pub const DEFAULT_MODELS_DIR: &str = "models/encoder";
/// The ONNX Runtime library file the set-up script installs in the models directory.
pub const DEFAULT_ORT_LIBRARY: &str = "libonnxruntime.so.1.32.0";
/// Environment variable that overrides the ONNX Runtime library path.
pub const ORT_DYLIB_ENV: &str = "ORT_DYLIB_PATH";
/// The id of the served model `scripts/setup-models.sh` installs (`model-dq8.onnx`, int8
/// matmuls), which the shipped GAT is trained on.
pub const DEFAULT_ENCODER_ID: &str = "all-MiniLM-L6-v2-dq8";
/// The id of `model.onnx` (int8 weights, fp32 compute), the reference precision; also the id
/// when an older `manifest.json` names none.
pub const REFERENCE_ENCODER_ID: &str = "all-MiniLM-L6-v2-int8";
/// all-MiniLM-L6-v2's embedding size.
pub const MINILM_DIM: usize = 384;

/// Options of [`OnnxPhraseEncoder::load_with`].
#[derive(Debug, Clone)]
pub struct OnnxOptions {
    /// The ONNX Runtime library; `None`: `$ORT_DYLIB_PATH`, else the `ort_library` of
    /// `manifest.json` (default [`DEFAULT_ORT_LIBRARY`]) in the models directory.
    pub ort_dylib: Option<PathBuf>,
    /// ONNX Runtime intra-op threads (≥ 1).
    pub threads: usize,
    /// The dimension the model must produce (checked once at load with a probe phrase);
    /// `None`: the `dim` of `manifest.json`, else [`MINILM_DIM`].
    pub expected_dim: Option<usize>,
    /// The model file in the models directory; `None`: the `model` of `manifest.json`, else
    /// `model.onnx`.
    pub model_file: Option<String>,
    /// Phrases per ONNX Runtime call.
    pub batch_size: usize,
    /// Truncation length in tokens, `[CLS]` and `[SEP]` included.
    pub max_tokens: usize,
    /// Let idle ONNX Runtime worker threads spin briefly before sleeping (ONNX Runtime's own
    /// default). Off by default: on a 2-core machine shared with other work, spinning workers
    /// fight for the busy core (measured: a batch of 32 on 2 threads took 185 ms with spinning,
    /// 67 ms without). Turn it on for a dedicated machine.
    pub spin: bool,
    /// ONNX Runtime graph optimisation (constant folding, fusions). On by default; off only to
    /// measure what it saves (with the int8 model, the weights are then dequantised on every
    /// call).
    pub optimize: bool,
    /// ONNX Runtime graph optimisers to leave out, by name; default
    /// [`DEFAULT_DISABLED_OPTIMIZERS`].
    pub disabled_optimizers: Vec<String>,
    /// Sessions of the model (at least 1), so that this many callers encode at once instead
    /// of queueing for one session (`Session::run` needs it exclusively). Each holds its own
    /// copy of the folded fp32 weights (about 90 MB).
    pub sessions: usize,
}

/// Graph optimisers [`OnnxOptions`] leaves out by default: `SkipLayerNormFusion`. Its fused
/// residual-add + LayerNorm kernel is slower on this model than the plain `Add` and
/// `LayerNormalization` it replaces (ONNX Runtime 1.32, CPU; measured in CPU time per phrase
/// in batches of 32: about 8% of the whole model). The outputs stay within 2e-7 of the fused
/// model's (normalised vectors), far inside the parity tolerance.
pub const DEFAULT_DISABLED_OPTIMIZERS: &[&str] = &["SkipLayerNormFusion"];

impl Default for OnnxOptions {
    fn default() -> Self {
        Self {
            ort_dylib: None,
            threads: 2,
            expected_dim: None,
            model_file: None,
            batch_size: 32,
            max_tokens: 128,
            spin: false,
            optimize: true,
            disabled_optimizers: DEFAULT_DISABLED_OPTIMIZERS
                .iter()
                .map(|s| (*s).to_owned())
                .collect(),
            sessions: 1,
        }
    }
}

/// What `manifest.json` says (every field optional).
#[derive(Debug, Default, serde::Deserialize)]
struct Manifest {
    encoder_id: Option<String>,
    /// The id of each model file the directory holds (the served one and the reference).
    #[serde(default)]
    encoder_ids: std::collections::BTreeMap<String, String>,
    /// The reference-precision model (`model.onnx`), for parity checks.
    reference_model: Option<String>,
    /// Model files that must run one phrase per call: dynamic quantisation scales a call's
    /// activations by the whole batch, so a phrase's vector would depend on its batch.
    #[serde(default)]
    one_phrase_per_run: Vec<String>,
    dim: Option<usize>,
    model: Option<String>,
    tokenizer: Option<String>,
    ort_library: Option<String>,
}

/// The sentence encoder all-MiniLM-L6-v2 run by ONNX Runtime on the CPU.
pub struct OnnxPhraseEncoder {
    id: String,
    dim: usize,
    model_path: PathBuf,
    tokenizer: Tokenizer,
    /// One or more sessions of the same model; a run takes whichever is free.
    sessions: Vec<Mutex<Session>>,
    /// Where the next run starts looking for a free session.
    next_session: AtomicUsize,
    has_token_type_ids: bool,
    output_name: String,
    batch_size: usize,
}

impl std::fmt::Debug for OnnxPhraseEncoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxPhraseEncoder")
            .field("id", &self.id)
            .field("dim", &self.dim)
            .field("model_path", &self.model_path)
            .field("batch_size", &self.batch_size)
            .finish_non_exhaustive()
    }
}

/// The process's ONNX Runtime environment: the library can be loaded only once per process.
static ENVIRONMENT: Mutex<Option<(PathBuf, Environment)>> = Mutex::new(None);

fn environment(lib: &Path) -> Result<Environment, EncodeError> {
    if !lib.is_file() {
        return Err(EncodeError::MissingFile {
            what: "ONNX Runtime library",
            path: lib.to_path_buf(),
        });
    }
    let mut slot = ENVIRONMENT.lock().unwrap_or_else(|p| p.into_inner());
    if let Some((loaded, env)) = slot.as_ref() {
        if loaded != lib {
            tracing::warn!(
                loaded = %loaded.display(),
                requested = %lib.display(),
                "ONNX Runtime is already loaded in this process; using the loaded library"
            );
        }
        return Ok(env.clone());
    }
    let runtime = |reason: String| EncodeError::Runtime {
        path: lib.to_path_buf(),
        reason,
    };
    let env = ort::init_from(lib)
        .map_err(|e| runtime(e.to_string()))?
        .with_name("t2g-encoder")
        .build()
        .map_err(|e| runtime(e.to_string()))?;
    *slot = Some((lib.to_path_buf(), env.clone()));
    Ok(env)
}

impl OnnxPhraseEncoder {
    /// Loads the encoder installed by `scripts/setup-models.sh` in `dir` (normally
    /// [`DEFAULT_MODELS_DIR`]), with ONNX Runtime from `ort_dylib` (else `$ORT_DYLIB_PATH`,
    /// else `dir/libonnxruntime.so.1.32.0`) on `threads` intra-op threads.
    ///
    /// Fails, naming the path, when a file is missing or unreadable, and when a probe phrase
    /// does not give a vector of the expected dimension (384).
    pub fn load(dir: &Path, ort_dylib: Option<&Path>, threads: usize) -> Result<Self, EncodeError> {
        Self::load_with(
            dir,
            &OnnxOptions {
                ort_dylib: ort_dylib.map(Path::to_path_buf),
                threads,
                ..OnnxOptions::default()
            },
        )
    }

    /// As [`load`](Self::load), requiring `expected_dim`-d output.
    pub fn load_with_expected_dim(
        dir: &Path,
        ort_dylib: Option<&Path>,
        threads: usize,
        expected_dim: usize,
    ) -> Result<Self, EncodeError> {
        Self::load_with(
            dir,
            &OnnxOptions {
                ort_dylib: ort_dylib.map(Path::to_path_buf),
                threads,
                expected_dim: Some(expected_dim),
                ..OnnxOptions::default()
            },
        )
    }

    /// The reference-precision model of `dir` (the manifest's `reference_model`, else
    /// `model.onnx`: int8 weights, fp32 compute), as the parity tests and `--fp32` use it;
    /// the served model is the manifest's `model`.
    pub fn load_reference(dir: &Path, threads: usize) -> Result<Self, EncodeError> {
        let reference = read_manifest(dir)?
            .reference_model
            .unwrap_or_else(|| "model.onnx".to_owned());
        Self::load_with(
            dir,
            &OnnxOptions {
                threads,
                model_file: Some(reference),
                ..OnnxOptions::default()
            },
        )
    }

    /// Loads with every option spelled out.
    pub fn load_with(dir: &Path, opts: &OnnxOptions) -> Result<Self, EncodeError> {
        let mut manifest = read_manifest(dir)?;
        let model_file = opts
            .model_file
            .as_deref()
            .or(manifest.model.as_deref())
            .unwrap_or("model.onnx")
            .to_owned();
        // Another file than the manifest's served model has its own id: its vectors differ.
        let id = match manifest.encoder_ids.remove(&model_file) {
            Some(id) => id,
            None if manifest.model.as_deref().is_none_or(|m| m == model_file) => manifest
                .encoder_id
                .take()
                .unwrap_or_else(|| REFERENCE_ENCODER_ID.to_owned()),
            None => format!("{REFERENCE_ENCODER_ID}:{model_file}"),
        };
        let one_per_run = manifest.one_phrase_per_run.contains(&model_file);
        let model_path = dir.join(&model_file);
        let tokenizer_path = dir.join(manifest.tokenizer.as_deref().unwrap_or("tokenizer.json"));
        if !model_path.is_file() {
            return Err(EncodeError::MissingFile {
                what: "encoder model",
                path: model_path,
            });
        }
        if !tokenizer_path.is_file() {
            return Err(EncodeError::MissingFile {
                what: "encoder tokenizer",
                path: tokenizer_path,
            });
        }
        let lib = match &opts.ort_dylib {
            Some(p) => p.clone(),
            None => match std::env::var_os(ORT_DYLIB_ENV) {
                Some(p) if !p.is_empty() => PathBuf::from(p),
                _ => dir.join(
                    manifest
                        .ort_library
                        .as_deref()
                        .unwrap_or(DEFAULT_ORT_LIBRARY),
                ),
            },
        };
        let expected_dim = opts.expected_dim.or(manifest.dim).unwrap_or(MINILM_DIM);

        let tokenizer = load_tokenizer(&tokenizer_path, opts.max_tokens)?;
        let env = environment(&lib)?;
        let session = build_session(&env, &model_path, opts)?;

        let input_names: Vec<&str> = session.inputs().iter().map(|i| i.name()).collect();
        for required in ["input_ids", "attention_mask"] {
            if !input_names.contains(&required) {
                return Err(EncodeError::Model {
                    path: model_path,
                    reason: format!("no input named `{required}` (inputs: {input_names:?})"),
                });
            }
        }
        let has_token_type_ids = input_names.contains(&"token_type_ids");
        let output_name = session
            .outputs()
            .iter()
            .map(|o| o.name())
            .find(|n| *n == "last_hidden_state")
            .or_else(|| session.outputs().first().map(|o| o.name()))
            .ok_or_else(|| EncodeError::Model {
                path: model_path.clone(),
                reason: "the model has no outputs".into(),
            })?
            .to_owned();

        let mut encoder = Self {
            id,
            dim: expected_dim,
            model_path,
            tokenizer,
            sessions: vec![Mutex::new(session)],
            next_session: AtomicUsize::new(0),
            has_token_type_ids,
            output_name,
            batch_size: if one_per_run {
                1
            } else {
                opts.batch_size.max(1)
            },
        };
        // Probe once, so that a wrong model fails here and not in the middle of a request.
        let (hidden, _) =
            encoder
                .run_chunk(&["red brick building"])
                .map_err(|e| EncodeError::Model {
                    path: encoder.model_path.clone(),
                    reason: format!("probe run failed: {e}"),
                })?;
        if hidden != expected_dim {
            return Err(EncodeError::DimensionMismatch {
                model: std::mem::take(&mut encoder.model_path),
                expected: expected_dim,
                actual: hidden,
            });
        }
        for _ in 1..opts.sessions.max(1) {
            let more = build_session(&env, &encoder.model_path, opts)?;
            encoder.sessions.push(Mutex::new(more));
        }
        tracing::info!(
            id = %encoder.id,
            model = %encoder.model_path.display(),
            runtime = %lib.display(),
            threads = opts.threads,
            sessions = encoder.sessions.len(),
            "phrase encoder loaded"
        );
        Ok(encoder)
    }

    /// The model file in use.
    pub fn model_path(&self) -> &Path {
        &self.model_path
    }

    /// How many tokens the model runs for `phrase`: `[CLS]` and `[SEP]` included, truncated at
    /// [`OnnxOptions::max_tokens`], never padded (`tokenizer.json` pads to 128; that is turned
    /// off, and each chunk is padded only to its own longest phrase).
    pub fn token_count(&self, phrase: &str) -> Result<usize, EncodeError> {
        Ok(self
            .tokenize(&[phrase])?
            .pop()
            .map_or(0, |e| e.get_ids().len()))
    }

    fn tokenize(&self, phrases: &[&str]) -> Result<Vec<Encoding>, EncodeError> {
        phrases
            .iter()
            .map(|p| self.tokenizer.encode(*p, true))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| EncodeError::Tokenize(e.to_string()))
    }

    /// A free session if there is one, else the next in turn (waiting for it).
    fn session(&self) -> std::sync::MutexGuard<'_, Session> {
        let n = self.sessions.len();
        let start = self.next_session.fetch_add(1, Ordering::Relaxed) % n;
        for k in 0..n {
            if let Ok(session) = self.sessions[(start + k) % n].try_lock() {
                return session;
            }
        }
        // A panic mid-run leaves nothing half-done that a later run depends on.
        self.sessions[start]
            .lock()
            .unwrap_or_else(|p| p.into_inner())
    }

    /// Runs one chunk of phrases; returns the hidden size and the pooled, normalised vectors.
    fn run_chunk(&self, phrases: &[&str]) -> Result<(usize, Vec<Vec<f32>>), EncodeError> {
        let encodings = self.tokenize(phrases)?;
        self.run_encodings(&encodings.iter().collect::<Vec<_>>())
    }

    /// Runs one chunk of tokenised phrases, padded to the longest.
    fn run_encodings(
        &self,
        encodings: &[&Encoding],
    ) -> Result<(usize, Vec<Vec<f32>>), EncodeError> {
        let batch = encodings.len();
        let seq = encodings
            .iter()
            .map(|e| e.get_ids().len())
            .max()
            .unwrap_or(0)
            .max(1);
        let mut ids = vec![0i64; batch * seq];
        let mut mask = vec![0i64; batch * seq];
        let mut types = vec![0i64; batch * seq];
        for (row, enc) in encodings.iter().enumerate() {
            let base = row * seq;
            for (j, ((&id, &m), &t)) in enc
                .get_ids()
                .iter()
                .zip(enc.get_attention_mask())
                .zip(enc.get_type_ids())
                .enumerate()
            {
                ids[base + j] = i64::from(id);
                mask[base + j] = i64::from(m);
                types[base + j] = i64::from(t);
            }
        }
        let shape = [batch, seq];
        let inference = |e: ort::Error| EncodeError::Inference(e.to_string());
        let ids_t = Tensor::from_array((shape, ids)).map_err(inference)?;
        let mask_t = Tensor::from_array((shape, mask.clone())).map_err(inference)?;
        let mut session = self.session();
        let outputs = if self.has_token_type_ids {
            let types_t = Tensor::from_array((shape, types)).map_err(inference)?;
            session.run(ort::inputs![
                "input_ids" => ids_t,
                "attention_mask" => mask_t,
                "token_type_ids" => types_t,
            ])
        } else {
            session.run(ort::inputs![
                "input_ids" => ids_t,
                "attention_mask" => mask_t,
            ])
        }
        .map_err(inference)?;
        let value = outputs
            .get(&self.output_name)
            .ok_or_else(|| EncodeError::Output(format!("no output `{}`", self.output_name)))?;
        let (out_shape, data) = value
            .try_extract_tensor::<f32>()
            .map_err(|e| EncodeError::Output(e.to_string()))?;
        let dims: Vec<i64> = out_shape.to_vec();
        if dims.len() != 3 || dims[0] as usize != batch || dims[1] as usize != seq {
            return Err(EncodeError::Output(format!(
                "expected a [{batch}, {seq}, hidden] tensor, got {dims:?}"
            )));
        }
        let hidden = dims[2] as usize;
        Ok((hidden, mean_pool_normalize(data, &mask, batch, seq, hidden)))
    }
}

/// The cost of one extra ONNX Runtime call, in padded tokens (measured: a call costs about as
/// much as a dozen tokens of compute).
const RUN_OVERHEAD_TOKENS: usize = 12;

/// Cuts ascending sequence lengths into consecutive chunks of at most `max_batch` that minimise
/// Σ (chunk size × longest in chunk + [`RUN_OVERHEAD_TOKENS`]): padded compute plus per-call
/// overhead. A batch of 32 with lengths 4..10 typically becomes 2–3 chunks of similar lengths.
fn length_groups(lens: &[usize], max_batch: usize) -> Vec<std::ops::Range<usize>> {
    let n = lens.len();
    let max_batch = max_batch.max(1);
    let mut best = vec![usize::MAX; n + 1];
    let mut cut = vec![0usize; n + 1];
    best[0] = 0;
    for j in 1..=n {
        for i in j.saturating_sub(max_batch)..j {
            let cost = best[i] + (j - i) * lens[j - 1] + RUN_OVERHEAD_TOKENS;
            if cost < best[j] {
                best[j] = cost;
                cut[j] = i;
            }
        }
    }
    let mut groups = Vec::new();
    let mut j = n;
    while j > 0 {
        groups.push(cut[j]..j);
        j = cut[j];
    }
    groups.reverse();
    groups
}

/// sentence-transformers' mean pooling (sum of masked token vectors / max(mask count, 1e-9))
/// followed by L2 normalisation (`x / max(‖x‖, 1e-12)`).
fn mean_pool_normalize(
    data: &[f32],
    mask: &[i64],
    batch: usize,
    seq: usize,
    hidden: usize,
) -> Vec<Vec<f32>> {
    (0..batch)
        .map(|b| {
            let mut v = vec![0f32; hidden];
            let mut count = 0f32;
            for t in 0..seq {
                if mask[b * seq + t] == 0 {
                    continue;
                }
                count += 1.0;
                let row = &data[(b * seq + t) * hidden..(b * seq + t + 1) * hidden];
                for (acc, x) in v.iter_mut().zip(row) {
                    *acc += x;
                }
            }
            let count = count.max(1e-9);
            v.iter_mut().for_each(|x| *x /= count);
            let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-12);
            v.iter_mut().for_each(|x| *x /= norm);
            v
        })
        .collect()
}

fn read_manifest(dir: &Path) -> Result<Manifest, EncodeError> {
    let path = dir.join("manifest.json");
    match std::fs::read_to_string(&path) {
        Ok(text) => serde_json::from_str(&text).map_err(|e| EncodeError::Manifest {
            path,
            reason: e.to_string(),
        }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Manifest::default()),
        Err(e) => Err(EncodeError::Manifest {
            path,
            reason: e.to_string(),
        }),
    }
}

fn load_tokenizer(path: &Path, max_tokens: usize) -> Result<Tokenizer, EncodeError> {
    let err = |reason: String| EncodeError::Tokenizer {
        path: path.to_path_buf(),
        reason,
    };
    let mut tokenizer = Tokenizer::from_file(path).map_err(|e| err(e.to_string()))?;
    // tokenizer.json pads every input to 128: padding is done per chunk here instead.
    tokenizer.with_padding(None);
    tokenizer
        .with_truncation(Some(TruncationParams {
            max_length: max_tokens.max(2),
            ..TruncationParams::default()
        }))
        .map_err(|e| err(e.to_string()))?;
    Ok(tokenizer)
}

fn build_session(
    env: &Environment,
    model: &Path,
    opts: &OnnxOptions,
) -> Result<Session, EncodeError> {
    let err = |reason: String| EncodeError::Model {
        path: model.to_path_buf(),
        reason,
    };
    let mut builder = Session::builder(env)
        .map_err(|e| err(e.to_string()))?
        .with_optimization_level(if opts.optimize {
            GraphOptimizationLevel::All
        } else {
            GraphOptimizationLevel::Disable
        })
        .map_err(|e| err(e.to_string()))?
        .with_intra_threads(opts.threads.max(1))
        .map_err(|e| err(e.to_string()))?
        .with_inter_threads(1)
        .map_err(|e| err(e.to_string()))?
        .with_intra_op_spinning(opts.spin)
        .map_err(|e| err(e.to_string()))?;
    if !opts.disabled_optimizers.is_empty() {
        builder = builder
            .with_disabled_optimizers(opts.disabled_optimizers.join(";"))
            .map_err(|e| err(e.to_string()))?;
    }
    builder
        .commit_from_file(model)
        .map_err(|e| err(e.to_string()))
}

impl PhraseEncoder for OnnxPhraseEncoder {
    fn id(&self) -> &str {
        &self.id
    }

    fn dim(&self) -> usize {
        self.dim
    }

    fn encode(&self, phrases: &[&str]) -> Result<Vec<Vec<f32>>, EncodeError> {
        let encodings = self.tokenize(phrases)?;
        // Shortest first, then cut into chunks that waste the least on padding.
        let mut order: Vec<usize> = (0..encodings.len()).collect();
        order.sort_by_key(|&i| encodings[i].get_ids().len());
        let lens: Vec<usize> = order
            .iter()
            .map(|&i| encodings[i].get_ids().len())
            .collect();
        let chunks = length_groups(&lens, self.batch_size);
        let run = |range: &std::ops::Range<usize>| -> Result<Vec<Vec<f32>>, EncodeError> {
            let chunk: Vec<&Encoding> = order[range.clone()]
                .iter()
                .map(|&i| &encodings[i])
                .collect();
            let (hidden, vectors) = self.run_encodings(&chunk)?;
            if hidden != self.dim {
                return Err(EncodeError::Output(format!(
                    "model returned {hidden}-d vectors, expected {}",
                    self.dim
                )));
            }
            Ok(vectors)
        };
        let mut out: Vec<Vec<f32>> = vec![Vec::new(); phrases.len()];
        for (range, vectors) in chunks.iter().zip(self.run_chunks(&chunks, run)?) {
            for (&i, v) in order[range.clone()].iter().zip(vectors) {
                out[i] = v;
            }
        }
        Ok(out)
    }
}

impl OnnxPhraseEncoder {
    /// `run` over every chunk, results in chunk order. With several sessions, the chunks of
    /// one call are spread over as many threads (this one and helpers), each taking the next
    /// chunk and a free session: a query's novel phrases, one run each with the int8 model,
    /// would otherwise take turns on one core while the other idles. A chunk's vectors do not
    /// depend on the thread or session that ran it. When every session is busy (a loaded
    /// server), the helpers wait for one like any caller, so this adds no work, only threads.
    fn run_chunks<T: Send>(
        &self,
        chunks: &[std::ops::Range<usize>],
        run: impl Fn(&std::ops::Range<usize>) -> Result<T, EncodeError> + Sync,
    ) -> Result<Vec<T>, EncodeError> {
        let threads = self.sessions.len().min(chunks.len());
        if threads <= 1 {
            return chunks.iter().map(run).collect();
        }
        let next = AtomicUsize::new(0);
        let work = || {
            let mut done = Vec::new();
            loop {
                let c = next.fetch_add(1, Ordering::Relaxed);
                let Some(range) = chunks.get(c) else {
                    return done;
                };
                let result = run(range);
                let failed = result.is_err();
                done.push((c, result));
                if failed {
                    // The others stop at their next chunk.
                    next.store(chunks.len(), Ordering::Relaxed);
                    return done;
                }
            }
        };
        let mut all = std::thread::scope(|scope| {
            // A thread the OS refuses (resource limits) only means fewer helpers: the
            // calling thread encodes every chunk no helper takes.
            let helpers: Vec<_> = (1..threads)
                .filter_map(|_| {
                    std::thread::Builder::new()
                        .name("t2g-encode".into())
                        .spawn_scoped(scope, work)
                        .inspect_err(|e| {
                            tracing::warn!(error = %e, "no helper thread for the phrase encoder");
                        })
                        .ok()
                })
                .collect();
            let mut all = work();
            for h in helpers {
                match h.join() {
                    Ok(done) => all.extend(done),
                    Err(panic) => std::panic::resume_unwind(panic),
                }
            }
            all
        });
        all.sort_unstable_by_key(|(c, _)| *c);
        // Chunks are missing only after one failed, and its error comes first.
        let out = all
            .into_iter()
            .map(|(_, r)| r)
            .collect::<Result<Vec<T>, EncodeError>>()?;
        if out.len() != chunks.len() {
            return Err(EncodeError::Output(
                "a chunk of phrases was not encoded".into(),
            ));
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pooling_ignores_padding_and_normalises() {
        // batch 2, seq 3, hidden 2; row 1 has one padded position holding garbage.
        let data = [
            1.0, 0.0, 3.0, 0.0, 2.0, 0.0, // row 0
            0.0, 3.0, 0.0, 1.0, 100.0, -100.0, // row 1
        ];
        let mask = [1, 1, 1, 1, 1, 0];
        let v = mean_pool_normalize(&data, &mask, 2, 3, 2);
        assert_eq!(v, vec![vec![1.0, 0.0], vec![0.0, 1.0]]);
        // An all-zero mean stays zero (no NaN).
        let z = mean_pool_normalize(&[0.0, 0.0], &[1], 1, 1, 2);
        assert_eq!(z, vec![vec![0.0, 0.0]]);
    }

    #[test]
    fn length_groups_cover_everything_in_order() {
        assert!(length_groups(&[], 32).is_empty());
        let lens = [4, 4, 4, 4, 4, 4, 4, 4, 5, 5, 5, 5, 5, 5, 6, 6, 9, 9, 30];
        let groups = length_groups(&lens, 32);
        let flat: Vec<usize> = groups.iter().flat_map(|r| r.clone()).collect();
        assert_eq!(flat, (0..lens.len()).collect::<Vec<_>>());
        assert!(groups.len() > 1, "{groups:?}");
        // The long phrase does not pad the short ones.
        assert_eq!(groups.last().unwrap().clone(), 18..19);
        // Equal lengths stay in one chunk, and chunks respect the size limit.
        assert_eq!(length_groups(&[5; 40], 32).len(), 2);
        assert!(length_groups(&[5; 40], 32).iter().all(|r| r.len() <= 32));
    }
}
