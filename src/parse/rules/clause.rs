//! The clause walker: noun phrases, relations, with-phrases, signage, verbs and interpretive
//! clauses of one segment (an enumerated item or a prose sentence).
//!
//! Noun phrases become nodes and relation phrases edges. Everything else the text says about
//! an object (a verb or participle, an interpretive clause, a relation or with-word written
//! differently from its canonical name) is *evidence*: its content words become one
//! attribute phrase of the object it describes.

use crate::graph::tfidf::is_stop_word;
use crate::parse::rules::Context;
use crate::parse::rules::builder::Builder;
use crate::parse::rules::chunk::{NounPhrase, is_participle, quote};
use crate::parse::rules::tokens::{Kind, Token};

/// What the next noun phrase is.
#[derive(Debug, Clone)]
enum Mode {
    /// A new top-level object of the clause.
    Plain,
    /// The target of a relation from `source`.
    Relation {
        source: Option<usize>,
        relation: String,
    },
    /// "On the corner stands a bank": the landmark comes first, the subject after. `surface`:
    /// the relation's written words, for the subject.
    Inverted {
        landmark: Option<usize>,
        relation: String,
        surface: Vec<String>,
    },
    /// A part, property or carried object of `host`; `surface`: the with-word's content
    /// words ("featuring", "filled"), not yet given to anyone.
    With { host: usize, surface: Vec<String> },
    /// An object running along `host` ("lined with trees").
    Lined { host: usize, surface: Vec<String> },
}

/// The objects one segment produced.
#[derive(Debug, Default)]
pub struct Clause {
    /// Top-level objects, in order (not relation targets or with-objects).
    pub top: Vec<usize>,
    /// The clause subject: the first top-level object.
    pub subject: Option<usize>,
}

impl Clause {
    /// The node standing for the whole segment: the first top-level object that is not
    /// transient, else the first one.
    pub fn main(&self, b: &Builder) -> Option<usize> {
        self.top
            .iter()
            .copied()
            .find(|&n| !b.is_transient(n))
            .or_else(|| self.top.first().copied())
    }
}

/// An inverted clause ("Behind it is a park", "Directly across from ...") starts with its
/// relation: nothing but adverbs before it.
fn only_adverbs(toks: &[Token]) -> bool {
    toks.iter()
        .all(|t| t.word().is_some_and(|w| w.ends_with("ly")) || t.is_punct(','))
}

/// The end of an interpretive clause: the next comma, stop, or "and" starting a new phrase.
fn skip_clause(ctx: &Context, toks: &[Token], mut i: usize) -> usize {
    while let Some(t) = toks.get(i) {
        if t.kind == Kind::Punct {
            return i;
        }
        if t.word()
            .is_some_and(|w| matches!(w, "and" | "or" | "with" | "while"))
            && toks.get(i + 1).is_some_and(|n| {
                ctx.is_determiner(n) || n.word().is_some_and(|w| ctx.lex.counts.contains(w))
            })
        {
            return i;
        }
        i += 1;
    }
    i
}

/// The words of `toks` worth keeping as evidence: lower-case, neither stop words nor picture
/// words (quoted text is handled apart).
fn content_words<'t>(ctx: &'t Context, toks: &'t [Token]) -> impl Iterator<Item = String> + 't {
    toks.iter()
        .filter_map(Token::word)
        .filter(|w| {
            !is_stop_word(w)
                && !ctx.lex.picture_words.contains(*w)
                && w.chars().any(char::is_alphanumeric)
        })
        .map(str::to_owned)
}

/// Words the rules read without making a node or an edge of them, waiting to become one
/// attribute phrase of `target` (`None`: the next object of the segment).
#[derive(Debug, Default)]
struct Evidence {
    words: Vec<String>,
    target: Option<usize>,
}

