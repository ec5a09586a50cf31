//! The learned embeddings of all places: a contiguous matrix for exact scoring and an HNSW
//! graph (`hnsw_rs`) for fast candidates.
//!
//! The matrix holds IEEE half precision (`half::f16`): at 1024 dimensions the row is 2 KB
//! instead of 4 KB, the largest single share of a place's memory (issue #16's 5 KB per place
//! at 1M). A row is widened to f32 (exactly: every f16 is an f32) before any product, so
//! every score, bound and explanation reads the same stored values, and the products keep
//! the bits of [`dot`] on any CPU. Rounding to f16 moves a unit vector's cosines by ~1e-4
//! (relative error 2^-11 per coordinate); SQLite keeps the f32 embedding.

use half::f16;
use half::slice::HalfFloatSliceExt;
use hnsw_rs::prelude::{Distance, Hnsw};
use serde::{Deserialize, Serialize};

/// HNSW parameters (`[search.hnsw]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HnswConfig {
    /// Neighbours per node and layer (hnsw_rs exits the process above 256: validated).
    pub max_connections: usize,
    pub ef_construction: usize,
    /// Breadth of the search; at least the number of candidates asked for.
    pub ef_search: usize,
    pub max_layers: usize,
}

impl Default for HnswConfig {
    fn default() -> Self {
        Self {
            max_connections: 24,
            ef_construction: 200,
            ef_search: 128,
            max_layers: 16,
        }
    }
}

impl HnswConfig {
    pub fn validate(&self) -> Result<(), String> {
        if !(2..=256).contains(&self.max_connections) {
            return Err(format!(
                "search.hnsw.max_connections must be within 2..=256, got {}",
                self.max_connections
            ));
        }
        if self.ef_construction == 0 || self.ef_search == 0 {
            return Err("search.hnsw.ef_construction and ef_search must be positive".into());
        }
        if !(1..=16).contains(&self.max_layers) {
            return Err(format!(
                "search.hnsw.max_layers must be within 1..=16, got {}",
                self.max_layers
            ));
        }
        Ok(())
    }
}

/// `1 − a·b` for unit vectors, clamped at 0: hnsw_rs's `DistDot` asserts `a·b ≤ 1`, which
/// rounding breaks for near-identical vectors.
#[derive(Debug, Clone, Copy, Default)]
pub struct UnitDot;

impl Distance<f32> for UnitDot {
    fn eval(&self, a: &[f32], b: &[f32]) -> f32 {
        (1.0 - dot(a, b)).max(0.0)
    }
}

/// Dot product of two embeddings.
///
/// 32 independent accumulators: an accumulator's additions form a dependency chain, so with
/// fewer the loop waits on add latency rather than filling the vector units. The lanes add in
/// the same order whatever the vector width, so the AVX2 build (chosen at run time) and the
/// portable one return the same bits.
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if crate::simd::avx2() {
        // SAFETY: the CPU supports AVX2 (`simd::avx2` is never true otherwise).
        return unsafe { dot_avx2(a, b) };
    }
    dot_lanes(a, b)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn dot_avx2(a: &[f32], b: &[f32]) -> f32 {
    dot_lanes(a, b)
}

#[inline(always)]
fn dot_lanes(a: &[f32], b: &[f32]) -> f32 {
    lanes::<f32, 32>(a, b)
}

