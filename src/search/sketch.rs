//! Low-rank sketches of the embeddings: for every place an upper bound on its cosine with a
//! query, at a sixteenth of the cost of the full dot product.
//!
//! With an orthonormal basis B of `rank` directions, every vector splits into its coordinates
//! `Bp` and a residual orthogonal to them, so by Cauchy–Schwarz
//!
//! ```text
//! q·p = (Bq)·(Bp) + q⊥·p⊥ ≤ (Bq)·(Bp) + |q⊥|·|p⊥|
//! ```
//!
//! The bound holds for any basis; the top principal directions of the embeddings make it
//! tight, because they leave little residual. The learned embeddings are far from isotropic:
//! on the Street360Loc train places 64 directions keep 93% of the energy (median residual
//! 0.27), and the bound lets through about 40 of 5001 places against a query's 10th best
//! cosine. Fast search bounds groups and places with it and computes real cosines only for
//! those that pass.
//!
//! The basis comes from subspace iteration on the second-moment matrix of a sample of the
//! embeddings (deterministic: strided sample, seeded start). Places inserted after a fit are
//! projected on the same basis, which keeps their bounds exact; the engine refits when the
//! index has doubled since the last fit.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::dense::{DenseIndex, dot, dot_wide};

/// Directions kept. 64 costs 256 bytes per place; 32 let through six times as many places,
/// 128 a third fewer at twice the bytes and scan time.
pub const RANK: usize = 64;
/// Most embeddings the basis is fitted on.
const SAMPLE: usize = 4096;
/// Subspace iterations: the leading directions converge within a few, and the bound is exact
/// for any basis, so more only tightens it.
const ITERATIONS: usize = 24;
/// Added to every bound: covers the f32 rounding of the coordinates, of the basis's
/// orthonormality (~1e-7) and of the dot products, the real cosine's included.
const SLACK: f64 = 1e-4;

#[derive(Debug, Clone, Default)]
pub struct Sketch {
    dim: usize,
    rank: usize,
    /// `rank` orthonormal rows of `dim` floats.
    basis: Vec<f32>,
    /// `rank` coordinates per slot.
    coords: Vec<f32>,
    /// Norm of each slot's residual, rounded up.
    residual: Vec<f32>,
    fitted_on: usize,
}

/// A query's coordinates on the basis and the norm of its residual.
#[derive(Debug, Clone)]
pub struct SketchQuery {
    coords: Vec<f32>,
    residual: f64,
}

impl Sketch {
    /// An empty sketch of rank 0: every bound is `|q|·|p|` until the first fit.
    pub fn new(dim: usize) -> Self {
        Self {
            dim,
            ..Self::default()
        }
    }

    /// Fits a basis of up to `rank` directions on the embeddings of `dense` and projects
    /// every slot on it.
    pub fn fit(dense: &DenseIndex, rank: usize) -> Self {
        let dim = dense.dim();
        let slots = dense.len();
        let rank = rank.min(dim).min(slots);
        let mut sketch = Self {
            dim,
            rank,
            basis: principal_basis(dense, rank),
            coords: Vec::with_capacity(slots * rank),
            residual: Vec::with_capacity(slots),
            fitted_on: slots,
        };
        for slot in 0..slots {
            sketch.push(&dense.embedding(slot));
        }
        sketch
    }

    /// Slots the basis was fitted on.
    pub fn fitted_on(&self) -> usize {
        self.fitted_on
    }

    /// Whether a refit pays: the index has doubled since the last fit (so refits cost
    /// amortised O(1) per insert), or the sketch has no basis yet and enough places for one.
    pub fn stale(&self, slots: usize) -> bool {
        slots >= (2 * self.fitted_on).max(4 * RANK)
    }

    /// Projects the next slot's embedding.
    pub fn push(&mut self, embedding: &[f32]) {
        let (coords, residual) = self.project(embedding);
        self.coords.extend_from_slice(&coords);
        self.residual.push(round_up(residual));
    }

