//! How much of what a description says reaches its scene graph.
//!
//! A description's *static content words* are its words (`[A-Za-z0-9']+`, lower-cased) that
//! are neither transient (vehicles, people, animals, sky, weather, light: the word list of the
//! raw-text baseline), nor scikit-learn English stop words, nor a short list of filler words
//! that describe the picture rather than the place ("foreground", "visible", "features"; also
//! "prominent", "partially", "distant": how an object shows in the frame, not what it is).
//! Both lists live in `[graph.coverage]`.
//!
//! A content word is *kept* when it appears, singular or plural, in the label, an attribute
//! (signage text included) or a relation of the graph parsed from that description: attached
//! to a node or edge, never as a raw-text dump. Words the parser read as describing a
//! transient object ("a **red** car", "**parked** along the curb" after a car, the relation
//! of "a bench **near** a car") leave the graph on purpose, with the object; they are counted
//! apart, not as losses (the most frequent are reported: `transient_object_top`). Every other
//! word that does not reach the graph is a loss, classified as:
//!
//! * **canonicalised** — the parser made it a node label, and the vocabulary mapped the
//!   label to another word ("cafe" → restaurant, "avenue" → road);
//! * **attribute dropped** — a known modifier (colour, material, size, style, count), or
//!   a word the parser had as an attribute, that the graph does not carry;
//! * **not parsed** — the rules skipped it (an unknown verb, a dropped clause, a phrase
//!   they do not recognise).
//!
//! *Wrong heads* are counted on the side: nodes whose label is not a known noun ("motion"
//! from "vehicles in motion").

use std::collections::{BTreeMap, HashSet};

use serde::{Deserialize, Serialize};

use crate::graph::tfidf::is_stop_word;
use crate::graph::{NormalizeOptions, SceneGraph};
use crate::parse::RuleParser;

/// The word lists of `[graph.coverage]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CoverageConfig {
    /// Transient words, deleted before counting (the raw-text baseline's list).
    pub transient_words: Vec<String>,
    /// Words about the picture, not the place, deleted before counting. Keep it short.
    pub filler_words: Vec<String>,
}

impl Default for CoverageConfig {
    fn default() -> Self {
        let words = |s: &str| s.split_whitespace().map(str::to_owned).collect();
        Self {
            transient_words: words(
                "car cars vehicle vehicles truck trucks van vans suv suvs bus buses taxi taxis \
                 cab cabs motorcycle motorcycles scooter scooters bicycle bicycles bike bikes \
                 train trains tram trams sedan jeep person persons people pedestrian \
                 pedestrians man men woman women child children kid kids individual \
                 individuals cyclist cyclists crowd figure figures worker workers dog dogs cat \
                 cats bird birds sky cloud clouds cloudy sun sunny sunlight weather rain rainy \
                 snow fog foggy shadow shadows shade",
            ),
            filler_words: words(
                "features feature main left right visible background foreground distance \
                 view image scene prominent prominently partially distant",
            ),
        }
    }
}

/// Why a content word did not reach the graph.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LossKind {
    Canonicalised,
    AttributeDropped,
    NotParsed,
}

impl LossKind {
    pub const ALL: [LossKind; 3] = [
        LossKind::Canonicalised,
        LossKind::AttributeDropped,
        LossKind::NotParsed,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Canonicalised => "canonicalised",
            Self::AttributeDropped => "attribute_dropped",
            Self::NotParsed => "not_parsed",
        }
    }
}

/// One description's coverage.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DescriptionCoverage {
    /// Static content words (distinct), transient-object words excluded.
    pub content: usize,
    pub kept: usize,
    /// Content words that described a transient object and left with it.
    pub transient_object: usize,
    /// Those words.
    pub transient_words: Vec<String>,
    /// `(word, why)` for every content word lost.
    pub lost: Vec<(String, LossKind)>,
    /// Labels of nodes whose head is not a known noun.
    pub wrong_heads: Vec<String>,
}

/// The words of a text as the baseline splits them: `[A-Za-z0-9']+`, lower-cased.
pub fn words(text: &str) -> impl Iterator<Item = String> + '_ {
    text.split(|c: char| !(c.is_ascii_alphanumeric() || c == '\''))
        .filter(|w| !w.is_empty())
        .map(str::to_ascii_lowercase)
}

/// Measures descriptions against the graphs a parser makes of them.
pub struct Coverage<'a> {
    parser: &'a RuleParser,
    excluded: HashSet<String>,
}

impl<'a> Coverage<'a> {
    pub fn new(parser: &'a RuleParser, config: &CoverageConfig) -> Self {
        let excluded = config
            .transient_words
            .iter()
            .chain(&config.filler_words)
            .map(|w| w.to_ascii_lowercase())
            .collect();
        Self { parser, excluded }
    }

    /// Is `word` a static content word?
    pub fn is_content(&self, word: &str) -> bool {
        !self.excluded.contains(word)
            && !is_stop_word(word)
            && word.chars().any(|c| c.is_ascii_alphabetic())
            && word.len() >= 2
    }