/// `dot(q, p)` for every `p` of `ps`, appended to `out`, with the same bits as [`dot`]:
/// with AVX2 three at a time, so that each chunk of `q` is loaded once for three products
/// (one product is bound by its two loads per multiply-add, not by arithmetic).
pub fn dot_each(q: &[f32], ps: &[&[f32]], out: &mut Vec<f32>) {
    out.reserve(ps.len());
    #[cfg(target_arch = "x86_64")]
    if crate::simd::avx2() {
        let mut triples = ps.chunks_exact(3);
        for t in &mut triples {
            if t.iter().all(|p| p.len() == q.len()) {
                // SAFETY: the CPU supports AVX2 (`simd::avx2`); the three are as long as `q`.
                out.extend(unsafe { avx2::dot3(q, [t[0], t[1], t[2]]) });
            } else {
                out.extend(t.iter().map(|p| dot(q, p)));
            }
        }
        out.extend(triples.remainder().iter().map(|p| dot(q, p)));
        return;
    }
    out.extend(ps.iter().map(|p| dot_lanes(q, p)));
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::{
        __m256, _mm_add_ps, _mm_add_ss, _mm_cvtss_f32, _mm_movehl_ps, _mm_shuffle_ps,
        _mm256_add_ps, _mm256_castps256_ps128, _mm256_extractf128_ps, _mm256_loadu_ps,
        _mm256_mul_ps, _mm256_setzero_ps,
    };

    /// [`super::lanes`] with 32 f32 lanes, for `q` against three vectors of its length:
    /// lane `8r + i` of a product lives in lane `i` of register `r`, the products and sums
    /// are the same IEEE operations in the same order (no fused multiply-add), and the
    /// pairwise reduction adds the same lanes, so the bits are those of [`super::dot`].
    ///
    /// # Safety
    /// The CPU must support AVX2; each of `p` must be as long as `q`.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn dot3(q: &[f32], p: [&[f32]; 3]) -> [f32; 3] {
        const L: usize = 32;
        let n = q.len();
        debug_assert!(p.iter().all(|p| p.len() == n));
        let chunks = n / L;
        let mut acc: [[__m256; 4]; 3] = [[_mm256_setzero_ps(); 4]; 3];
        let qp = q.as_ptr();
        let pp = [p[0].as_ptr(), p[1].as_ptr(), p[2].as_ptr()];
        for c in 0..chunks {
            for r in 0..4 {
                let at = c * L + r * 8;
                // SAFETY: at + 8 ≤ chunks · 32 ≤ n, the length of `q` and of each `p`.
                unsafe {
                    let x = _mm256_loadu_ps(qp.add(at));
                    for (acc, p) in acc.iter_mut().zip(pp) {
                        acc[r] =
                            _mm256_add_ps(acc[r], _mm256_mul_ps(x, _mm256_loadu_ps(p.add(at))));
                    }
                }
            }
        }
        let mut out = [0f32; 3];
        for ((acc, p), sum) in acc.iter().zip(p).zip(&mut out) {
            // Widths 16 and 8: registers pairwise; 4, 2, 1: inside the one left.
            let a = _mm256_add_ps(_mm256_add_ps(acc[0], acc[2]), _mm256_add_ps(acc[1], acc[3]));
            let four = _mm_add_ps(_mm256_castps256_ps128(a), _mm256_extractf128_ps(a, 1));
            let two = _mm_add_ps(four, _mm_movehl_ps(four, four));
            let one = _mm_add_ss(two, _mm_shuffle_ps(two, two, 1));
            let mut s = _mm_cvtss_f32(one);
            for (x, y) in q[chunks * L..].iter().zip(&p[chunks * L..]) {
                s += x * y;
            }
            *sum = s;
        }
        out
    }
}

/// What a lane-wise dot product accumulates in.
trait Accumulator: Copy + Default + std::ops::AddAssign {
    fn product(x: f32, y: f32) -> Self;
}

impl Accumulator for f32 {
    #[inline(always)]
    fn product(x: f32, y: f32) -> Self {
        x * y
    }
}

impl Accumulator for f64 {
    #[inline(always)]
    fn product(x: f32, y: f32) -> Self {
        f64::from(x) * f64::from(y)
    }
}

/// `L` independent accumulators over the common length, summed pairwise, then the remainder.
#[inline(always)]
fn lanes<A: Accumulator, const L: usize>(a: &[f32], b: &[f32]) -> A {
    let n = a.len().min(b.len());
    let mut acc = [A::default(); L];
    let (ca, cb) = (a[..n].chunks_exact(L), b[..n].chunks_exact(L));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for i in 0..L {
            acc[i] += A::product(x[i], y[i]);
        }
    }
    // Pairwise: a running sum over the lanes would be a chain of L − 1 dependent additions,
    // which dominates the short (sketch) vectors.
    let mut width = L / 2;
    while width > 0 {
        for i in 0..width {
            let upper = acc[i + width];
            acc[i] += upper;
        }
        width /= 2;
    }
    let mut sum = acc[0];
    for (x, y) in ra.iter().zip(rb) {
        sum += A::product(*x, *y);
    }
    sum
}

/// Dot product accumulated in f64 (the sketch's projections, whose residual norms must not
/// lose the small remainder of `|p|² − |Bp|²`): 16 lanes, AVX2 chosen at run time, the same
/// bits either way.
pub fn dot_wide(a: &[f32], b: &[f32]) -> f64 {
    #[cfg(target_arch = "x86_64")]
    if crate::simd::avx2() {
        // SAFETY: the CPU supports AVX2 (`simd::avx2` is never true otherwise).
        return unsafe { dot_wide_avx2(a, b) };
    }
    dot_wide_lanes(a, b)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn dot_wide_avx2(a: &[f32], b: &[f32]) -> f64 {
    dot_wide_lanes(a, b)
}

#[inline(always)]
fn dot_wide_lanes(a: &[f32], b: &[f32]) -> f64 {
    lanes::<f64, 16>(a, b)
}

/// Rows up to this dimension are widened on the stack (the shipped GAT's is 1024).
const STACK_ROW: usize = 1024;

/// Embeddings by slot, plus the HNSW graph over them when fast mode takes HNSW candidates.
pub struct DenseIndex {
    dim: usize,
    config: HnswConfig,
    /// Row-major, `dim` half-precision values per slot.
    matrix: Vec<f16>,
    hnsw: Option<Hnsw<'static, f32, UnitDot>>,
    slots: usize,
}

impl std::fmt::Debug for DenseIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DenseIndex")
            .field("dim", &self.dim)
            .field("slots", &self.slots)
            .finish_non_exhaustive()
    }
}

