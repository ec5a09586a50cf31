//! The learned models behind the service: the phrase encoder (behind an in-memory LRU and a
//! persistent SQLite phrase table, so each phrase is encoded once per deployment) and the GAT.
//!
//! Everything here is CPU-bound and synchronous: call it from the CPU pool (`Service::cpu`)
//! or `spawn_blocking` (the SQLite-backed phrase table bridges into the async store with
//! `Handle::block_on`, which is only allowed off the async worker threads).

use std::path::Path;
use std::sync::Arc;

use anyhow::Context;
use sha2::{Digest, Sha256};
use tokio::runtime::Handle;

use super::db_breaker::DbBreaker;
use crate::encode::gat::{
    EncoderFeatures, FirstLayerCache, GatEncoder, GatInference, PhraseFeatures,
};
use crate::encode::{CachedEncoder, EncodeError, OnnxOptions, OnnxPhraseEncoder, PhraseEncoder};
use crate::graph::SceneGraph;
use crate::search::confidence::ConfidenceModel;
use crate::search::rerank::RankerModel;
use crate::search::{Ranking, SearchConfig};
use crate::service::config::ModelsConfig;
use crate::store::Store;

/// The ONNX encoder with the SQLite phrase table in front of it.
pub struct StoreBackedEncoder {
    inner: OnnxPhraseEncoder,
    store: Store,
    handle: Handle,
    /// Bounds what a CPU worker waits for the table (see [`DbBreaker`]).
    breaker: Arc<DbBreaker>,
}

impl PhraseEncoder for StoreBackedEncoder {
    fn id(&self) -> &str {
        self.inner.id()
    }

    fn dim(&self) -> usize {
        self.inner.dim()
    }

    fn encode(&self, phrases: &[&str]) -> Result<Vec<Vec<f32>>, EncodeError> {
        if self.breaker.is_open() {
            metrics::counter!("t2g_phrase_table_total", "outcome" => "bypassed")
                .increment(phrases.len() as u64);
            return self.inner.encode(phrases);
        }
        let owned: Vec<String> = phrases.iter().map(|p| (*p).to_owned()).collect();
        // The table is a cache: a read failure costs time, not correctness.
        let read = self
            .breaker
            .call(self.store.phrase_vectors(self.id(), &owned));
        let mut found = match self.handle.block_on(read) {
            Ok(found) => found,
            Err(e) => {
                tracing::warn!(error = %e, "phrase table read failed");
                Default::default()
            }
        };
        found.retain(|_, v| v.len() == self.dim());
        let missing: Vec<&str> = phrases
            .iter()
            .copied()
            .filter(|p| !found.contains_key(*p))
            .collect();
        metrics::counter!("t2g_phrase_table_total", "outcome" => "hit")
            .increment((phrases.len() - missing.len()) as u64);
        metrics::counter!("t2g_phrase_table_total", "outcome" => "miss")
            .increment(missing.len() as u64);
        if !missing.is_empty() {
            let vectors = self.inner.encode(&missing)?;
            let rows: Vec<(String, Vec<f32>)> = missing
                .iter()
                .map(|p| (*p).to_owned())
                .zip(vectors)
                .collect();
            let write = self
                .breaker
                .call(self.store.put_phrase_vectors(self.id(), &rows));
            if let Err(e) = self.handle.block_on(write) {
                tracing::warn!(error = %e, "phrase table write failed");
            }
            found.extend(rows);
        }
        phrases
            .iter()
            .map(|p| {
                found
                    .get(*p)
                    .cloned()
                    .ok_or_else(|| EncodeError::Output(format!("no vector for phrase {p:?}")))
            })
            .collect()
    }
}

pub type Features = EncoderFeatures<CachedEncoder<StoreBackedEncoder>>;

/// The re-ranker of `models.ranker_dir`: required when the default ranking is the learned
/// one, optional otherwise; its neighbourhood radius must be the index's.
fn load_ranker(
    config: &ModelsConfig,
    search: &SearchConfig,
) -> anyhow::Result<Option<RankerModel>> {
    let path = config.ranker_dir.join("ranker.json");
    if !path.exists() && search.rerank.ranking != Ranking::Learned {
        tracing::warn!(path = %path.display(), "no ranker model: requests may not ask for the learned ranking");
        return Ok(None);
    }
    let model = RankerModel::load(&path).with_context(|| {
        format!(
            "the learned ranking (search.rerank.ranking = \"learned\") needs {} (t2g train-ranker)",
            path.display()
        )
    })?;
    anyhow::ensure!(
        model.neighbour_radius_m == search.rerank.neighbour_radius_m,
        "{} was trained with neighbour_radius_m = {}, but search.rerank.neighbour_radius_m = {}",
        path.display(),
        model.neighbour_radius_m,
        search.rerank.neighbour_radius_m
    );
    Ok(Some(model))
}

