//! Weight matrices of the inference path packed once for small-batch products.
//!
//! A query embeds one graph of ~16 nodes: candle's CPU matmul (the `gemm` crate) then packs
//! the whole right-hand side into a fresh buffer on every call (1.5 MB for the first layer,
//! 4 MB for the last layer's heads, 1 MB for the output projection), so each query read its
//! weights twice, wrote them once and page-faulted the buffers in: about half of the GAT's
//! time. [`PackedMatrix`] keeps the right-hand side in a panel layout from the start and
//! multiplies without copying.
//!
//! **Results that do not depend on the machine's cache sizes or on the batch.** Each output
//! element is one chain over `k` in order, starting from zero:
//! - the AVX2 + FMA kernels below (any x86-64 CPU with both: Intel and AMD alike) round once
//!   per step, `acc = fma(a, b, acc)`, 16 columns at a time;
//! - the portable kernel (no AVX2 or FMA, aarch64, or `T2G_SIMD=off`, see [`crate::simd`])
//!   multiplies, then adds, `acc = acc + a·b`, which every target vectorises without FMA.
//!   Emulating a fused multiply-add there (`f32::mul_add` calls `fmaf` where the target
//!   has no FMA) made a graph's forward 46× slower (20.8 ms instead of 0.45 ms).
//!
//! So each kernel gives the same bits on every machine that runs it, and a row's result
//! depends on that row alone: a graph embeds to the same bits alone or in any batch
//! (`service::embed_queue` and the first-layer row cache rely on it). Against an exact
//! product each errs by at most the classic bound of a length-`k` sum, `γₖ·Σ|aᵢbᵢ|` with
//! `γₖ = k·u / (1 − k·u)`, `u` = 2⁻²⁴, so the two kernels agree within twice that, as does
//! candle: `gemm` picks its kernel and its k-blocking at run time from the CPU's features and
//! cache sizes, so its order is not one to rely on. The tests check all three bounds.

use candle_core::{DType, Device, Tensor};

use super::Result;

/// Columns per panel: two AVX2 vectors.
const PANEL: usize = 16;

/// A `[k, n]` matrix packed in column panels of [`PANEL`] (the last one zero-padded):
/// panel `q` holds rows `0..k` of columns `16q..16q + 16`, each row's 16 values contiguous.
pub struct PackedMatrix {
    k: usize,
    n: usize,
    panels: Vec<f32>,
}

impl std::fmt::Debug for PackedMatrix {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PackedMatrix")
            .field("k", &self.k)
            .field("n", &self.n)
            .finish_non_exhaustive()
    }
}

impl PackedMatrix {
    /// Packs a 2-D tensor (any dtype or device; kept in f32 on the CPU).
    pub fn new(t: &Tensor) -> Result<Self> {
        let tensor = t
            .to_device(&Device::Cpu)?
            .to_dtype(DType::F32)?
            .contiguous()?;
        let (k, n) = tensor.dims2()?;
        let rows = tensor.to_vec2::<f32>()?;
        let count = n.div_ceil(PANEL);
        let mut panels = vec![0f32; count * k * PANEL];
        for (p, row) in rows.iter().enumerate() {
            for (q, cols) in row.chunks(PANEL).enumerate() {
                let at = (q * k + p) * PANEL;
                panels[at..at + cols.len()].copy_from_slice(cols);
            }
        }
        Ok(Self { k, n, panels })
    }

    pub fn n(&self) -> usize {
        self.n
    }

    /// `a · self` for `a` `[m, k]` row-major: `[m, n]` row-major, with the AVX2 + FMA
    /// kernels where the process uses them ([`crate::simd`]), else the portable one (within
    /// rounding of each other; see the module docs).
    pub fn matmul(&self, a: &[f32], m: usize) -> Result<Vec<f32>> {
        self.matmul_with(a, m, crate::simd::avx2_fma())
    }

