//! Recall@K with a localisation radius (REFERENCE.md §4): a query is recognised at K when a
//! database place within the radius (inclusive, haversine) is among its top K. Queries with no
//! positive at all are left out of the denominator and counted (the mapillary_sls convention).

use std::collections::BTreeMap;

use serde::Serialize;

use crate::geo::Location;
use crate::geo::haversine_m;

/// The database places within the radius of each query.
#[derive(Debug, Clone)]
pub struct GroundTruth {
    pub positives: Vec<Vec<usize>>,
    pub radius_m: f64,
}

impl GroundTruth {
    pub fn new(database: &[Location], queries: &[Location], radius_m: f64) -> Self {
        let positives = queries
            .iter()
            .map(|q| {
                database
                    .iter()
                    .enumerate()
                    .filter(|(_, d)| haversine_m(*q, **d) <= radius_m)
                    .map(|(i, _)| i)
                    .collect()
            })
            .collect();
        Self {
            positives,
            radius_m,
        }
    }

    pub fn queries_without_positive(&self) -> usize {
        self.positives.iter().filter(|p| p.is_empty()).count()
    }
}

/// Recall@K in percent for each K, over the queries that have a positive.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Recall {
    pub evaluated: usize,
    pub without_positive: usize,
    /// K → recall in percent.
    pub recall: BTreeMap<usize, f64>,
}

/// `rankings[q]` lists database indices best first (at least max K of them, or all).
pub fn recall_at_k(rankings: &[Vec<usize>], truth: &GroundTruth, ks: &[usize]) -> Recall {
    let mut hits: BTreeMap<usize, usize> = ks.iter().map(|&k| (k, 0)).collect();
    let mut evaluated = 0;
    for (ranking, positives) in rankings.iter().zip(&truth.positives) {
        if positives.is_empty() {
            continue;
        }
        evaluated += 1;
        let first_hit = ranking.iter().position(|d| positives.contains(d));
        for (&k, count) in hits.iter_mut() {
            if first_hit.is_some_and(|rank| rank < k) {
                *count += 1;
            }
        }
    }
    let recall = hits
        .into_iter()
        .map(|(k, h)| {
            let pct = if evaluated == 0 {
                0.0
            } else {
                100.0 * h as f64 / evaluated as f64
            };
            (k, pct)
        })
        .collect();
    Recall {
        evaluated,
        without_positive: truth.queries_without_positive(),
        recall,
    }
}

/// The indices of the `k` highest scores, best first; ties go to the lower index so that
/// rankings are reproducible.
pub fn top_k(scores: &[f64], k: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..scores.len()).collect();
    let k = k.min(order.len());
    let cmp = |a: &usize, b: &usize| scores[*b].total_cmp(&scores[*a]).then_with(|| a.cmp(b));
    if k < order.len() {
        order.select_nth_unstable_by(k, cmp);
        order.truncate(k);
    }
    order.sort_by(cmp);
    order
}

#[cfg(test)]
mod tests {
    use super::*;

    fn loc(lat: f64) -> Location {
        Location { lat, lon: 0.0 }
    }

    #[test]
    fn radius_is_inclusive_and_queries_without_positive_are_excluded() {
        // 0.0001° of latitude ≈ 11.12 m.
        let db = [loc(0.0), loc(0.0001), loc(0.01)];
        let queries = [loc(0.0), loc(0.5)];
        let d = haversine_m(loc(0.0), loc(0.0001));
        let truth = GroundTruth::new(&db, &queries, d);
        assert_eq!(truth.positives, vec![vec![0, 1], vec![]]);
        let r = recall_at_k(&[vec![2, 1, 0], vec![0, 1, 2]], &truth, &[1, 2, 3]);
        assert_eq!(r.evaluated, 1);
        assert_eq!(r.without_positive, 1);
        assert_eq!(r.recall[&1], 0.0);
        assert_eq!(r.recall[&2], 100.0);
        assert_eq!(r.recall[&3], 100.0);
    }

    #[test]
    fn top_k_orders_by_score_then_index() {
        assert_eq!(top_k(&[0.5, 0.9, 0.5, 0.1], 3), vec![1, 0, 2]);
        assert_eq!(top_k(&[0.5, 0.9], 10), vec![1, 0]);
        assert_eq!(top_k(&[], 3), Vec::<usize>::new());
    }
}
