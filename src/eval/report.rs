//! `t2g eval --report DIR`: a self-contained evaluation report written from an [`Output`].
//!
//! - `results.json`: the output itself (what `--json` writes), enough to redraw everything;
//! - `report.md`: every table in Markdown, the timings, graph statistics and the command line;
//! - `graph-stats.{svg,png}` and `recall-vs-alpha.{svg,png}`: the figures ([`super::plots`]).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::eval::output::{Output, Row, RowKind, SideStats};
use crate::eval::plots::{self, PlotError, PlotSummary};

pub const RESULTS_FILE: &str = "results.json";
pub const REPORT_FILE: &str = "report.md";
pub const GRAPH_STATS_STEM: &str = "graph-stats";
pub const RECALL_STEM: &str = "recall-vs-alpha";
pub const CONFIDENCE_STEM: &str = "confidence";

#[derive(Debug, Error)]
pub enum ReportError {
    #[error("cannot create report directory {}", .path.display())]
    CreateDir {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write {}", .path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Plot(#[from] PlotError),
}

/// The files a report consists of, and what the figures contain.
#[derive(Debug, Clone)]
pub struct ReportFiles {
    pub results_json: PathBuf,
    pub report_md: PathBuf,
    /// `[svg, png]` of each figure.
    pub graph_stats: [PathBuf; 2],
    pub recall_vs_alpha: [PathBuf; 2],
    pub graph_stats_plot: PlotSummary,
    pub recall_plot: PlotSummary,
    /// The reliability and precision–coverage figure, with `--absent-share`.
    pub confidence_plot: Option<PlotSummary>,
}

/// Creates `dir` (and its parents) when missing and checks that files can be written there, so
/// that a caller can fail before minutes of evaluation rather than after.
pub fn prepare_dir(dir: &Path) -> Result<(), ReportError> {
    std::fs::create_dir_all(dir).map_err(|source| ReportError::CreateDir {
        path: dir.to_path_buf(),
        source,
    })?;
    let probe = dir.join(".t2g-write-probe");
    std::fs::write(&probe, b"").map_err(|source| ReportError::Write {
        path: probe.clone(),
        source,
    })?;
    // Best effort: a probe left behind is harmless.
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// Writes the report into `dir`, creating it (and its parents) when missing.
pub fn write_report(out: &Output, dir: &Path) -> Result<ReportFiles, ReportError> {
    prepare_dir(dir)?;
    let write = |name: &str, text: &str| -> Result<PathBuf, ReportError> {
        let path = dir.join(name);
        std::fs::write(&path, text).map_err(|source| ReportError::Write {
            path: path.clone(),
            source,
        })?;
        Ok(path)
    };
    // results.json first: an unwritable directory fails here, before any drawing.
    let json = out.to_json_pretty().map_err(|e| ReportError::Write {
        path: dir.join(RESULTS_FILE),
        source: std::io::Error::other(e),
    })?;
    let results_json = write(RESULTS_FILE, &json)?;
    let graph_stats_plot = plots::graph_stats_plot(&out.graph_stats, &dir.join(GRAPH_STATS_STEM))?;
    let recall_plot = plots::recall_vs_alpha_plot(out, &dir.join(RECALL_STEM))?;
    let confidence_plot = match &out.confidence {
        Some(c) => Some(plots::confidence_plot(c, &dir.join(CONFIDENCE_STEM))?),
        None => None,
    };
    let report_md = write(REPORT_FILE, &render_markdown(out))?;
    let pair = |stem: &str| {
        [
            dir.join(format!("{stem}.svg")),
            dir.join(format!("{stem}.png")),
        ]
    };
    Ok(ReportFiles {
        results_json,
        report_md,
        graph_stats: pair(GRAPH_STATS_STEM),
        recall_vs_alpha: pair(RECALL_STEM),
        graph_stats_plot,
        confidence_plot,
        recall_plot,
    })
}

/// A Markdown table cell: pipes would end the cell, newlines the row.
fn cell(text: &str) -> String {
    text.replace('|', "\\|").replace('\n', " ")
}

/// A word as a POSIX shell would need it quoted to read back the same argument.
fn shell_quote(arg: &str) -> String {
    let plain = !arg.is_empty()
        && arg
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=:,+@%".contains(c));
    if plain {
        arg.to_string()
    } else {
        format!("'{}'", arg.replace('\'', "'\\''"))
    }
}

fn recall_table(md: &mut String, rows: &[&Row], ks: &[usize]) {
    let header: Vec<String> = ks.iter().map(|k| format!("R@{k}")).collect();
    let _ = writeln!(md, "| method | α | {} |", header.join(" | "));
    let _ = writeln!(md, "|---|---|{}", "---:|".repeat(ks.len()));
    for row in rows {
        let cells: Vec<String> = ks
            .iter()
            .map(|&k| row.recall_at(k).map_or("–".into(), |r| format!("{r:.1}")))
            .collect();
        let _ = writeln!(
            md,
            "| {} | {} | {} |",
            cell(&row.name),
            cell(&row.alpha_strategy),
            cells.join(" | ")
        );
    }
}

fn stats_rows(md: &mut String, side: &str, stats: &SideStats) {
    for (key, label) in [
        ("nodes", "nodes"),
        ("average_degree", "average degree"),
        ("density", "density"),
    ] {
        match stats.summary.get(key) {
            Some(s) => {
                let _ = writeln!(
                    md,
                    "| {side} | {label} | {:.3} | {:.3} | {:.3} | {:.3} |",
                    s.mean, s.median, s.min, s.max
                );
            }
            None => {
                let _ = writeln!(md, "| {side} | {label} | – | – | – | – |");
            }
        }
    }
}

/// `report.md`: every row of `out` appears in exactly one of the recall tables.
pub fn render_markdown(out: &Output) -> String {
    let mut md = String::new();
    let _ = writeln!(md, "# t2g eval report\n");
    let command: Vec<String> = out.command_line.iter().map(|a| shell_quote(a)).collect();
    let _ = writeln!(md, "```sh\n{}\n```\n", command.join(" "));
    let evaluated = out.queries - out.queries_without_positive.min(out.queries);
    let _ = writeln!(
        md,
        "- queries: {} ({} without a database place within {} m, excluded; {} evaluated)",
        out.queries, out.queries_without_positive, out.radius_m, evaluated
    );
    let _ = writeln!(md, "- database places: {}", out.graph_stats.database.places);
    let _ = writeln!(
        md,
        "- search: {} (`--exhaustive` {})",
        out.search_mode,
        if out.exhaustive { "given" } else { "not given" }
    );
    let _ = writeln!(md, "- α strategies: {}", out.alpha_strategies.join(", "));
    let _ = writeln!(md, "- build: {}\n", out.timings.profile);
    let _ = writeln!(
        md,
        "Recall@K in percent: a query counts at K when a database place within the radius \
         (inclusive, haversine) is among its K best.\n"
    );

    for kind in RowKind::ALL {
        let rows: Vec<&Row> = out.rows_of(kind).collect();
        if rows.is_empty() {
            continue;
        }
        let _ = writeln!(md, "## {}\n", kind.title());
        recall_table(&mut md, &rows, &out.ks);
        md.push('\n');
        if kind == RowKind::AlphaGrid {
            let _ = writeln!(md, "![Recall@K vs α]({RECALL_STEM}.svg)\n");
        }
    }

    if let Some(c) = &out.confidence {
        let _ = writeln!(md, "## Confidence and \"not in the map\"\n");
        md.push_str(&crate::eval::confidence::markdown(c));
        let _ = writeln!(
            md,
            "\n![Reliability and precision–coverage]({CONFIDENCE_STEM}.svg)\n"
        );
    }

    if let Some(s) = &out.served {
        let _ = writeln!(
            md,
            "The \"default\" row is what `t2g serve` returns: the `{}` ranking{} over a {} \
             first stage (α strategy `{}`, lexical weight λ = {}, view weight μ = {}). Fast and \
             exact top-10 identical for {:.1}% of queries; median search {:.3} ms (of which \
             re-ranking {:.3} ms) over a median of {:.0} places scored exactly.\n",
            cell(&s.ranking),
            s.ranker
                .as_deref()
                .map(|r| format!(" (`{}`)", cell(r)))
                .unwrap_or_default(),
            s.mode,
            cell(&s.default_strategy),
            s.lexical_weight,
            s.view_weight,
            s.fast_exact_top10_identical_percent,
            s.search_ms_median,
            s.rerank_ms_median,
            s.scored_median
        );
    }

    if !out.comparisons.is_empty() {
        let _ = writeln!(
            md,
            "## Query shapes against the raw-text baseline
"
        );
        let _ = writeln!(
            md,
            "Each shape as served against `raw_text_baseline.py`'s row of the same shape (TF-IDF \
             1–2-grams, English stop words, sublinear tf, transient words deleted).\n"
        );
        let _ = writeln!(
            md,
            "| shape | served | baseline | R@1 gain | R@5 gain |\n|---|---|---|---:|---:|"
        );
        for c in &out.comparisons {
            let _ = writeln!(
                md,
                "| {} | {} | {} | {:+.1} | {:+.1} |",
                cell(&c.shape),
                cell(&c.served),
                cell(&c.baseline),
                c.r1_gain,
                c.r5_gain
            );
        }
        md.push('\n');
    }

    if let Some(c) = &out.coverage {
        let _ = writeln!(md, "## Coverage\n");
        let _ = writeln!(
            md,
            "Static content words of the descriptions that reach the graphs (`t2g graph \
             coverage`).\n\n| side | graphs | kept | canonicalised | attribute dropped | not \
             parsed | wrong heads |\n|---|---|---:|---:|---:|---:|---:|"
        );
        for (side, graphs, r) in [
            ("database", "frames", &c.database_frames),
            ("database", "places", &c.database_places),
            ("queries", "frames", &c.queries_frames),
            ("queries", "places", &c.queries_places),
        ] {
            let loss = |k: &str| r.losses.get(k).map_or(0.0, |l| l.percent);
            let _ = writeln!(
                md,
                "| {side} | {graphs} | {:.1}% | {:.1}% | {:.1}% | {:.1}% | {} |",
                r.kept_percent,
                loss("canonicalised"),
                loss("attribute_dropped"),
                loss("not_parsed"),
                r.wrong_heads
            );
        }
        md.push('\n');
    }

    if let Some(m) = &out.manifest {
        let _ = writeln!(md, "## Manifest\n");
        let _ = writeln!(
            md,
            "- Recall@K: {}.\n- radius {} m, K = {:?}, {} queries, {} without a positive.\n- \
             git commit `{}`, {} build, configuration sha256 `{}`.",
            m.recall_definition,
            m.radius_m,
            m.ks,
            m.queries,
            m.queries_without_positive,
            cell(&m.git_commit),
            m.profile,
            m.config_sha256
        );
        for (role, seed) in &m.seeds {
            let _ = writeln!(md, "- seed of {role}: {seed}");
        }
        let _ = writeln!(md, "\n| file | path | sha256 | bytes |\n|---|---|---|---:|");
        for (role, f) in &m.files {
            let _ = writeln!(
                md,
                "| {} | `{}` | `{}` | {} |",
                cell(role),
                cell(&f.path),
                f.sha256,
                f.bytes
            );
        }
        md.push('\n');
    }

    let _ = writeln!(md, "## Frame reversal\n");
    let _ = writeln!(
        md,
        "Every query's frames reversed, scored with `{}`: scores {}.\n",
        cell(&out.frame_reversal_method),
        if out.frame_reversal_identical {
            "identical (the place graph is canonical)"
        } else {
            "**changed** (the place graph depends on frame order)"
        }
    );

    if let Some(identical) = out
        .served
        .as_ref()
        .and_then(|s| s.reversed_both_sides_identical)
    {
        let _ = writeln!(
            md,
            "As served, views are compared by position, so the check reverses the frames of \
             database and queries together: rankings {}.\n",
            if identical {
                "identical"
            } else {
                "**changed**"
            }
        );
    }

    let t = &out.timings;
    let _ = writeln!(md, "## Timings\n");
    let _ = writeln!(md, "{}.\n", t.note);
    let _ = writeln!(
        md,
        "| per query (median) | ms |\n|---|---:|\n\
         | build (parse + merge frames) | {:.3} |\n\
         | encode (phrases + GAT) | {:.3} |\n\
         | search (`{}`, all {} places) | {:.3} |\n\
         | of which rerank (kernel + fusion) | {:.3} |\n",
        t.build_ms_per_query,
        t.encode_ms_per_query,
        cell(&t.search_method),
        t.database_places,
        t.search_ms_per_query,
        t.rerank_ms_per_query
    );
    let _ = writeln!(
        md,
        "| stage | median ms | mean ms | max ms | total ms | samples |\n|---|---:|---:|---:|---:|---:|"
    );
    for (stage, s) in &t.stages {
        let _ = writeln!(
            md,
            "| {} | {:.3} | {:.3} | {:.3} | {:.1} | {} |",
            cell(stage),
            s.median_ms,
            s.mean_ms,
            s.max_ms,
            s.total_ms,
            s.samples
        );
    }
    md.push('\n');

    let _ = writeln!(md, "## Graph statistics\n");
    let _ = writeln!(
        md,
        "Undirected simple view of each place graph ({} database, {} query graphs).\n",
        out.graph_stats.database.places, out.graph_stats.queries.places
    );
    let _ = writeln!(
        md,
        "| side | statistic | mean | median | min | max |\n|---|---|---:|---:|---:|---:|"
    );
    stats_rows(&mut md, "database", &out.graph_stats.database);
    stats_rows(&mut md, "queries", &out.graph_stats.queries);
    let _ = writeln!(md, "\n![Graph statistics]({GRAPH_STATS_STEM}.svg)\n");
    let _ = writeln!(
        md,
        "Figures as SVG and PNG: `{GRAPH_STATS_STEM}.{{svg,png}}`, `{RECALL_STEM}.{{svg,png}}`; \
         all numbers in `{RESULTS_FILE}`."
    );
    md
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use crate::eval::output::{GraphStatsReport, Summary};
    use crate::eval::timing::{StageTiming, Timings};
    use crate::graph::stats::GraphStats;

    const KS: [usize; 4] = [1, 5, 10, 20];

    fn row(kind: RowKind, name: &str, alpha: Option<f64>, base: f64) -> Row {
        Row {
            name: name.to_string(),
            alpha_strategy: alpha.map_or("-".into(), |a| format!("constant {a:.1}")),
            kind,
            alpha,
            recall: KS
                .iter()
                .enumerate()
                .map(|(i, k)| (k.to_string(), (base + 10.0 * i as f64).min(100.0)))
                .collect(),
        }
    }

    fn side(sizes: &[(usize, usize)]) -> SideStats {
        let stats: Vec<GraphStats> = sizes
            .iter()
            .map(|&(n, e)| GraphStats {
                nodes: n,
                edges: e,
                undirected_edges: e,
                average_degree: if n == 0 {
                    0.0
                } else {
                    2.0 * e as f64 / n as f64
                },
                density: if n < 2 {
                    0.0
                } else {
                    2.0 * e as f64 / (n * (n - 1)) as f64
                },
                average_shortest_path_length: 1.0,
                diameter: 1,
                connected_components: 1,
            })
            .collect();
        SideStats::from_stats(&stats)
    }

    fn synthetic() -> Output {
        let mut rows = vec![
            row(RowKind::Baseline, "tfidf-raw-bigram", None, 60.0),
            row(RowKind::Baseline, "sp-kernel", None, 20.0),
            row(RowKind::Strategy, "gat+sp constant", None, 40.0),
            row(RowKind::Lexical, "gat+lexical 0.7+sp 0.1", None, 55.0),
            row(
                RowKind::Partial,
                "gat+lexical 0.7+sp 0.1, 1 frame(s)",
                None,
                30.0,
            ),
        ];
        for tenth in 0..=10 {
            let alpha = f64::from(tenth) / 10.0;
            rows.push(row(
                RowKind::AlphaGrid,
                &format!("gat+sp alpha={alpha:.1}"),
                Some(alpha),
                20.0 + 2.0 * f64::from(tenth),
            ));
        }
        let stage = StageTiming {
            median_ms: 1.5,
            mean_ms: 1.6,
            max_ms: 3.0,
            total_ms: 4.8,
            samples: 3,
        };
        Output {
            queries: 3,
            queries_without_positive: 0,
            radius_m: 25.0,
            ks: KS.to_vec(),
            exhaustive: true,
            search_mode: "exhaustive".into(),
            alpha_strategies: vec!["constant".into()],
            frame_reversal_identical: true,
            frame_reversal_method: "gat+lexical 0.7+sp 0.1".into(),
            rows,
            timings: Timings {
                profile: "debug".into(),
                queries: 3,
                database_places: 4,
                build_ms_per_query: 1.5,
                encode_ms_per_query: 2.5,
                search_ms_per_query: 0.5,
                rerank_ms_per_query: 0.25,
                build_ms_total: 4.8,
                encode_ms_total: 7.5,
                search_ms_total: 1.5,
                search_method: "gat+sp constant".into(),
                stages: BTreeMap::from([("build".to_string(), stage)]),
                note: "synthetic".into(),
            },
            graph_stats: GraphStatsReport {
                database: side(&[(3, 2), (5, 4), (8, 9), (12, 11)]),
                queries: side(&[(4, 3), (6, 5), (9, 12)]),
            },
            command_line: vec![
                "t2g".into(),
                "eval".into(),
                "--report".into(),
                "out dir".into(),
            ],
            served: None,
            comparisons: vec![crate::eval::output::ShapeComparison {
                shape: "frames".into(),
                served: "default".into(),
                baseline: "static-views".into(),
                r1_gain: 4.5,
                r5_gain: 1.25,
            }],
            coverage: None,
            manifest: Some(crate::eval::manifest::Manifest::new(
                25.0,
                &KS,
                3,
                0,
                &[],
                &serde_json::json!({}),
                BTreeMap::new(),
            )),
            confidence: None,
        }
    }

    #[test]
    fn writes_every_file_and_results_read_back() {
        let tmp = tempfile::tempdir().expect("temp dir");
        let dir = tmp.path().join("nested/report");
        let out = synthetic();
        let files = write_report(&out, &dir).expect("report");

        let back: Output = serde_json::from_str(
            &std::fs::read_to_string(&files.results_json).expect("results.json"),
        )
        .expect("results.json parses");
        assert_eq!(back.rows, out.rows);
        // Everything else too, except summaries whose last float bit may not survive a
        // round trip through decimal text.
        assert_eq!(
            (back.queries, &back.ks, back.exhaustive, &back.timings),
            (out.queries, &out.ks, out.exhaustive, &out.timings)
        );
        assert_eq!(
            back.graph_stats.queries.density,
            out.graph_stats.queries.density
        );
        assert_eq!(back.command_line, out.command_line);

        for png in [&files.graph_stats[1], &files.recall_vs_alpha[1]] {
            let bytes = std::fs::read(png).expect("png");
            assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "{}", png.display());
        }
        for svg in [&files.graph_stats[0], &files.recall_vs_alpha[0]] {
            let text = std::fs::read_to_string(svg).expect("svg");
            assert!(text.contains("<svg") && text.trim_end().ends_with("</svg>"));
        }
    }

    #[test]
    fn plots_hold_the_expected_series() {
        let tmp = tempfile::tempdir().expect("temp dir");
        let out = synthetic();
        let files = write_report(&out, tmp.path()).expect("report");

        // Recall vs α: one line per K, one point per α-grid row.
        let recall = &files.recall_plot.panels[0].series;
        let labels: Vec<&str> = recall.iter().map(|s| s.label.as_str()).collect();
        assert_eq!(labels, ["R@1", "R@5", "R@10", "R@20"]);
        assert!(recall.iter().all(|s| s.points == 11));
        // Markers: 11 per K, drawn as SVG circles (the legend shows line segments).
        let svg = std::fs::read_to_string(&files.recall_vs_alpha[0]).expect("svg");
        assert_eq!(svg.matches("<circle").count(), 4 * 11);

        // Graph statistics: a scatter and three histograms, database and queries in each.
        let panels = &files.graph_stats_plot.panels;
        assert_eq!(panels.len(), 4);
        assert!(panels.iter().all(|p| p.series.len() == 2));
        assert_eq!(panels[0].series[0].points, 4);
        assert_eq!(panels[0].series[1].points, 3);
        // Node counts 3..=12: one integer bin per value, on both sides.
        assert_eq!(panels[1].series[0].points, 10);
        assert_eq!(panels[1].series[1].points, 10);
        let svg = std::fs::read_to_string(&files.graph_stats[0]).expect("svg");
        // 7 scatter markers and the two legend markers of the scatter panel.
        assert_eq!(svg.matches("<circle").count(), 7 + 2);
        for text in [
            "Node count vs density",
            "Average degree",
            "Density",
            "database (4 graphs)",
        ] {
            assert!(svg.contains(text), "{text}");
        }
    }

    #[test]
    fn markdown_has_every_row_and_section() {
        let out = synthetic();
        let md = render_markdown(&out);
        assert!(
            md.contains("| tfidf-raw-bigram | - | 60.0 | 70.0 | 80.0 | 90.0 |"),
            "{md}"
        );
        assert!(md.contains("| gat+sp alpha=1.0 | constant 1.0 | 40.0 | 50.0 | 60.0 | 70.0 |"));
        for row in &out.rows {
            assert_eq!(
                md.matches(&format!("| {} |", row.name)).count(),
                1,
                "{}",
                row.name
            );
        }
        for heading in [
            "## Baselines",
            "## α grid",
            "## Partial observation",
            "## Frame reversal",
            "## Timings",
            "## Graph statistics",
        ] {
            assert!(md.contains(heading), "{heading}");
        }
        assert!(md.contains("t2g eval --report 'out dir'"));
        assert!(md.contains("| build | 1.500 |"));
        assert!(
            md.contains("| frames | default | static-views | +4.5 | +1.2 |"),
            "{md}"
        );
        assert!(
            md.contains("## Manifest") && md.contains("inclusive"),
            "{md}"
        );
        let nodes = Summary::of(&[3.0, 5.0, 8.0, 12.0]).expect("sample");
        assert!(md.contains(&format!(
            "| database | nodes | {:.3} | {:.3} | 3.000 | 12.000 |",
            nodes.mean, nodes.median
        )));
    }

    #[test]
    fn empty_statistics_and_no_grid_still_draw() {
        let tmp = tempfile::tempdir().expect("temp dir");
        let mut out = synthetic();
        out.rows.retain(|r| r.kind != RowKind::AlphaGrid);
        out.graph_stats = GraphStatsReport::default();
        let files = write_report(&out, tmp.path()).expect("report");
        assert!(
            files.recall_plot.panels[0]
                .series
                .iter()
                .all(|s| s.points == 0)
        );
        assert!(render_markdown(&out).contains("| database | nodes | – |"));
    }

    #[test]
    fn unwritable_target_is_a_clear_error() {
        let tmp = tempfile::tempdir().expect("temp dir");
        let file = tmp.path().join("plain-file");
        std::fs::write(&file, "x").expect("write");
        let err = write_report(&synthetic(), &file.join("report")).expect_err("not a directory");
        let message = format!("{:#}", anyhow::Error::from(err));
        assert!(
            message.starts_with("cannot create report directory"),
            "{message}"
        );
        assert!(message.contains("plain-file"), "{message}");
    }

    #[test]
    fn shell_quoting() {
        assert_eq!(shell_quote("--k"), "--k");
        assert_eq!(shell_quote("a b"), "'a b'");
        assert_eq!(shell_quote("it's"), "'it'\\''s'");
        assert_eq!(shell_quote(""), "''");
    }
}
