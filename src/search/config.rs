//! The `[search]` configuration section: fusion weights, fast-mode breadth, HNSW, α.

use serde::{Deserialize, Serialize};

use super::alpha::AlphaConfig;
use super::dense::HnswConfig;

/// Exact scores every place; fast scores only the places whose upper bound can still reach
/// the top k (best bound first), and returns the same top k.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum SearchMode {
    Exact,
    #[default]
    Fast,
}

impl std::str::FromStr for SearchMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "exact" => Ok(Self::Exact),
            "fast" => Ok(Self::Fast),
            other => Err(format!(
                "unknown search mode {other:?}: expected exact or fast"
            )),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SearchConfig {
    /// Default mode when a request names none.
    pub mode: SearchMode,
    /// λ: share of the α side given to lexical evidence (TF-IDF of node phrases);
    /// `score = α·[(1−λ)·semantic + λ·lexical] + (1−α)·structural`. 0 is the paper's fusion.
    pub lexical_weight: f64,
    /// μ: for queries of camera frames (one or more, sent as `frames`), share of the lexical
    /// evidence given to comparing the views side by side (query frame i against place frame
    /// i, as a fixed camera rig takes them; one frame is the first); the rest compares the
    /// merged place graphs. An operator's text has no position and no view evidence.
    pub view_weight: f64,
    /// Frames per place compared side by side; later frames only enter the merged graph.
    pub max_views: usize,
    /// Fast mode: nearest neighbours taken from HNSW and scored exactly before the groups
    /// are bounded. 0 keeps no HNSW graph over the places.
    pub candidates: usize,
    /// Indexes, or filtered subsets (traversal, geographic radius), of at most this many
    /// places are scored exactly even in fast mode.
    pub exact_below: usize,
    /// Largest `k` a request may ask for.
    pub max_k: usize,
    /// An answer's `confidence` is the probability that its first candidate lies this
    /// close (m) to where the query was taken; the confidence model must be fitted at it.
    pub confidence_radius_m: f64,
    /// Answers below this confidence say `"in_map": false` (a request may set its own
    /// `min_confidence`); 0 = never.
    pub min_confidence: f64,
    pub hnsw: HnswConfig,
    /// How α is chosen.
    pub alpha: AlphaConfig,
    /// How results are ranked by default, and the learned re-ranker's stage.
    pub rerank: RerankConfig,
}

/// How a query's results are ranked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Ranking {
    /// The first stage's candidates re-scored by the learned linear model (`models.ranker_dir`).
    #[default]
    Learned,
    /// The first stage alone: `α·[(1−λ)·semantic + λ·lexical] + (1−α)·structural`.
    Fusion,
    /// The paper's fusion: `α·cosine + (1−α)·shortest-path kernel` (λ = 0, no views).
    Paper,
}

impl Ranking {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Learned => "learned",
            Self::Fusion => "fusion",
            Self::Paper => "paper",
        }
    }
}

/// `[search.rerank]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RerankConfig {
    /// The ranking of a request that names none.
    pub ranking: Ranking,
    /// First-stage candidates re-scored (at least the request's k); 0 = the model's own.
    pub candidates: usize,
    /// Radius of the `neighbours` evidence; must be the ranker model's (checked at start-up).
    pub neighbour_radius_m: f64,
}

impl Default for RerankConfig {
    fn default() -> Self {
        Self {
            ranking: Ranking::Learned,
            candidates: 0,
            neighbour_radius_m: 25.0,
        }
    }
}

impl Default for SearchConfig {
    fn default() -> Self {
        Self {
            mode: SearchMode::Fast,
            lexical_weight: 0.7,
            view_weight: 0.7,
            max_views: 8,
            candidates: 0,
            exact_below: 4096,
            max_k: 100,
            confidence_radius_m: 25.0,
            min_confidence: 0.0,
            hnsw: HnswConfig::default(),
            alpha: AlphaConfig::default(),
            rerank: RerankConfig::default(),
        }
    }
}

impl SearchConfig {
    pub fn validate(&self) -> Result<(), String> {
        if !(0.0..=1.0).contains(&self.lexical_weight) {
            return Err(format!(
                "search.lexical_weight must be within [0, 1], got {}",
                self.lexical_weight
            ));
        }
        if !(0.0..=1.0).contains(&self.view_weight) {
            return Err(format!(
                "search.view_weight must be within [0, 1], got {}",
                self.view_weight
            ));
        }
        if self.max_k == 0 {
            return Err("search.max_k must be positive".into());
        }
        if !(self.confidence_radius_m.is_finite() && self.confidence_radius_m > 0.0) {
            return Err(format!(
                "search.confidence_radius_m must be positive, got {}",
                self.confidence_radius_m
            ));
        }
        if !(0.0..=1.0).contains(&self.min_confidence) {
            return Err(format!(
                "search.min_confidence must be within [0, 1], got {}",
                self.min_confidence
            ));
        }
        let r = self.rerank.neighbour_radius_m;
        if !(r.is_finite() && r >= 0.0) {
            return Err(format!(
                "search.rerank.neighbour_radius_m must be a distance in metres, got {r}"
            ));
        }
        self.hnsw.validate()
    }
}
