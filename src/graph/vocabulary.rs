//! The canonical label and relation vocabulary and the transient-object filter.
//!
//! The data lives in `config/vocabulary.toml` (compiled in as the default) so that users can
//! extend synonyms and relations without rebuilding.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::Path;

use serde::Deserialize;

use crate::graph::GraphError;

const DEFAULT_VOCABULARY: &str = include_str!("../../config/vocabulary.toml");

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct VocabularyFile {
    #[serde(default)]
    labels: BTreeMap<String, Vec<String>>,
    #[serde(default)]
    relations: BTreeMap<String, Vec<String>>,
    #[serde(default)]
    transient: TransientSection,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct TransientSection {
    #[serde(default)]
    labels: Vec<String>,
}

/// Label synonyms, canonical relations and transient labels, ready for look-up.
#[derive(Debug, Clone)]
pub struct Vocabulary {
    label_synonyms: HashMap<String, String>,
    canonical_labels: HashSet<String>,
    relation_phrases: HashMap<String, String>,
    canonical_relations: Vec<String>,
    transient: HashSet<String>,
    /// Words that are never singularised ("glass", "grass", "bus"): the pluralizer crate
    /// handles English, but some domain words must stay as they are.
    keep_as_is: HashSet<String>,
}

impl Vocabulary {
    /// The vocabulary compiled into the binary (`config/vocabulary.toml`).
    pub fn builtin() -> &'static Vocabulary {
        static BUILTIN: std::sync::OnceLock<Vocabulary> = std::sync::OnceLock::new();
        BUILTIN.get_or_init(|| {
            Vocabulary::from_toml(DEFAULT_VOCABULARY)
                .expect("the compiled-in config/vocabulary.toml is valid (checked by a unit test)")
        })
    }

    pub fn from_path(path: &Path) -> Result<Self, GraphError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| GraphError::Vocabulary(format!("cannot read {}: {e}", path.display())))?;
        Self::from_toml(&text)
    }

    pub fn from_toml(text: &str) -> Result<Self, GraphError> {
        let file: VocabularyFile =
            toml::from_str(text).map_err(|e| GraphError::Vocabulary(e.to_string()))?;
        let mut label_synonyms = HashMap::new();
        let mut canonical_labels = HashSet::new();
        for (canonical, synonyms) in &file.labels {
            let canonical = squash(canonical);
            for synonym in synonyms {
                label_synonyms.insert(squash(synonym), canonical.clone());
            }
            canonical_labels.insert(canonical);
        }
        let mut relation_phrases = HashMap::new();
        let mut canonical_relations = Vec::new();
        for (canonical, phrases) in &file.relations {
            let canonical = squash(canonical);
            relation_phrases.insert(canonical.clone(), canonical.clone());
            for phrase in phrases {
                relation_phrases.insert(squash(phrase), canonical.clone());
            }
            canonical_relations.push(canonical);
        }
        let transient: HashSet<String> = file.transient.labels.iter().map(|l| squash(l)).collect();
        let keep_as_is = [
            "glass",
            "grass",
            "bus",
            "gas",
            "canvas",
            "class",
            "moss",
            "terrace",
            "overpass",
            "campus",
            "cross",
            "boss",
            "bypass",
            "trellis",
            "series",
            "species",
            "news",
            "lettering",
            "signage",
            "foliage",
            "greenery",
            "scaffolding",
            "shrubbery",
            "people",
            "debris",
            "mattress",
            "business",
            "access",
            "express",
            "press",
            "fitness",
            "address",
            "atlas",
            "chassis",
            "corps",
            "apparatus",
            "compass",
            "walrus",
            "octopus",
            "cactus",
            "minibus",
            "plus",
            "trolleybus",
            "status",
            "circus",
            "lotus",
            "bonus",
            "virus",
        ]
        .into_iter()
        .map(String::from)
        .collect();
        Ok(Self {
            label_synonyms,
            canonical_labels,
            relation_phrases,
            canonical_relations,
            transient,
            keep_as_is,
        })
    }

    /// Lower-case, singular, synonym-mapped label ("Street Lamps" → "street light").
    pub fn canonical_label(&self, raw: &str) -> String {
        let squashed = squash(raw);
        if let Some(c) = self.label_synonyms.get(&squashed) {
            return c.clone();
        }
        if self.canonical_labels.contains(&squashed) {
            return squashed;
        }
        let singular = self.singular_phrase(&squashed);
        self.label_synonyms
            .get(&singular)
            .cloned()
            .unwrap_or(singular)
    }

    /// Singularise the head (last word) of a phrase: "palm trees" → "palm tree".
    pub fn singular_phrase(&self, phrase: &str) -> String {
        match phrase.rsplit_once(' ') {
            Some((modifiers, head)) => format!("{modifiers} {}", self.singular_head(head)),
            None => self.singular_head(phrase),
        }
    }

    /// The head of a label: irregular plurals ("men") first, then [`Self::singular_word`].
    /// Only labels: free text such as signage ("Men's Wearhouse") is left alone.
    fn singular_head(&self, word: &str) -> String {
        match IRREGULAR_PLURALS.iter().find(|(plural, _)| *plural == word) {
            Some(&(_, singular)) => singular.to_string(),
            None => self.singular_word(word),
        }
    }

    pub fn singular_word(&self, word: &str) -> String {
        if word.len() <= 3 || self.keep_as_is.contains(word) || !word.ends_with('s') {
            return word.to_string();
        }
        pluralizer::pluralize(word, 1, false)
    }

    /// The canonical relation for a free phrasing ("to the left of" → "left of"), if known.
    pub fn canonical_relation(&self, raw: &str) -> Option<&str> {
        self.relation_phrases.get(&squash(raw)).map(String::as_str)
    }

    /// All canonical relations, sorted.
    pub fn relations(&self) -> &[String] {
        &self.canonical_relations
    }

    /// Every relation phrasing (canonical or free) with its canonical form.
    pub fn relation_phrases(&self) -> impl Iterator<Item = (&str, &str)> {
        self.relation_phrases
            .iter()
            .map(|(k, v)| (k.as_str(), v.as_str()))
    }

    /// Every label synonym with its canonical form.
    pub fn label_synonyms(&self) -> impl Iterator<Item = (&str, &str)> {
        self.label_synonyms
            .iter()
            .map(|(k, v)| (k.as_str(), v.as_str()))
    }

    /// Canonical labels declared in the vocabulary.
    pub fn canonical_labels(&self) -> impl Iterator<Item = &str> {
        self.canonical_labels.iter().map(String::as_str)
    }

    /// Is this (canonical) label a transient thing: traffic, people, animals, weather, light?
    pub fn is_transient_label(&self, label: &str) -> bool {
        let label = squash(label);
        if self.transient.contains(&label) {
            return true;
        }
        if self.canonical_labels.contains(&label) {
            return false;
        }
        // "parked car", "black suv": the head word decides.
        label
            .rsplit(' ')
            .next()
            .is_some_and(|head| self.transient.contains(&self.singular_word(head)))
    }

    /// Does free text (an attribute) mention a transient thing ("filled with cars")?
    pub fn mentions_transient(&self, text: &str) -> bool {
        text.split(|c: char| !c.is_alphanumeric() && c != '-')
            .filter(|w| !w.is_empty())
            .any(|w| {
                let w = w.to_lowercase();
                self.transient.contains(&w) || self.transient.contains(&self.singular_word(&w))
            })
    }
}

