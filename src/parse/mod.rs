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
//! Conventions (the gold set in `tests/fixtures/parser-gold.jsonl` follows them). The rule is
//! *canonical for structure, surface for evidence*: labels and relations are canonical (merging,
//! the kernel and the encoder rely on them), and what the text said about an object stays on
//! that object as attributes, so that almost every static content word of a description
//! reaches its graph (`t2g graph coverage` measures it; see [`coverage`]).
//!
//! * A noun phrase is one node: the head noun is the label (canonicalised by the vocabulary),
//!   colours, materials, sizes, styles and counts are attributes, one word each; runs of other
//!   modifiers before the head are one attribute ("hair salon sign" → sign ["hair salon"]).
//!   Relative and non-visual modifiers ("various", "nearby", "adjacent", "distinctive",
//!   "additional") are kept like any modifier; stop words and picture words ("visible",
//!   "background", "prominent", "partially", "distant") are not.
//!   A participle right before a noun modifies it ("parked cars" → car ["parked"], "textured
//!   walls"), also in a list ("parked and moving cars").
//! * **Written head**: when the vocabulary names the head otherwise, the words of the written
//!   head that the canonical label lacks are an attribute: "palm trees" → tree ["palm"], "cafe"
//!   → restaurant ["cafe"], "roadway" → road ["roadway"], "lamp post" → street light ["lamp
//!   post"], "façade" → wall ["façade"], "traffic signal" → traffic light ["signal"] (not when a
//!   name already says it: "Main Street" → road ["\"Main Street\""]).
//! * Visible text is an attribute in double quotes, with its case as written: quoted text,
//!   capitalised names inside a phrase (`A Verizon sign` → sign ["\"Verizon\""], a capitalised
//!   modifier belongs to the name: "Main Street"), and text after a signage verb ("reading",
//!   "called", "labeled", "with the text" ...); the verb's content words are kept beside the
//!   text (sign ["labeled", "\"EXIT\""], barrier ["text", "\"GOTHAM\""]). A capitalised name as
//!   a head keeps its last word as label if it is a known noun ("Main Street" → road
//!   ["\"Main Street\""]), else it is a `shop`; a known noun alone, capitalised ("the Hotel"),
//!   and a transient thing ("a black SUV") are no names.
//! * "with X" (also "featuring", "filled with", "that has" ...): if X is a part or property of
//!   the host (roof, windows, foliage, awning, facade, signage, or any unknown noun), the
//!   phrase "red roof" becomes an attribute of the host (a text-bearing part keeps its word
//!   beside its text: "with "OPEN" lettering" → ["lettering", "\"OPEN\""]). If X is a
//!   stand-alone object (a known noun that is not a part: sign, tree, street light, bench,
//!   fence ...), X is its own node with an edge X → host: `on` if X is a mounted thing (sign,
//!   flag, billboard ...) or the host a surface (sidewalk, road ...), `in` if the host is an
//!   area (park, parking lot, plaza ...), else `near`. A with-word other than "with" is
//!   evidence about the host ("a building featuring large windows" → building ["featuring",
//!   "large windows"]), unless its first object is transient: "a parking lot filled with cars"
//!   → parking lot [] ("filled" leaves with the cars). A relation after a transient
//!   with-object is the host's ("a parking lot filled with cars sits behind a wall").
//! * A relation phrase (any phrasing of `config/vocabulary.toml`) makes an edge from the noun
//!   phrase just before it to the one after it; after a comma it attaches to the clause's
//!   subject ("a church next to a park, across from a gas station" → church across from gas
//!   station). "and" after a relation target repeats the relation ("between a bank and a
//!   shop"). A sentence starting with a relation ("Behind it is a park") is inverted. The
//!   content words of the phrasing that the canonical name lacks are evidence about the source
//!   ("trees lining the street" → tree ["lining"] --along--> road, "at the corner of" → the
//!   source gets ["corner"]).
//! * **Verbs and participles** after an object ("arching", "parked", "sits", "positioned",
//!   "displaying") are evidence about it: one attribute phrase with the relation words that
//!   follow ("a streetlight positioned alongside the road" → street light ["positioned
//!   alongside"] --next to--> road; "a bridge arching over the water" → bridge ["arching"]
//!   --above--> water). A known object after the verb is its own node ("pedestrians crossing
//!   the street" keeps the road); other words join the phrase ("a sign displaying parking
//!   information" → sign ["displaying parking information"]). Words no rule reads ("ahead",
//!   "directly") are evidence about the object they follow, or the next one if none came yet.
//!   A preposition is never a head ("mounted above", "driving down the road"); "in motion",
//!   "under construction" are evidence, not nodes.
//! * **Interpretive clauses** ("indicating ...", "providing shade", "suggesting ...",
//!   "likely ...") up to the next comma become one attribute phrase of the object they follow
//!   (after a comma: the clause subject), stop words removed: "a sign indicating a turn ahead"
//!   → sign ["indicating turn ahead"]. A phrase that mentions a transient thing ("indicating
//!   vehicle movement") is dropped with it by normalisation.
//! * "X of Y": collections and vague parts ("a row of", "a series of", "the edge of") make Y
//!   the head and are kept as its attribute (tree ["row"], arch ["series"], road ["edge"]),
//!   stop words aside ("the side of", "the top of"); otherwise Y describes X (an attribute, or
//!   its text).
//! * Position-in-image phrases ("in the background", "on the left", "into the distance",
//!   "towards the camera", "on top") are dropped: they describe the picture, not the place.
//! * Coordinated phrases in one item ("a storefront and a traffic light") are separate nodes
//!   without an edge between them.
//! * Transient things become nodes here and are removed by [`crate::graph::normalize()`] (with
//!   their edges and attributes that mention them), so "a parking lot filled with cars" keeps
//!   only the parking lot, and what the text said about them ("parked", "walking") leaves
//!   with them. "Traffic" as an object is transient (the vocabulary maps it to `vehicle`);
//!   "traffic light", "traffic sign" are not.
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
