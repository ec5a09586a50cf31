//! Evaluating calibrated confidence (`t2g eval --absent-share`, `t2g train-confidence`):
//! each query ranked as served, a share of them made "not in the map" by hiding every
//! database place within the radius from that query's own search only; then the average
//! precision of the confidence for "first candidate correct", its expected calibration
//! error with a bootstrap interval, precision and coverage at operating points, and the
//! share of absent queries that abstain, beside the raw-score and margin baselines.

use rand::{Rng as _, SeedableRng as _};
use serde::{Deserialize, Serialize};

use super::dataset::Side;
use super::recall::GroundTruth;
use super::served::Serving;
use crate::graph::stats::stats;
use crate::search::alpha::AlphaStrategy;
use crate::search::confidence::{
    ConfidenceFeatures, ConfidenceModel, TOP, candidate_features, features,
};
use crate::search::{EngineQuery, Hit, SearchFilter, SearchMode};

/// One answered query.
#[derive(Debug, Clone)]
pub struct Sample {
    pub features: ConfidenceFeatures,
    /// The first candidate lies within the radius of the query.
    pub correct: bool,
    /// The query's places were hidden from it.
    pub absent: bool,
    /// The baselines': the first score, and its margin over the second.
    pub score: f64,
    pub margin: f64,
    /// The first [`TOP`] hits as ranked, and which of them lie within the radius (for
    /// `t2g train-confidence --dump`).
    pub hits: Vec<Hit>,
    pub hits_correct: Vec<bool>,
    /// Frames the query was sent as.
    pub frames: usize,
}

/// The candidates at ranks 2 to [`TOP`] of every answer: their features and whether each lies
/// within the radius (what the candidate model is fitted and measured on).
pub fn candidate_samples(samples: &[Sample], radius_m: f64) -> (Vec<Vec<f64>>, Vec<bool>) {
    let mut x = Vec::new();
    let mut y = Vec::new();
    for s in samples {
        for (i, &right) in s.hits_correct.iter().enumerate().skip(1) {
            if let Some(f) = candidate_features(&s.hits, i, s.frames, radius_m) {
                x.push(f.to_vec());
                y.push(right);
            }
        }
    }
    (x, y)
}

/// Which queries are made absent: a seeded draw, the same for every run.
pub fn absent_queries(n: usize, share: f64, seed: u64) -> Vec<bool> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| rng.random::<f64>() < share).collect()
}

/// Ranks every query as served (top `k`), hiding its positives when it is absent.
#[allow(clippy::too_many_arguments)]
pub fn collect_samples(
    serving: Serving<'_>,
    queries: &Side,
    embeddings: &[Vec<f32>],
    truth: &GroundTruth,
    strategy: &AlphaStrategy,
    k: usize,
    mode: SearchMode,
    absent: &[bool],
) -> anyhow::Result<Vec<Sample>> {
    let config = serving.config;
    let mut out = Vec::with_capacity(queries.graphs.len());
    for (i, ((g, e), frames)) in queries
        .graphs
        .iter()
        .zip(embeddings)
        .zip(&queries.frame_graphs)
        .enumerate()
    {
        let positives = &truth.positives[i];
        let hidden = absent.get(i).copied().unwrap_or(false);
        let mut exclude: Vec<i64> = if hidden {
            positives.iter().map(|&d| d as i64).collect()
        } else {
            Vec::new()
        };
        exclude.sort_unstable();
        let alpha = strategy.choose(&stats(g)).alpha;
        let query = queries.query(
            EngineQuery::new(g, e.clone(), alpha, config.kernel.labelled).with_views(frames),
        );
        let ranked = serving.rank(
            &query,
            g,
            k,
            mode,
            &SearchFilter {
                exclude,
                ..SearchFilter::default()
            },
        )?;
        let correct = !hidden
            && ranked
                .hits
                .first()
                .is_some_and(|h| positives.contains(&(h.meta.id as usize)));
        let top: Vec<Hit> = ranked.hits.iter().take(TOP).cloned().collect();
        let hits_correct = top
            .iter()
            .map(|h| !hidden && positives.contains(&(h.meta.id as usize)))
            .collect();
        out.push(Sample {
            features: features(&ranked.hits, frames.len().max(1), truth.radius_m),
            correct,
            absent: hidden,
            score: ranked.hits.first().map_or(0.0, |h| h.score),
            margin: match ranked.hits.as_slice() {
                [a, b, ..] => a.score - b.score,
                [a] => a.score,
                [] => 0.0,
            },
            hits: top,
            hits_correct,
            frames: frames.len().max(1),
        });
    }
    Ok(out)
}