impl DenseIndex {
    /// `graph`: whether to keep an HNSW graph for [`candidates`](Self::candidates).
    pub fn new(dim: usize, config: HnswConfig, capacity: usize, graph: bool) -> Self {
        let hnsw = graph.then(|| new_hnsw(&config, capacity));
        Self {
            dim,
            config,
            matrix: Vec::with_capacity(capacity * dim),
            hnsw,
            slots: 0,
        }
    }

    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Whether an HNSW graph is kept over the slots.
    pub fn has_graph(&self) -> bool {
        self.hnsw.is_some()
    }

    /// Slots pushed so far.
    pub fn len(&self) -> usize {
        self.slots
    }

    pub fn is_empty(&self) -> bool {
        self.slots == 0
    }

    /// Appends the embedding of the next slot (the caller checks the dimension).
    pub fn push(&mut self, embedding: &[f32]) -> usize {
        let slot = self.slots;
        self.append(embedding);
        if let Some(hnsw) = &self.hnsw {
            hnsw.insert_slice((embedding, slot));
        }
        self.slots += 1;
        slot
    }

    /// Appends many embeddings, inserting them into the HNSW graph in parallel.
    pub fn extend(&mut self, embeddings: &[Vec<f32>]) {
        let first = self.slots;
        for e in embeddings {
            self.append(e);
        }
        if let Some(hnsw) = &self.hnsw {
            let items: Vec<(&[f32], usize)> = embeddings
                .iter()
                .enumerate()
                .map(|(i, e)| (e.as_slice(), first + i))
                .collect();
            hnsw.parallel_insert_slice(&items);
        }
        self.slots += embeddings.len();
    }

    /// Rounds `embedding` to half precision onto the end of the matrix.
    fn append(&mut self, embedding: &[f32]) {
        let start = self.matrix.len();
        self.matrix.resize(start + embedding.len(), f16::ZERO);
        self.matrix[start..].convert_from_f32_slice(embedding);
    }

    fn row(&self, slot: usize) -> &[f16] {
        &self.matrix[slot * self.dim..(slot + 1) * self.dim]
    }

    /// The slot's stored embedding, widened to f32 (a copy).
    pub fn embedding(&self, slot: usize) -> Vec<f32> {
        self.row(slot).to_f32_vec()
    }

    /// `f` over the slot's widened embedding, on the stack for rows up to [`STACK_ROW`].
    fn with_row<R>(&self, slot: usize, f: impl FnOnce(&[f32]) -> R) -> R {
        let row = self.row(slot);
        if row.len() <= STACK_ROW {
            let mut buf = [0f32; STACK_ROW];
            let wide = &mut buf[..row.len()];
            row.convert_to_f32_slice(wide);
            f(wide)
        } else {
            f(&row.to_f32_vec())
        }
    }

    /// [`dot`] of `query` with the slot's stored embedding.
    pub fn dot(&self, query: &[f32], slot: usize) -> f32 {
        self.with_row(slot, |p| dot(query, p))
    }

    pub fn cosine(&self, query: &[f32], slot: usize) -> f64 {
        f64::from(self.dot(query, slot))
    }

    /// Up to `limit` nearest slots with their cosine (approximate; none without a graph).
    pub fn candidates(&self, query: &[f32], limit: usize) -> Vec<(usize, f64)> {
        let Some(hnsw) = self.hnsw.as_ref().filter(|_| self.slots > 0 && limit > 0) else {
            return Vec::new();
        };
        let ef = self.config.ef_search.max(limit);
        hnsw.search(query, limit, ef)
            .into_iter()
            .filter(|n| n.d_id < self.slots)
            .map(|n| (n.d_id, self.cosine(query, n.d_id)))
            .collect()
    }

    /// Heap bytes per slot: our half-precision matrix row, plus hnsw_rs's own f32 copy and
    /// neighbour lists.
    pub fn bytes_per_slot(&self) -> usize {
        let row = self.dim * size_of::<f16>();
        match self.hnsw {
            Some(_) => row + self.dim * 4 + self.config.max_connections * 2 * 16,
            None => row,
        }
    }
}

