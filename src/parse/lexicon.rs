//! Word lists for the rule-based parser, loaded from `config/lexicon.toml`.

use std::collections::{HashMap, HashSet};

use serde::Deserialize;

use crate::graph::GraphError;
use crate::parse::rules::tokens::Token;

const DEFAULT_LEXICON: &str = include_str!("../../config/lexicon.toml");

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LexiconFile {
    colours: Vec<String>,
    materials: Vec<String>,
    adjectives: Vec<String>,
    counts: Vec<String>,
    determiners: Vec<String>,
    fillers: Vec<String>,
    picture_words: Vec<String>,
    prepositions: Vec<String>,
    collectives: Vec<String>,
    collectives_kept: Vec<String>,
    nouns: Vec<String>,
    parts: Vec<String>,
    text_nouns: Vec<String>,
    mounted: Vec<String>,
    area_hosts: Vec<String>,
    surface_hosts: Vec<String>,
    with_words: Vec<String>,
    signage_verbs: Vec<String>,
    drop_clauses: Vec<String>,
    skip_verbs: Vec<String>,
    drop_phrases: Vec<String>,
    openers: Vec<String>,
    conjunctions: Vec<String>,
}

/// A set of (possibly multi-word) phrases matched greedily, longest first, against tokens.
#[derive(Debug, Clone, Default)]
pub struct PhraseSet {
    by_first: HashMap<String, Vec<Vec<String>>>,
}

impl PhraseSet {
    pub fn new<'a>(phrases: impl IntoIterator<Item = &'a str>) -> Self {
        let mut set = Self::default();
        for p in phrases {
            set.insert(p);
        }
        set
    }

    pub fn insert(&mut self, phrase: &str) {
        let words: Vec<String> = phrase
            .split_whitespace()
            .map(|w| w.to_lowercase().replace('’', "'"))
            .collect();
        let Some(first) = words.first().cloned() else {
            return;
        };
        let list = self.by_first.entry(first).or_default();
        if !list.contains(&words) {
            list.push(words);
            list.sort_by_key(|w| std::cmp::Reverse(w.len()));
        }
    }

    /// Length in tokens of the longest phrase starting at `pos` (word tokens only).
    pub fn match_at(&self, tokens: &[Token], pos: usize) -> Option<usize> {
        self.match_with(tokens, pos, |t, w| t == w)
    }

    /// Like [`PhraseSet::match_at`], but the last word may also match in plural form.
    pub fn match_at_plural(
        &self,
        tokens: &[Token],
        pos: usize,
        singular: impl Fn(&str) -> String,
    ) -> Option<usize> {
        self.match_with(tokens, pos, |t, w| {
            t == w || (t.ends_with('s') && singular(t) == w)
        })
    }

    fn match_with(
        &self,
        tokens: &[Token],
        pos: usize,
        last_eq: impl Fn(&str, &str) -> bool,
    ) -> Option<usize> {
        let first = tokens.get(pos)?.word()?;
        // A one-word plural ("trees") is looked up by its singular too.
        let candidates = self.by_first.get(first);
        let candidates = match candidates {
            Some(c) => c,
            None => return self.single_plural(first, &last_eq),
        };
        'outer: for phrase in candidates {
            if pos + phrase.len() > tokens.len() {
                continue;
            }
            for (i, w) in phrase.iter().enumerate() {
                let Some(t) = tokens[pos + i].word() else {
                    continue 'outer;
                };
                let last = i + 1 == phrase.len();
                let ok = if last && i > 0 { last_eq(t, w) } else { t == w };
                if !ok {
                    continue 'outer;
                }
            }
            return Some(phrase.len());
        }
        None
    }

    fn single_plural(&self, first: &str, last_eq: &impl Fn(&str, &str) -> bool) -> Option<usize> {
        if !first.ends_with('s') {
            return None;
        }
        let stem = first.trim_end_matches("es");
        for key in [first.trim_end_matches('s'), stem] {
            if let Some(list) = self.by_first.get(key)
                && list.iter().any(|p| p.len() == 1 && last_eq(first, &p[0]))
            {
                return Some(1);
            }
        }
        None
    }

    pub fn contains(&self, phrase: &str) -> bool {
        let words: Vec<&str> = phrase.split_whitespace().collect();
        words.first().is_some_and(|f| {
            self.by_first.get(*f).is_some_and(|l| {
                l.iter()
                    .any(|p| p.iter().map(String::as_str).eq(words.iter().copied()))
            })
        })
    }
}