/// The confidence model of `models.confidence_dir`, if there is one; it must be fitted at
/// `search.confidence_radius_m`, and `search.min_confidence` needs it.
fn load_confidence(
    config: &ModelsConfig,
    search: &SearchConfig,
) -> anyhow::Result<Option<ConfidenceModel>> {
    let path = config.confidence_dir.join("confidence.json");
    if !path.exists() {
        anyhow::ensure!(
            search.min_confidence == 0.0,
            "search.min_confidence = {} needs the confidence model {} (t2g train-confidence)",
            search.min_confidence,
            path.display()
        );
        tracing::warn!(path = %path.display(), "no confidence model: answers carry no confidence");
        return Ok(None);
    }
    let model = ConfidenceModel::load(&path)?;
    anyhow::ensure!(
        (model.radius_m - search.confidence_radius_m).abs() < 1e-9,
        "{} was fitted at {} m, but search.confidence_radius_m = {}",
        path.display(),
        model.radius_m,
        search.confidence_radius_m
    );
    Ok(Some(model))
}

pub struct Models {
    pub features: Features,
    pub gat: GatEncoder,
    /// The GAT's inference path (folded attention, same weights and embeddings).
    pub inference: GatInference,
    /// The GAT's first-layer rows by phrase (`models.gat_row_cache_capacity`).
    pub first_layer: FirstLayerCache,
    /// Keys stored embeddings: the encoder id and a digest of the GAT weights.
    pub model_id: String,
    /// The learned re-ranker (`None` when `models.ranker_dir` holds none and the configured
    /// ranking does not need it).
    pub ranker: Option<RankerModel>,
    /// The calibrated confidence of an answer's first candidate.
    pub confidence: Option<ConfidenceModel>,
}

impl Models {
    /// Loads both models; fails with one clear error naming the missing or bad file.
    pub fn load(
        config: &ModelsConfig,
        search: &SearchConfig,
        store: Store,
        handle: Handle,
        breaker: Arc<DbBreaker>,
    ) -> anyhow::Result<Self> {
        let ranker = load_ranker(config, search)?;
        let confidence = load_confidence(config, search)?;
        let sessions = match config.encoder_sessions {
            0 => std::thread::available_parallelism().map_or(2, |n| n.get()),
            n => n,
        };
        let encoder = OnnxPhraseEncoder::load_with(
            &config.encoder_dir,
            &OnnxOptions {
                ort_dylib: config.ort_dylib.clone(),
                threads: config.encoder_threads.max(1),
                sessions,
                ..OnnxOptions::default()
            },
        )
        .with_context(|| {
            format!(
                "phrase encoder in {} (run scripts/setup-models.sh)",
                config.encoder_dir.display()
            )
        })?;
        let backed = StoreBackedEncoder {
            inner: encoder,
            store,
            handle,
            breaker,
        };
        let features = EncoderFeatures(CachedEncoder::new(backed, config.phrase_cache_capacity));
        let gat = GatEncoder::load_for(&config.gat_dir, &features)
            .with_context(|| format!("GAT checkpoint {}", config.gat_dir.display()))?;
        let model_id = model_id(&config.gat_dir, features.id())?;
        let inference = gat.inference()?;
        Ok(Self {
            features,
            gat,
            inference,
            first_layer: FirstLayerCache::new(config.gat_row_cache_capacity),
            model_id,
            ranker,
            confidence,
        })
    }

    pub fn dim(&self) -> usize {
        self.gat.config().out_dim
    }

    /// One L2-normalised embedding per graph.
    pub fn embed(&self, graphs: &[SceneGraph]) -> anyhow::Result<Vec<Vec<f32>>> {
        let mut out = Vec::with_capacity(graphs.len());
        for chunk in graphs.chunks(64) {
            out.extend(
                self.inference
                    .embed_cached(chunk, &self.features, &self.first_layer)?,
            );
        }
        Ok(out)
    }

    /// Phrase vectors (for explanations' node similarity).
    pub fn phrases(&self, phrases: &[&str]) -> anyhow::Result<Vec<Vec<f32>>> {
        self.features.features(phrases)
    }

    /// The phrase encoder's id (the phrase table's key).
    pub fn encoder_id(&self) -> &str {
        self.features.id()
    }

    /// Phrase vectors as the cache holds them (no copies): explanations' node similarity.
    pub fn phrases_shared(&self, phrases: &[&str]) -> anyhow::Result<Vec<std::sync::Arc<[f32]>>> {
        Ok(self.features.0.encode_shared(phrases)?)
    }

    pub fn cache_stats(&self) -> crate::encode::CacheStats {
        self.features.0.stats()
    }
}

fn model_id(gat_dir: &Path, encoder_id: &str) -> anyhow::Result<String> {
    let path = gat_dir.join("model.safetensors");
    let bytes = std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
    let digest = Sha256::digest(&bytes);
    let hex: String = digest.iter().take(8).map(|b| format!("{b:02x}")).collect();
    Ok(format!("gat-{hex}+{encoder_id}"))
}