    fn key(&self, word: &str) -> String {
        let word = word.trim_matches('\'');
        let word = word.strip_suffix("'s").unwrap_or(word);
        self.parser.vocabulary().singular_word(word)
    }

    /// The keys of every word a graph carries: labels, attributes, relations.
    pub fn graph_keys(&self, graph: &SceneGraph) -> HashSet<String> {
        let mut keys = HashSet::new();
        let mut add = |text: &str| {
            for w in words(text) {
                keys.insert(self.key(&w));
            }
        };
        for n in &graph.nodes {
            add(&n.label);
            for a in &n.attributes {
                add(a);
            }
        }
        for e in &graph.edges {
            add(&e.relation);
        }
        keys
    }

    /// The coverage of one description by the graph the parser makes of it.
    pub fn description(&self, text: &str) -> DescriptionCoverage {
        let raw = self.parser.parse_raw(text);
        let graph = self.parser.parse_with(text, NormalizeOptions::default());
        self.compare(text, &raw, &graph)
    }

    /// `graph` is what the service keeps of `text`; `raw` the parser's graph before
    /// normalisation (labels as written, transient nodes still there).
    pub fn compare(&self, text: &str, raw: &SceneGraph, graph: &SceneGraph) -> DescriptionCoverage {
        let vocab = self.parser.vocabulary();
        let kept = self.graph_keys(graph);
        let mut transient_words = HashSet::new();
        let mut raw_labels = HashSet::new();
        let mut raw_attributes = HashSet::new();
        let mut transient_ids = HashSet::new();
        for n in &raw.nodes {
            let transient = vocab.is_transient_label(&vocab.canonical_label(&n.label));
            if transient {
                transient_ids.insert(n.id.as_str());
            }
            for w in words(&n.label) {
                if transient {
                    transient_words.insert(self.key(&w));
                } else {
                    raw_labels.insert(self.key(&w));
                }
            }
            for a in &n.attributes {
                // "filled with cars": an attribute mentioning a transient thing goes with it.
                let gone = transient || vocab.mentions_transient(a);
                for w in words(a) {
                    if gone {
                        transient_words.insert(self.key(&w));
                    } else {
                        raw_attributes.insert(self.key(&w));
                    }
                }
            }
        }
        // "a bench near a car": a relation to a transient object leaves with it.
        for e in &raw.edges {
            if transient_ids.contains(e.source.as_str())
                || transient_ids.contains(e.target.as_str())
            {
                for w in words(&e.relation) {
                    transient_words.insert(self.key(&w));
                }
            }
        }
        let mut out = DescriptionCoverage::default();
        let mut seen = HashSet::new();
        for word in words(text) {
            if !self.is_content(&word) {
                continue;
            }
            let key = self.key(&word);
            if !seen.insert(key.clone()) {
                continue;
            }
            if kept.contains(&key) {
                out.content += 1;
                out.kept += 1;
                continue;
            }
            if transient_words.contains(&key) {
                out.transient_object += 1;
                out.transient_words.push(word);
                continue;
            }
            out.content += 1;
            let kind = if raw_labels.contains(&key) {
                LossKind::Canonicalised
            } else if raw_attributes.contains(&key) || self.parser.lexicon().is_modifier(&word) {
                LossKind::AttributeDropped
            } else {
                LossKind::NotParsed
            };
            out.lost.push((word, kind));
        }
        out.wrong_heads = graph
            .nodes
            .iter()
            .filter(|n| !self.parser.is_known_noun(&n.label))
            .map(|n| n.label.clone())
            .collect();
        out
    }
}

/// Coverage summed over many descriptions, with the most frequent losses.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CoverageReport {
    pub descriptions: usize,
    pub content_words: usize,
    pub kept_words: usize,
    /// `kept / content`, in percent.
    pub kept_percent: f64,
    /// Content words that described a transient object (not in `content_words`).
    pub transient_object_words: usize,
    /// The most frequent of them, `(word, times)`: what left the graph with traffic.
    pub transient_object_top: Vec<(String, usize)>,
    /// Per kind: how many words were lost, and the most frequent ones.
    pub losses: BTreeMap<String, LossSummary>,
    /// Nodes whose label is not a known noun, and the most frequent such labels.
    pub wrong_heads: usize,
    pub wrong_head_labels: Vec<(String, usize)>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LossSummary {
    pub words: usize,
    /// Share of all content words, in percent.
    pub percent: f64,
    /// The most frequent lost words, `(word, times)`.
    pub top: Vec<(String, usize)>,
}

/// How many of the most frequent words a report lists per kind.
pub const TOP_WORDS: usize = 25;

