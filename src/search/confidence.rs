//! Calibrated confidence: the probability that a query's first candidate lies within
//! `search.confidence_radius_m` of where the query was taken, and the "not in the map"
//! answer below `min_confidence`.
//!
//! It is a logistic regression over evidence every answer already has ([`FEATURES`]): the
//! first score's gaps to the next ones and to the best candidate elsewhere, how scattered
//! the top candidates lie (a place seen from a street has neighbours that match too;
//! candidates all over the map mean the ranking is guessing, Zaffar et al., CVPR 2024), and
//! the number of frames. Candidates below the first get their own, from a second regression
//! ([`CANDIDATE_FEATURES`]). `t2g train-confidence` fits both on a split of the training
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
/// | `margin_far_rel` | `(s₁ − s_far) / s₁`, `s_far` the best of the next nine lying more than 2 radii from the first (1 when none does): its lead over a rival elsewhere, which the plain margin hides behind the first's own neighbours |
/// | `zscore` | `(s₁ − mean) / std` of the next nine scores: how far it stands out |
/// | `consensus` | share of the next nine candidates within 2 radii of the first (SUE-style: candidates scattered over the map mean the ranking guesses) |
/// | `frames` | `min(frames, 4) / 4`: a single description says less than a sequence |
///
/// Chosen for holding across splits of the training traversal (fitted on one, measured on
/// another, both ways); the raw score, the first candidate's own evidence, the spread and
/// the query's size added nothing there (`models/confidence/README.md`).
pub const FEATURES: [&str; 6] = [
    "margin_rel",
    "margin_5_rel",
    "margin_far_rel",
    "zscore",
    "consensus",
    "frames",
];

pub const N_FEATURES: usize = FEATURES.len();

pub type ConfidenceFeatures = [f64; N_FEATURES];

/// The model file's format; bumped when the features change.
pub const FORMAT: u32 = 2;

/// Candidates looked at: the first and the next nine.
pub const TOP: usize = 10;

/// What [`ConfidenceModel::confidence`] reads of an answer: its ranked hits (best first,
/// at least [`TOP`] of them when there are) and its number of frames.
pub fn features(hits: &[Hit], frames: usize, radius_m: f64) -> ConfidenceFeatures {
    let frames = frames.clamp(1, 4) as f64 / 4.0;
    let Some(first) = hits.first() else {
        return [0.0, 0.0, 0.0, 0.0, 0.0, frames];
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
    let near = |h: &Hit| haversine_m(first.meta.location, h.meta.location) <= 2.0 * radius_m;
    let consensus = if rest.is_empty() {
        0.0
    } else {
        rest.iter().filter(|h| near(h)).count() as f64 / rest.len() as f64
    };
    // Hits are ranked best first: the first one far away is the best rival elsewhere.
    let margin_far = rest
        .iter()
        .find(|h| !near(h))
        .map_or(1.0, |h| relative(s1 - h.score));
    [
        relative(s1 - score(1)),
        relative(s1 - score(4)),
        margin_far,
        zscore,
        consensus,
        frames,
    ]
}

/// The features of a candidate below the first (ranks 2 to [`TOP`]), in the order of the
/// candidate model's weights. Whether a lower candidate is right depends on where it lies:
/// near the first (likely right when the first is), among the others, or alone.
///
/// | feature | what it measures |
/// |---|---|
/// | `log_rank` | `ln(rank)` |
/// | `gap_first_rel` | `(s₁ − sᵢ) / s₁` |
/// | `gap_next_rel` | `(sᵢ − sᵢ₊₁) / s₁` (1 for the last) |
/// | `consensus` | share of the other top candidates within 2 radii of it |
/// | `near_first` | 1 when it lies within 2 radii of the first |
/// | `far_above` | share of the candidates ranked above it that lie more than 2 radii away |
/// | `frames` | `min(frames, 4) / 4` |
pub const CANDIDATE_FEATURES: [&str; 7] = [
    "log_rank",
    "gap_first_rel",
    "gap_next_rel",
    "consensus",
    "near_first",
    "far_above",
    "frames",
];

pub type CandidateFeatures = [f64; CANDIDATE_FEATURES.len()];

/// The features of `hits[i]`, for `1 <= i < TOP` (`None` otherwise: the first has the
/// answer's model, and candidates past [`TOP`] were not calibrated).
pub fn candidate_features(
    hits: &[Hit],
    i: usize,
    frames: usize,
    radius_m: f64,
) -> Option<CandidateFeatures> {
    let top = &hits[..hits.len().min(TOP)];
    let hit = top.get(i).filter(|_| i >= 1)?;
    let s1 = top[0].score;
    let relative = |gap: f64| {
        if s1 > 1e-9 {
            (gap / s1).clamp(0.0, 1.0)
        } else {
            0.0
        }
    };
    let near = |h: &Hit| haversine_m(hit.meta.location, h.meta.location) <= 2.0 * radius_m;
    let others = top.len() - 1;
    let consensus = top
        .iter()
        .enumerate()
        .filter(|&(j, h)| j != i && near(h))
        .count() as f64
        / others as f64;
    let far_above = top[..i].iter().filter(|h| !near(h)).count() as f64 / i as f64;
    Some([
        ((i + 1) as f64).ln(),
        relative(s1 - hit.score),
        top.get(i + 1)
            .map_or(1.0, |next| relative(hit.score - next.score)),
        consensus,
        f64::from(u8::from(near(&top[0]))),
        far_above,
        frames.clamp(1, 4) as f64 / 4.0,
    ])
}

/// An answer's confidences: its first candidate's, with the evidence it was read from, and
/// each candidate's (`None` past [`TOP`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Assessment {
    pub confidence: f64,
    pub features: ConfidenceFeatures,
    pub candidates: Vec<Option<f64>>,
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
    /// Each candidate's below the first ([`CANDIDATE_FEATURES`]), fitted on the same answers'
    /// candidates at ranks 2 to [`TOP`].
    pub candidate: Logistic,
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
        if self.candidate.features != CANDIDATE_FEATURES {
            return Err(format!(
                "candidate features {:?}, this build computes {CANDIDATE_FEATURES:?}",
                self.candidate.features
            ));
        }
        self.model.validate(N_FEATURES)?;
        self.candidate.validate(CANDIDATE_FEATURES.len())?;
        self.baseline_score.validate(1)?;
        self.baseline_margin.validate(1)
    }

    /// The probability that the first candidate is within the radius of the truth.
    pub fn confidence(&self, features: &ConfidenceFeatures) -> f64 {
        self.model.probability(features)
    }

    /// The confidences of an answer ranked as `hits` (best first, at least [`TOP`] of them
    /// when there are).
    pub fn assess(&self, hits: &[Hit], frames: usize) -> Assessment {
        let features = features(hits, frames, self.radius_m);
        let confidence = self.confidence(&features);
        let candidates = (0..hits.len())
            .map(|i| {
                if i == 0 {
                    Some(confidence)
                } else {
                    candidate_features(hits, i, frames, self.radius_m)
                        .map(|f| self.candidate.probability(&f))
                }
            })
            .collect();
        Assessment {
            confidence,
            features,
            candidates,
        }
    }
}