/// The state of one segment's walk.
struct Walker<'w, 'c> {
    ctx: &'w Context<'c>,
    toks: &'w [Token],
    b: &'w mut Builder,
    /// The subject of the previous sentence, for "it".
    previous: Option<usize>,
    clause: Clause,
    mode: Mode,
    after_comma: bool,
    last: Option<usize>,
    evidence: Evidence,
    /// Evidence met before any object it could describe: it goes to the next object.
    orphans: Vec<String>,
    /// Quoted text met before any object.
    orphan_texts: Vec<String>,
    /// A transient with-object and its host: "a parking lot filled with cars sits behind a
    /// wall" — the relation is the host's.
    carried: Option<(usize, usize)>,
}

impl Context<'_> {
    /// Walk one segment, adding nodes and edges to `b`. `previous` is the subject of the
    /// previous sentence, for "it".
    pub fn walk(&self, toks: &[Token], b: &mut Builder, previous: Option<usize>) -> Clause {
        Walker {
            ctx: self,
            toks,
            b,
            previous,
            clause: Clause::default(),
            mode: Mode::Plain,
            after_comma: false,
            last: None,
            evidence: Evidence::default(),
            orphans: Vec::new(),
            orphan_texts: Vec::new(),
            carried: None,
        }
        .run()
    }

    /// A node for a noun phrase, with its modifiers, written head and text as attributes.
    pub fn add(&self, b: &mut Builder, np: &NounPhrase) -> Option<usize> {
        let canonical = self.vocab.canonical_label(&np.head);
        let mut attributes = np.modifiers.clone();
        // "Main Street" → road ["\"Main Street\""]: a name already says the written head.
        let named = np
            .texts
            .iter()
            .any(|t| t.to_lowercase().contains(&np.head.to_lowercase()));
        if !named {
            attributes.extend(self.written_head(&np.head, &canonical));
        }
        attributes.extend(np.texts.iter().cloned());
        let transient = self.vocab.is_transient_label(&canonical);
        b.add_node(&np.head, attributes, transient)
    }

    /// What the text called an object that the vocabulary names otherwise: the words of the
    /// written head that the canonical label lacks ("palm trees" → tree: "palm"; "cafe" →
    /// restaurant: "cafe"; "traffic signal" → traffic light: "signal").
    fn written_head(&self, head: &str, canonical: &str) -> Option<String> {
        let singular = self
            .vocab
            .singular_phrase(&crate::graph::vocabulary::squash(head));
        if singular == canonical {
            return None;
        }
        let label: Vec<&str> = canonical.split(' ').collect();
        let lacking: Vec<&str> = singular.split(' ').filter(|w| !label.contains(w)).collect();
        (!lacking.is_empty()).then(|| lacking.join(" "))
    }

    /// "with X": a part or property of the host becomes an attribute; a stand-alone object
    /// becomes a node linked to the host. Returns the object's node, if one was made.
    fn with_phrase(&self, b: &mut Builder, host: usize, np: NounPhrase) -> Option<usize> {
        let lex = self.lex;
        let head_word = np.head.rsplit(' ').next().unwrap_or("");
        let canonical = self.vocab.canonical_label(&np.head);
        let transient = self.vocab.is_transient_label(&canonical);
        let singular = self.vocab.singular_word(head_word);
        let is_part = lex.parts.contains(&np.head)
            || lex.parts.contains(head_word)
            || lex.parts.contains(&singular)
            || !np.known;
        if transient || !is_part {
            let n = self.add(b, &np)?;
            let host_label = self.vocab.canonical_label(b.label(host));
            let relation = if lex.mounted.contains(&canonical) || lex.mounted.contains(&np.head) {
                "on"
            } else if lex.area_hosts.contains(&host_label) {
                "in"
            } else if lex.surface_hosts.contains(&host_label) {
                "on"
            } else {
                "near"
            };
            b.add_edge(n, host, relation);
            return Some(n);
        }
        // "with "OPEN" lettering": the part is kept beside its text.
        b.add_attribute(host, np.phrase());
        for text in np.texts {
            b.add_attribute(host, text);
        }
        None
    }

    /// Is the word at `i` a verb form ("parked", "lining", "arching") rather than a modifier of
    /// the noun phrase it starts ("textured walls", "parked cars")?
    fn verb_at(&self, toks: &[Token], i: usize) -> bool {
        let Some(w) = toks.get(i).and_then(Token::word) else {
            return false;
        };
        is_participle(w)
            && !self.lex.is_modifier(w)
            && self
                .nouns
                .match_at_plural(toks, i, |x| self.vocab.singular_word(x))
                .is_none()
            && !self.modifies_next(toks, i)
    }

    /// A participle right before a noun or modifier describes it: "textured walls", "parked
    /// white vans".
    pub fn modifies_next(&self, toks: &[Token], i: usize) -> bool {
        let participle = toks.get(i).and_then(Token::word).is_some_and(is_participle);
        let Some(next) = toks.get(i + 1).and_then(Token::word) else {
            return false;
        };
        if !participle || self.relations.match_at(toks, i).is_some() {
            return false;
        }
        if self.coordinated_modifier(toks, i + 1) {
            return true;
        }
        if self.is_boundary(toks, i + 1) || self.is_determiner(&toks[i + 1]) {
            return false;
        }
        // "marked spaces,": a past participle and a lower-case word that ends the phrase.
        let ends_phrase = toks.get(i + 1).is_some_and(|t| !t.is_capitalised())
            && toks.get(i).is_some_and(|t| t.lower.ends_with("ed"))
            && self.is_boundary(toks, i + 2);
        self.lex.is_modifier(next) || self.is_noun_at(toks, i + 1) || ends_phrase
    }
}