/// Plurals that do not end in "s" (so [`Vocabulary::singular_word`] would keep them): the
/// label of "two men" must be `man`, a transient label, as "two pedestrians" gives
/// `pedestrian`.
const IRREGULAR_PLURALS: [(&str, &str); 8] = [
    ("men", "man"),
    ("women", "woman"),
    ("children", "child"),
    ("feet", "foot"),
    ("teeth", "tooth"),
    ("geese", "goose"),
    ("mice", "mouse"),
    ("oxen", "ox"),
];

/// Lower-case, trim and collapse inner whitespace.
pub fn squash(text: &str) -> String {
    text.split_whitespace()
        .collect::<Vec<_>>()
        .join(" ")
        .to_lowercase()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_vocabulary_parses() {
        let v = Vocabulary::from_toml(DEFAULT_VOCABULARY).expect("builtin vocabulary");
        assert!(v.relations().iter().any(|r| r == "left of"));
    }

    #[test]
    fn labels_are_singular_lowercase_and_canonical() {
        let v = Vocabulary::builtin();
        assert_eq!(v.canonical_label("Trees"), "tree");
        assert_eq!(v.canonical_label("street lamps"), "street light");
        assert_eq!(v.canonical_label("Lamppost"), "street light");
        assert_eq!(v.canonical_label("streetlight"), "street light");
        assert_eq!(v.canonical_label("buses"), "bus");
        assert_eq!(v.canonical_label("grass"), "grass");
        assert_eq!(v.canonical_label("benches"), "bench");
        assert_eq!(v.canonical_label("palm trees"), "tree");
        assert_eq!(v.canonical_label("windows"), "window");
        assert_eq!(v.canonical_label("utility poles"), "utility pole");
    }

    #[test]
    fn free_relation_phrasings_map_to_canonical() {
        let v = Vocabulary::builtin();
        assert_eq!(v.canonical_relation("to the left of"), Some("left of"));
        assert_eq!(v.canonical_relation("Beside"), Some("next to"));
        assert_eq!(v.canonical_relation("opposite"), Some("across from"));
        assert_eq!(v.canonical_relation("left of"), Some("left of"));
        assert_eq!(v.canonical_relation("inside-out"), None);
    }

    #[test]
    fn transient_labels_and_mentions() {
        let v = Vocabulary::builtin();
        assert!(v.is_transient_label("taxi"));
        assert!(v.is_transient_label("parked car"));
        assert!(v.is_transient_label("cyclist"));
        assert!(!v.is_transient_label("street light"));
        assert!(!v.is_transient_label("building"));
        assert!(v.mentions_transient("filled with cars"));
        assert!(!v.mentions_transient("red brick"));
    }

    /// Found by `tests/fuzz_parser.rs` (`traffic_alone_is_empty`): "a car above a men" kept
    /// a `men` node; irregular plurals were neither singular nor recognised as transient.
    #[test]
    fn irregular_plurals_are_singular_and_transient() {
        let v = Vocabulary::builtin();
        assert_eq!(v.canonical_label("Men"), "man");
        assert_eq!(v.canonical_label("women"), "woman");
        assert_eq!(v.canonical_label("children"), "child");
        assert_eq!(v.canonical_label("geese"), "goose");
        assert!(v.is_transient_label(&v.canonical_label("men")));
        assert!(v.is_transient_label(&v.canonical_label("young women")));
        // Free text is not touched: signage such as "Men's Wearhouse" stays.
        assert_eq!(v.singular_word("men"), "men");
        assert!(!v.mentions_transient("\"Men's Wearhouse\""));
    }
}