pub(super) fn new_hnsw(config: &HnswConfig, capacity: usize) -> Hnsw<'static, f32, UnitDot> {
    let mut hnsw = Hnsw::new(
        config.max_connections,
        capacity.max(1024),
        config.max_layers,
        config.ef_construction,
        UnitDot,
    );
    hnsw.set_searching_mode(false);
    hnsw
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dot_matches_a_wide_reference_and_every_build_gives_the_same_bits() {
        for n in [0usize, 1, 7, 31, 32, 33, 100, 1024] {
            let a: Vec<f32> = (0..n)
                .map(|i| ((i * 37 % 101) as f32 - 50.0) / 64.0)
                .collect();
            let b: Vec<f32> = (0..n)
                .map(|i| ((i * 53 % 97) as f32 - 48.0) / 32.0)
                .collect();
            let wide: f64 = a
                .iter()
                .zip(&b)
                .map(|(x, y)| f64::from(*x) * f64::from(*y))
                .sum();
            let got = dot(&a, &b);
            assert!(
                (f64::from(got) - wide).abs() < 1e-4 * (1.0 + wide.abs()),
                "{n}"
            );
            assert_eq!(got.to_bits(), dot_lanes(&a, &b).to_bits(), "{n}");
        }
        assert_eq!(
            dot(&[1.0, 2.0, 3.0], &[4.0, 5.0]),
            14.0,
            "the shorter length"
        );
        for n in [0usize, 5, 16, 17, 64, 1000] {
            let a: Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin()).collect();
            let b: Vec<f32> = (0..n).map(|i| (i as f32 * 0.11).cos()).collect();
            let wide: f64 = a
                .iter()
                .zip(&b)
                .map(|(x, y)| f64::from(*x) * f64::from(*y))
                .sum();
            let got = dot_wide(&a, &b);
            assert!((got - wide).abs() < 1e-12 * (1.0 + wide.abs()), "{n}");
            assert_eq!(got.to_bits(), dot_wide_lanes(&a, &b).to_bits(), "{n}");
        }
    }

    #[test]
    fn rows_are_stored_in_half_precision_and_scored_from_the_stored_values() {
        for dim in [3usize, 384, 1024, 1500] {
            let mut dense = DenseIndex::new(dim, HnswConfig::default(), 2, false);
            let e: Vec<f32> = (0..dim).map(|i| (i as f32 * 0.731).sin() * 0.05).collect();
            let slot = dense.push(&e);
            let stored = dense.embedding(slot);
            // Each value is the nearest f16 (round to nearest even), widened exactly.
            for (x, y) in e.iter().zip(&stored) {
                assert_eq!(y.to_bits(), f16::from_f32(*x).to_f32().to_bits());
                assert!(
                    (x - y).abs() <= x.abs() * 2f32.powi(-11) + 1e-7,
                    "{x} vs {y}"
                );
            }
            // Rounding twice changes nothing (compaction re-pushes stored rows).
            let again = dense.push(&stored);
            assert_eq!(dense.embedding(again), stored);
            let q: Vec<f32> = (0..dim).map(|i| (i as f32 * 0.37).cos()).collect();
            assert_eq!(dense.dot(&q, slot).to_bits(), dot(&q, &stored).to_bits());
            assert_eq!(dense.cosine(&q, slot), f64::from(dot(&q, &stored)));
            assert_eq!(dense.bytes_per_slot(), 2 * dim);
        }
    }

    #[test]
    fn dot_each_gives_the_bits_of_dot() {
        for n in [0usize, 1, 31, 32, 33, 384, 1000] {
            let q: Vec<f32> = (0..n).map(|i| (i as f32 * 0.29).sin()).collect();
            // Seven vectors: two full triples and one left over; one of another length.
            let ps: Vec<Vec<f32>> = (0..7)
                .map(|j| {
                    let len = if j == 4 { n / 2 } else { n };
                    (0..len)
                        .map(|i| ((i * (j + 3)) as f32 * 0.13).cos())
                        .collect()
                })
                .collect();
            let refs: Vec<&[f32]> = ps.iter().map(Vec::as_slice).collect();
            let mut got = vec![9.0];
            dot_each(&q, &refs, &mut got);
            let want: Vec<u32> = std::iter::once(9.0f32)
                .chain(refs.iter().map(|p| dot(&q, p)))
                .map(f32::to_bits)
                .collect();
            assert_eq!(
                got.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                want,
                "{n}"
            );
            let portable: Vec<u32> = refs.iter().map(|p| dot_lanes(&q, p).to_bits()).collect();
            assert_eq!(portable, want[1..], "{n}");
        }
    }
}