impl Walker<'_, '_> {
    fn run(mut self) -> Clause {
        let mut i = 0;
        while i < self.toks.len() {
            let next = self.step(i);
            i = next.max(i + 1);
        }
        self.finish()
    }

    /// Handle the construction starting at `i`; returns where the next one starts.
    fn step(&mut self, i: usize) -> usize {
        let ctx = self.ctx;
        let lex = ctx.lex;
        let toks = self.toks;
        let t = &toks[i];
        match t.kind {
            Kind::Punct => {
                self.punctuation(t);
                return i + 1;
            }
            Kind::Quoted => {
                self.text(quote(&t.text));
                return i + 1;
            }
            Kind::Word | Kind::Number => {}
        }
        if let Some(end) = self.relation(i) {
            return end;
        }
        if let Some(k) = lex.drop_phrases.match_at(toks, i) {
            return i + k;
        }
        if let Some(k) = lex.openers.match_at(toks, i) {
            return i + k;
        }
        // "marked spaces", "labeled doors": a past participle before a noun modifies it.
        let modifier_here = ctx.modifies_next(toks, i);
        let signage = lex
            .signage_verbs
            .match_at(toks, i)
            .filter(|_| !(modifier_here && t.lower.ends_with("ed")));
        if let Some(k) = signage {
            return self.signage(i, k);
        }
        if let Some(k) = lex.with_words.match_at(toks, i) {
            return self.with_words(i, k);
        }
        // "loading docks": a multi-word noun wins over the verb reading of its first word.
        let noun_here = ctx
            .nouns
            .match_at_plural(toks, i, |x| ctx.vocab.singular_word(x))
            .is_some_and(|k| k >= 2);
        if let Some(k) = lex.drop_clauses.match_at(toks, i).filter(|_| !noun_here) {
            return self.interpretive(i, k);
        }
        if let Some(k) = lex.conjunctions.match_at(toks, i) {
            self.flush();
            return i + k;
        }
        // "parked cars", "textured walls": a participle modifying the noun after it.
        if let Some(k) = lex.skip_verbs.match_at(toks, i).filter(|_| !modifier_here) {
            self.note(self.describes(), &toks[i..i + k]);
            return i + k;
        }
        if self.anchor().is_some() && !noun_here && ctx.verb_at(toks, i) {
            return self.participle(i);
        }
        if t.word().is_some_and(|w| lex.prepositions.contains(w)) {
            // A preposition that starts no relation ("mounted above", "driving down the
            // road") is never a head.
            self.note(self.describes(), &toks[i..i + 1]);
            return i + 1;
        }
        match ctx.noun_phrase(toks, i, 0) {
            Some((np, end)) => {
                self.noun_phrase(np);
                end
            }
            None => {
                // A word that starts no phrase ("walking", "ahead"): it describes the object.
                self.note(self.describes(), &toks[i..i + 1]);
                i + 1
            }
        }
    }