/// An answer's confidence as served, kept with each of its matches so that
/// `GET /explain/{match_id}` shows what the answer said.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AnswerConfidence {
    /// The probability that the answer's first candidate is within the radius.
    pub confidence: f64,
    /// `confidence >= min_confidence`.
    pub in_map: bool,
    pub min_confidence: f64,
    /// Why the confidence is low, when `in_map` is false.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub abstention: Vec<String>,
}

impl AnswerConfidence {
    /// `coverage`: the share of the query's objects the first candidate matched.
    pub fn new(
        confidence: f64,
        features: &ConfidenceFeatures,
        min_confidence: f64,
        coverage: Option<f64>,
    ) -> Self {
        let in_map = confidence >= min_confidence;
        Self {
            confidence,
            in_map,
            min_confidence,
            abstention: if in_map {
                Vec::new()
            } else {
                low_confidence_reasons(features, coverage)
            },
        }
    }

    /// One sentence for an explanation's summary.
    pub fn sentence(&self) -> String {
        let verdict = if self.in_map {
            String::new()
        } else {
            format!(
                ", below the minimum {:.0} %: likely not in the map ({})",
                100.0 * self.min_confidence,
                self.abstention.join("; ")
            )
        };
        format!(
            "The answer's confidence that its first candidate is right: {:.0} %{verdict}.",
            100.0 * self.confidence
        )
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
    if f[4] < 0.3 {
        why.push(format!(
            "candidates scattered: {:.0} % of the next nine lie near the first",
            100.0 * f[4]
        ));
    }
    if f[0] < 0.05 {
        why.push(format!(
            "a small margin: the first candidate leads the second by {:.1} %",
            100.0 * f[0]
        ));
    }
    if f[2] < 0.05 {
        why.push(format!(
            "a close rival elsewhere: a candidate more than two radii away scores within {:.1} % of the first",
            100.0 * f[2]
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
            (f[3] - 0.25 / 0.0125_f64.sqrt()).abs() < 1e-9,
            "zscore {}",
            f[3]
        );
        // 11.1, 22.2, 33.4, 44.5 m: all within 50 m, so no rival elsewhere.
        assert!((f[2] - 1.0).abs() < 1e-12, "margin_far_rel {}", f[2]);
        assert!((f[4] - 1.0).abs() < 1e-12, "consensus");
        assert!((f[5] - 0.5).abs() < 1e-12, "frames");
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
        assert_eq!(features(&[], 1, 25.0), [0.0, 0.0, 0.0, 0.0, 0.0, 0.25]);
    }

    #[test]
    fn the_rival_elsewhere_is_the_best_hit_beyond_two_radii() {
        // 0.5 here, 0.45 at ~11 m (a neighbour), 0.4 at ~111 m (elsewhere), 0.1 at ~222 m.
        let hits = vec![
            hit(0.5, 0.0),
            hit(0.45, 1e-4),
            hit(0.4, 1e-3),
            hit(0.1, 2e-3),
        ];
        let f = features(&hits, 1, 25.0);
        assert!((f[0] - 0.1).abs() < 1e-12, "margin_rel {}", f[0]);
        assert!((f[2] - 0.2).abs() < 1e-12, "margin_far_rel {}", f[2]);
        assert!((f[4] - 1.0 / 3.0).abs() < 1e-12, "consensus {}", f[4]);
        let why = low_confidence_reasons(&f, Some(0.9));
        assert!(!why.iter().any(|w| w.contains("rival")), "{why:?}");
        let close: Vec<Hit> = vec![hit(0.5, 0.0), hit(0.49, 1e-3)];
        let why = low_confidence_reasons(&features(&close, 1, 25.0), Some(0.9));
        assert!(
            why.iter().any(|w| w.contains("close rival elsewhere")),
            "{why:?}"
        );
    }

    #[test]
    fn a_candidate_is_read_against_the_first_and_the_others() {
        // 0.5 here; 0.4 at ~11 m; 0.3 at ~111 m; 0.25 at ~122 m.
        let hits = vec![
            hit(0.5, 0.0),
            hit(0.4, 1e-4),
            hit(0.3, 1e-3),
            hit(0.25, 1.1e-3),
        ];
        assert_eq!(candidate_features(&hits, 0, 4, 25.0), None);
        assert_eq!(candidate_features(&hits, 4, 4, 25.0), None);
        let near = candidate_features(&hits, 1, 4, 25.0).expect("rank 2");
        let expected_near = [2f64.ln(), 0.2, 0.2, 1.0 / 3.0, 1.0, 0.0, 1.0];
        let far = candidate_features(&hits, 2, 4, 25.0).expect("rank 3");
        let expected_far = [3f64.ln(), 0.4, 0.1, 1.0 / 3.0, 0.0, 1.0, 1.0];
        let last = candidate_features(&hits, 3, 4, 25.0).expect("rank 4");
        let expected_last = [4f64.ln(), 0.5, 1.0, 1.0 / 3.0, 0.0, 2.0 / 3.0, 1.0];
        for (got, want) in [
            (near, expected_near),
            (far, expected_far),
            (last, expected_last),
        ] {
            for (g, w) in got.iter().zip(&want) {
                assert!((g - w).abs() < 1e-9, "{got:?} vs {want:?}");
            }
        }
        // Past TOP nothing is calibrated.
        let many: Vec<Hit> = (0..TOP + 2)
            .map(|i| hit(1.0 - 0.01 * i as f64, 0.0))
            .collect();
        assert!(candidate_features(&many, TOP - 1, 1, 25.0).is_some());
        assert_eq!(candidate_features(&many, TOP, 1, 25.0), None);
    }

    #[test]
    fn an_assessment_gives_the_first_the_answers_confidence_and_none_past_top() {
        let flat = |names: &[&str]| Logistic {
            features: names.iter().map(|n| (*n).to_owned()).collect(),
            mean: vec![0.0; names.len()],
            std: vec![1.0; names.len()],
            weights: vec![0.5; names.len()],
            bias: -1.0,
        };
        let model = ConfidenceModel {
            format: FORMAT,
            radius_m: 25.0,
            model: flat(&FEATURES),
            candidate: flat(&CANDIDATE_FEATURES),
            baseline_score: flat(&["score"]),
            baseline_margin: flat(&["margin"]),
            trained_on: serde_json::Value::Null,
        };
        assert!(model.validate().is_ok());
        let hits: Vec<Hit> = (0..TOP + 3)
            .map(|i| hit(1.0 - 0.05 * i as f64, 1e-4 * i as f64))
            .collect();
        let a = model.assess(&hits, 2);
        assert_eq!(a.features, features(&hits, 2, 25.0));
        assert_eq!(a.candidates.len(), hits.len());
        assert_eq!(a.candidates[0], Some(a.confidence));
        for (i, c) in a.candidates.iter().enumerate().skip(1) {
            let f = candidate_features(&hits, i, 2, 25.0);
            assert_eq!(
                *c,
                f.map(|f| model.candidate.probability(&f)),
                "rank {}",
                i + 1
            );
            assert_eq!(c.is_some(), i < TOP, "rank {}", i + 1);
        }
        let wrong = ConfidenceModel {
            candidate: flat(&FEATURES),
            ..model
        };
        assert!(wrong.validate().is_err());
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
