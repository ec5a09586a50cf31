//! Weight matrices of the inference path packed once for small-batch products.
//!
//! A query embeds one graph of ~16 nodes: candle's CPU matmul (the `gemm` crate) then packs
//! the whole right-hand side into a fresh buffer on every call (1.5 MB for the first layer,
//! 4 MB for the last layer's heads, 1 MB for the output projection), so each query read its
//! weights twice, wrote them once and page-faulted the buffers in: about half of the GAT's
//! time. [`PackedMatrix`] keeps the right-hand side in `gemm`'s panel layout from the start
//! and multiplies without copying.
//!
//! **Same results, bit for bit.** With AVX2 and FMA, `gemm` computes every output element as
//! one fused multiply-add chain over `k` in order, starting from zero (checked for every
//! shape used here, `m` = 1‥300, against a scalar chain of `f32::mul_add`); the kernels below
//! do exactly that, so embeddings do not move by a rounding step. Without AVX2 and FMA (where
//! `gemm` takes other paths) products go through candle as before. The one product of the
//! inference path that `gemm` computes in another order for small `m` (`[N, 1024] × [1024, 8]`,
//! the last layer's attention columns) is packed too, so its bits differ from candle's by
//! rounding, but every product is now row by row: a graph embeds to the same bits alone or
//! in any batch.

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
    /// The matrix as candle holds it, for machines without AVX2 and FMA.
    tensor: Tensor,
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
        Ok(Self {
            k,
            n,
            panels,
            tensor,
        })
    }

    pub fn n(&self) -> usize {
        self.n
    }

    /// Whether each output row depends on its own input row alone, bit for bit (the AVX2
    /// and FMA kernels); candle's products, taken otherwise, may sum in an order that
    /// depends on the number of rows.
    pub fn rows_independent() -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    }

    /// `a · self` for `a` `[m, k]` row-major: `[m, n]` row-major.
    pub fn matmul(&self, a: &[f32], m: usize) -> Result<Vec<f32>> {
        if a.len() != m * self.k {
            return Err(super::GatError::InvalidInput(format!(
                "matmul: {} values for a [{m}, {}] matrix",
                a.len(),
                self.k
            )));
        }
        if m == 0 || self.n == 0 {
            return Ok(vec![0f32; m * self.n]);
        }
        #[cfg(target_arch = "x86_64")]
        if Self::rows_independent() {
            let mut out = vec![0f32; m * self.n];
            // SAFETY: the CPU has AVX2 and FMA (checked above); the slice lengths the kernels
            // index by are checked here and in `matmul_fma`.
            unsafe { fma::matmul(a, m, self.k, &self.panels, self.n, &mut out) };
            return Ok(out);
        }
        let a = Tensor::from_slice(a, (m, self.k), &Device::Cpu)?;
        Ok(a.matmul(&self.tensor)?.flatten_all()?.to_vec1::<f32>()?)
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

    /// Equal to candle's matmul bit for bit, for the inference path's shapes, odd widths,
    /// one row and many.
    #[test]
    fn equals_candle_bit_for_bit() {
        for (k, n) in [
            (384, 1032),
            (1024, 256),
            (256, 1024),
            (384, 8),
            (7, 5),
            (33, 70),
        ] {
            let b = matrix(k, n, (k * n) as u64, 0.1);
            let tb = Tensor::from_slice(&b, (k, n), &Device::Cpu).unwrap();
            let packed = PackedMatrix::new(&tb).unwrap();
            assert_eq!(packed.n(), n);
            for m in [1, 2, 3, 4, 5, 16, 17, 65] {
                let a = matrix(m, k, m as u64, 1.0);
                let ta = Tensor::from_slice(&a, (m, k), &Device::Cpu).unwrap();
                let want = ta.matmul(&tb).unwrap().flatten_all().unwrap();
                let want = want.to_vec1::<f32>().unwrap();
                let got = packed.matmul(&a, m).unwrap();
                assert_eq!(got.len(), want.len());
                let same = got
                    .iter()
                    .zip(&want)
                    .all(|(x, y)| x.to_bits() == y.to_bits());
                assert!(same, "[{m}, {k}] x [{k}, {n}] differs from candle");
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