    /// [`Self::matmul`] with the kernel chosen by the caller (`simd` is ignored where the CPU
    /// lacks AVX2 or FMA): the tests compare the two on every machine.
    fn matmul_with(&self, a: &[f32], m: usize, simd: bool) -> Result<Vec<f32>> {
        if a.len() != m * self.k {
            return Err(super::GatError::InvalidInput(format!(
                "matmul: {} values for a [{m}, {}] matrix",
                a.len(),
                self.k
            )));
        }
        let mut out = vec![0f32; m * self.n];
        if m == 0 || self.n == 0 {
            return Ok(out);
        }
        #[cfg(target_arch = "x86_64")]
        if simd && crate::simd::detected() == crate::simd::Kernels::Avx2Fma {
            // SAFETY: the CPU has AVX2 and FMA (checked just above); the slice lengths the
            // kernels index by are checked in `fma::matmul`.
            unsafe { fma::matmul(a, m, self.k, &self.panels, self.n, &mut out) };
            return Ok(out);
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = simd;
        portable(a, m, self.k, &self.panels, self.n, &mut out);
        Ok(out)
    }
}

/// `out[m, n] = a[m, k] · b` with `b` packed as in [`PackedMatrix`]: row by row and panel by
/// panel, every output a chain over `k` in order from zero of a product and a sum, each
/// rounded (the 16 columns of a panel vectorise with SSE2, NEON or whatever the target has).
fn portable(a: &[f32], m: usize, k: usize, panels: &[f32], n: usize, out: &mut [f32]) {
    if k == 0 {
        return;
    }
    for (row, out_row) in a.chunks_exact(k).zip(out.chunks_exact_mut(n)).take(m) {
        for (q, panel) in panels.chunks_exact(k * PANEL).enumerate() {
            let mut acc = [0f32; PANEL];
            for (&x, b) in row.iter().zip(panel.chunks_exact(PANEL)) {
                for (acc, &b) in acc.iter_mut().zip(b) {
                    *acc += x * b;
                }
            }
            let col = q * PANEL;
            let end = (col + PANEL).min(n);
            out_row[col..end].copy_from_slice(&acc[..end - col]);
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod fma {
    use std::arch::x86_64::{
        __m256, _mm256_fmadd_ps, _mm256_loadu_ps, _mm256_set1_ps, _mm256_setzero_ps,
        _mm256_storeu_ps,
    };

    use super::PANEL;

    /// Rows per tile of the many-row kernel: 12 accumulators, two panel vectors and a
    /// broadcast fill the 16 AVX registers.
    const ROWS: usize = 6;
    /// Panels per pass of the one-row kernel: 8 independent accumulators hide the FMA latency
    /// that a single panel's two would wait on.
    const PANELS: usize = 4;

    /// `out[m, n] = a[m, k] · b` with `b` packed as in [`super::PackedMatrix`]; every output
    /// is one FMA chain over `k` in order from zero.
    ///
    /// # Safety
    /// The CPU must support AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn matmul(
        a: &[f32],
        m: usize,
        k: usize,
        panels: &[f32],
        n: usize,
        out: &mut [f32],
    ) {
        let count = n.div_ceil(PANEL);
        assert!(a.len() >= m * k && panels.len() >= count * k * PANEL && out.len() >= m * n);
        let mut q = 0;
        if m == 1 {
            while q + PANELS <= count {
                // SAFETY: panels q..q + PANELS exist (loop condition, assert above).
                unsafe { row_panels::<PANELS>(a, k, panels, q, n, out) };
                q += PANELS;
            }
        }
        // Panel-major: a panel (k × 64 bytes) stays in L1 while every row tile passes over it.
        while q < count {
            let mut r = 0;
            while r + ROWS <= m {
                // SAFETY: rows r..r + ROWS and panel q exist.
                unsafe { tile::<ROWS>(a, k, r, panels, q, n, out) };
                r += ROWS;
            }
            // The last rows in one tile too: row by row, a panel's two accumulators would
            // wait on each other's FMA latency (a quarter of the throughput).
            // SAFETY: rows r..m and panel q exist.
            unsafe {
                match m - r {
                    0 => {}
                    1 => tile::<1>(a, k, r, panels, q, n, out),
                    2 => tile::<2>(a, k, r, panels, q, n, out),
                    3 => tile::<3>(a, k, r, panels, q, n, out),
                    4 => tile::<4>(a, k, r, panels, q, n, out),
                    _ => tile::<5>(a, k, r, panels, q, n, out),
                }
            }
            q += 1;
        }
    }

    /// Rows `r..r + R` against panel `q`.
    ///
    /// # Safety
    /// AVX2 and FMA; rows `r..r + R` of `a` (`k` values each) and panel `q` exist.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn tile<const R: usize>(
        a: &[f32],
        k: usize,
        r: usize,
        panels: &[f32],
        q: usize,
        n: usize,
        out: &mut [f32],
    ) {
        debug_assert!(a.len() >= (r + R) * k && panels.len() >= (q + 1) * k * PANEL);
        let mut acc = [[_mm256_setzero_ps(); 2]; R];
        // Raw pointers: four bounds checks per step cost as much as the loads themselves.
        let panel = unsafe { panels.as_ptr().add(q * k * PANEL) };
        let rows = unsafe { a.as_ptr().add(r * k) };
        for p in 0..k {
            // SAFETY: p < k, so the 16 values at p·16 lie inside panel q, and row i's value
            // p inside `a` (the caller's guarantee).
            unsafe {
                let at = panel.add(p * PANEL);
                let (b0, b1) = (_mm256_loadu_ps(at), _mm256_loadu_ps(at.add(8)));
                for (i, acc) in acc.iter_mut().enumerate() {
                    let x = _mm256_set1_ps(*rows.add(i * k + p));
                    acc[0] = _mm256_fmadd_ps(x, b0, acc[0]);
                    acc[1] = _mm256_fmadd_ps(x, b1, acc[1]);
                }
            }
        }
        for (i, acc) in acc.iter().enumerate() {
            store(acc, &mut out[(r + i) * n..(r + i + 1) * n], q * PANEL);
        }
    }

    /// Row 0 against panels `q..q + P`.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn row_panels<const P: usize>(
        a: &[f32],
        k: usize,
        panels: &[f32],
        q: usize,
        n: usize,
        out: &mut [f32],
    ) {
        let mut acc = [[_mm256_setzero_ps(); 2]; P];
        let block = &panels[q * k * PANEL..(q + P) * k * PANEL];
        for (p, &x) in a[..k].iter().enumerate() {
            let x = _mm256_set1_ps(x);
            for (j, acc) in acc.iter_mut().enumerate() {
                // SAFETY: p < k and j < P, so the 16 values lie inside `block`.
                let (b0, b1) = unsafe {
                    let at = block.as_ptr().add((j * k + p) * PANEL);
                    (_mm256_loadu_ps(at), _mm256_loadu_ps(at.add(8)))
                };
                acc[0] = _mm256_fmadd_ps(x, b0, acc[0]);
                acc[1] = _mm256_fmadd_ps(x, b1, acc[1]);
            }
        }
        for (j, acc) in acc.iter().enumerate() {
            store(acc, &mut out[..n], (q + j) * PANEL);
        }
    }

    /// Writes a panel's 16 sums to `row[col..]`, dropping the padding past the row's end.
    #[target_feature(enable = "avx2,fma")]
    fn store(acc: &[__m256; 2], row: &mut [f32], col: usize) {
        let mut sums = [0f32; PANEL];
        // SAFETY: `sums` holds 16 floats.
        unsafe {
            _mm256_storeu_ps(sums.as_mut_ptr(), acc[0]);
            _mm256_storeu_ps(sums.as_mut_ptr().add(8), acc[1]);
        }
        let end = (col + PANEL).min(row.len());
        row[col..end].copy_from_slice(&sums[..end - col]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic pseudo-random matrix in [-scale, scale).
    fn matrix(rows: usize, cols: usize, seed: u64, scale: f32) -> Vec<f32> {
        let mut s = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (0..rows * cols)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0) * scale
            })
            .collect()
    }

