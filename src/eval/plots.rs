//! The report's figures, drawn with plotters as SVG and PNG from an [`Output`] alone:
//!
//! - graph statistics of database and query place graphs (the paper's Figure 3): node count
//!   against density, and the distributions of node count, average degree and density;
//! - Recall@K against α over the α-grid rows, one line per K.
//!
//! Text is laid out with ab_glyph, which needs a registered font even for SVG (to measure
//! labels). DejaVu Sans is compiled in (`assets/fonts/`, permissive licence) so the figures do
//! not depend on the fonts of the machine that draws them.

use std::path::Path;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::register_font;
use serde::Serialize;
use thiserror::Error;

use crate::eval::output::{GraphStatsReport, Output, RowKind};

/// The family name the embedded font is registered under; SVG viewers that lack it fall back
/// to their own sans-serif.
const FONT: &str = "sans-serif";
static FONT_BYTES: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

const DATABASE_COLOUR: RGBColor = RGBColor(31, 119, 180);
const QUERY_COLOUR: RGBColor = RGBColor(255, 127, 14);
/// One colour per K (matplotlib's tab10 order, which readers of the paper's figures know).
const LINE_COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

pub const GRAPH_STATS_SIZE: (u32, u32) = (1400, 1000);
pub const RECALL_SIZE: (u32, u32) = (1000, 650);
/// Most bars per side in a histogram panel.
const MAX_BINS: usize = 20;

#[derive(Debug, Error)]
pub enum PlotError {
    #[error("the embedded font could not be loaded")]
    Font,
    #[error("cannot draw {path}: {message}")]
    Draw { path: String, message: String },
}

/// What a figure contains, so tests (and readers of the code) can check it without looking.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlotSummary {
    pub panels: Vec<PanelSummary>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PanelSummary {
    pub title: String,
    pub series: Vec<SeriesSummary>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SeriesSummary {
    pub label: String,
    /// Markers, line vertices or histogram bars drawn.
    pub points: usize,
}

fn ensure_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| register_font(FONT, FontStyle::Normal, FONT_BYTES).is_ok());
    if ok { Ok(()) } else { Err(PlotError::Font) }
}

/// `DIR/graph-stats.{svg,png}`: the 2×2 panel of graph statistics.
pub fn graph_stats_plot(stats: &GraphStatsReport, stem: &Path) -> Result<PlotSummary, PlotError> {
    // The two backends share one generic method through this wrapper.
    struct Draw<'a>(&'a GraphStatsReport);
    impl Draw<'_> {
        fn run<DB: DrawingBackend>(
            &self,
            root: &DrawingArea<DB, Shift>,
        ) -> Result<PlotSummary, String> {
            draw_graph_stats(root, self.0).map_err(|e| e.to_string())
        }
    }
    let d = Draw(stats);
    draw_both(stem, GRAPH_STATS_SIZE, |r| d.run(r), |r| d.run(r))
}

/// `DIR/recall-vs-alpha.{svg,png}`: Recall@K against α over the α-grid rows.
pub fn recall_vs_alpha_plot(out: &Output, stem: &Path) -> Result<PlotSummary, PlotError> {
    struct Draw<'a>(&'a Output);
    impl Draw<'_> {
        fn run<DB: DrawingBackend>(
            &self,
            root: &DrawingArea<DB, Shift>,
        ) -> Result<PlotSummary, String> {
            draw_recall_vs_alpha(root, self.0).map_err(|e| e.to_string())
        }
    }
    let d = Draw(out);
    draw_both(stem, RECALL_SIZE, |r| d.run(r), |r| d.run(r))
}

/// Draws one figure into `stem.svg` and `stem.png`, with one closure per backend (closures
/// cannot be generic over the backend); the summary is the SVG pass's (both draw the same).
fn draw_both(
    stem: &Path,
    size: (u32, u32),
    svg_draw: impl Fn(&DrawingArea<SVGBackend, Shift>) -> Result<PlotSummary, String>,
    png_draw: impl Fn(&DrawingArea<BitMapBackend, Shift>) -> Result<PlotSummary, String>,
) -> Result<PlotSummary, PlotError> {
    ensure_font()?;
    let svg = stem.with_extension("svg");
    let png = stem.with_extension("png");
    let fail = |path: &Path, message: String| PlotError::Draw {
        path: path.display().to_string(),
        message,
    };
    let summary = {
        let root = SVGBackend::new(&svg, size).into_drawing_area();
        let summary = svg_draw(&root).map_err(|m| fail(&svg, m))?;
        root.present().map_err(|e| fail(&svg, e.to_string()))?;
        summary
    };
    let root = BitMapBackend::new(&png, size).into_drawing_area();
    png_draw(&root).map_err(|m| fail(&png, m))?;
    root.present().map_err(|e| fail(&png, e.to_string()))?;
    Ok(summary)
}