    /// The object a relation or with-phrase hangs off: after a comma, the subject.
    fn anchor(&self) -> Option<usize> {
        if self.after_comma {
            self.clause.subject.or(self.last)
        } else {
            self.last.or(self.clause.subject)
        }
    }

    /// The source of a relation: the anchor, or the host of a transient with-object.
    fn source(&self) -> Option<usize> {
        let anchor = self.anchor();
        match self.carried {
            Some((object, host)) if anchor == Some(object) => Some(host),
            _ => anchor,
        }
    }

    /// The object evidence met now describes: the anchor, except in an inverted clause,
    /// where it describes the subject still to come.
    fn describes(&self) -> Option<usize> {
        match self.mode {
            Mode::Inverted { .. } => None,
            _ => self.anchor(),
        }
    }

    /// Keep the content words of `toks` as evidence about `target`; quoted text among them
    /// becomes its own text attribute.
    fn note(&mut self, target: Option<usize>, toks: &[Token]) {
        let words: Vec<String> = content_words(self.ctx, toks).collect();
        self.note_words(target, words);
        for t in toks.iter().filter(|t| t.kind == Kind::Quoted) {
            self.text(quote(&t.text));
        }
    }

    fn note_words(&mut self, target: Option<usize>, words: Vec<String>) {
        if words.is_empty() {
            return;
        }
        if self.evidence.target != target {
            self.flush();
        }
        self.evidence.target = target;
        self.evidence.words.extend(words);
    }

    /// Evidence so far becomes one attribute phrase of the object it describes.
    fn flush(&mut self) {
        let evidence = std::mem::take(&mut self.evidence);
        if evidence.words.is_empty() {
            return;
        }
        match evidence.target {
            Some(n) => self.b.add_attribute(n, evidence.words.join(" ")),
            None => self.orphans.extend(evidence.words),
        }
    }

    /// Quoted text describes the last object (or the next one, if none came yet).
    fn text(&mut self, text: String) {
        match self.last.or(self.clause.subject) {
            Some(n) => self.b.add_attribute(n, text),
            None => self.orphan_texts.push(text),
        }
    }

    /// A new object takes the evidence that was waiting for it.
    fn adopt(&mut self, n: usize) {
        if !self.orphans.is_empty() {
            let words = std::mem::take(&mut self.orphans);
            self.b.add_attribute(n, words.join(" "));
        }
        for text in std::mem::take(&mut self.orphan_texts) {
            self.b.add_attribute(n, text);
        }
    }

    /// Switch mode; a with-word or relation phrasing that found no object goes to its owner.
    fn set_mode(&mut self, mode: Mode) {
        match std::mem::replace(&mut self.mode, mode) {
            Mode::With { host, surface } | Mode::Lined { host, surface } => {
                self.give(host, surface);
            }
            Mode::Inverted {
                landmark: Some(landmark),
                surface,
                ..
            } => self.give(landmark, surface),
            _ => {}
        }
    }

    fn give(&mut self, n: usize, words: Vec<String>) {
        if !words.is_empty() {
            self.b.add_attribute(n, words.join(" "));
        }
    }

    fn punctuation(&mut self, t: &Token) {
        self.flush();
        if t.is_punct(',') {
            self.after_comma = true;
            // "along the road, and a fence behind them": a comma ends the targets of a
            // relation ("between a bank and a shop" has none).
            if matches!(self.mode, Mode::Relation { .. }) {
                self.set_mode(Mode::Plain);
            }
        } else {
            self.after_comma = false;
            self.set_mode(Mode::Plain);
        }
    }

