//! Property-based fuzzing of the rule-based text → scene-graph parser (see
//! `docs/robustness.md`).
//!
//! For arbitrary text (unicode, control characters, huge repetition, punctuation soup) and
//! for description-like text built from the real vocabulary, the parser must not panic and
//! its output must be a valid, normalised graph; parsing is deterministic (also across
//! parser instances, whose hash maps are seeded differently) and ignores surrounding
//! whitespace.
//!
//! Bounded by default; a long run: `PROPTEST_CASES=20000 cargo test --release --test
//! fuzz_parser --test fuzz_graph_json`.

mod fuzz_common;

use std::collections::HashSet;
use std::sync::LazyLock;

use proptest::prelude::*;
use proptest::sample::select;
use proptest::test_runner::TestCaseError;

use fuzz_common::{ODD, PUNCT, WORDS, check_normalised, config, description, noise};
use t2g::graph::{GraphLimits, NormalizeOptions, SceneGraph, Vocabulary, normalize, validate};
use t2g::parse::RuleParser;

/// A second parser instance: its phrase tables are filled from differently seeded hash
/// maps, so comparing it with the builtin one catches iteration-order dependence.
static FRESH: LazyLock<RuleParser> =
    LazyLock::new(|| RuleParser::new(Vocabulary::builtin().clone()));

/// Everything the parser promises about `text`.
fn check_parse(text: &str) -> Result<(), TestCaseError> {
    let parser = RuleParser::builtin();
    let vocab = parser.vocabulary();
    let limits = GraphLimits::default();

    let g = parser.parse(text);
    prop_assert_eq!(
        validate(&g, &limits),
        Ok(()),
        "parse output invalid: {:?}",
        g
    );
    check_normalised(&g, vocab, true)?;
    for (i, n) in g.nodes.iter().enumerate() {
        prop_assert_eq!(&n.id, &(i + 1).to_string(), "ids not renumbered 1..n");
        prop_assert!(n.frames.is_empty());
    }

    // Deterministic, also across instances, and blind to surrounding whitespace.
    prop_assert_eq!(&parser.parse(text), &g, "second parse differs");
    prop_assert_eq!(&FRESH.parse(text), &g, "another parser instance differs");
    let padded = format!(" \t\n\u{3000}{text}\r\n \u{a0}");
    prop_assert_eq!(
        &parser.parse(&padded),
        &g,
        "surrounding whitespace changes the graph"
    );

    // Normalisation is idempotent on parser output, and the JSON form round-trips.
    prop_assert_eq!(
        &normalize(&g, vocab, NormalizeOptions::default()),
        &g,
        "normalising parser output again changes it"
    );
    let json = serde_json::to_string(&g).expect("serialise");
    let back: SceneGraph = serde_json::from_str(&json).expect("parser output JSON reads back");
    prop_assert_eq!(&back, &g);

    // The raw graph (before normalisation) is already within the limits, and keeping
    // transient objects still gives a valid normalised graph.
    let raw = parser.parse_raw(text);
    prop_assert_eq!(
        validate(&raw, &limits),
        Ok(()),
        "raw graph invalid: {:?}",
        raw
    );
    let kept = parser.parse_with(
        text,
        NormalizeOptions {
            drop_transient: false,
        },
    );
    prop_assert_eq!(
        validate(&kept, &limits),
        Ok(()),
        "graph with transients invalid"
    );
    check_normalised(&kept, vocab, false)?;
    prop_assert!(kept.nodes.len() >= g.nodes.len());
    Ok(())
}

/// Concatenated fragments: words of the vocabulary, punctuation, quotes, numbers and odd
/// characters, with or without spaces between them.
fn soup() -> BoxedStrategy<String> {
    let fragment = prop_oneof![
        3 => select(&WORDS.nouns[..]),
        2 => select(&WORDS.relations[..]),
        2 => select(&WORDS.modifiers[..]),
        1 => select(&WORDS.signage_verbs[..]),
        1 => select(&WORDS.with_words[..]),
        1 => select(&WORDS.openers[..]),
        3 => noise(),
        1 => any::<i64>().prop_map(|n| n.to_string()),
        1 => any::<f64>().prop_map(|n| n.to_string()),
    ];
    (
        prop::collection::vec(fragment, 0..60),
        select(&[" ", "", ", ", "\n", " . ", "\t"][..]),
    )
        .prop_map(|(parts, sep)| parts.join(sep))
        .boxed()
}

/// A fragment repeated many times (up to the service's 8 KiB description limit and beyond),
/// between a prefix and a suffix.
fn repetition() -> BoxedStrategy<String> {
    let unit = prop_oneof![
        Just("a tree, ".to_owned()),
        Just("1. A sign; ".to_owned()),
        Just("a red sign reading \"".to_owned()),
        Just("left of ".to_owned()),
        Just("(".to_owned()),
        Just("\"".to_owned()),
        Just("with ".to_owned()),
        Just("a row of ".to_owned()),
        Just("a car next to ".to_owned()),
        Just("İ".to_owned()),
        select(PUNCT).prop_map(str::to_owned),
        select(ODD).prop_map(str::to_owned),
        fuzz_common::clause(),
    ];
    ("\\PC{0,20}", unit, 1usize..3000, "\\PC{0,20}")
        .prop_map(|(pre, unit, n, post)| {
            // At most ~24 KiB, whatever the unit.
            let n = n.min(24_000 / unit.len().max(1));
            format!("{pre}{}{post}", unit.repeat(n))
        })
        .boxed()
}