/// Average precision of `score` for `label`: the mean, over the true labels, of the
/// precision among the answers scored at least as high (ties in the given order).
pub fn average_precision(score: &[f64], label: &[bool]) -> f64 {
    let mut order: Vec<usize> = (0..score.len()).collect();
    order.sort_by(|&a, &b| score[b].total_cmp(&score[a]));
    let positives = label.iter().filter(|&&l| l).count();
    if positives == 0 {
        return 0.0;
    }
    let (mut hits, mut sum) = (0usize, 0.0);
    for (rank, &i) in order.iter().enumerate() {
        if label[i] {
            hits += 1;
            sum += hits as f64 / (rank + 1) as f64;
        }
    }
    sum / positives as f64
}

/// Expected calibration error over `bins` equal-mass bins of the sorted probabilities:
/// `Σ (n_b / N) · |mean p − accuracy|`.
pub fn ece(probability: &[f64], label: &[bool], bins: usize) -> f64 {
    let n = probability.len();
    if n == 0 {
        return 0.0;
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| probability[a].total_cmp(&probability[b]));
    let mut total = 0.0;
    for b in 0..bins {
        let (lo, hi) = (b * n / bins, (b + 1) * n / bins);
        if hi <= lo {
            continue;
        }
        let members = &order[lo..hi];
        let p = members.iter().map(|&i| probability[i]).sum::<f64>() / members.len() as f64;
        let acc = members.iter().filter(|&&i| label[i]).count() as f64 / members.len() as f64;
        total += members.len() as f64 / n as f64 * (p - acc).abs();
    }
    total
}

/// A 95 % bootstrap interval of [`ece`] (`rounds` resamples with replacement, seeded).
pub fn ece_interval(probability: &[f64], label: &[bool], bins: usize, rounds: usize) -> [f64; 2] {
    let n = probability.len();
    if n == 0 {
        return [0.0, 0.0];
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(95);
    let mut values: Vec<f64> = (0..rounds)
        .map(|_| {
            let pick: Vec<usize> = (0..n).map(|_| rng.random_range(0..n)).collect();
            let p: Vec<f64> = pick.iter().map(|&i| probability[i]).collect();
            let l: Vec<bool> = pick.iter().map(|&i| label[i]).collect();
            ece(&p, &l, bins)
        })
        .collect();
    values.sort_by(f64::total_cmp);
    let at = |q: f64| values[((q * (rounds - 1) as f64).round() as usize).min(rounds - 1)];
    [at(0.025), at(0.975)]
}

/// An operating point: answer only when the confidence is at least `threshold`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OperatingPoint {
    pub target_precision: f64,
    /// The lowest threshold whose answers reach the target (`None` if none does).
    pub threshold: Option<f64>,
    /// Correct first candidates among the answered queries.
    pub precision: f64,
    /// Answered queries whose place is in the map, over all such queries.
    pub coverage: f64,
}

/// Precision and coverage at each target precision, on the precision–coverage curve.
pub fn operating_points(
    score: &[f64],
    label: &[bool],
    in_map: &[bool],
    targets: &[f64],
) -> Vec<OperatingPoint> {
    let curve = precision_coverage(score, label, in_map);
    targets
        .iter()
        .map(|&target| {
            // The largest coverage whose precision reaches the target.
            let best = curve
                .iter()
                .filter(|p| p.1 >= target)
                .max_by(|a, b| a.2.total_cmp(&b.2));
            match best {
                Some(&(threshold, precision, coverage)) => OperatingPoint {
                    target_precision: target,
                    threshold: Some(threshold),
                    precision,
                    coverage,
                },
                None => OperatingPoint {
                    target_precision: target,
                    threshold: None,
                    precision: 0.0,
                    coverage: 0.0,
                },
            }
        })
        .collect()
}

/// `(threshold, precision, coverage)` at each distinct score, highest first.
pub fn precision_coverage(score: &[f64], label: &[bool], in_map: &[bool]) -> Vec<(f64, f64, f64)> {
    let mut order: Vec<usize> = (0..score.len()).collect();
    order.sort_by(|&a, &b| score[b].total_cmp(&score[a]));
    let mapped = in_map.iter().filter(|&&m| m).count().max(1) as f64;
    let (mut answered, mut correct, mut answered_mapped) = (0usize, 0usize, 0usize);
    let mut out = Vec::new();
    for (j, &i) in order.iter().enumerate() {
        answered += 1;
        correct += usize::from(label[i]);
        answered_mapped += usize::from(in_map[i]);
        let last_of_tie = order.get(j + 1).is_none_or(|&next| score[next] < score[i]);
        if last_of_tie {
            out.push((
                score[i],
                correct as f64 / answered as f64,
                answered_mapped as f64 / mapped,
            ));
        }
    }
    out
}

