//! Text → scene graph with hand-written rules: offline, no model, no network.
//!
//! Two description styles are recognised:
//!
//! * **Enumerations** written by a VLM: "From left to right, the features are: 1. A tree with
//!   green foliage; 2. A blue construction barrier with the text "GOTHAM"; ...". Numbered
//!   items (`1.`, `1)`), or items after a header separated by semicolons or by commas before a
//!   new phrase. Each item is parsed like a prose clause; its *main node* is its first
//!   top-level object that is not transient (else its first one). Left-to-right order gives a
//!   `left of` edge from each item's main node to the next one's (right-to-left: `right of`);
//!   normalisation bridges the chain over dropped transient items.
//! * **Prose** written by an operator: sentences of noun phrases joined by relation phrases.
//!
//! Conventions (the gold set in `tests/fixtures/parser-gold.jsonl` follows them):
//!
//! * A noun phrase is one node: the head noun is the label (canonicalised by the vocabulary),
//!   colours, materials, sizes, styles and counts are attributes, one word each; runs of other
//!   modifiers before the head are one attribute ("hair salon sign" → sign ["hair salon"]). A
//!   synonym that loses a modifier keeps it: "palm trees" → tree ["palm"].
//! * Visible text is an attribute in double quotes, with its case as written: quoted text,
//!   capitalised names inside a phrase (`A Verizon sign` → sign ["\"Verizon\""]), and text after
//!   a signage verb ("reading", "called", "labeled", "with the text" ...). A capitalised name as
//!   a head keeps its last word as label if it is a known noun ("Main Street" → road
//!   ["\"Main Street\""]), else it is a `shop`. Text-bearing parts ("the text", "the name",
//!   "signage", "logo") carrying text are replaced by the text.
//! * "with X" (also "featuring", "filled with", "that has" ...): if X is a part or property of
//!   the host (roof, windows, foliage, awning, facade, signage, or any unknown noun), the
//!   phrase "red roof" becomes an attribute of the host. If X is a stand-alone object (a known
//!   noun that is not a part: sign, tree, street light, bench, fence ...), X is its own node
//!   with an edge X → host: `on` if X is a mounted thing (sign, flag, billboard ...) or the host
//!   a surface (sidewalk, road ...), `in` if the host is an area (park, parking lot, plaza ...),
//!   else `near`.
//! * A relation phrase (any phrasing of `config/vocabulary.toml`) makes an edge from the noun
//!   phrase just before it to the one after it; after a comma it attaches to the clause's
//!   subject ("a church next to a park, across from a gas station" → church across from gas
//!   station). "and" after a relation target repeats the relation ("between a bank and a
//!   shop"). A sentence starting with a relation ("Behind it is a park") is inverted.
//! * "X of Y": collections and vague parts ("a row of", "a group of", "the edge of") make Y
//!   the head ("row" is kept as attribute); otherwise Y describes X (an attribute, or its text).
//! * Non-visual filler is dropped: interpretive clauses ("indicating ...", "providing shade",
//!   "enhancing ...", "suggesting ..."), position-in-image phrases ("in the background", "on the
//!   left", "in the foreground") and the words "visible", "prominent", "various", "nearby".
//! * Coordinated phrases in one item ("a storefront and a traffic light") are separate nodes
//!   without an edge between them.
//! * Transient things become nodes here and are removed by [`crate::graph::normalize`] (with
//!   their edges and attributes that mention them), so "a parking lot filled with cars" keeps
//!   only the parking lot.
//!
//! * A description whose every object is transient ("a white van, a black SUV, a man walking")
//!   yields an empty graph: no node is invented for traffic.
//!
//! Output is normalised and renumbered "1", "2", ... in order of mention, at most 256 nodes.

pub mod coverage;
pub mod gold;
pub mod lexicon;
pub mod llm;
pub mod rules;

use std::collections::HashMap;
use std::sync::OnceLock;

use crate::graph::{Edge, NormalizeOptions, SceneGraph, Vocabulary, normalize};

use lexicon::{Lexicon, PhraseSet};
use rules::Context;
use rules::builder::Builder;
use rules::tokens::tokenize;

