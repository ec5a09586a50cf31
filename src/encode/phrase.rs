//! The phrase-encoder trait.

use super::EncodeError;

/// Turns short phrases (node phrases such as "red metal mailbox", edge phrases such as
/// "left of") into fixed-size vectors.
pub trait PhraseEncoder: Send + Sync {
    /// A stable identifier of the model and its post-processing (e.g.
    /// `"all-MiniLM-L6-v2-int8"`): it keys caches and checkpoints, so two encoders with the same
    /// id must give the same vectors.
    fn id(&self) -> &str;

    /// The length of every vector [`encode`](Self::encode) returns.
    fn dim(&self) -> usize;

    /// Encodes `phrases` in one call; the result has one vector per phrase, in order.
    ///
    /// Implementations batch internally; an empty slice gives an empty result.
    fn encode(&self, phrases: &[&str]) -> Result<Vec<Vec<f32>>, EncodeError>;

    /// Encodes one phrase.
    fn encode_one(&self, phrase: &str) -> Result<Vec<f32>, EncodeError> {
        self.encode(&[phrase])?
            .pop()
            .ok_or_else(|| EncodeError::Output("no vector returned".into()))
    }
}

impl<E: PhraseEncoder + ?Sized> PhraseEncoder for &E {
    fn id(&self) -> &str {
        (**self).id()
    }
    fn dim(&self) -> usize {
        (**self).dim()
    }
    fn encode(&self, phrases: &[&str]) -> Result<Vec<Vec<f32>>, EncodeError> {
        (**self).encode(phrases)
    }
}

impl<E: PhraseEncoder + ?Sized> PhraseEncoder for std::sync::Arc<E> {
    fn id(&self) -> &str {
        (**self).id()
    }
    fn dim(&self) -> usize {
        (**self).dim()
    }
    fn encode(&self, phrases: &[&str]) -> Result<Vec<Vec<f32>>, EncodeError> {
        (**self).encode(phrases)
    }
}

impl<E: PhraseEncoder + ?Sized> PhraseEncoder for Box<E> {
    fn id(&self) -> &str {
        (**self).id()
    }
    fn dim(&self) -> usize {
        (**self).dim()
    }
    fn encode(&self, phrases: &[&str]) -> Result<Vec<Vec<f32>>, EncodeError> {
        (**self).encode(phrases)
    }
}
