//! α strategies for `score = α·semantic + (1−α)·structural` (the paper's §4.3.1): a constant,
//! threshold rules on the query graph's statistics (Func1), or a logistic of node count and
//! average degree (Func2). Every choice reports the α it picked and why, for explanations.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::graph::stats::GraphStats;

#[derive(Debug, Error, PartialEq)]
pub enum AlphaError {
    #[error("alpha {0} is outside [0, 1]")]
    OutOfRange(f64),
    #[error("unknown alpha strategy {0:?}: expected constant, threshold or logistic")]
    UnknownStrategy(String),
}

/// A graph statistic a threshold rule tests.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Feature {
    Nodes,
    AverageDegree,
    Density,
}

/// "If `feature` is below `below` (or at/above `at_least`), use `alpha`": rules are tried in
/// order and the first that holds wins.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThresholdRule {
    pub feature: Feature,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub below: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub at_least: Option<f64>,
    pub alpha: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AlphaConfig {
    /// The strategy used when a request names none: "constant", "threshold" or "logistic".
    pub strategy: String,
    /// α of the constant strategy.
    pub constant: f64,
    /// Func1: rules tried in order; `threshold_default` when none holds.
    pub threshold_rules: Vec<ThresholdRule>,
    pub threshold_default: f64,
    /// Func2: α = min + (max − min) · σ(bias + w_nodes·nodes + w_degree·average_degree).
    pub logistic_bias: f64,
    pub logistic_w_nodes: f64,
    pub logistic_w_degree: f64,
    pub logistic_min: f64,
    pub logistic_max: f64,
}

impl Default for AlphaConfig {
    fn default() -> Self {
        // Small or sparse graphs carry little structure: lean on semantics (the paper's
        // rationale). Larger, denser graphs give the kernel more to compare.
        Self {
            strategy: "constant".into(),
            constant: 0.9,
            threshold_rules: vec![
                ThresholdRule {
                    feature: Feature::Nodes,
                    below: Some(8.0),
                    at_least: None,
                    alpha: 0.95,
                },
                ThresholdRule {
                    feature: Feature::AverageDegree,
                    below: Some(1.5),
                    at_least: None,
                    alpha: 0.9,
                },
                ThresholdRule {
                    feature: Feature::Density,
                    below: None,
                    at_least: Some(0.3),
                    alpha: 0.8,
                },
            ],
            threshold_default: 0.9,
            logistic_bias: 2.5,
            logistic_w_nodes: -0.05,
            logistic_w_degree: -0.3,
            logistic_min: 0.5,
            logistic_max: 1.0,
        }
    }
}

/// One of the three strategies, ready to apply to a query graph.
#[derive(Debug, Clone, PartialEq)]
pub enum AlphaStrategy {
    Constant(f64),
    Threshold {
        rules: Vec<ThresholdRule>,
        default: f64,
    },
    Logistic {
        bias: f64,
        w_nodes: f64,
        w_degree: f64,
        min: f64,
        max: f64,
    },
}

/// The α a strategy chose for one query, with the reason in words.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlphaChoice {
    pub strategy: String,
    pub alpha: f64,
    pub reason: String,
}

fn check(alpha: f64) -> Result<f64, AlphaError> {
    if alpha.is_finite() && (0.0..=1.0).contains(&alpha) {
        Ok(alpha)
    } else {
        Err(AlphaError::OutOfRange(alpha))
    }
}

impl AlphaStrategy {
    /// The strategy `name` with its parameters from `config`.
    pub fn from_config(name: &str, config: &AlphaConfig) -> Result<Self, AlphaError> {
        match name {
            "constant" => Ok(Self::Constant(check(config.constant)?)),
            "threshold" => {
                for rule in &config.threshold_rules {
                    check(rule.alpha)?;
                }
                Ok(Self::Threshold {
                    rules: config.threshold_rules.clone(),
                    default: check(config.threshold_default)?,
                })
            }
            "logistic" => Ok(Self::Logistic {
                bias: config.logistic_bias,
                w_nodes: config.logistic_w_nodes,
                w_degree: config.logistic_w_degree,
                min: check(config.logistic_min)?,
                max: check(config.logistic_max)?,
            }),
            other => Err(AlphaError::UnknownStrategy(other.to_string())),
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            Self::Constant(_) => "constant",
            Self::Threshold { .. } => "threshold",
            Self::Logistic { .. } => "logistic",
        }
    }