    /// The inference path's shapes (first layer, last layer's heads and attention columns,
    /// output projection), odd widths and an empty inner dimension.
    const SHAPES: [(usize, usize); 7] = [
        (384, 1032),
        (1024, 256),
        (256, 1024),
        (1024, 8),
        (7, 5),
        (33, 70),
        (0, 3),
    ];
    const ROWS: [usize; 9] = [1, 2, 3, 4, 5, 6, 16, 17, 65];

    /// Exact products (f64; its own error is ~2⁻⁵³ relative, nothing beside f32's) and
    /// `Σ|aᵢbᵢ|`, the scale of the rounding bound.
    fn reference(a: &[f32], b: &[f32], m: usize, k: usize, n: usize) -> (Vec<f64>, Vec<f64>) {
        let mut exact = vec![0f64; m * n];
        let mut scale = vec![0f64; m * n];
        for i in 0..m {
            for p in 0..k {
                let x = f64::from(a[i * k + p]);
                for j in 0..n {
                    let y = f64::from(b[p * n + j]);
                    exact[i * n + j] += x * y;
                    scale[i * n + j] += (x * y).abs();
                }
            }
        }
        (exact, scale)
    }

    /// The rounding bound of a length-`k` f32 sum of products, `γₖ · Σ|aᵢbᵢ|` with
    /// `γₖ = k·u / (1 − k·u)`, `u` = 2⁻²⁴ (Higham, *Accuracy and Stability of Numerical
    /// Algorithms*, §3.1: it holds for any order of summation, fused or not), plus the f64
    /// reference's own bound.
    fn bound(k: usize, scale: f64) -> f64 {
        let gamma = |u: f64| {
            let ku = k as f64 * u;
            ku / (1.0 - ku)
        };
        (gamma(f64::from(f32::EPSILON) / 2.0) + gamma(f64::EPSILON / 2.0)) * scale
    }

