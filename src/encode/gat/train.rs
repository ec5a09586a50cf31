//! Contrastive training: AdamW, per-step cosine annealing, InfoNCE.

use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{GatEncoder, GatError, GraphTensors, PhraseFeatures, Result, info_nce};
use crate::graph::SceneGraph;

/// Optimisation hyper-parameters (paper: lr 1e-4, weight decay 1e-5, cosine annealing, τ 0.07).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Initial (peak) learning rate.
    pub lr: f64,
    /// Learning rate reached at `total_steps`.
    pub min_lr: f64,
    /// Decoupled (AdamW) weight decay.
    pub weight_decay: f64,
    /// InfoNCE temperature τ.
    pub temperature: f64,
    /// Length of the cosine schedule in optimiser steps (epochs × batches per epoch).
    pub total_steps: usize,
    /// Seed of the attention-dropout RNG.
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            lr: 1e-4,
            min_lr: 0.0,
            weight_decay: 1e-5,
            temperature: 0.07,
            total_steps: 1000,
            seed: 0,
        }
    }
}

/// Cosine annealing: `min + (base − min)·(1 + cos(π·step/total))/2`, constant at `min` after `total`.
pub fn cosine_lr(base: f64, min: f64, step: usize, total: usize) -> f64 {
    if total == 0 {
        return base;
    }
    let t = step.min(total) as f64 / total as f64;
    min + (base - min) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
}

/// Optimises a [`GatEncoder`]'s variables in place.
pub struct Trainer<'m> {
    model: &'m GatEncoder,
    optimizer: AdamW,
    config: TrainConfig,
    step: usize,
    rng: ChaCha8Rng,
}

impl<'m> Trainer<'m> {
    pub fn new(model: &'m GatEncoder, config: TrainConfig) -> Result<Self> {
        let positive = |v: f64| v > 0.0 && v.is_finite();
        if !positive(config.temperature)
            || !positive(config.lr)
            || config.min_lr.is_nan()
            || config.min_lr < 0.0
        {
            return Err(GatError::InvalidConfig(format!(
                "training needs lr > 0, min_lr ≥ 0, temperature > 0: {config:?}"
            )));
        }
        let vars = model.named_vars().into_iter().map(|(_, v)| v).collect();
        let optimizer = AdamW::new(
            vars,
            ParamsAdamW {
                lr: config.lr,
                weight_decay: config.weight_decay,
                ..ParamsAdamW::default()
            },
        )?;
        Ok(Self {
            model,
            optimizer,
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            config,
            step: 0,
        })
    }

    /// Optimiser steps taken so far.
    pub fn steps(&self) -> usize {
        self.step
    }

    /// Learning rate the next step will use.
    pub fn learning_rate(&self) -> f64 {
        cosine_lr(
            self.config.lr,
            self.config.min_lr,
            self.step,
            self.config.total_steps,
        )
    }

    /// One step on a batch of `2B` graphs: anchors `0..B`, then their positives `B..2B`.
    /// Returns the loss before the update.
    pub fn train_step(&mut self, batch: &GraphTensors) -> Result<f32> {
        let lr = self.learning_rate();
        self.optimizer.set_learning_rate(lr);
        let z = self.model.forward_train(batch, &mut self.rng)?;
        let loss = info_nce(&z, self.config.temperature)?;
        self.optimizer.backward_step(&loss)?;
        self.step += 1;
        Ok(loss.to_dtype(candle_core::DType::F32)?.to_scalar::<f32>()?)
    }

    /// One step on `B` anchor–positive pairs of scene graphs.
    pub fn train_pairs<F: PhraseFeatures + ?Sized>(
        &mut self,
        anchors: &[SceneGraph],
        positives: &[SceneGraph],
        features: &F,
    ) -> Result<f32> {
        if anchors.len() != positives.len() {
            return Err(GatError::InvalidInput(format!(
                "{} anchors but {} positives",
                anchors.len(),
                positives.len()
            )));
        }
        let batch = self
            .model
            .tensors(anchors.iter().chain(positives), features)?;
        self.train_step(&batch)
    }

    /// The loss of a `2B` batch without dropout and without updating anything.
    pub fn eval_loss(&self, batch: &GraphTensors) -> Result<f32> {
        let z = self.model.forward(batch)?;
        let loss = info_nce(&z.detach(), self.config.temperature)?;
        Ok(loss.to_dtype(candle_core::DType::F32)?.to_scalar::<f32>()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cosine_schedule_endpoints() {
        assert_eq!(cosine_lr(1e-4, 0.0, 0, 100), 1e-4);
        assert!((cosine_lr(1e-4, 0.0, 50, 100) - 5e-5).abs() < 1e-12);
        assert!(cosine_lr(1e-4, 1e-6, 100, 100) - 1e-6 < 1e-15);
        assert_eq!(
            cosine_lr(1e-4, 1e-6, 500, 100),
            cosine_lr(1e-4, 1e-6, 100, 100)
        );
    }
}