    /// α for a query graph with these statistics.
    pub fn choose(&self, stats: &GraphStats) -> AlphaChoice {
        let (alpha, reason) = match self {
            Self::Constant(a) => (*a, format!("constant α = {a}")),
            Self::Threshold { rules, default } => rules
                .iter()
                .find_map(|r| {
                    let value = match r.feature {
                        Feature::Nodes => stats.nodes as f64,
                        Feature::AverageDegree => stats.average_degree,
                        Feature::Density => stats.density,
                    };
                    let name = match r.feature {
                        Feature::Nodes => "nodes",
                        Feature::AverageDegree => "average degree",
                        Feature::Density => "density",
                    };
                    match (r.below, r.at_least) {
                        (Some(b), _) if value < b => {
                            Some((r.alpha, format!("{name} {value:.3} < {b}: α = {}", r.alpha)))
                        }
                        (_, Some(a)) if value >= a => {
                            Some((r.alpha, format!("{name} {value:.3} ≥ {a}: α = {}", r.alpha)))
                        }
                        _ => None,
                    }
                })
                .unwrap_or((*default, format!("no rule applies: α = {default}"))),
            Self::Logistic {
                bias,
                w_nodes,
                w_degree,
                min,
                max,
            } => {
                let z = bias + w_nodes * stats.nodes as f64 + w_degree * stats.average_degree;
                let alpha = min + (max - min) / (1.0 + (-z).exp());
                (
                    alpha,
                    format!(
                        "logistic of {} nodes and average degree {:.3}: α = {alpha:.3}",
                        stats.nodes, stats.average_degree
                    ),
                )
            }
        };
        AlphaChoice {
            strategy: self.name().to_string(),
            alpha,
            reason,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::SceneGraph;
    use crate::graph::stats::stats;

    fn path(n: usize) -> GraphStats {
        let ids: Vec<String> = (0..n).map(|i| i.to_string()).collect();
        let nodes: Vec<(&str, &str, &[&str])> =
            ids.iter().map(|i| (i.as_str(), "tree", &[][..])).collect();
        let edges: Vec<(&str, &str, &str)> = ids
            .windows(2)
            .map(|w| (w[0].as_str(), w[1].as_str(), "left of"))
            .collect();
        stats(&SceneGraph::from_parts(&nodes, &edges))
    }

    #[test]
    fn constant_reports_its_alpha() {
        let s = AlphaStrategy::from_config("constant", &AlphaConfig::default()).expect("valid");
        let c = s.choose(&path(5));
        assert_eq!((c.strategy.as_str(), c.alpha), ("constant", 0.9));
    }

    #[test]
    fn threshold_rules_apply_in_order() {
        let s = AlphaStrategy::from_config("threshold", &AlphaConfig::default()).expect("valid");
        // 5 nodes: the node rule fires first.
        let small = s.choose(&path(5));
        assert_eq!(small.alpha, 0.95);
        assert!(
            small.reason.starts_with("nodes 5.000 < 8"),
            "{}",
            small.reason
        );
        // A 12-node path: average degree 22/12 ≈ 1.83, density 0.167 → no rule.
        let long = s.choose(&path(12));
        assert_eq!(long.alpha, 0.9);
        assert!(long.reason.starts_with("no rule applies"));
    }

    #[test]
    fn logistic_is_bounded_and_decreases_with_size() {
        let s = AlphaStrategy::from_config("logistic", &AlphaConfig::default()).expect("valid");
        let a = s.choose(&path(4)).alpha;
        let b = s.choose(&path(30)).alpha;
        assert!((0.5..=1.0).contains(&a) && (0.5..=1.0).contains(&b));
        assert!(a > b, "{a} vs {b}");
        // σ(2.5 − 0.05·4 − 0.3·1.5) = σ(1.85)
        let expected = 0.5 + 0.5 / (1.0 + (-1.85f64).exp());
        assert!((a - expected).abs() < 1e-12);
    }

    #[test]
    fn bad_names_and_values_are_errors() {
        assert_eq!(
            AlphaStrategy::from_config("magic", &AlphaConfig::default()),
            Err(AlphaError::UnknownStrategy("magic".into()))
        );
        let bad = AlphaConfig {
            constant: 1.5,
            ..AlphaConfig::default()
        };
        assert_eq!(
            AlphaStrategy::from_config("constant", &bad),
            Err(AlphaError::OutOfRange(1.5))
        );
    }
}