/// One method's figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MethodReport {
    pub name: String,
    pub average_precision: f64,
    pub ece: f64,
    pub ece_95: [f64; 2],
    pub operating_points: Vec<OperatingPoint>,
    /// Absent queries answered with a probability below 0.5.
    pub absent_below_half: f64,
    /// Reliability diagram: (mean probability, accuracy, count) per equal-mass bin.
    pub reliability: Vec<(f64, f64, usize)>,
    /// Precision–coverage curve: (coverage, precision), at most 200 points.
    pub curve: Vec<(f64, f64)>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConfidenceReport {
    pub queries: usize,
    pub absent: usize,
    pub correct: usize,
    pub absent_share: f64,
    pub radius_m: f64,
    pub methods: Vec<MethodReport>,
    /// The per-candidate confidence of ranks 2 to 10.
    pub candidates: CandidateReport,
}

/// How well the per-candidate confidence of ranks 2 to [`TOP`] is calibrated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CandidateReport {
    pub candidates: usize,
    /// Those within the radius.
    pub right: usize,
    pub average_precision: f64,
    pub ece: f64,
    pub ece_95: [f64; 2],
    /// Mean probability: calibrated when it is near `right / candidates`.
    pub mean_probability: f64,
}

fn reliability(probability: &[f64], label: &[bool], bins: usize) -> Vec<(f64, f64, usize)> {
    let n = probability.len();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| probability[a].total_cmp(&probability[b]));
    (0..bins)
        .filter_map(|b| {
            let members = &order[b * n / bins..(b + 1) * n / bins];
            (!members.is_empty()).then(|| {
                let m = members.len() as f64;
                (
                    members.iter().map(|&i| probability[i]).sum::<f64>() / m,
                    members.iter().filter(|&&i| label[i]).count() as f64 / m,
                    members.len(),
                )
            })
        })
        .collect()
}

fn method(name: &str, probability: &[f64], samples: &[Sample]) -> MethodReport {
    let label: Vec<bool> = samples.iter().map(|s| s.correct).collect();
    let in_map: Vec<bool> = samples.iter().map(|s| !s.absent).collect();
    let absent: Vec<f64> = samples
        .iter()
        .zip(probability)
        .filter(|(s, _)| s.absent)
        .map(|(_, &p)| p)
        .collect();
    MethodReport {
        name: name.to_owned(),
        average_precision: average_precision(probability, &label),
        ece: ece(probability, &label, 10),
        ece_95: ece_interval(probability, &label, 10, 1000),
        operating_points: operating_points(probability, &label, &in_map, &[0.90, 0.95, 0.99]),
        absent_below_half: if absent.is_empty() {
            0.0
        } else {
            absent.iter().filter(|&&p| p < 0.5).count() as f64 / absent.len() as f64
        },
        reliability: reliability(probability, &label, 10),
        curve: {
            let full = precision_coverage(probability, &label, &in_map);
            let step = full.len().div_ceil(200).max(1);
            full.iter()
                .enumerate()
                .filter(|(i, _)| i % step == 0 || *i + 1 == full.len())
                .map(|(_, &(_, precision, coverage))| (coverage, precision))
                .collect()
        },
    }
}

/// The model's figures beside the two calibrated baselines'.
pub fn report(model: &ConfidenceModel, samples: &[Sample], absent_share: f64) -> ConfidenceReport {
    let confidence: Vec<f64> = samples
        .iter()
        .map(|s| model.confidence(&s.features))
        .collect();
    let raw: Vec<f64> = samples
        .iter()
        .map(|s| model.baseline_score.probability(&[s.score]))
        .collect();
    let margin: Vec<f64> = samples
        .iter()
        .map(|s| model.baseline_margin.probability(&[s.margin]))
        .collect();
    ConfidenceReport {
        queries: samples.len(),
        absent: samples.iter().filter(|s| s.absent).count(),
        correct: samples.iter().filter(|s| s.correct).count(),
        absent_share,
        radius_m: model.radius_m,
        methods: vec![
            method("confidence", &confidence, samples),
            method("raw top-1 score (calibrated)", &raw, samples),
            method("margin s1 − s2 (calibrated)", &margin, samples),
        ],
        candidates: {
            let (x, y) = candidate_samples(samples, model.radius_m);
            let p: Vec<f64> = x.iter().map(|f| model.candidate.probability(f)).collect();
            CandidateReport {
                candidates: y.len(),
                right: y.iter().filter(|&&r| r).count(),
                average_precision: average_precision(&p, &y),
                ece: ece(&p, &y, 10),
                ece_95: ece_interval(&p, &y, 10, 1000),
                mean_probability: p.iter().sum::<f64>() / p.len().max(1) as f64,
            }
        },
    }
}

