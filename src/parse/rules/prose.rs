//! Operator prose: "a red brick church next to a small park, across the street from a gas
//! station. Behind it is a parking lot."

use std::ops::Range;

use crate::parse::rules::Context;
use crate::parse::rules::builder::Builder;
use crate::parse::rules::tokens::Token;

/// Abbreviations whose full stop does not end a sentence.
const ABBREVIATIONS: [&str; 16] = [
    "st", "ave", "inc", "dr", "co", "mr", "mrs", "ms", "jr", "sr", "ltd", "corp", "blvd", "rd",
    "no", "mt",
];

/// Sentence ranges: split at `.`, `!`, `?`, `;` (not after abbreviations).
pub fn sentences(toks: &[Token]) -> Vec<Range<usize>> {
    let mut out = Vec::new();
    let mut start = 0;
    for (i, t) in toks.iter().enumerate() {
        let stop = t.is_punct('!')
            || t.is_punct('?')
            || t.is_punct(';')
            || (t.is_punct('.')
                && !(i > 0
                    && ABBREVIATIONS.contains(&toks[i - 1].lower.as_str())
                    && toks.get(i + 1).is_some_and(|n| n.word().is_some())));
        if stop {
            if i > start {
                out.push(start..i);
            }
            start = i + 1;
        }
    }
    if start < toks.len() {
        out.push(start..toks.len());
    }
    out
}

impl Context<'_> {
    /// Parse prose: each sentence is walked on its own; "it" refers to the previous subject.
    pub fn prose(&self, toks: &[Token], b: &mut Builder) {
        let mut previous = None;
        for range in sentences(toks) {
            let clause = self.walk(&toks[range], b, previous);
            if clause.subject.is_some() {
                previous = clause.main(b).or(clause.subject);
            }
        }
    }
}
