//! Fitting the confidence model ([`crate::search::confidence`]): L2-regularised logistic
//! regression on standardised features, by full-batch gradient descent (a few thousand
//! samples and a dozen features: deterministic and quick).

use crate::search::confidence::Logistic;

/// Fits `P(correct | x)`. `names` label the columns of `x`; `l2` is the penalty on the
/// weights (not the bias), per sample.
pub fn fit_logistic(names: &[&str], x: &[Vec<f64>], y: &[bool], l2: f64) -> Logistic {
    let n = x.len().max(1) as f64;
    let d = names.len();
    let mut mean = vec![0.0; d];
    let mut std = vec![0.0; d];
    for row in x {
        for (m, v) in mean.iter_mut().zip(row) {
            *m += v / n;
        }
    }
    for row in x {
        for ((s, v), m) in std.iter_mut().zip(row).zip(&mean) {
            *s += (v - m) * (v - m) / n;
        }
    }
    // A constant column gets unit scale (its weight then stays ~0 under the penalty).
    let std: Vec<f64> = std
        .into_iter()
        .map(|v| if v.sqrt() > 1e-12 { v.sqrt() } else { 1.0 })
        .collect();
    let z: Vec<Vec<f64>> = x
        .iter()
        .map(|row| {
            row.iter()
                .zip(&mean)
                .zip(&std)
                .map(|((v, m), s)| (v - m) / s)
                .collect()
        })
        .collect();
    let positives = y.iter().filter(|&&b| b).count() as f64;
    let prior = ((positives + 0.5) / (n + 1.0)).clamp(1e-6, 1.0 - 1e-6);
    let mut bias = (prior / (1.0 - prior)).ln();
    let mut w = vec![0.0; d];
    // Standardised features keep the curvature near 1/4: a fixed step of 1 converges.
    let step = 1.0;
    for _ in 0..3000 {
        let mut grad_w = vec![0.0; d];
        let mut grad_b = 0.0;
        for (row, &label) in z.iter().zip(y) {
            let s = bias + row.iter().zip(&w).map(|(a, b)| a * b).sum::<f64>();
            let p = 1.0 / (1.0 + (-s).exp());
            let err = p - f64::from(u8::from(label));
            grad_b += err / n;
            for (g, v) in grad_w.iter_mut().zip(row) {
                *g += err * v / n;
            }
        }
        let mut moved = grad_b.abs();
        bias -= step * grad_b;
        for ((wi, g), _) in w.iter_mut().zip(&grad_w).zip(0..d) {
            let g = g + l2 * *wi;
            moved = moved.max(g.abs());
            *wi -= step * g;
        }
        if moved < 1e-7 {
            break;
        }
    }
    Logistic {
        features: names.iter().map(|s| (*s).to_owned()).collect(),
        mean,
        std,
        weights: w,
        bias,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_known_logistic_law() {
        // y ~ Bernoulli(σ(2·x0 − 1)); x1 is noise. Deterministic pseudo-random draws.
        let mut state = 7_u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let (mut x, mut y) = (vec![], vec![]);
        for _ in 0..4000 {
            let (a, b) = (next() * 2.0 - 1.0, next());
            let p = 1.0 / (1.0 + (-(2.0 * a - 1.0)).exp());
            x.push(vec![a, b]);
            y.push(next() < p);
        }
        let m = fit_logistic(&["a", "b"], &x, &y, 0.0);
        // Back to raw units: w/std.
        let wa = m.weights[0] / m.std[0];
        let wb = m.weights[1] / m.std[1];
        assert!((wa - 2.0).abs() < 0.35, "slope {wa}");
        assert!(wb.abs() < 0.5, "noise slope {wb}");
        let p0 = m.probability(&[0.0, 0.5]);
        assert!(
            (p0 - 1.0 / (1.0 + 1.0_f64.exp())).abs() < 0.05,
            "P at 0: {p0}"
        );
    }
}