    /// A relation phrase followed by a noun phrase: the next phrase is its target. Its written
    /// words that the canonical name lacks ("lining" for `along`) describe the source.
    fn relation(&mut self, i: usize) -> Option<usize> {
        let ctx = self.ctx;
        let toks = self.toks;
        let k = ctx
            .relations
            .match_at(toks, i)
            .filter(|&k| ctx.np_starts(toks, i + k))?;
        // "in the background", "under construction", "in motion": a longer phrase wins.
        let lex = ctx.lex;
        let longer = [&lex.drop_phrases, &lex.drop_clauses, &lex.skip_verbs]
            .iter()
            .any(|set| set.match_at(toks, i).is_some_and(|d| d > k));
        if longer {
            return None;
        }
        let phrase: Vec<&str> = toks[i..i + k].iter().map(|t| t.lower.as_str()).collect();
        let relation = ctx
            .vocab
            .canonical_relation(&phrase.join(" "))
            .unwrap_or(crate::graph::normalize::FALLBACK_RELATION)
            .to_string();
        let surface: Vec<String> = content_words(ctx, &toks[i..i + k])
            .filter(|w| !relation.split(' ').any(|r| r == w))
            .collect();
        let anchor = self.source();
        if anchor.is_none() && self.clause.top.is_empty() && only_adverbs(&toks[..i]) {
            // "Directly across from ...": the adverbs describe the subject too.
            self.flush();
            let mut words = std::mem::take(&mut self.orphans);
            words.extend(surface);
            self.set_mode(Mode::Inverted {
                landmark: None,
                relation,
                surface: words,
            });
        } else {
            // "parked along": the verb and the relation's words are one phrase of the source.
            self.note_words(anchor, surface);
            self.flush();
            self.set_mode(Mode::Relation {
                source: anchor,
                relation,
            });
        }
        self.after_comma = false;
        Some(i + k)
    }

    /// A signage verb: its text is an attribute of the object before it, and so is the verb.
    fn signage(&mut self, i: usize, k: usize) -> usize {
        let toks = self.toks;
        let verb = if k == 1 { toks[i].lower.as_str() } else { "" };
        let target = self.last.or(self.clause.subject);
        match self.ctx.signage_text(toks, i + k, verb) {
            Some((text, end)) => {
                self.note(target, &toks[i..i + k]);
                self.flush();
                match target {
                    Some(n) => self.b.add_attribute(n, text),
                    None => self.orphan_texts.push(text),
                }
                end
            }
            // "displaying information", "signage for parking": no text, a description.
            None => self.participle_phrase(i, i + k),
        }
    }

    fn with_words(&mut self, i: usize, k: usize) -> usize {
        let surface: Vec<String> = content_words(self.ctx, &self.toks[i..i + k]).collect();
        self.flush();
        match self.anchor() {
            // "lined with trees": the objects run along the host.
            Some(host) if self.toks[i].lower == "lined" => {
                self.set_mode(Mode::Lined { host, surface })
            }
            Some(host) => self.set_mode(Mode::With { host, surface }),
            None => {
                self.note_words(None, surface);
                self.set_mode(Mode::Plain);
            }
        }
        self.after_comma = false;
        i + k
    }

    /// "indicating a turn ahead", "providing shade": the clause up to the next comma is one
    /// attribute phrase of the object it follows.
    fn interpretive(&mut self, i: usize, k: usize) -> usize {
        let end = skip_clause(self.ctx, self.toks, i + k);
        let toks = self.toks;
        let target = self.describes();
        self.flush();
        self.note(target, &toks[i..end]);
        self.flush();
        end
    }

    /// A verb form after an object ("arching over the water", "parked", "displaying
    /// information"): evidence about the object. A relation after it still makes an edge, a
    /// known object its own node; other words after it belong to the phrase.
    fn participle(&mut self, i: usize) -> usize {
        self.participle_phrase(i, i + 1)
    }

