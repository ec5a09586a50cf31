//! What `t2g eval` produces: every Recall@K row, the robustness checks, timings and graph
//! statistics. It is library data (not CLI-private) so the report writer and its tests can
//! work from an [`Output`] alone, and so `results.json` can be read back into one.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::eval::timing::{Timings, median_sorted};
use crate::graph::stats::GraphStats;

/// Which table a row belongs to; the report groups rows by it instead of parsing names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RowKind {
    /// Single-method baselines (TF-IDF, kernel, phrase mean, GAT).
    Baseline,
    /// GAT + shortest-path kernel with α from one of the configured strategies.
    Strategy,
    /// GAT + shortest-path kernel with a fixed α from the grid 0.0, 0.1, …, 1.0.
    AlphaGrid,
    /// The fusion with lexical evidence from node phrases.
    Lexical,
    /// The best fused configuration on queries seen through fewer frames.
    Partial,
    /// Through the ranking engine with the shipped search configuration, as `t2g serve`
    /// answers (the row named "default" uses the configured α strategy).
    Served,
}

impl RowKind {
    pub const ALL: [RowKind; 6] = [
        RowKind::Served,
        RowKind::Baseline,
        RowKind::Strategy,
        RowKind::AlphaGrid,
        RowKind::Lexical,
        RowKind::Partial,
    ];

    /// Section heading in the report.
    pub fn title(self) -> &'static str {
        match self {
            RowKind::Baseline => "Baselines",
            RowKind::Strategy => "GAT + shortest-path kernel, α strategies",
            RowKind::AlphaGrid => "α grid (GAT + shortest-path kernel, constant α)",
            RowKind::Lexical => "Fusion with lexical evidence",
            RowKind::Partial => "Partial observation (best fused configuration)",
            RowKind::Served => "As served (ranking engine, shipped configuration)",
        }
    }
}

/// One method's Recall@K.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    pub name: String,
    /// How α was chosen ("-" for methods without fusion, "constant 0.8", "threshold", …).
    pub alpha_strategy: String,
    pub kind: RowKind,
    /// The fixed α of an α-grid row (the x value of the recall-vs-α plot).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alpha: Option<f64>,
    /// K (as a string, JSON keys being strings) → recall in percent.
    pub recall: BTreeMap<String, f64>,
}

impl Row {
    /// Recall at `k` in percent, if this row was evaluated at `k`.
    pub fn recall_at(&self, k: usize) -> Option<f64> {
        self.recall.get(&k.to_string()).copied()
    }
}

/// Mean, median and range of one statistic over a set of graphs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub mean: f64,
    pub median: f64,
    pub min: f64,
    pub max: f64,
}

impl Summary {
    /// `None` for an empty sample (there is no meaningful mean or range).
    pub fn of(values: &[f64]) -> Option<Self> {
        if values.is_empty() {
            return None;
        }
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        Some(Self {
            mean: values.iter().sum::<f64>() / values.len() as f64,
            median: median_sorted(&sorted),
            min: sorted[0],
            max: sorted[sorted.len() - 1],
        })
    }
}

/// The graph statistics of one side (database or queries), per graph — kept so the plots can
/// be redrawn from `results.json` — and summarised.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct SideStats {
    pub places: usize,
    pub nodes: Vec<usize>,
    pub average_degree: Vec<f64>,
    pub density: Vec<f64>,
    /// Statistic name ("nodes", "average_degree", "density") → summary; empty without places.
    pub summary: BTreeMap<String, Summary>,
}

impl SideStats {
    pub fn from_stats(stats: &[GraphStats]) -> Self {
        let nodes: Vec<usize> = stats.iter().map(|s| s.nodes).collect();
        let average_degree: Vec<f64> = stats.iter().map(|s| s.average_degree).collect();
        let density: Vec<f64> = stats.iter().map(|s| s.density).collect();
        let node_values: Vec<f64> = nodes.iter().map(|&n| n as f64).collect();
        let summary = [
            ("nodes", &node_values),
            ("average_degree", &average_degree),
            ("density", &density),
        ]
        .into_iter()
        .filter_map(|(name, values)| Summary::of(values).map(|s| (name.to_string(), s)))
        .collect();
        Self {
            places: stats.len(),
            nodes,
            average_degree,
            density,
            summary,
        }
    }
}

/// Graph statistics of both sides (the paper's Figure 3).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct GraphStatsReport {
    pub database: SideStats,
    pub queries: SideStats,
}