/// The report as a Markdown table.
pub fn markdown(r: &ConfidenceReport) -> String {
    let mut out = format!(
        "Confidence: {} queries, {} made absent ({:.0} %), {} first candidates within {} m.\n\n\
         | method | AP | ECE [95 % CI] | coverage @ 90 / 95 / 99 % precision | absent < 0.5 |\n|---|---|---|---|---|\n",
        r.queries,
        r.absent,
        100.0 * r.absent_share,
        r.correct,
        r.radius_m
    );
    for m in &r.methods {
        let cov: Vec<String> = m
            .operating_points
            .iter()
            .map(|p| format!("{:.1} %", 100.0 * p.coverage))
            .collect();
        out.push_str(&format!(
            "| {} | {:.3} | {:.3} [{:.3}, {:.3}] | {} | {:.1} % |\n",
            m.name,
            m.average_precision,
            m.ece,
            m.ece_95[0],
            m.ece_95[1],
            cov.join(" / "),
            100.0 * m.absent_below_half
        ));
    }
    let c = &r.candidates;
    out.push_str(&format!(
        "\nEach candidate's confidence, ranks 2–{TOP}: {} candidates, {} within {} m ({:.1} %), \
         mean probability {:.1} %; AP {:.3}, ECE {:.3} [{:.3}, {:.3}].\n",
        c.candidates,
        c.right,
        r.radius_m,
        100.0 * c.right as f64 / c.candidates.max(1) as f64,
        100.0 * c.mean_probability,
        c.average_precision,
        c.ece,
        c.ece_95[0],
        c.ece_95[1]
    ));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn average_precision_of_a_perfect_and_a_reversed_ranking() {
        let label = [true, true, false, false];
        assert!((average_precision(&[0.9, 0.8, 0.2, 0.1], &label) - 1.0).abs() < 1e-12);
        // Positives at ranks 3 and 4: (1/3 + 2/4) / 2.
        let reversed = average_precision(&[0.1, 0.2, 0.8, 0.9], &label);
        assert!((reversed - (1.0 / 3.0 + 0.5) / 2.0).abs() < 1e-12);
    }

    #[test]
    fn ece_of_calibrated_and_overconfident_probabilities() {
        // Ten at 0.3 with three right, ten at 0.8 with eight right: calibrated.
        let p: Vec<f64> = [0.3; 10].iter().chain(&[0.8; 10]).copied().collect();
        let l: Vec<bool> = (0..20)
            .map(|i| if i < 10 { i < 3 } else { i < 18 })
            .collect();
        assert!(ece(&p, &l, 2) < 1e-12);
        // Always 0.9 for a coin that lands half the time: 0.4 in one bin (ten bins of one
        // answer each would measure each answer against itself instead).
        let p = vec![0.9; 10];
        let l: Vec<bool> = (0..10).map(|i| i % 2 == 0).collect();
        assert!((ece(&p, &l, 1) - 0.4).abs() < 1e-12);
        assert!((ece(&p, &l, 10) - 0.5).abs() < 1e-12);
        let [lo, hi] = ece_interval(&p, &l, 1, 200);
        assert!(lo <= 0.4 + 1e-12 && hi >= 0.2, "{lo} {hi}");
    }

    #[test]
    fn operating_points_take_the_largest_coverage_at_the_precision() {
        // Scores 5..1: right, right, wrong, right, wrong; the last two are absent.
        let score = [5.0, 4.0, 3.0, 2.0, 1.0];
        let label = [true, true, false, true, false];
        let in_map = [true, true, true, false, false];
        let points = operating_points(&score, &label, &in_map, &[0.75, 1.0]);
        // At ≥ 75 %: the first four (3/4 right), 3 of the 3 mapped ones answered.
        assert_eq!(points[0].threshold, Some(2.0));
        assert!((points[0].precision - 0.75).abs() < 1e-12);
        assert!((points[0].coverage - 1.0).abs() < 1e-12);
        // At 100 %: the first two, 2 of 3 mapped.
        assert_eq!(points[1].threshold, Some(4.0));
        assert!((points[1].coverage - 2.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn absent_draw_is_seeded() {
        let a = absent_queries(1000, 0.25, 1);
        assert_eq!(a, absent_queries(1000, 0.25, 1));
        let share = a.iter().filter(|&&x| x).count() as f64 / 1000.0;
        assert!((share - 0.25).abs() < 0.05, "{share}");
    }
}