impl CoverageReport {
    pub fn from_descriptions(items: &[DescriptionCoverage]) -> Self {
        let mut report = Self {
            descriptions: items.len(),
            ..Self::default()
        };
        let mut by_kind: BTreeMap<LossKind, BTreeMap<String, usize>> = BTreeMap::new();
        let mut heads: BTreeMap<String, usize> = BTreeMap::new();
        let mut transient: BTreeMap<String, usize> = BTreeMap::new();
        for d in items {
            report.content_words += d.content;
            report.kept_words += d.kept;
            report.transient_object_words += d.transient_object;
            for w in &d.transient_words {
                *transient.entry(w.clone()).or_default() += 1;
            }
            for (word, kind) in &d.lost {
                *by_kind
                    .entry(*kind)
                    .or_default()
                    .entry(word.clone())
                    .or_default() += 1;
            }
            report.wrong_heads += d.wrong_heads.len();
            for h in &d.wrong_heads {
                *heads.entry(h.clone()).or_default() += 1;
            }
        }
        let total = report.content_words.max(1) as f64;
        report.kept_percent = 100.0 * report.kept_words as f64 / total;
        for kind in LossKind::ALL {
            let words = by_kind.remove(&kind).unwrap_or_default();
            let count: usize = words.values().sum();
            report.losses.insert(
                kind.as_str().to_owned(),
                LossSummary {
                    words: count,
                    percent: 100.0 * count as f64 / total,
                    top: most_frequent(words, TOP_WORDS),
                },
            );
        }
        report.wrong_head_labels = most_frequent(heads, TOP_WORDS);
        report.transient_object_top = most_frequent(transient, TOP_WORDS);
        report
    }
}

fn most_frequent(counts: BTreeMap<String, usize>, n: usize) -> Vec<(String, usize)> {
    let mut v: Vec<(String, usize)> = counts.into_iter().collect();
    v.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
    v.truncate(n);
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    fn coverage(text: &str) -> DescriptionCoverage {
        let parser = RuleParser::builtin();
        Coverage::new(parser, &CoverageConfig::default()).description(text)
    }

    #[test]
    fn words_split_like_the_baseline() {
        let w: Vec<String> = words("A café's \"GOTHAM\" sign, 2-story.").collect();
        assert_eq!(w, ["a", "caf", "'s", "gotham", "sign", "2", "story"]);
    }

    #[test]
    fn kept_words_and_transient_objects() {
        let c = coverage("A red brick church next to a tall tree and a blue car.");
        // church, red, brick, tall, tree kept; "blue" went with the car; "car" is transient.
        assert_eq!(c.kept, 5, "{c:?}");
        assert_eq!(c.content, 5, "{c:?}");
        assert_eq!(c.transient_object, 1, "{c:?}");
        assert!(c.lost.is_empty(), "{c:?}");
    }

    #[test]
    fn losses_are_classified() {
        let parser = RuleParser::builtin();
        let cov = Coverage::new(parser, &CoverageConfig::default());
        let text = "A cafe with a shiny roof";
        let raw = parser.parse_raw(text);
        // A graph that lost the label as written and the attribute.
        let graph = SceneGraph::from_parts(&[("1", "restaurant", &["roof"])], &[]);
        let c = cov.compare(text, &raw, &graph);
        let kinds: BTreeMap<&str, LossKind> =
            c.lost.iter().map(|(w, k)| (w.as_str(), *k)).collect();
        assert_eq!(kinds.get("cafe"), Some(&LossKind::Canonicalised), "{c:?}");
        assert_eq!(
            kinds.get("shiny"),
            Some(&LossKind::AttributeDropped),
            "{c:?}"
        );
        let c = cov.compare(
            "A glorbish wibble",
            &SceneGraph::default(),
            &SceneGraph::default(),
        );
        assert!(
            c.lost.iter().all(|(_, k)| *k == LossKind::NotParsed),
            "{c:?}"
        );
        assert_eq!(c.content, 2);
    }

    #[test]
    fn report_sums_and_ranks() {
        let a = DescriptionCoverage {
            content: 4,
            kept: 3,
            transient_object: 1,
            transient_words: vec!["blue".into()],
            lost: vec![("cafe".into(), LossKind::Canonicalised)],
            wrong_heads: vec!["motion".into()],
        };
        let b = DescriptionCoverage {
            content: 6,
            kept: 4,
            transient_object: 0,
            transient_words: vec![],
            lost: vec![
                ("cafe".into(), LossKind::Canonicalised),
                ("glorb".into(), LossKind::NotParsed),
            ],
            wrong_heads: vec![],
        };
        let r = CoverageReport::from_descriptions(&[a, b]);
        assert_eq!((r.content_words, r.kept_words), (10, 7));
        assert!((r.kept_percent - 70.0).abs() < 1e-9);
        assert_eq!(r.losses["canonicalised"].words, 2);
        assert_eq!(r.losses["canonicalised"].top, vec![("cafe".into(), 2)]);
        assert_eq!(r.losses["not_parsed"].words, 1);
        assert_eq!(r.losses["attribute_dropped"].words, 0);
        assert_eq!(r.wrong_head_labels, vec![("motion".into(), 1)]);
        assert_eq!(r.transient_object_top, vec![("blue".into(), 1)]);
    }
}
