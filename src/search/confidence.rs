//! Calibrated confidence: the probability that a query's first candidate lies within
//! `search.confidence_radius_m` of where the query was taken, and the "not in the map"
//! answer below `min_confidence`.
//!
//! It is a logistic regression over evidence every answer already has ([`FEATURES`]): the
//! first score and its gaps to the next ones, how scattered the top candidates lie (a
//! place seen from a street has neighbours that match too; candidates all over the map mean
//! the ranking is guessing, Zaffar et al., CVPR 2024), the first candidate's own evidence,
//! and the query's size. `t2g train-confidence` fits it on a split of the training
//! traversal with a share of queries made "absent" (their places hidden from their own
//! search), so that the model has seen what an unmapped street looks like.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::engine::Hit;
use crate::geo::haversine_m;

/// The features, in the order of every feature vector and weight vector. Each is free of
/// the database's score scale (which moves with its size and its vocabulary), so that a
/// model fitted on one split holds on another:
///
/// | feature | what it measures |
/// |---|---|
/// | `margin_rel` | `(s₁ − s₂) / s₁`: how far the first candidate leads the second |
/// | `margin_5_rel` | `(s₁ − s₅) / s₁`: and the fifth |
/// | `zscore` | `(s₁ − mean) / std` of the next nine scores: how far it stands out |
/// | `consensus` | share of the next nine candidates within 2 radii of the first (SUE-style: candidates scattered over the map mean the ranking guesses) |
/// | `frames` | `min(frames, 4) / 4`: a single description says less than a sequence |
///
/// Chosen for holding across splits of the training traversal (fitted on one, measured on
/// another, both ways); the raw score, the first candidate's own evidence, the spread and
/// the query's size added nothing there (`models/confidence/README.md`).
pub const FEATURES: [&str; 5] = [
    "margin_rel",
    "margin_5_rel",
    "zscore",
    "consensus",
    "frames",
];

pub const N_FEATURES: usize = FEATURES.len();

pub type ConfidenceFeatures = [f64; N_FEATURES];

/// The model file's format; bumped when the features change.
pub const FORMAT: u32 = 1;

/// Candidates looked at: the first and the next nine.
pub const TOP: usize = 10;

/// What [`ConfidenceModel::confidence`] reads of an answer: its ranked hits (best first,
/// at least [`TOP`] of them when there are) and its number of frames.
pub fn features(hits: &[Hit], frames: usize, radius_m: f64) -> ConfidenceFeatures {
    let frames = frames.clamp(1, 4) as f64 / 4.0;
    let Some(first) = hits.first() else {
        return [0.0, 0.0, 0.0, 0.0, frames];
    };
    let s1 = first.score;
    let score = |i: usize| hits.get(i).map_or(0.0, |h| h.score);
    let relative = |gap: f64| {
        if s1 > 1e-9 {
            (gap / s1).clamp(0.0, 1.0)
        } else {
            0.0
        }
    };
    let rest: Vec<&Hit> = hits.iter().skip(1).take(TOP - 1).collect();
    let zscore = if rest.len() >= 2 {
        let n = rest.len() as f64;
        let mean = rest.iter().map(|h| h.score).sum::<f64>() / n;
        let var = rest.iter().map(|h| (h.score - mean).powi(2)).sum::<f64>() / n;
        ((s1 - mean) / var.sqrt().max(1e-6)).clamp(0.0, 50.0)
    } else {
        0.0
    };
    let consensus = if rest.is_empty() {
        0.0
    } else {
        rest.iter()
            .filter(|h| haversine_m(first.meta.location, h.meta.location) <= 2.0 * radius_m)
            .count() as f64
            / rest.len() as f64
    };
    [
        relative(s1 - score(1)),
        relative(s1 - score(4)),
        zscore,
        consensus,
        frames,
    ]
}

/// A logistic regression over standardised features: `σ(bias + Σ wᵢ·(xᵢ − meanᵢ)/stdᵢ)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Logistic {
    pub features: Vec<String>,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    pub weights: Vec<f64>,
    pub bias: f64,
}

impl Logistic {
    pub fn probability(&self, x: &[f64]) -> f64 {
        let z = self.bias
            + x.iter()
                .zip(&self.mean)
                .zip(&self.std)
                .zip(&self.weights)
                .map(|(((x, m), s), w)| w * (x - m) / s)
                .sum::<f64>();
        1.0 / (1.0 + (-z).exp())
    }

    fn validate(&self, n: usize) -> Result<(), String> {
        if [self.mean.len(), self.std.len(), self.weights.len()] != [n; 3] {
            return Err(format!(
                "a logistic model needs {n} means, stds and weights"
            ));
        }
        if self.std.iter().any(|s| !(s.is_finite() && *s > 0.0))
            || self
                .weights
                .iter()
                .chain(&self.mean)
                .any(|v| !v.is_finite())
            || !self.bias.is_finite()
        {
            return Err("non-finite or non-positive parameters".into());
        }
        Ok(())
    }
}

/// A confidence model file that cannot be read or is invalid.
pub type ConfidenceError = super::model_file::ModelFileError;

