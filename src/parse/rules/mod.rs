//! The rules: tokenizer, noun-phrase chunker, clause walker and the two description styles.

pub mod builder;
pub mod chunk;
pub mod clause;
pub mod enumeration;
pub mod prose;
pub mod signage;
pub mod tokens;

use crate::graph::Vocabulary;
use crate::parse::lexicon::{Lexicon, PhraseSet};

/// Everything the rules look words up in.
pub struct Context<'a> {
    pub vocab: &'a Vocabulary,
    pub lex: &'a Lexicon,
    /// Relation phrasings of the vocabulary ("to the left of", "across the street from").
    pub relations: &'a PhraseSet,
    /// Lexicon nouns plus every label and synonym of the vocabulary.
    pub nouns: &'a PhraseSet,
}
