//! In-batch InfoNCE (paper eqs. 1–3).

use candle_core::{DType, Tensor};

use super::{GatError, Result};

/// InfoNCE over `2B` embeddings `z` `[2B, D]`: rows `0..B` are anchors, rows `B..2B` their
/// positives (`p(i) = (i + B) mod 2B`). With `S_ij = <z_i, z_j>/τ`,
/// `L_i = −log(exp(S_{i,p(i)}) / Σ_{j≠i} exp(S_ij))`, and the loss is the mean over all `2B` rows.
///
/// `z` is expected L2-normalised (the encoder's output is). Returns a scalar tensor.
pub fn info_nce(z: &Tensor, temperature: f64) -> Result<Tensor> {
    let (n, _) = z.dims2()?;
    if n < 2 || n % 2 != 0 {
        return Err(GatError::InvalidInput(format!(
            "InfoNCE needs an even number ≥ 2 of embeddings (anchors then positives), got {n}"
        )));
    }
    if temperature.is_nan() || temperature <= 0.0 || temperature.is_infinite() {
        return Err(GatError::InvalidInput(format!(
            "temperature must be > 0, got {temperature}"
        )));
    }
    let b = n / 2;
    let device = z.device();
    let s = (z.matmul(&z.t()?)? / temperature)?;
    // Exclude j = i from the denominator: a large negative constant on the diagonal.
    let diag = (Tensor::eye(n, DType::F64, device)? * -1e9)?.to_dtype(z.dtype())?;
    let masked = (&s + diag)?;
    let max = masked.detach().max_keepdim(1)?;
    let lse = (masked.broadcast_sub(&max)?.exp()?.sum_keepdim(1)?.log()? + max)?; // [2B, 1]
    let positive: Vec<u32> = (0..n).map(|i| ((i + b) % n) as u32).collect();
    let positive = Tensor::from_vec(positive, (n, 1), device)?;
    let pos = s.gather(&positive, 1)?; // [2B, 1]
    Ok((lse - pos)?.mean_all()?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn loss_of(rows: &[[f64; 2]], tau: f64) -> f64 {
        let flat: Vec<f64> = rows.iter().flatten().copied().collect();
        let z = Tensor::from_vec(flat, (rows.len(), 2), &Device::Cpu).unwrap();
        info_nce(&z, tau).unwrap().to_scalar::<f64>().unwrap()
    }

    #[test]
    fn one_pair_has_zero_loss() {
        // With B = 1 the only j ≠ i is the positive itself.
        assert!(loss_of(&[[1.0, 0.0], [0.0, 1.0]], 0.07).abs() < 1e-12);
    }

    #[test]
    fn two_pairs_match_hand_computation() {
        // Anchors a0 = (1,0), a1 = (0,1); positives p0 = (0.6,0.8), p1 = (0.8,0.6); τ = 0.5.
        // Rows: 0 = a0, 1 = a1, 2 = p0, 3 = p1. Dot products:
        // <a0,a1>=0, <a0,p0>=0.6, <a0,p1>=0.8, <a1,p0>=0.8, <a1,p1>=0.6, <p0,p1>=0.96.
        let e = |x: f64| (x / 0.5f64).exp();
        let l0 = -(0.6 / 0.5) + (e(0.0) + e(0.6) + e(0.8)).ln();
        let l1 = -(0.6 / 0.5) + (e(0.0) + e(0.8) + e(0.6)).ln();
        let l2 = -(0.6 / 0.5) + (e(0.6) + e(0.8) + e(0.96)).ln();
        let l3 = -(0.6 / 0.5) + (e(0.8) + e(0.6) + e(0.96)).ln();
        let expected = (l0 + l1 + l2 + l3) / 4.0;
        let got = loss_of(&[[1.0, 0.0], [0.0, 1.0], [0.6, 0.8], [0.8, 0.6]], 0.5);
        assert!((got - expected).abs() < 1e-12, "{got} vs {expected}");
        // The numbers, for the record.
        assert!((expected - 1.2707).abs() < 1e-3, "{expected}");
    }

    #[test]
    fn rejects_odd_batches() {
        let z = Tensor::zeros((3, 2), DType::F32, &Device::Cpu).unwrap();
        assert!(info_nce(&z, 0.07).is_err());
    }
}