/// The whole result of one `t2g eval` run; `--json` and `results.json` are this, serialised.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Output {
    /// Query places read.
    pub queries: usize,
    /// Of those, the queries with no database place within the radius (excluded from recall).
    pub queries_without_positive: usize,
    pub radius_m: f64,
    /// The recall cut-offs, in the order asked for.
    pub ks: Vec<usize>,
    /// Whether `--exhaustive` was given.
    pub exhaustive: bool,
    /// How the database was actually searched: "exhaustive" (every place scored exactly) is
    /// the only mode today, whatever `exhaustive` says.
    pub search_mode: String,
    /// The α strategies whose fused rows were computed (`--alpha-strategy`).
    pub alpha_strategies: Vec<String>,
    /// Whether reversing the order of every query's frames left the scores unchanged.
    pub frame_reversal_identical: bool,
    /// The configuration the frame-reversal check scored.
    pub frame_reversal_method: String,
    pub rows: Vec<Row>,
    pub timings: Timings,
    pub graph_stats: GraphStatsReport,
    /// The command line of the run (program name first).
    pub command_line: Vec<String>,
    /// How the "default" row (what `t2g serve` returns) was searched.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub served: Option<ServedSummary>,
    /// Each query shape as served against the raw-text baseline of that shape.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub comparisons: Vec<ShapeComparison>,
    /// How much of the descriptions reached the graphs (`t2g graph coverage`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coverage: Option<CoverageBlock>,
    /// Files, models, configuration and build the figures came from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub manifest: Option<crate::eval::manifest::Manifest>,
    /// Calibrated confidence with "not in the map" queries (`--absent-share`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub confidence: Option<crate::eval::confidence::ConfidenceReport>,
}

/// Coverage of the database's and the queries' descriptions, frame graphs and place graphs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CoverageBlock {
    pub database_frames: crate::parse::coverage::CoverageReport,
    pub database_places: crate::parse::coverage::CoverageReport,
    pub queries_frames: crate::parse::coverage::CoverageReport,
    pub queries_places: crate::parse::coverage::CoverageReport,
}

/// A served row against its baseline row: the shape, both rows' names, and the differences
/// in points of Recall@1 and @5.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShapeComparison {
    pub shape: String,
    pub served: String,
    pub baseline: String,
    pub r1_gain: f64,
    pub r5_gain: f64,
}

impl ShapeComparison {
    pub fn of(shape: &str, served: &Row, baseline: &Row) -> Self {
        let gain = |k| served.recall_at(k).unwrap_or(0.0) - baseline.recall_at(k).unwrap_or(0.0);
        Self {
            shape: shape.into(),
            served: served.name.clone(),
            baseline: baseline.name.clone(),
            r1_gain: gain(1),
            r5_gain: gain(5),
        }
    }
}

/// The ranking engine's run over the split with the shipped configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ServedSummary {
    /// "fast" (bound-checked exact scoring) or "exact" (`--exhaustive`).
    pub mode: String,
    /// "learned" (the re-ranker over the first stage), "fusion" or "paper".
    #[serde(default)]
    pub ranking: String,
    /// The re-ranker's model file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ranker: Option<String>,
    /// λ of `α·[(1−λ)·semantic + λ·lexical] + (1−α)·structural`.
    pub lexical_weight: f64,
    /// μ: share of the lexical evidence from comparing the views side by side.
    #[serde(default)]
    pub view_weight: f64,
    /// Whether reversing the frames of both database and queries left every ranking as is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reversed_both_sides_identical: Option<bool>,
    pub default_strategy: String,
    /// Queries whose fast top-10 is identical to the exact top-10 (percent).
    pub fast_exact_top10_identical_percent: f64,
    /// Median per-query search time of the engine in the mode above (after encoding),
    /// re-ranking included.
    pub search_ms_median: f64,
    /// Median per-query time of the re-ranking stage alone.
    #[serde(default)]
    pub rerank_ms_median: f64,
    /// Median per-query time of the learned ranking's second stage (node correspondences of
    /// the first candidates; the service computes them anyway for the matched objects).
    #[serde(default)]
    pub refine_ms_median: f64,
    /// Median number of places scored exactly per query.
    pub scored_median: f64,
}

impl Output {
    pub fn rows_of(&self, kind: RowKind) -> impl Iterator<Item = &Row> {
        self.rows.iter().filter(move |r| r.kind == kind)
    }

    pub fn to_json_pretty(&self) -> serde_json::Result<String> {
        Ok(serde_json::to_string_pretty(self)? + "\n")
    }

    /// Writes the JSON form to `path` (what `--json` and `results.json` hold).
    pub fn write_json(&self, path: &Path) -> std::io::Result<()> {
        let text = self.to_json_pretty().map_err(std::io::Error::other)?;
        std::fs::write(path, text)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_of_odd_even_and_empty_samples() {
        let s = Summary::of(&[3.0, 1.0, 2.0]).expect("non-empty");
        assert_eq!((s.mean, s.median, s.min, s.max), (2.0, 2.0, 1.0, 3.0));
        let s = Summary::of(&[4.0, 1.0, 2.0, 3.0]).expect("non-empty");
        assert_eq!(s.median, 2.5);
        assert_eq!(Summary::of(&[]), None);
    }

    #[test]
    fn side_stats_summarise_each_statistic() {
        let g = |nodes, average_degree, density| GraphStats {
            nodes,
            edges: 0,
            undirected_edges: 0,
            average_degree,
            density,
            average_shortest_path_length: 0.0,
            diameter: 0,
            connected_components: 0,
        };
        let s = SideStats::from_stats(&[g(2, 1.0, 1.0), g(4, 1.5, 0.5)]);
        assert_eq!(s.places, 2);
        assert_eq!(s.nodes, vec![2, 4]);
        assert_eq!(s.summary["nodes"].mean, 3.0);
        assert_eq!(s.summary["density"].min, 0.5);
        assert!(SideStats::from_stats(&[]).summary.is_empty());
    }
}
