//! VLM enumerations: "From left to right, the features are: 1. A tree; 2. A church ...".

use std::ops::Range;

use crate::parse::rules::Context;
use crate::parse::rules::tokens::{Kind, Token};

/// An enumeration: the items' token ranges and the relation implied by their order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Enumeration {
    pub items: Vec<Range<usize>>,
    /// "left of" for left-to-right enumerations, "right of" for right-to-left ones.
    pub order: Option<&'static str>,
}

/// Header words that announce a list ("the features are:").
const LIST_WORDS: [&str; 8] = [
    "features",
    "feature",
    "items",
    "elements",
    "objects",
    "landmarks",
    "things",
    "include",
];

/// How far into the text the header may reach.
const HEADER_TOKENS: usize = 20;

fn order_in(toks: &[Token]) -> Option<(&'static str, usize)> {
    toks.windows(3)
        .position(|w| {
            matches!(
                (
                    w[0].lower.as_str(),
                    w[1].lower.as_str(),
                    w[2].lower.as_str()
                ),
                ("left", "to", "right") | ("right", "to", "left")
            )
        })
        .map(|p| {
            (
                if toks[p].lower == "left" {
                    "left of"
                } else {
                    "right of"
                },
                p + 3,
            )
        })
}

/// Numbered item markers "1." "2)" in sequence; returns (marker index, first item token).
fn markers(toks: &[Token]) -> Vec<(usize, usize)> {
    let mut found = Vec::new();
    let mut expected: u32 = 1;
    for i in 0..toks.len() {
        let t = &toks[i];
        if t.kind != Kind::Number || t.text.parse::<u32>().ok() != Some(expected) {
            continue;
        }
        let Some(p) = toks.get(i + 1) else { continue };
        let punct = p.is_punct('.') || p.is_punct(')') || p.is_punct(':');
        let decimal = toks.get(i + 2).is_some_and(|n| n.kind == Kind::Number);
        if punct && !decimal {
            found.push((i, i + 2));
            expected += 1;
        }
    }
    found
}

impl Context<'_> {
    /// Recognise an enumeration and split it into items.
    pub fn enumeration(&self, toks: &[Token]) -> Option<Enumeration> {
        let head_len = toks.len().min(HEADER_TOKENS);
        let order = order_in(&toks[..head_len]);
        let marks = markers(toks);
        if marks.len() >= 2 || (marks.len() == 1 && order.is_some()) {
            let header = &toks[..marks[0].0];
            let order = order_in(header).map(|(o, _)| o).or(order.map(|(o, _)| o));
            let mut items = Vec::with_capacity(marks.len());
            for (k, &(_, start)) in marks.iter().enumerate() {
                let end = marks.get(k + 1).map_or(toks.len(), |m| m.0);
                items.push(start..end.max(start));
            }
            return Some(Enumeration { items, order });
        }
        // Unnumbered: a header ("From left to right:", "the features are:") then items
        // separated by semicolons, or commas before a new phrase.
        let colon = toks[..head_len].iter().position(|t| t.is_punct(':'));
        let listy = colon.is_some_and(|c| {
            toks[..c]
                .iter()
                .any(|t| LIST_WORDS.contains(&t.lower.as_str()))
        });
        let start = match (colon, order) {
            (Some(c), Some(_)) => c + 1,
            (Some(c), None) if listy => c + 1,
            (None, Some((_, after))) => {
                after + usize::from(toks.get(after).is_some_and(|t| t.is_punct(',')))
            }
            _ => return None,
        };
        let mut items = Vec::new();
        let mut item_start = start;
        let mut i = start;
        while i < toks.len() {
            let t = &toks[i];
            let split_here = if t.is_punct(';') || t.is_punct('.') {
                Some(1)
            } else if t.is_punct(',') {
                let mut j = i + 1;
                while toks
                    .get(j)
                    .is_some_and(|n| matches!(n.lower.as_str(), "and" | "then"))
                {
                    j += 1;
                }
                let next = toks.get(j);
                let new_phrase = next.is_some_and(|n| {
                    self.is_determiner(n)
                        || n.word().is_some_and(|w| self.lex.counts.contains(w))
                        || n.kind == Kind::Number
                });
                new_phrase.then_some(j - i)
            } else {
                None
            };
            if let Some(skip) = split_here {
                if i > item_start {
                    items.push(item_start..i);
                }
                i += skip;
                item_start = i;
                continue;
            }
            i += 1;
        }
        if item_start < toks.len() {
            items.push(item_start..toks.len());
        }
        if items.is_empty() {
            return None;
        }
        Some(Enumeration {
            items,
            order: order.map(|(o, _)| o),
        })
    }
}

#[cfg(test)]
mod tests {
    use crate::parse::RuleParser;
    use crate::parse::rules::tokens::tokenize;

    fn items(text: &str) -> (usize, Option<&'static str>) {
        let p = RuleParser::builtin();
        let toks = tokenize(text);
        let e = p.context().enumeration(&toks).expect("an enumeration");
        (e.items.len(), e.order)
    }

    #[test]
    fn numbered_and_unnumbered_items() {
        assert_eq!(
            items("From left to right, the features are: 1. A tree; 2. A sign, and 3. A bench."),
            (3, Some("left of"))
        );
        assert_eq!(
            items("From left to right: 1) a tree 2) a sign"),
            (2, Some("left of"))
        );
        assert_eq!(
            items("From right to left, a tree, a tall sign, and a bench."),
            (3, Some("right of"))
        );
        assert_eq!(
            items("The four main features are: a tree; a sign; a bench; a fence"),
            (4, None)
        );
        assert_eq!(items("1. A tree with 12.5 m 2. A sign"), (2, None));
    }
}