type DrawResult<T, DB> = Result<T, DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// A range that plotters can draw even for a single value (which would give a zero span).
fn padded(lo: f64, hi: f64, pad_fraction: f64) -> std::ops::Range<f64> {
    let (lo, hi) = if lo.is_finite() && hi.is_finite() && lo <= hi {
        (lo, hi)
    } else {
        (0.0, 1.0)
    };
    let span = if hi > lo { hi - lo } else { 1.0 };
    (lo - span * pad_fraction)..(hi + span * pad_fraction)
}

/// Tick count for an axis whose labels are printed as integers: at most one tick per unit, so
/// plotters never picks a fractional step that would print the same integer twice.
fn integer_ticks(span: f64, most: usize) -> usize {
    (span.max(0.0).floor() as usize + 1).clamp(2, most)
}

fn as_integer(v: &f64) -> String {
    format!("{v:.0}")
}

fn min_max(values: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    values.into_iter().fold(None, |acc, v| match acc {
        None => Some((v, v)),
        Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
    })
}

/// Histogram bins shared by both sides, so their bars line up.
#[derive(Debug, Clone, PartialEq)]
struct Bins {
    /// `edges.len() == counts.len() + 1`.
    edges: Vec<f64>,
    database: Vec<usize>,
    queries: Vec<usize>,
}

impl Bins {
    /// Integer data (node counts) get bins centred on integers, `integer_width` values wide;
    /// continuous data get `MAX_BINS` equal bins over the observed range.
    fn new(database: &[f64], queries: &[f64], integer: bool) -> Self {
        let (lo, hi) = min_max(database.iter().chain(queries).copied()).unwrap_or((0.0, 1.0));
        let (start, width, n) = if integer {
            let values = (hi - lo).round() as usize + 1;
            let width = values.div_ceil(MAX_BINS).max(1);
            (lo - 0.5, width as f64, values.div_ceil(width))
        } else if hi > lo {
            (lo, (hi - lo) / MAX_BINS as f64, MAX_BINS)
        } else {
            (lo - 0.5, 1.0, 1)
        };
        let index = |v: f64| (((v - start) / width).floor().max(0.0) as usize).min(n - 1);
        let count = |values: &[f64]| {
            let mut c = vec![0; n];
            for &v in values {
                c[index(v)] += 1;
            }
            c
        };
        Self {
            edges: (0..=n).map(|i| start + width * i as f64).collect(),
            database: count(database),
            queries: count(queries),
        }
    }
}

fn side_label(name: &str, places: usize) -> String {
    format!("{name} ({places} graphs)")
}

fn draw_graph_stats<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    stats: &GraphStatsReport,
) -> DrawResult<PlotSummary, DB> {
    root.fill(&WHITE)?;
    let root = root.titled(
        "Place-graph statistics: database vs queries",
        (FONT, 30).into_font(),
    )?;
    let areas = root.split_evenly((2, 2));
    let (db, q) = (&stats.database, &stats.queries);
    let as_f64 = |v: &[usize]| v.iter().map(|&n| n as f64).collect::<Vec<f64>>();
    let (db_nodes, q_nodes) = (as_f64(&db.nodes), as_f64(&q.nodes));

    let mut panels = vec![scatter_panel(
        &areas[0],
        "Node count vs density",
        [
            (
                side_label("database", db.places),
                &db_nodes,
                &db.density,
                DATABASE_COLOUR,
            ),
            (
                side_label("queries", q.places),
                &q_nodes,
                &q.density,
                QUERY_COLOUR,
            ),
        ],
    )?];
    let labels = || {
        [
            side_label("database", db.places),
            side_label("queries", q.places),
        ]
    };
    let histograms = [
        Histogram {
            title: "Node count",
            x_desc: "nodes per place graph",
            bins: Bins::new(&db_nodes, &q_nodes, true),
            x_decimals: 0,
        },
        Histogram {
            title: "Average degree",
            x_desc: "average degree (2E/N)",
            bins: Bins::new(&db.average_degree, &q.average_degree, false),
            x_decimals: 1,
        },
        Histogram {
            title: "Density",
            x_desc: "density (2E/(N(N−1)))",
            bins: Bins::new(&db.density, &q.density, false),
            x_decimals: 2,
        },
    ];
    for (area, histogram) in areas[1..].iter().zip(&histograms) {
        panels.push(histogram_panel(area, histogram, labels())?);
    }
    Ok(PlotSummary { panels })
}

