//! Noun-phrase chunking: determiners, modifiers and a head noun, with visible text.
//!
//! "A tall, red-brick building" → head "building", attributes ["tall", "red-brick"];
//! "a Verizon sign" → head "sign", attributes ["\"Verizon\""]; "a row of palm trees" → head
//! "palm trees", attributes ["row"].

use crate::graph::tfidf::is_stop_word;
use crate::parse::rules::Context;
use crate::parse::rules::tokens::{Kind, Token};

/// How deep "a row of a group of ..." may nest.
const MAX_DEPTH: usize = 3;

#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct NounPhrase {
    /// Lower-case head as written ("palm trees"); empty for a pronoun.
    pub head: String,
    /// Modifier attributes, in order ("tall", "red-brick", "bus stop").
    pub modifiers: Vec<String>,
    /// Visible text, already quoted: `"GOTHAM"`.
    pub texts: Vec<String>,
    /// Is the head a known noun (lexicon or vocabulary)?
    pub known: bool,
    /// "it", "them": refers back to the clause subject.
    pub pronoun: bool,
}

impl NounPhrase {
    /// Modifiers and head as one phrase ("red roof"), for with-attributes.
    pub fn phrase(&self) -> String {
        let mut p = self.modifiers.join(" ");
        if !p.is_empty() {
            p.push(' ');
        }
        p.push_str(&self.head);
        p
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
enum UnitKind {
    Modifier,
    Text,
    Noun,
    Unknown,
}

#[derive(Debug, Clone)]
struct Unit {
    kind: UnitKind,
    lower: String,
    text: String,
    /// Part of a name: capitalised where a name can start (not the segment's first word).
    capitalised: bool,
    /// Capitalised as written, also a modifier ("Main" of "Main Street").
    written_caps: bool,
}

pub fn quote(text: &str) -> String {
    format!("\"{}\"", text.trim())
}

pub fn is_participle(w: &str) -> bool {
    w.len() > 4 && (w.ends_with("ing") || w.ends_with("ed"))
}

impl Context<'_> {
    pub fn is_determiner(&self, t: &Token) -> bool {
        t.word().is_some_and(|w| self.lex.determiners.contains(w))
    }

    /// Could a noun phrase start at `pos`?
    pub fn np_starts(&self, toks: &[Token], pos: usize) -> bool {
        match toks.get(pos) {
            Some(t) if t.kind == Kind::Quoted => true,
            Some(t) if t.kind == Kind::Number => true,
            Some(t) if t.kind == Kind::Word => {
                self.is_determiner(t)
                    || matches!(t.lower.as_str(), "it" | "them")
                    || self
                        .nouns
                        .match_at_plural(toks, pos, |x| self.vocab.singular_word(x))
                        .is_some()
                    || !self.is_boundary(toks, pos)
            }
            _ => false,
        }
    }

    /// Does a clause-level construction (relation, with, verb, conjunction ...) start here?
    pub fn is_boundary(&self, toks: &[Token], pos: usize) -> bool {
        let Some(t) = toks.get(pos) else {
            return true;
        };
        let Some(w) = t.word() else {
            return t.kind != Kind::Quoted;
        };
        if matches!(
            w,
            "of" | "to" | "for" | "that" | "which" | "who" | "where" | "while" | "whose"
        ) {
            return true;
        }
        let lex = self.lex;
        lex.prepositions.contains(w)
            || self.relations.match_at(toks, pos).is_some()
            || lex.with_words.match_at(toks, pos).is_some()
            || lex.signage_verbs.match_at(toks, pos).is_some()
            || lex.drop_clauses.match_at(toks, pos).is_some()
            || lex.conjunctions.match_at(toks, pos).is_some()
            || lex.skip_verbs.match_at(toks, pos).is_some()
            || lex.drop_phrases.match_at(toks, pos).is_some()
    }

    /// At `pos`, "and" (or "or", "&") followed by a modifier: "red and white", "parked and
    /// moving cars".
    pub fn coordinated_modifier(&self, toks: &[Token], pos: usize) -> bool {
        let conjunction = toks
            .get(pos)
            .and_then(Token::word)
            .is_some_and(|w| matches!(w, "and" | "or" | "&"));
        conjunction
            && toks.get(pos + 1).and_then(Token::word).is_some_and(|x| {
                self.lex.is_modifier(x) || (is_participle(x) && self.modifies_next(toks, pos + 1))
            })
    }

    /// Does a noun start at `pos`: a known one, or a transient thing ("cars")?
    pub fn is_noun_at(&self, toks: &[Token], pos: usize) -> bool {
        if self
            .nouns
            .match_at_plural(toks, pos, |x| self.vocab.singular_word(x))
            .is_some()
        {
            return true;
        }
        toks.get(pos).and_then(Token::word).is_some_and(|w| {
            self.vocab
                .is_transient_label(&self.vocab.canonical_label(w))
        })
    }

    /// After a comma inside a modifier list, does the list go on ("a modern, glass-fronted
    /// building")? A modifier, or an unknown word that is followed by more of the phrase.
    fn modifier_list_goes_on(&self, toks: &[Token], j: usize) -> bool {
        let Some(w) = toks.get(j).and_then(Token::word) else {
            return false;
        };
        if self.lex.is_modifier(w) {
            return true;
        }
        let continues = |k: usize| {
            toks.get(k).is_some_and(|t| {
                t.kind == Kind::Word && !self.is_boundary(toks, k) && !self.is_determiner(t)
            })
        };
        continues(j)
            && self
                .nouns
                .match_at_plural(toks, j, |x| self.vocab.singular_word(x))
                .is_none()
            && continues(j + 1)
    }

    fn is_known_word(&self, w: &str) -> bool {
        let lex = self.lex;
        lex.is_modifier(w) || lex.fillers.contains(w) || lex.determiners.contains(w)
    }

    /// Parse a noun phrase at `pos`; `initial` is the segment's first token index (its
    /// capital letter is not a name). Returns the phrase and the index after it.
    pub fn noun_phrase(
        &self,
        toks: &[Token],
        pos: usize,
        initial: usize,
    ) -> Option<(NounPhrase, usize)> {
        self.noun_phrase_at(toks, pos, initial, 0)
    }

    fn noun_phrase_at(
        &self,
        toks: &[Token],
        pos: usize,
        initial: usize,
        depth: usize,
    ) -> Option<(NounPhrase, usize)> {
        let lex = self.lex;
        let mut i = pos;
        let mut units: Vec<Unit> = Vec::new();
        let mut had_det = false;
        while i < toks.len() {
            let t = &toks[i];
            match t.kind {
                Kind::Quoted => {
                    units.push(Unit {
                        kind: UnitKind::Text,
                        lower: t.lower.clone(),
                        text: t.text.clone(),
                        capitalised: false,
                        written_caps: false,
                    });
                    i += 1;
                    continue;
                }
                Kind::Punct => {
                    // "a tall, multi-story building": a comma inside a modifier list.
                    let in_list = t.is_punct(',')
                        && units.last().is_some_and(|u| u.kind == UnitKind::Modifier)
                        && self.modifier_list_goes_on(toks, i + 1);
                    if in_list {
                        i += 1;
                        continue;
                    }
                    break;
                }
                Kind::Number => {
                    let next_word = toks
                        .get(i + 1)
                        .is_some_and(|n| n.kind == Kind::Word && !self.is_boundary(toks, i + 1));
                    if next_word {
                        units.push(Unit {
                            kind: UnitKind::Modifier,
                            lower: t.lower.clone(),
                            text: t.text.clone(),
                            capitalised: false,
                            written_caps: false,
                        });
                        i += 1;
                        continue;
                    }
                    break;
                }
                Kind::Word => {}
            }
            let w = t.lower.as_str();
            let started = had_det || !units.is_empty();
            // Fillers and picture words read as modifiers ("a street scene" → road).
            let filler = lex.fillers.contains(w) || lex.picture_words.contains(w);
            if units.is_empty() && lex.determiners.contains(w) {
                had_det = true;
                i += 1;
                continue;
            }
            if !started && matches!(w, "it" | "them") {
                let np = NounPhrase {
                    pronoun: true,
                    ..NounPhrase::default()
                };
                return Some((np, i + 1));
            }
            // "a pair of" / "a couple of": a count.
            if let Some(k) = self
                .nouns
                .match_at_plural(toks, i, |x| self.vocab.singular_word(x))
                // "a skyscraper towers over a park": a longer relation phrase wins.
                && !(started && self.relations.match_at(toks, i).is_some_and(|r| r > k))
            {
                let words: Vec<&str> = toks[i..i + k].iter().map(|t| t.lower.as_str()).collect();
                let text: Vec<&str> = toks[i..i + k].iter().map(|t| t.text.as_str()).collect();
                units.push(Unit {
                    kind: UnitKind::Noun,
                    lower: words.join(" "),
                    text: text.join(" "),
                    capitalised: i > initial && t.is_capitalised(),
                    written_caps: i > initial && t.is_capitalised(),
                });
                i += k;
                continue;
            }
            if started {
                if lex.determiners.contains(w) {
                    break;
                }
                // "red and white awning", "parked and moving cars": a conjunction between
                // modifiers.
                let and_list = units.last().is_some_and(|u| {
                    u.kind == UnitKind::Modifier
                        || (u.kind == UnitKind::Unknown && is_participle(&u.lower))
                }) && self.coordinated_modifier(toks, i);
                if and_list {
                    i += 1;
                    continue;
                }
                // "a nearby building", "the adjacent wall": relation words used as adjectives.
                let adjectival = filler
                    && toks.get(i + 1).is_some_and(|n| {
                        n.kind == Kind::Word && !matches!(n.lower.as_str(), "to" | "of" | "from")
                    });
                // "a no standing sign": a participle right before a known noun modifies it.
                let before_noun = is_participle(w)
                    && self.relations.match_at(toks, i).is_none()
                    && lex.with_words.match_at(toks, i).is_none()
                    && lex.drop_clauses.match_at(toks, i).is_none()
                    && lex.signage_verbs.match_at(toks, i).is_none()
                    && self.is_noun_at(toks, i + 1);
                if !adjectival && !before_noun && self.is_boundary(toks, i) {
                    break;
                }
            } else if filler && toks.get(i + 1).is_none_or(|n| n.kind != Kind::Word) {
                break;
            }
            // "lighting", "cars": nouns, whatever their ending.
            if is_participle(w) && !self.is_known_word(w) && !self.is_noun_at(toks, i) {
                // "a winding road": a participle inside the phrase only if a word follows.
                let continues = toks.get(i + 1).is_some_and(|n| {
                    n.kind == Kind::Word && !self.is_boundary(toks, i + 1) && !self.is_determiner(n)
                }) || self.coordinated_modifier(toks, i + 1);
                // "a street leading deeper into ...": after a noun, a participle is a verb
                // unless it modifies the next word ("a no standing sign").
                let verb_after_noun = units.last().is_some_and(|u| u.kind == UnitKind::Noun)
                    && !self.modifies_next(toks, i);
                if !continues || verb_after_noun {
                    if started {
                        break;
                    }
                    // A phrase cannot start with a bare participle ("walking"), only with
                    // one that modifies what follows ("parked white vans").
                    return None;
                }
            }
            let kind = if lex.is_modifier(w) || filler {
                UnitKind::Modifier
            } else {
                UnitKind::Unknown
            };
            let is_caps_word = t.text.len() >= 2
                && t.text.chars().all(|c| !c.is_lowercase())
                && t.text.chars().any(char::is_alphabetic);
            // "A black SUV": a transient thing is no name, however it is written.
            let capitalised = t.is_capitalised()
                && kind == UnitKind::Unknown
                && (i > initial || is_caps_word)
                && w != "i"
                && !self.is_noun_at(toks, i);
            units.push(Unit {
                kind,
                lower: w.to_string(),
                text: t.text.clone(),
                capitalised,
                written_caps: t.is_capitalised() && i > initial,
            });
            i += 1;
            if units.len() > 12 {
                break;
            }
        }
        let head_at = units
            .iter()
            .rposition(|u| matches!(u.kind, UnitKind::Noun | UnitKind::Unknown))
            // "a pedestrian waiting": a modifier that is also a noun, last, is the head.
            .or_else(|| {
                let last = units.len().checked_sub(1)?;
                let u = &units[last];
                let noun = self.nouns.contains(&u.lower)
                    || self
                        .vocab
                        .is_transient_label(&self.vocab.canonical_label(&u.lower));
                (u.kind == UnitKind::Modifier && noun).then_some(last)
            });
        let Some(head_at) = head_at else {
            // Only text ("the "OPEN""): a phrase without head, carrying the text.
            let texts: Vec<String> = units
                .iter()
                .filter(|u| u.kind == UnitKind::Text)
                .map(|u| quote(&u.text))
                .collect();
            if texts.is_empty() {
                return None;
            }
            return Some((
                NounPhrase {
                    texts,
                    ..NounPhrase::default()
                },
                i,
            ));
        };
        let mut np = self.assemble(&units, head_at);
        // Visible text right after the head: `the number "12"`, `the number 12`.
        let head_word = np.head.rsplit(' ').next().unwrap_or("").to_string();
        let text_noun = lex.text_nouns.contains(&head_word);
        while let Some(t) = toks
            .get(i)
            .filter(|t| t.kind == Kind::Quoted || (text_noun && t.kind == Kind::Number))
        {
            np.texts.push(quote(&t.text));
            i += 1;
        }
        // "a row of trees", "the edge of the road": the noun after "of" becomes the head.
        let of_next = toks
            .get(i)
            .is_some_and(|t| matches!(t.lower.as_str(), "of" | "to"));
        if of_next && depth < MAX_DEPTH {
            let collective =
                lex.collectives.contains(&head_word) || lex.collectives_kept.contains(&head_word);
            let preposition_of = toks[i].lower == "of";
            if let Some((inner, end)) = self.noun_phrase_at(toks, i + 1, initial, depth + 1) {
                if collective && preposition_of && !inner.head.is_empty() && !inner.pronoun {
                    let mut merged = inner;
                    let mut modifiers = np.modifiers;
                    // "a series of arches" → arch ["series"]: the collection word is what
                    // the text said about the objects (stop words such as "side" aside).
                    if !is_stop_word(&head_word) {
                        modifiers.push(self.vocab.singular_word(&head_word));
                    }
                    modifiers.append(&mut merged.modifiers);
                    merged.modifiers = modifiers;
                    np.texts.append(&mut merged.texts);
                    merged.texts = np.texts;
                    return Some((merged, end));
                }
                if !inner.pronoun && (!collective || inner.head.is_empty()) {
                    // "the entrance to the Post Office": the complement describes the head.
                    if inner.texts.is_empty() && !inner.head.is_empty() {
                        np.modifiers.push(inner.phrase());
                    }
                    np.texts.extend(inner.texts);
                    return Some((np, end));
                }
            }
        }
        Some((np, i))
    }

    fn assemble(&self, units: &[Unit], head_at: usize) -> NounPhrase {
        let head = &units[head_at];
        let mut np = NounPhrase {
            known: head.kind == UnitKind::Noun,
            ..NounPhrase::default()
        };
        // A capitalised run ending in the head is a name: "United States Post Office", "Main
        // Street" (a capitalised modifier belongs to the name).
        let mut name_start = head_at;
        while name_start > 0
            && (units[name_start - 1].capitalised
                || (units[name_start - 1].written_caps
                    && units[name_start - 1].kind == UnitKind::Modifier))
            && units[name_start - 1].kind != UnitKind::Text
        {
            name_start -= 1;
        }
        // "the Hotel": a known noun alone, capitalised, is no visible text.
        let head_is_name =
            head.capitalised && !(head.kind == UnitKind::Noun && name_start == head_at);
        if head_is_name {
            let name: Vec<&str> = units[name_start..=head_at]
                .iter()
                .map(|u| u.text.as_str())
                .collect();
            np.texts.push(quote(&name.join(" ")));
            np.head = if head.kind == UnitKind::Noun {
                head.lower.clone()
            } else {
                "shop".to_string()
            };
            if head.kind != UnitKind::Noun {
                np.known = true;
            }
        } else {
            np.head = head.lower.clone();
        }
        let mod_end = if head_is_name { name_start } else { head_at };
        let mut pending: Vec<&str> = Vec::new();
        let mut name: Vec<&str> = Vec::new();
        let flush = |pending: &mut Vec<&str>, np: &mut NounPhrase| {
            if !pending.is_empty() {
                np.modifiers.push(pending.join(" "));
                pending.clear();
            }
        };
        for u in &units[..mod_end] {
            if u.capitalised {
                flush(&mut pending, &mut np);
                name.push(&u.text);
                continue;
            }
            if !name.is_empty() {
                np.texts.push(quote(&name.join(" ")));
                name.clear();
            }
            match u.kind {
                UnitKind::Modifier => {
                    flush(&mut pending, &mut np);
                    if self.lex.keeps_modifier(&u.lower) {
                        np.modifiers.push(u.lower.clone());
                    }
                }
                UnitKind::Text => {
                    flush(&mut pending, &mut np);
                    np.texts.push(quote(&u.text));
                }
                UnitKind::Noun | UnitKind::Unknown => pending.push(&u.lower),
            }
        }
        flush(&mut pending, &mut np);
        if !name.is_empty() {
            np.texts.push(quote(&name.join(" ")));
        }
        // Modifiers after the head ("buildings visible"), and text.
        for u in &units[head_at + 1..] {
            match u.kind {
                UnitKind::Text => np.texts.push(quote(&u.text)),
                UnitKind::Modifier if self.lex.keeps_modifier(&u.lower) => {
                    np.modifiers.push(u.lower.clone())
                }
                _ => {}
            }
        }
        np
    }
}