/// Regular English plural ("bus" → "buses", "city" → "cities"), irregulars aside.
fn english_plural(noun: &str) -> String {
    match noun {
        "man" => "men".into(),
        "woman" => "women".into(),
        "child" => "children".into(),
        "person" => "people".into(),
        "people" | "sunshine" | "weather" | "lighting" | "daylight" | "fog" | "mist" => noun.into(),
        n if ["s", "x", "ch", "sh", "z"].iter().any(|e| n.ends_with(e)) => format!("{n}es"),
        n if n.ends_with('y') && !n.ends_with("ey") && !n.ends_with("ay") => {
            format!("{}ies", &n[..n.len() - 1])
        }
        n => format!("{n}s"),
    }
}

/// Modifiers that are not also nouns ("high-rise" is a skyscraper too).
static PURE_MODIFIERS: LazyLock<Vec<String>> = LazyLock::new(|| {
    let nouns: HashSet<&str> = WORDS.nouns.iter().map(String::as_str).collect();
    WORDS
        .modifiers
        .iter()
        .filter(|m| !nouns.contains(m.as_str()))
        .cloned()
        .collect()
});

/// Text about traffic, people and weather only: every noun is transient.
fn traffic_only() -> BoxedStrategy<String> {
    let np = (
        select(&["a", "the", "two", "several", "A", ""][..]),
        prop::collection::vec(select(&PURE_MODIFIERS[..]), 0..3),
        select(&WORDS.transient[..]),
        prop::bool::ANY,
    )
        .prop_map(|(d, mods, noun, plural)| {
            let noun = if plural { english_plural(&noun) } else { noun };
            format!("{d} {} {noun}", mods.join(" "))
        });
    let link = prop_oneof![
        select(&WORDS.relations[..]).prop_map(|r| format!(" {r} ")),
        select(&[", ", " and ", "; ", ". "][..]).prop_map(str::to_owned),
    ];
    (
        select(&["", "From left to right: ", "1. "][..]),
        np.clone(),
        prop::collection::vec((link, np), 0..5),
    )
        .prop_map(|(head, first, rest)| {
            let mut s = format!("{head}{first}");
            for (l, np) in rest {
                s.push_str(&l);
                s.push_str(&np);
            }
            s
        })
        .boxed()
}

proptest! {
    #![proptest_config(config(256))]

    /// Any Unicode scalar values, control characters included.
    #[test]
    fn arbitrary_chars(text in prop::collection::vec(any::<char>(), 0..400)
        .prop_map(String::from_iter))
    {
        check_parse(&text)?;
    }

    /// Printable text of any script (proptest's `\PC` class).
    #[test]
    fn arbitrary_printable(text in "\\PC{0,300}") {
        check_parse(&text)?;
    }

    #[test]
    fn vocabulary_soup(text in soup()) {
        check_parse(&text)?;
    }

    #[test]
    fn description_like(text in description()) {
        check_parse(&text)?;
    }

    /// "A description of traffic alone yields an empty graph" (`RuleParser::parse`).
    #[test]
    fn traffic_alone_is_empty(text in traffic_only()) {
        check_parse(&text)?;
        let g = RuleParser::builtin().parse(&text);
        prop_assert!(g.nodes.is_empty(), "{:?} gave {:?}", text, g);
    }
}

proptest! {
    #![proptest_config(config(32))]

    #[test]
    fn huge_repetition(text in repetition()) {
        check_parse(&text)?;
    }
}

mod regressions {
    use super::*;

    /// Hand-picked edge cases.
    #[test]
    fn edge_cases() {
        for text in [
            "",
            " ",
            "\u{0}",
            "\"",
            "1.",
            "1. 2. 3.",
            "((((((((((",
            "a tree left of",
            "left of a tree",
            "İİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİ",
            "a aİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİİ sign",
        ] {
            check_parse(text).unwrap_or_else(|e| panic!("{text:?}: {e}"));
        }
    }

    /// Shrunk failures of `traffic_alone_is_empty` (fixed in `src/graph/vocabulary.rs`:
    /// irregular plural labels, and `src/parse/rules/chunk.rs`: "towers over").
    #[test]
    fn traffic_found_by_the_fuzzer() {
        for text in ["a  car above a  men", "a  car towers over a  car"] {
            check_parse(text).unwrap_or_else(|e| panic!("{text:?}: {e}"));
            let g = RuleParser::builtin().parse(text);
            assert!(g.nodes.is_empty(), "{text:?} gave {g:?}");
        }
    }
}