type ScatterSide<'a> = (String, &'a Vec<f64>, &'a Vec<f64>, RGBColor);

fn scatter_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    sides: [ScatterSide<'_>; 2],
) -> DrawResult<PanelSummary, DB> {
    let xs = sides.iter().flat_map(|s| s.1.iter().copied());
    let ys = sides.iter().flat_map(|s| s.2.iter().copied());
    let (x_lo, x_hi) = min_max(xs).unwrap_or((0.0, 1.0));
    let (y_lo, y_hi) = min_max(ys).unwrap_or((0.0, 1.0));
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, 22).into_font())
        .margin(14)
        .x_label_area_size(48)
        .y_label_area_size(64)
        .build_cartesian_2d(padded(x_lo, x_hi, 0.04), padded(y_lo, y_hi, 0.06))?;
    chart
        .configure_mesh()
        .x_desc("nodes")
        .y_desc("density")
        .x_labels(integer_ticks(x_hi - x_lo, 12))
        .x_label_formatter(&as_integer)
        .y_label_formatter(&|v| format!("{v:.2}"))
        .label_style((FONT, 15).into_font())
        .axis_desc_style((FONT, 17).into_font())
        .bold_line_style(BLACK.mix(0.12))
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    let mut series = Vec::new();
    for (label, x, y, colour) in sides {
        let points: Vec<(f64, f64)> = x.iter().copied().zip(y.iter().copied()).collect();
        series.push(SeriesSummary {
            label: label.clone(),
            points: points.len(),
        });
        chart
            .draw_series(
                points
                    .into_iter()
                    .map(move |p| Circle::new(p, 4, colour.mix(0.45).filled())),
            )?
            .label(label)
            .legend(move |(x, y)| Circle::new((x + 10, y), 5, colour.filled()));
    }
    draw_legend(&mut chart)?;
    Ok(PanelSummary {
        title: title.to_string(),
        series,
    })
}

/// One histogram panel: both sides' counts over shared bins.
struct Histogram {
    title: &'static str,
    x_desc: &'static str,
    bins: Bins,
    /// Decimals of the x-axis labels; 0 (node counts) also keeps ticks on whole numbers.
    x_decimals: usize,
}

fn histogram_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    histogram: &Histogram,
    labels: [String; 2],
) -> DrawResult<PanelSummary, DB> {
    let Histogram {
        title,
        x_desc,
        bins,
        x_decimals,
    } = histogram;
    let n = bins.database.len();
    let x_range = bins.edges[0]..bins.edges[n];
    let y_max = bins
        .database
        .iter()
        .chain(&bins.queries)
        .copied()
        .max()
        .unwrap_or(0)
        .max(1) as f64;
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, 22).into_font())
        .margin(14)
        .x_label_area_size(48)
        .y_label_area_size(64)
        // Headroom above the tallest bar for the legend.
        .build_cartesian_2d(x_range.clone(), 0.0..y_max * 1.3)?;
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(*x_desc)
        .y_desc("place graphs")
        .y_labels(integer_ticks(y_max * 1.3, 10))
        .y_label_formatter(&as_integer)
        .label_style((FONT, 15).into_font())
        .axis_desc_style((FONT, 17).into_font())
        .bold_line_style(BLACK.mix(0.12))
        .light_line_style(WHITE.mix(0.0))
        .disable_x_mesh();
    let x_format = |v: &f64| format!("{v:.*}", *x_decimals);
    mesh.x_label_formatter(&x_format);
    if *x_decimals == 0 {
        mesh.x_labels(integer_ticks(x_range.end - x_range.start, 12));
    }
    mesh.draw()?;
    let mut series = Vec::new();
    // Side by side inside each bin: database on the left half, queries on the right.
    for ((label, counts), (colour, half)) in labels
        .into_iter()
        .zip([&bins.database, &bins.queries])
        .zip([(DATABASE_COLOUR, 0.0), (QUERY_COLOUR, 0.5)])
    {
        let bars: Vec<Rectangle<(f64, f64)>> = counts
            .iter()
            .enumerate()
            .map(|(i, &c)| {
                let (x0, x1) = (bins.edges[i], bins.edges[i + 1]);
                let w = x1 - x0;
                let left = x0 + w * (0.05 + 0.45 * half / 0.5);
                Rectangle::new(
                    [(left, 0.0), (left + w * 0.45, c as f64)],
                    colour.mix(0.85).filled(),
                )
            })
            .collect();
        series.push(SeriesSummary {
            label: label.clone(),
            points: bars.len(),
        });
        chart
            .draw_series(bars)?
            .label(label)
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 18, y + 6)], colour.filled()));
    }
    draw_legend(&mut chart)?;
    Ok(PanelSummary {
        title: title.to_string(),
        series,
    })
}