/// The rule-based text → scene-graph parser.
#[derive(Debug, Clone)]
pub struct RuleParser {
    vocab: Vocabulary,
    lexicon: Lexicon,
    relations: PhraseSet,
    nouns: PhraseSet,
}

impl RuleParser {
    /// A parser with the given vocabulary and the builtin lexicon.
    pub fn new(vocab: Vocabulary) -> Self {
        Self::with_lexicon(vocab, Lexicon::builtin().clone())
    }

    pub fn with_lexicon(vocab: Vocabulary, lexicon: Lexicon) -> Self {
        let relations = PhraseSet::new(vocab.relation_phrases().map(|(p, _)| p));
        let mut nouns = lexicon.nouns.clone();
        for (synonym, canonical) in vocab.label_synonyms() {
            nouns.insert(synonym);
            nouns.insert(canonical);
        }
        for label in vocab.canonical_labels() {
            nouns.insert(label);
        }
        Self {
            vocab,
            lexicon,
            relations,
            nouns,
        }
    }

    /// The builtin vocabulary and lexicon, built once.
    pub fn builtin() -> &'static RuleParser {
        static BUILTIN: OnceLock<RuleParser> = OnceLock::new();
        BUILTIN.get_or_init(|| RuleParser::new(Vocabulary::builtin().clone()))
    }

    pub fn vocabulary(&self) -> &Vocabulary {
        &self.vocab
    }

    pub fn lexicon(&self) -> &Lexicon {
        &self.lexicon
    }

    /// Is `label` a noun the rules know (the lexicon's, or a label or synonym of the
    /// vocabulary)?
    pub fn is_known_noun(&self, label: &str) -> bool {
        self.nouns.contains(label)
    }

    pub(crate) fn context(&self) -> Context<'_> {
        Context {
            vocab: &self.vocab,
            lex: &self.lexicon,
            relations: &self.relations,
            nouns: &self.nouns,
        }
    }

    /// Parse a description into a normalised scene graph (default normalisation: transient
    /// objects dropped). Never panics. A description of traffic alone yields an empty graph.
    pub fn parse(&self, text: &str) -> SceneGraph {
        self.parse_with(text, NormalizeOptions::default())
    }

    /// Parse and normalise with the given options.
    pub fn parse_with(&self, text: &str, options: NormalizeOptions) -> SceneGraph {
        let raw = self.parse_raw(text);
        renumber(normalize(&raw, &self.vocab, options))
    }

    /// The graph before normalisation (transient nodes still present).
    pub fn parse_raw(&self, text: &str) -> SceneGraph {
        let ctx = self.context();
        let toks = tokenize(text);
        let mut b = Builder::default();
        if let Some(list) = ctx.enumeration(&toks) {
            let mut previous_main: Option<usize> = None;
            for range in list.items {
                let clause = ctx.walk(&toks[range], &mut b, None);
                let Some(main) = clause.main(&b) else {
                    continue;
                };
                if let (Some(prev), Some(order)) = (previous_main, list.order) {
                    b.add_edge(prev, main, order);
                }
                previous_main = Some(main);
            }
        } else {
            ctx.prose(&toks, &mut b);
        }
        b.into_graph()
    }
}

/// Ids "1", "2", ... in order, edges remapped.
fn renumber(graph: SceneGraph) -> SceneGraph {
    let mut map = HashMap::with_capacity(graph.nodes.len());
    let nodes = graph
        .nodes
        .into_iter()
        .enumerate()
        .map(|(i, mut n)| {
            let id = (i + 1).to_string();
            map.insert(std::mem::replace(&mut n.id, id.clone()), id);
            n
        })
        .collect();
    let edges = graph
        .edges
        .into_iter()
        .filter_map(|e| {
            let mut out = Edge::new(
                map.get(&e.source)?.clone(),
                map.get(&e.target)?.clone(),
                e.relation,
            );
            out.frames = e.frames;
            Some(out)
        })
        .collect();
    SceneGraph { nodes, edges }
}

#[cfg(test)]
mod tests;
