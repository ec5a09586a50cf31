//! Which vector kernels this process runs: AVX2 (and FMA) where the CPU has them, else the
//! portable loops; `T2G_SIMD=off` forces the portable loops on any CPU.
//!
//! Every kernel chosen here has a portable twin of the project's own that performs the same
//! IEEE operations in the same order (`search::dense` sums its lanes in a fixed order, and
//! `encode::gat::packed` computes each output as one fused multiply-add chain over `k`), so
//! the choice changes speed, never results: the same bits on an AVX-512 Xeon, an AVX2-only
//! EPYC, an aarch64 machine or with `T2G_SIMD=off`. The switch exists so that the portable
//! loops are tested on every machine (CI runs the suite both ways) and so that a suspected
//! kernel bug can be ruled out in production without a rebuild.
//!
//! The variable is read once, at the first kernel call. It is not configuration (a
//! `T2G_SECTION__KEY` setting) because kernels run in places that have no configuration:
//! `t2g graph`, `t2g eval`, benches and tests.

use std::sync::OnceLock;

/// The variable that forces the portable kernels.
pub const ENV: &str = "T2G_SIMD";

/// What the kernels of this process use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernels {
    /// AVX2 with FMA: the dense dot products and the packed GAT products.
    Avx2Fma,
    /// AVX2 without FMA (no such CPU is known, but the dot products only need AVX2).
    Avx2,
    /// The portable loops: no x86-64 vector extension beyond the baseline, or `T2G_SIMD=off`.
    Portable,
}

/// How the kernels were chosen, for the start-up log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Choice {
    pub kernels: Kernels,
    /// Why: detected from the CPU, forced off, or a value of `T2G_SIMD` not understood.
    pub reason: String,
    /// `T2G_SIMD` held a value other than `auto`/`off` (it was treated as `auto`).
    pub unrecognised: Option<String>,
}

impl Kernels {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Avx2Fma => "avx2+fma",
            Self::Avx2 => "avx2",
            Self::Portable => "portable",
        }
    }
}

/// What the CPU offers, whatever `T2G_SIMD` says.
pub fn detected() -> Kernels {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            if std::arch::is_x86_feature_detected!("fma") {
                return Kernels::Avx2Fma;
            }
            return Kernels::Avx2;
        }
    }
    Kernels::Portable
}

/// Parses a `T2G_SIMD` value against what the CPU offers.
pub fn choose(value: Option<&str>, cpu: Kernels) -> Choice {
    let value = value.map(str::trim).unwrap_or("");
    match value.to_ascii_lowercase().as_str() {
        "off" | "portable" | "none" | "0" | "false" => Choice {
            kernels: Kernels::Portable,
            reason: format!("{ENV}={value}"),
            unrecognised: None,
        },
        v => Choice {
            kernels: cpu,
            reason: "detected".into(),
            unrecognised: (!matches!(v, "" | "auto" | "on" | "1" | "true"))
                .then(|| value.to_owned()),
        },
    }
}

/// The choice of this process (read once).
pub fn choice() -> &'static Choice {
    static CHOICE: OnceLock<Choice> = OnceLock::new();
    CHOICE.get_or_init(|| {
        let value = std::env::var(ENV).ok();
        choose(value.as_deref(), detected())
    })
}

/// The kernels of this process.
#[inline]
pub fn kernels() -> Kernels {
    choice().kernels
}

/// Whether the AVX2 dot products may run.
#[inline]
pub fn avx2() -> bool {
    matches!(kernels(), Kernels::Avx2Fma | Kernels::Avx2)
}

/// Whether the AVX2 + FMA products may run.
#[inline]
pub fn avx2_fma() -> bool {
    kernels() == Kernels::Avx2Fma
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn off_forces_the_portable_kernels_and_auto_keeps_the_cpus() {
        for off in ["off", "OFF", " portable ", "0", "false", "none"] {
            let c = choose(Some(off), Kernels::Avx2Fma);
            assert_eq!(c.kernels, Kernels::Portable, "{off:?}");
            assert!(c.unrecognised.is_none());
        }
        for auto in [None, Some(""), Some("auto"), Some("on"), Some("1")] {
            let c = choose(auto, Kernels::Avx2Fma);
            assert_eq!(c.kernels, Kernels::Avx2Fma, "{auto:?}");
            assert!(c.unrecognised.is_none());
            assert_eq!(choose(auto, Kernels::Portable).kernels, Kernels::Portable);
        }
        let c = choose(Some("avx512"), Kernels::Avx2);
        assert_eq!(
            c.kernels,
            Kernels::Avx2,
            "an unknown value keeps what the CPU has"
        );
        assert_eq!(c.unrecognised.as_deref(), Some("avx512"));
    }

    #[test]
    fn the_process_choice_never_exceeds_the_cpu() {
        let cpu = detected();
        match kernels() {
            Kernels::Portable => {}
            k => assert_eq!(k, cpu),
        }
        assert!(!avx2_fma() || cpu == Kernels::Avx2Fma);
    }
}