type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

fn draw_legend<'a, DB: DrawingBackend + 'a>(chart: &mut Chart<'a, DB>) -> DrawResult<(), DB> {
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.5))
        .label_font((FONT, 16).into_font())
        .draw()
}

/// The α-grid rows as `(α, recall at k)` points for each K, sorted by α.
pub fn alpha_grid_series(out: &Output) -> Vec<(usize, Vec<(f64, f64)>)> {
    out.ks
        .iter()
        .map(|&k| {
            let mut points: Vec<(f64, f64)> = out
                .rows_of(RowKind::AlphaGrid)
                .filter_map(|r| Some((r.alpha?, r.recall_at(k)?)))
                .collect();
            points.sort_by(|a, b| a.0.total_cmp(&b.0));
            (k, points)
        })
        .collect()
}

fn draw_recall_vs_alpha<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    out: &Output,
) -> DrawResult<PlotSummary, DB> {
    root.fill(&WHITE)?;
    let lines = alpha_grid_series(out);
    let (lo, hi) =
        min_max(lines.iter().flat_map(|(_, p)| p.iter().map(|&(_, r)| r))).unwrap_or((0.0, 100.0));
    // Whole tens around the data, within [0, 100]: recall differences stay visible.
    let y_hi = ((hi / 10.0).ceil() * 10.0 + 5.0).min(100.0);
    let y_lo = ((lo / 10.0).floor() * 10.0 - 5.0).clamp(0.0, y_hi - 10.0);
    let title = format!(
        "Recall@K vs α (α·GAT cosine + (1 − α)·shortest-path kernel, {} m)",
        out.radius_m
    );
    let mut chart = ChartBuilder::on(root)
        .caption(&title, (FONT, 24).into_font())
        .margin(18)
        .x_label_area_size(52)
        .y_label_area_size(64)
        .build_cartesian_2d(-0.02f64..1.02f64, y_lo..y_hi)?;
    chart
        .configure_mesh()
        .x_desc("α (weight of the GAT cosine)")
        .y_desc("Recall@K (%)")
        .x_labels(11)
        .y_label_formatter(&as_integer)
        .label_style((FONT, 16).into_font())
        .axis_desc_style((FONT, 18).into_font())
        .bold_line_style(BLACK.mix(0.12))
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    let mut series = Vec::new();
    for (i, (k, points)) in lines.into_iter().enumerate() {
        let colour = LINE_COLOURS[i % LINE_COLOURS.len()];
        let label = format!("R@{k}");
        series.push(SeriesSummary {
            label: label.clone(),
            points: points.len(),
        });
        chart
            .draw_series(LineSeries::new(points.clone(), colour.stroke_width(3)))?
            .label(label)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 24, y)], colour.stroke_width(3))
            });
        chart.draw_series(
            points
                .into_iter()
                .map(move |p| Circle::new(p, 5, colour.filled())),
        )?;
    }
    if series.iter().all(|s| s.points == 0) {
        root.draw(&Text::new(
            "no α-grid rows in this run",
            (RECALL_SIZE.0 as i32 / 2 - 120, RECALL_SIZE.1 as i32 / 2),
            (FONT, 20).into_font(),
        ))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.5))
        .label_font((FONT, 17).into_font())
        .draw()?;
    Ok(PlotSummary {
        panels: vec![PanelSummary { title, series }],
    })
}

pub const CONFIDENCE_SIZE: (u32, u32) = (1300, 600);

/// `DIR/confidence.{svg,png}`: the reliability diagram and the precision–coverage curve of
/// the confidence and its baselines.
pub fn confidence_plot(
    report: &crate::eval::confidence::ConfidenceReport,
    stem: &Path,
) -> Result<PlotSummary, PlotError> {
    struct Draw<'a>(&'a crate::eval::confidence::ConfidenceReport);
    impl Draw<'_> {
        fn run<DB: DrawingBackend>(
            &self,
            root: &DrawingArea<DB, Shift>,
        ) -> Result<PlotSummary, String> {
            draw_confidence(root, self.0).map_err(|e| e.to_string())
        }
    }
    let d = Draw(report);
    draw_both(stem, CONFIDENCE_SIZE, |r| d.run(r), |r| d.run(r))
}