/// `models/confidence/confidence.json`: the model, what it was fitted on, and the same
/// calibration of the two baselines it is compared against (the raw first score, the margin
/// between the first two), for `t2g eval`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConfidenceModel {
    pub format: u32,
    /// The radius the truth was judged at, which must be `search.confidence_radius_m`.
    pub radius_m: f64,
    pub model: Logistic,
    /// One-feature calibrations of the baselines, fitted on the same data.
    pub baseline_score: Logistic,
    pub baseline_margin: Logistic,
    /// What it was fitted on (files, counts, the absent share), for the model card.
    #[serde(default)]
    pub trained_on: serde_json::Value,
}

impl ConfidenceModel {
    pub fn load(path: &Path) -> Result<Self, ConfidenceError> {
        super::model_file::load(path, "confidence model", Self::validate)
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.format != FORMAT {
            return Err(format!(
                "format {} (this build reads {FORMAT})",
                self.format
            ));
        }
        if self.model.features != FEATURES {
            return Err(format!(
                "features {:?}, this build computes {FEATURES:?}",
                self.model.features
            ));
        }
        if !(self.radius_m.is_finite() && self.radius_m > 0.0) {
            return Err(format!("radius_m must be positive, got {}", self.radius_m));
        }
        self.model.validate(N_FEATURES)?;
        self.baseline_score.validate(1)?;
        self.baseline_margin.validate(1)
    }

    /// The probability that the first candidate is within the radius of the truth.
    pub fn confidence(&self, features: &ConfidenceFeatures) -> f64 {
        self.model.probability(features)
    }
}

/// Why an answer's confidence is low, in words: the explanation of a "not in the map"
/// answer. `coverage` is the share of the query's objects the first candidate matched.
pub fn low_confidence_reasons(f: &ConfidenceFeatures, coverage: Option<f64>) -> Vec<String> {
    let mut why = Vec::new();
    if let Some(c) = coverage.filter(|&c| c < 0.5) {
        why.push(format!(
            "low match coverage: the first candidate matched {:.0} % of the query's objects",
            100.0 * c
        ));
    }
    if f[3] < 0.3 {
        why.push(format!(
            "candidates scattered: {:.0} % of the next nine lie near the first",
            100.0 * f[3]
        ));
    }
    if f[0] < 0.05 {
        why.push(format!(
            "a small margin: the first candidate leads the second by {:.1} %",
            100.0 * f[0]
        ));
    }
    if why.is_empty() {
        why.push("the evidence as a whole is weak".into());
    }
    why
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::Location;
    use crate::search::engine::PlaceMeta;
    use crate::search::explain::ScoreBreakdown;

    fn hit(score: f64, lat: f64) -> Hit {
        Hit {
            meta: PlaceMeta {
                id: 0,
                key: "k".into(),
                traversal: "t".into(),
                location: Location { lat, lon: 0.0 },
            },
            score,
            breakdown: ScoreBreakdown::new(0.5, 0.5, 0.5).expect("valid"),
            geo: None,
            rank: None,
        }
    }

    #[test]
    fn relative_gaps_zscore_and_consensus() {
        // Scores 0.5, 0.4, …, 0.1 every 1e-4 degrees of latitude (~11.1 m).
        let hits: Vec<Hit> = (0..5)
            .map(|i| hit(0.5 - 0.1 * i as f64, 1e-4 * i as f64))
            .collect();
        let f = features(&hits, 2, 25.0);
        assert!((f[0] - 0.2).abs() < 1e-12, "margin_rel {}", f[0]);
        assert!((f[1] - 0.8).abs() < 1e-12, "margin_5_rel {}", f[1]);
        // The rest: 0.4, 0.3, 0.2, 0.1, mean 0.25, std sqrt(0.0125).
        assert!(
            (f[2] - 0.25 / 0.0125_f64.sqrt()).abs() < 1e-9,
            "zscore {}",
            f[2]
        );
        // 11.1, 22.2, 33.4, 44.5 m: all within 50 m.
        assert!((f[3] - 1.0).abs() < 1e-12, "consensus");
        assert!((f[4] - 0.5).abs() < 1e-12, "frames");
        // The same with the scale halved: scale-free.
        let halved: Vec<Hit> = hits
            .iter()
            .map(|h| hit(h.score / 2.0, h.meta.location.lat))
            .collect();
        let g = features(&halved, 2, 25.0);
        for (a, b) in f.iter().zip(&g) {
            assert!((a - b).abs() < 1e-9);
        }
    }

    #[test]
    fn no_hits_is_no_evidence() {
        assert_eq!(features(&[], 1, 25.0), [0.0, 0.0, 0.0, 0.0, 0.25]);
    }

    #[test]
    fn logistic_is_a_probability() {
        let m = Logistic {
            features: vec!["x".into()],
            mean: vec![1.0],
            std: vec![2.0],
            weights: vec![4.0],
            bias: 0.0,
        };
        assert!((m.probability(&[1.0]) - 0.5).abs() < 1e-12);
        assert!((m.probability(&[3.0]) - 1.0 / (1.0 + (-4.0_f64).exp())).abs() < 1e-12);
        assert!(m.validate(1).is_ok());
        assert!(
            Logistic {
                std: vec![0.0],
                ..m
            }
            .validate(1)
            .is_err()
        );
    }
}
