//! Visible text after a signage verb: "a sign reading GOTHAM", "a shop called Joe's",
//! `with the text "GOTHAM"`.

use crate::parse::rules::Context;
use crate::parse::rules::chunk::quote;
use crate::parse::rules::tokens::{Kind, Token};

/// Verbs that only introduce text when the text is quoted or capitalised: "a billboard
/// advertising Coca-Cola" yes, "signage for parking" no.
const WEAK: [&str; 5] = ["for", "displaying", "advertising", "promoting", "showing"];

/// Longest unquoted text captured.
const MAX_WORDS: usize = 6;

impl Context<'_> {
    /// At `pos` (just after a signage verb phrase starting with `verb`), read the text.
    /// Returns the quoted attribute and the index after it.
    pub fn signage_text(
        &self,
        toks: &[Token],
        mut pos: usize,
        verb: &str,
    ) -> Option<(String, usize)> {
        // "labeled with the text", "displaying the name": skip to the text itself.
        while let Some(t) = toks.get(pos) {
            let skip = t.word().is_some_and(|w| {
                matches!(w, "with" | "as" | "the" | "a" | "an" | "in")
                    || self.lex.text_nouns.contains(w)
            });
            if !skip {
                break;
            }
            pos += 1;
        }
        let first = toks.get(pos)?;
        if first.kind == Kind::Quoted {
            return Some((quote(&first.text), pos + 1));
        }
        let capitalised = first.is_capitalised() || first.kind == Kind::Number;
        if !capitalised && WEAK.contains(&verb) {
            return None;
        }
        let mut end = pos;
        let mut words = Vec::new();
        while let Some(t) = toks.get(end) {
            if words.len() >= MAX_WORDS {
                break;
            }
            let Some(w) = t.word() else { break };
            let glue = matches!(w, "of" | "&" | "the" | "and") && !words.is_empty();
            let ok = if capitalised {
                t.is_capitalised()
                    || t.kind == Kind::Number
                    || (glue && toks.get(end + 1).is_some_and(Token::is_capitalised))
            } else {
                !self.is_boundary(toks, end) && !self.is_determiner(t)
            };
            if !ok {
                break;
            }
            words.push(t.text.as_str());
            end += 1;
        }
        if words.is_empty() {
            return None;
        }
        Some((quote(&words.join(" ")), end))
    }
}
