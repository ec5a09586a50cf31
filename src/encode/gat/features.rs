//! Where node and edge features come from: a phrase → vector function.

/// Turns phrases (node phrases, relation strings) into fixed-size vectors.
///
/// The real implementation wraps the project's phrase encoder (all-MiniLM-L6-v2, 384-d); the id
/// is recorded in checkpoints so a model is never fed features from another encoder.
pub trait PhraseFeatures {
    /// Identifier of the underlying encoder (e.g. `"all-MiniLM-L6-v2"`).
    fn id(&self) -> &str;
    /// Length of every returned vector.
    fn dim(&self) -> usize;
    /// One vector per phrase, in order.
    fn features(&self, phrases: &[&str]) -> anyhow::Result<Vec<Vec<f32>>>;
}

impl<T: PhraseFeatures + ?Sized> PhraseFeatures for &T {
    fn id(&self) -> &str {
        (**self).id()
    }
    fn dim(&self) -> usize {
        (**self).dim()
    }
    fn features(&self, phrases: &[&str]) -> anyhow::Result<Vec<Vec<f32>>> {
        (**self).features(phrases)
    }
}

/// Adapts a closure `Fn(&[&str]) -> anyhow::Result<Vec<Vec<f32>>>` to [`PhraseFeatures`].
pub struct FnFeatures<F> {
    id: String,
    dim: usize,
    f: F,
}

impl<F> FnFeatures<F>
where
    F: Fn(&[&str]) -> anyhow::Result<Vec<Vec<f32>>>,
{
    pub fn new(id: impl Into<String>, dim: usize, f: F) -> Self {
        Self {
            id: id.into(),
            dim,
            f,
        }
    }
}

impl<F> PhraseFeatures for FnFeatures<F>
where
    F: Fn(&[&str]) -> anyhow::Result<Vec<Vec<f32>>>,
{
    fn id(&self) -> &str {
        &self.id
    }
    fn dim(&self) -> usize {
        self.dim
    }
    fn features(&self, phrases: &[&str]) -> anyhow::Result<Vec<Vec<f32>>> {
        (self.f)(phrases)
    }
}

/// Deterministic hashed bag-of-words vectors (FNV-1a, signed feature hashing, L2-normalised).
///
/// For tests, benchmarks and toy training only: it has no notion of meaning. The empty phrase
/// (and any phrase without a word character) maps to the zero vector.
#[derive(Debug, Clone)]
pub struct HashedBagOfWords {
    id: String,
    dim: usize,
}

impl HashedBagOfWords {
    pub fn new(dim: usize) -> Self {
        Self {
            id: format!("hashed-bow-{dim}"),
            dim,
        }
    }

    /// The vector of one phrase.
    pub fn vector(&self, phrase: &str) -> Vec<f32> {
        let mut v = vec![0f32; self.dim];
        for token in phrase
            .split(|c: char| !c.is_alphanumeric())
            .filter(|t| !t.is_empty())
        {
            let token = token.to_lowercase();
            // Two hashed slots per token (seeded differently) make collisions less destructive.
            for seed in [0xcbf2_9ce4_8422_2325u64, 0x9e37_79b9_7f4a_7c15] {
                let h = fnv1a(seed, token.as_bytes());
                let slot = (h % self.dim as u64) as usize;
                let sign = if h >> 63 == 0 { 1.0 } else { -1.0 };
                v[slot] += sign;
            }
        }
        let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        if norm > 0.0 {
            v.iter_mut().for_each(|x| *x /= norm);
        }
        v
    }
}

fn fnv1a(seed: u64, bytes: &[u8]) -> u64 {
    let mut h = seed;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    // Final avalanche so the top bit (the sign) depends on every byte.
    h ^= h >> 33;
    h = h.wrapping_mul(0xff51_afd7_ed55_8ccd);
    h ^ (h >> 33)
}

impl PhraseFeatures for HashedBagOfWords {
    fn id(&self) -> &str {
        &self.id
    }
    fn dim(&self) -> usize {
        self.dim
    }
    fn features(&self, phrases: &[&str]) -> anyhow::Result<Vec<Vec<f32>>> {
        Ok(phrases.iter().map(|p| self.vector(p)).collect())
    }
}

/// The project's phrase encoder as GAT input features.
pub struct EncoderFeatures<E>(pub E);

impl<E: crate::encode::PhraseEncoder> PhraseFeatures for EncoderFeatures<E> {
    fn id(&self) -> &str {
        self.0.id()
    }
    fn dim(&self) -> usize {
        self.0.dim()
    }
    fn features(&self, phrases: &[&str]) -> anyhow::Result<Vec<Vec<f32>>> {
        Ok(self.0.encode(phrases)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hashed_bow_is_deterministic_normalised_and_case_insensitive() {
        let f = HashedBagOfWords::new(64);
        let a = f.vector("Red metal mailbox");
        assert_eq!(a, f.vector("red, metal MAILBOX"));
        let norm: f32 = a.iter().map(|x| x * x).sum::<f32>().sqrt();
        assert!((norm - 1.0).abs() < 1e-6);
        assert!(f.vector("").iter().all(|&x| x == 0.0));
        assert_ne!(a, f.vector("green tree"));
    }

    #[test]
    fn closures_adapt_to_phrase_features() {
        let f = FnFeatures::new("const", 2, |p: &[&str]| Ok(vec![vec![1.0, 0.0]; p.len()]));
        assert_eq!(f.id(), "const");
        assert_eq!(f.features(&["a", "b"]).unwrap().len(), 2);
    }
}
