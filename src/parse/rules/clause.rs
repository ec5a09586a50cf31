//! The clause walker: noun phrases, relations, with-phrases, signage and dropped clauses of
//! one segment (an enumerated item or a prose sentence).

use crate::parse::rules::Context;
use crate::parse::rules::builder::Builder;
use crate::parse::rules::chunk::NounPhrase;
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
    /// "On the corner stands a bank": the landmark comes first, the subject after.
    Inverted { landmark: usize, relation: String },
    /// A part, property or carried object of `host`.
    With { host: usize },
    /// An object running along `host` ("lined with trees").
    Lined { host: usize },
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

/// The end of a dropped clause: the next comma, stop, or "and" starting a new phrase.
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

impl Context<'_> {
    /// Walk one segment, adding nodes and edges to `b`. `previous` is the subject of the
    /// previous sentence, for "it".
    pub fn walk(&self, toks: &[Token], b: &mut Builder, previous: Option<usize>) -> Clause {
        let lex = self.lex;
        let mut clause = Clause::default();
        let mut mode = Mode::Plain;
        let mut after_comma = false;
        let mut last: Option<usize> = None;
        let mut i = 0;
        while i < toks.len() {
            let t = &toks[i];
            match t.kind {
                Kind::Punct => {
                    if t.is_punct(',') {
                        after_comma = true;
                    } else {
                        after_comma = false;
                        mode = Mode::Plain;
                    }
                    i += 1;
                    continue;
                }
                Kind::Quoted => {
                    if let Some(n) = last.or(clause.subject) {
                        b.add_attribute(n, crate::parse::rules::chunk::quote(&t.text));
                    }
                    i += 1;
                    continue;
                }
                Kind::Word | Kind::Number => {}
            }
            // The object a relation or with-phrase hangs off: after a comma, the subject.
            let anchor = if after_comma {
                clause.subject.or(last)
            } else {
                last.or(clause.subject)
            };
            let relation = self
                .relations
                .match_at(toks, i)
                .filter(|&k| self.np_starts(toks, i + k));
            let dropped = lex.drop_phrases.match_at(toks, i);
            if let Some(k) = relation
                && dropped.is_none_or(|d| k >= d)
            {
                let phrase: Vec<&str> = toks[i..i + k].iter().map(|t| t.lower.as_str()).collect();
                let relation = self
                    .vocab
                    .canonical_relation(&phrase.join(" "))
                    .unwrap_or(crate::graph::normalize::FALLBACK_RELATION)
                    .to_string();
                mode = if anchor.is_none() && clause.top.is_empty() && only_adverbs(&toks[..i]) {
                    Mode::Inverted {
                        landmark: usize::MAX,
                        relation,
                    }
                } else {
                    Mode::Relation {
                        source: anchor,
                        relation,
                    }
                };
                after_comma = false;
                i += k;
                continue;
            }
            if let Some(k) = dropped {
                i += k;
                continue;
            }
            if let Some(k) = lex.openers.match_at(toks, i) {
                i += k;
                continue;
            }
            if let Some(k) = lex.signage_verbs.match_at(toks, i) {
                let verb = if k == 1 { t.lower.as_str() } else { "" };
                if let Some((text, end)) = self.signage_text(toks, i + k, verb) {
                    if let Some(n) = last.or(clause.subject) {
                        b.add_attribute(n, text);
                    }
                    i = end;
                } else {
                    i = skip_clause(self, toks, i + k);
                }
                continue;
            }
            if let Some(k) = lex.with_words.match_at(toks, i) {
                match anchor {
                    // "lined with trees": the objects run along the host.
                    Some(host) if t.lower == "lined" => mode = Mode::Lined { host },
                    Some(host) => mode = Mode::With { host },
                    None => mode = Mode::Plain,
                }
                after_comma = false;
                i += k;
                continue;
            }
            // "loading docks": a multi-word noun wins over the verb reading of its first word.
            let noun_here = self
                .nouns
                .match_at_plural(toks, i, |x| self.vocab.singular_word(x))
                .is_some_and(|k| k >= 2);
            if let Some(k) = lex.drop_clauses.match_at(toks, i).filter(|_| !noun_here) {
                i = skip_clause(self, toks, i + k);
                continue;
            }
            if let Some(k) = lex.conjunctions.match_at(toks, i) {
                i += k;
                continue;
            }
            if let Some(k) = lex.skip_verbs.match_at(toks, i) {
                i += k;
                continue;
            }
            let w = t.lower.as_str();
            let participle = w.len() > 4
                && (w.ends_with("ing") || w.ends_with("ed"))
                && !lex.is_modifier(w)
                && self
                    .nouns
                    .match_at_plural(toks, i, |x| self.vocab.singular_word(x))
                    .is_none();
            if participle && last.is_some() && !noun_here {
                // "parked along the curb" keeps the relation; "reflecting the sky" is dropped.
                if self.relations.match_at(toks, i + 1).is_some()
                    || toks.get(i + 1).is_none_or(|n| n.kind == Kind::Punct)
                {
                    i += 1;
                } else {
                    i = skip_clause(self, toks, i + 1);
                }
                continue;
            }
            if matches!(
                w,
                "of" | "to" | "from" | "in" | "on" | "at" | "into" | "onto" | "as"
            ) {
                i += 1;
                continue;
            }
            let Some((np, end)) = self.noun_phrase(toks, i, 0) else {
                i += 1;
                continue;
            };
            i = end.max(i + 1);
            after_comma = false;
            let node = if np.pronoun {
                previous.or(clause.subject)
            } else if np.head.is_empty() {
                // Text without a head: it describes the last object.
                if let Some(n) = last.or(clause.subject) {
                    for text in np.texts {
                        b.add_attribute(n, text);
                    }
                }
                continue;
            } else {
                None
            };
            match mode.clone() {
                Mode::Plain => {
                    let Some(n) = node.or_else(|| self.add(b, &np)) else {
                        continue;
                    };
                    if !np.pronoun {
                        clause.top.push(n);
                    }
                    clause.subject.get_or_insert(n);
                    last = Some(n);
                }
                Mode::Relation { source, relation } => {
                    let Some(n) = node.or_else(|| self.add(b, &np)) else {
                        continue;
                    };
                    if let Some(s) = source {
                        b.add_edge(s, n, &relation);
                    } else {
                        clause.top.push(n);
                        clause.subject.get_or_insert(n);
                    }
                    last = Some(n);
                }
                Mode::Inverted { landmark, relation } => {
                    let Some(n) = node.or_else(|| self.add(b, &np)) else {
                        continue;
                    };
                    if landmark == usize::MAX {
                        mode = Mode::Inverted {
                            landmark: n,
                            relation,
                        };
                    } else {
                        b.add_edge(n, landmark, &relation);
                        clause.top.insert(0, n);
                        clause.subject = Some(n);
                        mode = Mode::Plain;
                    }
                    last = Some(n);
                }
                Mode::Lined { host } => {
                    if let Some(n) = node.or_else(|| self.add(b, &np)) {
                        b.add_edge(n, host, "along");
                        last = Some(n);
                    }
                }
                Mode::With { host } => {
                    if node.is_some() {
                        continue;
                    }
                    if let Some(n) = self.with_phrase(b, host, np) {
                        last = Some(n);
                    }
                }
            }
        }
        if let Mode::Inverted { landmark, .. } = mode
            && landmark != usize::MAX
            && clause.top.is_empty()
        {
            clause.top.push(landmark);
            clause.subject = Some(landmark);
        }
        clause
    }

    /// A node for a noun phrase, with its modifiers and text as attributes.
    pub fn add(&self, b: &mut Builder, np: &NounPhrase) -> Option<usize> {
        let canonical = self.vocab.canonical_label(&np.head);
        let mut attributes = np.modifiers.clone();
        // "palm trees" → tree [palm]: keep the modifier the synonym mapping would lose.
        let singular = self.vocab.singular_phrase(&np.head);
        if canonical != singular
            && let Some(prefix) = singular.strip_suffix(canonical.as_str())
            && let Some(prefix) = prefix.strip_suffix(' ')
        {
            attributes.push(prefix.to_string());
        }
        attributes.extend(np.texts.iter().cloned());
        let transient = self.vocab.is_transient_label(&canonical);
        b.add_node(&np.head, attributes, transient)
    }

    /// "with X": a part or property of the host becomes an attribute; a stand-alone object
    /// becomes a node linked to the host. Returns the object's node, if one was made.
    fn with_phrase(&self, b: &mut Builder, host: usize, np: NounPhrase) -> Option<usize> {
        let lex = self.lex;
        let head_word = np.head.rsplit(' ').next().unwrap_or("");
        let canonical = self.vocab.canonical_label(&np.head);
        let transient = self.vocab.is_transient_label(&canonical);
        let is_part = lex.parts.contains(&np.head) || lex.parts.contains(head_word) || !np.known;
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
        let text_noun = lex.text_nouns.contains(&np.head) || lex.text_nouns.contains(head_word);
        if !text_noun || np.texts.is_empty() {
            b.add_attribute(host, np.phrase());
        }
        for text in np.texts {
            b.add_attribute(host, text);
        }
        None
    }
}
