//! Hyper-parameters of the GAT encoder.

use serde::{Deserialize, Serialize};

use super::{GatError, Result};

/// Architecture of the GAT encoder (serialised into a checkpoint's `config.json`).
///
/// The default is 384 → GAT(4 heads × 256, concat, ELU) → GAT(4 heads × 256, mean) → mean pool →
/// Linear(256 → 1024) → L2: 2,498,816 parameters (the paper reports about 2.4 M).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GatConfig {
    /// Node feature dimension (phrase-encoder dimension, 384 for all-MiniLM-L6-v2).
    pub in_dim: usize,
    /// Edge feature dimension (the relation phrase, same encoder).
    pub edge_dim: usize,
    /// Channels per attention head.
    pub hidden: usize,
    /// Attention heads per layer.
    pub heads: usize,
    /// Number of GAT layers (1–3).
    pub layers: usize,
    /// Concatenate the heads of the last layer (`false`: average them, as PyG's `concat=False`).
    pub concat_last: bool,
    /// Output embedding dimension.
    pub out_dim: usize,
    /// LeakyReLU slope of the attention logits.
    pub negative_slope: f64,
    /// Dropout on the attention coefficients, training only (inference never drops).
    pub dropout: f64,
    /// Also pass messages against the direction of every scene-graph edge (same relation feature).
    pub bidirectional: bool,
}

impl Default for GatConfig {
    fn default() -> Self {
        Self {
            in_dim: 384,
            edge_dim: 384,
            hidden: 256,
            heads: 4,
            layers: 2,
            concat_last: false,
            out_dim: 1024,
            negative_slope: 0.2,
            dropout: 0.0,
            bidirectional: true,
        }
    }
}

impl GatConfig {
    /// Checks ranges: dimensions positive, 1–3 layers, slope ≥ 0, dropout in [0, 1).
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(GatError::InvalidConfig(m));
        for (name, v) in [
            ("in_dim", self.in_dim),
            ("edge_dim", self.edge_dim),
            ("hidden", self.hidden),
            ("heads", self.heads),
            ("out_dim", self.out_dim),
        ] {
            if v == 0 {
                return bad(format!("{name} must be positive"));
            }
        }
        if !(1..=3).contains(&self.layers) {
            return bad(format!("layers must be 1–3, got {}", self.layers));
        }
        if self.negative_slope.is_nan()
            || self.negative_slope < 0.0
            || self.negative_slope.is_infinite()
        {
            return bad(format!(
                "negative_slope must be ≥ 0, got {}",
                self.negative_slope
            ));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return bad(format!("dropout must be in [0, 1), got {}", self.dropout));
        }
        Ok(())
    }

    /// Input width of GAT layer `layer` (0-based).
    pub fn layer_in_dim(&self, layer: usize) -> usize {
        if layer == 0 {
            self.in_dim
        } else {
            self.layer_out_dim(layer - 1)
        }
    }

    /// Output width of GAT layer `layer`: `heads·hidden` when concatenating, `hidden` when averaging.
    pub fn layer_out_dim(&self, layer: usize) -> usize {
        if self.layer_concat(layer) {
            self.heads * self.hidden
        } else {
            self.hidden
        }
    }

    /// Whether layer `layer` concatenates its heads (all but the last always do).
    pub fn layer_concat(&self, layer: usize) -> bool {
        layer + 1 < self.layers || self.concat_last
    }

    /// Width of the pooled graph vector (input of the output projection).
    pub fn pooled_dim(&self) -> usize {
        self.layer_out_dim(self.layers - 1)
    }

    /// Number of trainable scalars.
    pub fn parameter_count(&self) -> usize {
        let hc = self.heads * self.hidden;
        let convs: usize = (0..self.layers)
            .map(|l| {
                self.layer_in_dim(l) * hc // lin
                    + self.edge_dim * hc // lin_edge
                    + 3 * hc // att_src, att_dst, att_edge
                    + self.layer_out_dim(l) // bias
            })
            .sum();
        convs + self.pooled_dim() * self.out_dim + self.out_dim
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_has_about_two_and_a_half_million_parameters() {
        let c = GatConfig::default();
        c.validate().unwrap();
        assert_eq!(c.parameter_count(), 2_498_816);
    }

    #[test]
    fn rejects_bad_layer_counts() {
        for layers in [0, 4] {
            let c = GatConfig {
                layers,
                ..GatConfig::default()
            };
            assert!(matches!(c.validate(), Err(GatError::InvalidConfig(_))));
        }
    }

    #[test]
    fn deserialises_partial_json_with_defaults() {
        let c: GatConfig = serde_json::from_str(r#"{"layers":3,"heads":2}"#).unwrap();
        assert_eq!(c.layers, 3);
        assert_eq!(c.heads, 2);
        assert_eq!(c.out_dim, 1024);
        assert_eq!(c.layer_in_dim(2), 2 * 256);
    }
}