/// The parser's word lists (see `config/lexicon.toml` for what each list means).
#[derive(Debug, Clone)]
pub struct Lexicon {
    pub modifiers: HashSet<String>,
    pub counts: HashSet<String>,
    pub determiners: HashSet<String>,
    pub fillers: HashSet<String>,
    /// Fillers about the picture, not the place ("visible", "background"): dropped.
    pub picture_words: HashSet<String>,
    /// Prepositions: never heads; outside a relation phrase they are skipped.
    pub prepositions: HashSet<String>,
    pub collectives: HashSet<String>,
    pub collectives_kept: HashSet<String>,
    pub nouns: PhraseSet,
    pub parts: HashSet<String>,
    pub text_nouns: HashSet<String>,
    pub mounted: HashSet<String>,
    pub area_hosts: HashSet<String>,
    pub surface_hosts: HashSet<String>,
    pub with_words: PhraseSet,
    pub signage_verbs: PhraseSet,
    pub drop_clauses: PhraseSet,
    pub skip_verbs: PhraseSet,
    pub drop_phrases: PhraseSet,
    pub openers: PhraseSet,
    pub conjunctions: PhraseSet,
}

fn set(list: &[String]) -> HashSet<String> {
    list.iter().map(|s| s.to_lowercase()).collect()
}

fn phrases(list: &[String]) -> PhraseSet {
    PhraseSet::new(list.iter().map(String::as_str))
}

impl Lexicon {
    /// The lexicon compiled into the binary.
    pub fn builtin() -> &'static Lexicon {
        static BUILTIN: std::sync::OnceLock<Lexicon> = std::sync::OnceLock::new();
        BUILTIN.get_or_init(|| {
            Lexicon::from_toml(DEFAULT_LEXICON)
                .expect("the compiled-in config/lexicon.toml is valid (checked by a unit test)")
        })
    }

    pub fn from_toml(text: &str) -> Result<Self, GraphError> {
        let f: LexiconFile =
            toml::from_str(text).map_err(|e| GraphError::Vocabulary(e.to_string()))?;
        let mut modifiers = set(&f.colours);
        modifiers.extend(set(&f.materials));
        modifiers.extend(set(&f.adjectives));
        Ok(Self {
            modifiers,
            counts: set(&f.counts),
            determiners: set(&f.determiners),
            fillers: set(&f.fillers),
            picture_words: set(&f.picture_words),
            prepositions: set(&f.prepositions),
            collectives: set(&f.collectives),
            collectives_kept: set(&f.collectives_kept),
            nouns: phrases(&f.nouns),
            parts: set(&f.parts),
            text_nouns: set(&f.text_nouns),
            mounted: set(&f.mounted),
            area_hosts: set(&f.area_hosts),
            surface_hosts: set(&f.surface_hosts),
            with_words: phrases(&f.with_words),
            signage_verbs: phrases(&f.signage_verbs),
            drop_clauses: phrases(&f.drop_clauses),
            skip_verbs: phrases(&f.skip_verbs),
            drop_phrases: phrases(&f.drop_phrases),
            openers: phrases(&f.openers),
            conjunctions: phrases(&f.conjunctions),
        })
    }

    /// Is this word a known adjective, colour, material or count?
    pub fn is_modifier(&self, word: &str) -> bool {
        self.modifiers.contains(word) || self.counts.contains(word)
    }

    /// Is this modifier kept as an attribute? Fillers are, unless they are stop words or
    /// about the picture ("a **prominent** sign" keeps it, "a **visible** sign" does not).
    pub fn keeps_modifier(&self, word: &str) -> bool {
        !self.picture_words.contains(word)
            && (!self.fillers.contains(word) || !crate::graph::tfidf::is_stop_word(word))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::parse::rules::tokens::tokenize;

    #[test]
    fn builtin_lexicon_parses() {
        let l = Lexicon::from_toml(DEFAULT_LEXICON).expect("builtin lexicon");
        assert!(l.modifiers.contains("brick"));
        assert!(l.nouns.contains("gas station"));
    }

    #[test]
    fn phrase_sets_match_longest_and_plurals() {
        let l = Lexicon::builtin();
        let t = tokenize("traffic lights and gas stations");
        let sing = |w: &str| crate::graph::Vocabulary::builtin().singular_word(w);
        assert_eq!(l.nouns.match_at_plural(&t, 0, sing), Some(2));
        assert_eq!(l.nouns.match_at_plural(&t, 3, sing), Some(2));
        let t = tokenize("filled with cars");
        assert_eq!(l.with_words.match_at(&t, 0), Some(2));
    }
}