    fn participle_phrase(&mut self, i: usize, after: usize) -> usize {
        let ctx = self.ctx;
        let toks = self.toks;
        let target = self.describes();
        self.note(target, &toks[i..after]);
        let ends_here = toks.get(after).is_none_or(|t| t.kind == Kind::Punct)
            || ctx.relations.match_at(toks, after).is_some();
        if ends_here {
            return after;
        }
        match ctx.noun_phrase(toks, after, 0) {
            Some((np, end)) if !np.known && !np.pronoun && !np.head.is_empty() => {
                self.note(target, &toks[after..end]);
                end
            }
            _ => after,
        }
    }

    fn noun_phrase(&mut self, np: NounPhrase) {
        self.after_comma = false;
        self.flush();
        let node = if np.pronoun {
            self.previous.or(self.clause.subject)
        } else if np.head.is_empty() {
            // Text without a head: it describes the last object.
            for text in np.texts {
                self.text(text);
            }
            return;
        } else {
            None
        };
        let is_new = node.is_none();
        match self.mode.clone() {
            Mode::Plain => {
                let Some(n) = node.or_else(|| self.ctx.add(self.b, &np)) else {
                    return;
                };
                if !np.pronoun {
                    self.clause.top.push(n);
                }
                self.clause.subject.get_or_insert(n);
                self.last = Some(n);
            }
            Mode::Relation { source, relation } => {
                let Some(n) = node.or_else(|| self.ctx.add(self.b, &np)) else {
                    return;
                };
                if let Some(s) = source {
                    self.b.add_edge(s, n, &relation);
                } else {
                    self.clause.top.push(n);
                    self.clause.subject.get_or_insert(n);
                }
                self.last = Some(n);
            }
            Mode::Inverted {
                landmark,
                relation,
                surface,
            } => {
                let Some(n) = node.or_else(|| self.ctx.add(self.b, &np)) else {
                    return;
                };
                match landmark {
                    None => {
                        self.mode = Mode::Inverted {
                            landmark: Some(n),
                            relation,
                            surface,
                        };
                    }
                    Some(landmark) => {
                        self.b.add_edge(n, landmark, &relation);
                        self.give(n, surface);
                        self.clause.top.insert(0, n);
                        self.clause.subject = Some(n);
                        self.mode = Mode::Plain;
                    }
                }
                self.last = Some(n);
            }
            Mode::Lined { host, surface } => {
                if let Some(n) = node.or_else(|| self.ctx.add(self.b, &np)) {
                    self.b.add_edge(n, host, "along");
                    let rest = Mode::Lined {
                        host,
                        surface: vec![],
                    };
                    self.surface_to(host, n, surface, rest);
                    self.last = Some(n);
                    if self.b.is_transient(n) {
                        self.carried = Some((n, host));
                    }
                }
            }
            Mode::With { host, surface } => {
                if node.is_some() {
                    return;
                }
                let n = self.ctx.with_phrase(self.b, host, np);
                let rest = Mode::With {
                    host,
                    surface: vec![],
                };
                self.surface_to(host, n.unwrap_or(host), surface, rest);
                if let Some(n) = n {
                    self.last = Some(n);
                    if self.b.is_transient(n) {
                        self.carried = Some((n, host));
                    }
                }
            }
        }
        if is_new && let Some(n) = self.last {
            self.adopt(n);
        }
    }

    /// The with-word of a host ("filled with", "lined with") describes the host, unless its
    /// first object is transient: "filled with cars" leaves with the cars.
    fn surface_to(&mut self, host: usize, object: usize, surface: Vec<String>, rest: Mode) {
        let owner = if self.b.is_transient(object) {
            object
        } else {
            host
        };
        self.give(owner, surface);
        self.mode = rest;
    }

    fn finish(mut self) -> Clause {
        self.flush();
        // "Behind the church.": an inverted clause without subject keeps its landmark.
        if let Mode::Inverted {
            landmark: Some(landmark),
            ..
        } = self.mode
            && self.clause.top.is_empty()
        {
            self.clause.top.push(landmark);
            self.clause.subject = Some(landmark);
        }
        self.set_mode(Mode::Plain);
        if let Some(n) = self.clause.subject {
            self.adopt(n);
        }
        self.clause
    }
}