    #[test]
    fn within_the_rounding_bound_of_an_exact_product_with_either_kernel() {
        let mut worst = 0f64;
        for (k, n) in SHAPES {
            let b = matrix(k, n, (k * n) as u64 + 1, 0.1);
            let tb = Tensor::from_slice(&b, (k, n), &Device::Cpu).unwrap();
            let packed = PackedMatrix::new(&tb).unwrap();
            assert_eq!(packed.n(), n);
            for m in ROWS {
                let a = matrix(m, k, m as u64, 1.0);
                let (exact, scale) = reference(&a, &b, m, k, n);
                for simd in [true, false] {
                    let got = packed.matmul_with(&a, m, simd).unwrap();
                    assert_eq!(got.len(), m * n);
                    for (i, (g, (e, s))) in got.iter().zip(exact.iter().zip(&scale)).enumerate() {
                        let err = (f64::from(*g) - e).abs();
                        assert!(
                            err <= bound(k, *s),
                            "[{m}, {k}] x [{k}, {n}] (simd {simd}), output {i}: {g} vs {e}, \
                             error {err:e} over the bound {:e}",
                            bound(k, *s)
                        );
                        if *s > 0.0 {
                            worst = worst.max(err / bound(k, *s));
                        }
                    }
                }
            }
        }
        println!("worst error: {worst:.3} of the bound");
    }

    /// candle's matmul sums in an order of `gemm`'s choosing (it depends on the CPU), so the
    /// two agree within twice the bound (each within one of the exact product), not bit for
    /// bit.
    #[test]
    fn agrees_with_candle_within_the_rounding_bound() {
        for (k, n) in SHAPES.into_iter().filter(|(k, _)| *k > 0) {
            let b = matrix(k, n, (k * n) as u64, 0.1);
            let tb = Tensor::from_slice(&b, (k, n), &Device::Cpu).unwrap();
            let packed = PackedMatrix::new(&tb).unwrap();
            for m in ROWS {
                let a = matrix(m, k, m as u64 + 7, 1.0);
                let ta = Tensor::from_slice(&a, (m, k), &Device::Cpu).unwrap();
                let want = ta.matmul(&tb).unwrap().flatten_all().unwrap();
                let want = want.to_vec1::<f32>().unwrap();
                let (_, scale) = reference(&a, &b, m, k, n);
                let got = packed.matmul(&a, m).unwrap();
                assert_eq!(got.len(), want.len());
                for (i, (g, (w, s))) in got.iter().zip(want.iter().zip(&scale)).enumerate() {
                    let diff = f64::from((g - w).abs());
                    assert!(
                        diff <= 2.0 * bound(k, *s),
                        "[{m}, {k}] x [{k}, {n}] output {i}: {g} vs candle's {w}"
                    );
                }
            }
        }
    }

    /// The property the service relies on, which holds for both kernels on every machine:
    /// a row gives the same bits alone as in any batch. And the two kernels agree within
    /// twice the rounding bound (each within one of the exact product).
    #[test]
    fn rows_are_independent_and_the_kernels_agree_within_rounding() {
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for (k, n) in SHAPES {
            let b = matrix(k, n, (k * n) as u64 + 3, 0.1);
            let packed =
                PackedMatrix::new(&Tensor::from_slice(&b, (k, n), &Device::Cpu).unwrap()).unwrap();
            for m in ROWS {
                let a = matrix(m, k, m as u64 + 11, 1.0);
                let (_, scale) = reference(&a, &b, m, k, n);
                let simd = packed.matmul_with(&a, m, true).unwrap();
                let portable = packed.matmul_with(&a, m, false).unwrap();
                for (i, (x, (y, s))) in simd.iter().zip(portable.iter().zip(&scale)).enumerate() {
                    assert!(
                        f64::from((x - y).abs()) <= 2.0 * bound(k, *s),
                        "[{m}, {k}] x [{k}, {n}] output {i}: {x} (simd) vs {y} (portable)"
                    );
                }
                for (kernel, batch) in [(true, &simd), (false, &portable)] {
                    for i in 0..m {
                        let alone = packed
                            .matmul_with(&a[i * k..(i + 1) * k], 1, kernel)
                            .unwrap();
                        assert!(
                            bits(&alone) == bits(&batch[i * n..(i + 1) * n]),
                            "[{m}, {k}] x [{k}, {n}] (simd {kernel}): row {i} alone differs \
                             from the batch"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn empty_and_mismatched_inputs() {
        let tb = Tensor::from_slice(&matrix(3, 4, 1, 1.0), (3, 4), &Device::Cpu).unwrap();
        let packed = PackedMatrix::new(&tb).unwrap();
        assert!(packed.matmul(&[], 0).unwrap().is_empty());
        assert!(packed.matmul(&[1.0, 2.0], 1).is_err());
    }
}