fn draw_confidence<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    report: &crate::eval::confidence::ConfidenceReport,
) -> DrawResult<PlotSummary, DB> {
    root.fill(&WHITE)?;
    let (left, right) = root.split_horizontally(CONFIDENCE_SIZE.0 / 2);
    let mut panels = Vec::new();
    for (area, title, x_desc, y_desc, reliability) in [
        (
            &left,
            "Reliability (10 equal-mass bins)",
            "mean predicted probability",
            "share correct",
            true,
        ),
        (
            &right,
            "Precision vs coverage",
            "coverage of the queries in the map",
            "precision",
            false,
        ),
    ] {
        let mut chart = ChartBuilder::on(area)
            .caption(title, (FONT, 22).into_font())
            .margin(16)
            .x_label_area_size(48)
            .y_label_area_size(56)
            .build_cartesian_2d(0f64..1f64, 0f64..1.02f64)?;
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc(y_desc)
            .label_style((FONT, 15).into_font())
            .axis_desc_style((FONT, 16).into_font())
            .bold_line_style(BLACK.mix(0.12))
            .light_line_style(WHITE.mix(0.0))
            .draw()?;
        if reliability {
            chart.draw_series(LineSeries::new(
                vec![(0.0, 0.0), (1.0, 1.0)],
                BLACK.mix(0.4).stroke_width(1),
            ))?;
        }
        let mut series = Vec::new();
        for (i, m) in report.methods.iter().enumerate() {
            let colour = LINE_COLOURS[i % LINE_COLOURS.len()];
            let points: Vec<(f64, f64)> = if reliability {
                m.reliability.iter().map(|&(p, a, _)| (p, a)).collect()
            } else {
                m.curve.clone()
            };
            series.push(SeriesSummary {
                label: m.name.clone(),
                points: points.len(),
            });
            chart
                .draw_series(LineSeries::new(points.clone(), colour.stroke_width(3)))?
                .label(m.name.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 24, y)], colour.stroke_width(3))
                });
            if reliability {
                chart.draw_series(
                    points
                        .into_iter()
                        .map(move |p| Circle::new(p, 4, colour.filled())),
                )?;
            }
        }
        chart
            .configure_series_labels()
            .position(if reliability {
                SeriesLabelPosition::UpperLeft
            } else {
                SeriesLabelPosition::LowerLeft
            })
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.5))
            .label_font((FONT, 14).into_font())
            .draw()?;
        panels.push(PanelSummary {
            title: title.to_owned(),
            series,
        });
    }
    Ok(PlotSummary { panels })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integer_bins_are_centred_on_values() {
        let b = Bins::new(&[1.0, 2.0, 2.0], &[3.0], true);
        assert_eq!(b.edges, vec![0.5, 1.5, 2.5, 3.5]);
        assert_eq!(b.database, vec![1, 2, 0]);
        assert_eq!(b.queries, vec![0, 0, 1]);
    }

    #[test]
    fn wide_integer_ranges_are_grouped() {
        let values: Vec<f64> = (0..=99).map(f64::from).collect();
        let b = Bins::new(&values, &[], true);
        assert!(b.database.len() <= MAX_BINS);
        assert_eq!(b.database.iter().sum::<usize>(), 100);
    }

    #[test]
    fn continuous_bins_cover_the_maximum_and_a_single_value() {
        let b = Bins::new(&[0.0, 0.5, 1.0], &[1.0], false);
        assert_eq!(b.database.len(), MAX_BINS);
        assert_eq!(b.database[MAX_BINS - 1], 1);
        assert_eq!(b.queries[MAX_BINS - 1], 1);
        let single = Bins::new(&[0.3], &[0.3], false);
        assert_eq!(
            (single.database.clone(), single.queries.clone()),
            (vec![1], vec![1])
        );
        let empty = Bins::new(&[], &[], false);
        assert_eq!(empty.database.iter().sum::<usize>(), 0);
    }

    #[test]
    fn padded_ranges_are_never_empty() {
        let r = padded(3.0, 3.0, 0.1);
        assert!(r.start < r.end);
        let r = padded(f64::NAN, 1.0, 0.0);
        assert_eq!(r, 0.0..1.0);
    }
}