    pub fn query(&self, embedding: &[f32]) -> SketchQuery {
        let (coords, residual) = self.project(embedding);
        SketchQuery { coords, residual }
    }

    /// An upper bound on `query · embedding(slot)`.
    pub fn cosine_bound(&self, query: &SketchQuery, slot: usize) -> f64 {
        let coords = &self.coords[slot * self.rank..(slot + 1) * self.rank];
        f64::from(dot(&query.coords, coords))
            + query.residual * f64::from(self.residual[slot])
            + SLACK
    }

    pub fn bytes(&self) -> usize {
        (self.basis.len() + self.coords.len() + self.residual.len()) * 4
    }

    /// Coordinates (f32) and the residual's norm (from the norms, in f64).
    fn project(&self, v: &[f32]) -> (Vec<f32>, f64) {
        let norm2 = dot_wide(v, v);
        let mut kept = 0.0;
        let coords = self
            .basis
            .chunks_exact(self.dim.max(1))
            .map(|row| {
                let c = dot_wide(row, v);
                kept += c * c;
                c as f32
            })
            .collect();
        (coords, (norm2 - kept).max(0.0).sqrt())
    }
}

/// The top `rank` principal directions (uncentred: dot products are what the bound needs)
/// of a strided sample of the embeddings, as orthonormal rows.
fn principal_basis(dense: &DenseIndex, rank: usize) -> Vec<f32> {
    let dim = dense.dim();
    let slots = dense.len();
    if rank == 0 || slots == 0 {
        return Vec::new();
    }
    let n = slots.min(SAMPLE);
    // The sample by columns, so that each entry of the second-moment matrix is one dot.
    let mut columns = vec![0f32; dim * n];
    for i in 0..n {
        let row = dense.embedding(i * slots / n);
        for (d, &x) in row.iter().enumerate() {
            columns[d * n + i] = x;
        }
    }
    let column = |d: usize| &columns[d * n..(d + 1) * n];
    let mut moment = vec![0f32; dim * dim];
    for a in 0..dim {
        for b in a..dim {
            let m = dot(column(a), column(b));
            moment[a * dim + b] = m;
            moment[b * dim + a] = m;
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut basis: Vec<f64> = (0..rank * dim).map(|_| rng.random::<f64>() - 0.5).collect();
    orthonormalise(&mut basis, dim);
    let mut row = vec![0f32; dim];
    for _ in 0..ITERATIONS {
        for r in 0..rank {
            let v = &mut basis[r * dim..(r + 1) * dim];
            for (x, y) in row.iter_mut().zip(v.iter()) {
                *x = *y as f32;
            }
            for (d, y) in v.iter_mut().enumerate() {
                *y = f64::from(dot(&moment[d * dim..(d + 1) * dim], &row));
            }
        }
        orthonormalise(&mut basis, dim);
    }
    basis.into_iter().map(|x| x as f32).collect()
}

/// Modified Gram–Schmidt on the rows, twice (one pass leaves rounding-level overlaps when
/// rows are nearly dependent); a row that vanishes is replaced by a unit axis not yet spanned.
fn orthonormalise(rows: &mut [f64], dim: usize) {
    let n = rows.len() / dim;
    for _ in 0..2 {
        for r in 0..n {
            let (done, rest) = rows.split_at_mut(r * dim);
            let v = &mut rest[..dim];
            for prev in done.chunks_exact(dim) {
                let c: f64 = prev.iter().zip(v.iter()).map(|(a, b)| a * b).sum();
                for (x, p) in v.iter_mut().zip(prev) {
                    *x -= c * p;
                }
            }
            let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            if norm > 1e-9 {
                v.iter_mut().for_each(|x| *x /= norm);
            } else {
                v.iter_mut().for_each(|x| *x = 0.0);
                v[r % dim] = 1.0;
            }
        }
    }
}

fn round_up(x: f64) -> f32 {
    let f = x as f32;
    if f64::from(f) < x { f.next_up() } else { f }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::search::dense::HnswConfig;

    fn unit(v: Vec<f32>) -> Vec<f32> {
        let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        v.into_iter().map(|x| x / n).collect()
    }

    /// Embeddings in a 6-d subspace of 48 dimensions plus a little isotropic noise.
    fn embeddings(count: usize, seed: u64) -> Vec<Vec<f32>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..count)
            .map(|_| {
                let latent: Vec<f32> = (0..6).map(|_| rng.random::<f32>() - 0.5).collect();
                unit(
                    (0..48)
                        .map(|d| latent[d % 6] * (1.0 + d as f32 / 48.0))
                        .map(|x| x + 0.01 * (rng.random::<f32>() - 0.5))
                        .collect(),
                )
            })
            .collect()
    }

    fn dense(vectors: &[Vec<f32>]) -> DenseIndex {
        let mut d = DenseIndex::new(48, HnswConfig::default(), vectors.len(), false);
        d.extend(vectors);
        d
    }

    #[test]
    fn bounds_every_cosine_and_is_tight_on_low_rank_embeddings() {
        let places = embeddings(300, 1);
        let dense = dense(&places);
        let sketch = Sketch::fit(&dense, 8);
        assert_eq!(sketch.fitted_on(), 300);
        let mut slack = 0.0f64;
        for q in embeddings(40, 2) {
            let sq = sketch.query(&q);
            for slot in 0..places.len() {
                let cos = f64::from(dot(&q, &dense.embedding(slot)));
                let bound = sketch.cosine_bound(&sq, slot);
                assert!(bound >= cos, "slot {slot}: bound {bound} < cosine {cos}");
                slack = slack.max(bound - cos);
            }
        }
        // Eight directions hold the six-dimensional signal: only the noise is left.
        assert!(slack < 0.02, "loosest bound {slack}");
    }

    #[test]
    fn places_pushed_after_the_fit_keep_exact_bounds() {
        let first = embeddings(100, 3);
        let mut dense = dense(&first);
        let mut sketch = Sketch::fit(&dense, 4);
        // Off the fitted subspace: the bound must widen, not break.
        let odd: Vec<Vec<f32>> = (0..20)
            .map(|i| unit((0..48).map(|d| if d == i { 1.0 } else { 0.01 }).collect()))
            .collect();
        for e in &odd {
            let slot = dense.push(e);
            sketch.push(&dense.embedding(slot));
        }
        for q in odd.iter().chain(&first[..10]) {
            let sq = sketch.query(q);
            for slot in 0..dense.len() {
                let cos = f64::from(dot(q, &dense.embedding(slot)));
                assert!(sketch.cosine_bound(&sq, slot) >= cos, "slot {slot}");
            }
        }
        assert!(!sketch.stale(120), "below 4·RANK places");
        assert!(sketch.stale(4 * RANK));
    }

    #[test]
    fn without_a_basis_the_bound_is_the_product_of_norms() {
        let sketch = {
            let mut s = Sketch::new(3);
            s.push(&[0.6, 0.8, 0.0]);
            s
        };
        let q = sketch.query(&[1.0, 0.0, 0.0]);
        assert!((sketch.cosine_bound(&q, 0) - (1.0 + SLACK)).abs() < 1e-6);
        assert!(sketch.stale(4 * RANK));
        assert!(!sketch.stale(4 * RANK - 1));
    }

    #[test]
    fn the_basis_is_orthonormal() {
        let dense = dense(&embeddings(200, 4));
        let sketch = Sketch::fit(&dense, 10);
        for a in 0..10 {
            for b in 0..10 {
                let d: f64 = (0..48)
                    .map(|k| {
                        f64::from(sketch.basis[a * 48 + k]) * f64::from(sketch.basis[b * 48 + k])
                    })
                    .sum();
                let want = if a == b { 1.0 } else { 0.0 };
                assert!((d - want).abs() < 1e-6, "rows {a},{b}: {d}");
            }
        }
    }
}
