//! Shared pieces of the property-based fuzz suites (`tests/fuzz_parser.rs`,
//! `tests/fuzz_graph_json.rs`): the case budget, word lists read from the real vocabulary
//! and lexicon, text generators and the scene-graph invariants.
//!
//! Each test crate uses a different subset of this module.
#![allow(dead_code)]

use std::collections::HashSet;
use std::sync::LazyLock;

use proptest::prelude::*;
use proptest::sample::select;
use proptest::test_runner::{FileFailurePersistence, TestCaseError};

use t2g::graph::vocabulary::squash;
use t2g::graph::{GraphLimits, SceneGraph, Vocabulary, validate};

/// Cases per property: `PROPTEST_CASES` when set (the long run), else `default` (kept small
/// so that both suites finish well within a minute in the debug test profile).
pub fn config(default: u32) -> ProptestConfig {
    let cases = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(default);
    ProptestConfig {
        cases,
        max_shrink_iters: 2048,
        // Failures are saved beside the test file (`tests/<suite>.proptest-regressions`) and
        // replayed first on the next run.
        failure_persistence: Some(Box::new(FileFailurePersistence::WithSource(
            "proptest-regressions",
        ))),
        ..ProptestConfig::default()
    }
}

/// Limits that check structure only (ids, labels, edges), not sizes.
pub const STRUCTURE_ONLY: GraphLimits = GraphLimits {
    max_nodes: usize::MAX,
    max_edges: usize::MAX,
    max_label_chars: usize::MAX,
    max_attributes: usize::MAX,
    max_attribute_chars: usize::MAX,
};

/// Word lists from `config/lexicon.toml` and `config/vocabulary.toml`.
pub struct Words {
    pub nouns: Vec<String>,
    pub modifiers: Vec<String>,
    pub counts: Vec<String>,
    pub parts: Vec<String>,
    pub with_words: Vec<String>,
    pub signage_verbs: Vec<String>,
    pub drop_clauses: Vec<String>,
    pub openers: Vec<String>,
    pub conjunctions: Vec<String>,
    pub collectives: Vec<String>,
    pub relations: Vec<String>,
    pub transient: Vec<String>,
}

fn list(table: &toml::Table, key: &str) -> Vec<String> {
    table
        .get(key)
        .and_then(toml::Value::as_array)
        .unwrap_or_else(|| panic!("list {key:?} in the config"))
        .iter()
        .map(|v| v.as_str().expect("a string").to_owned())
        .collect()
}

pub static WORDS: LazyLock<Words> = LazyLock::new(|| {
    let lex: toml::Table =
        toml::from_str(include_str!("../../config/lexicon.toml")).expect("lexicon.toml");
    let voc: toml::Table =
        toml::from_str(include_str!("../../config/vocabulary.toml")).expect("vocabulary.toml");
    let section = |name: &str| -> toml::Table {
        voc.get(name)
            .and_then(toml::Value::as_table)
            .cloned()
            .unwrap_or_else(|| panic!("[{name}] in vocabulary.toml"))
    };
    let flatten = |t: toml::Table| -> Vec<String> {
        t.iter()
            .flat_map(|(k, v)| {
                let mut out = vec![k.clone()];
                out.extend(
                    v.as_array()
                        .into_iter()
                        .flatten()
                        .filter_map(|s| s.as_str().map(str::to_owned)),
                );
                out
            })
            .collect()
    };
    let transient = list(&section("transient"), "labels");
    let mut nouns = list(&lex, "nouns");
    nouns.extend(flatten(section("labels")));
    nouns.extend(transient.iter().cloned());
    let mut modifiers = list(&lex, "colours");
    modifiers.extend(list(&lex, "materials"));
    modifiers.extend(list(&lex, "adjectives"));
    let mut collectives = list(&lex, "collectives");
    collectives.extend(list(&lex, "collectives_kept"));
    Words {
        nouns,
        modifiers,
        counts: list(&lex, "counts"),
        parts: list(&lex, "parts"),
        with_words: list(&lex, "with_words"),
        signage_verbs: list(&lex, "signage_verbs"),
        drop_clauses: list(&lex, "drop_clauses"),
        openers: list(&lex, "openers"),
        conjunctions: list(&lex, "conjunctions"),
        collectives,
        relations: flatten(section("relations")),
        transient,
    }
});

/// The `[transient] labels` of the vocabulary file, squashed.
pub static TRANSIENT: LazyLock<HashSet<String>> =
    LazyLock::new(|| WORDS.transient.iter().map(|l| squash(l)).collect());

fn words(list: &'static [String]) -> BoxedStrategy<String> {
    select(list).boxed()
}

/// Characters that tend to break hand-written text code: case changes that grow
/// (`İ` lower-cases to two chars), combining marks, zero-width and bidi controls, NUL,
/// typographic quotes, dashes, emoji, CJK, full-width digits.
pub const ODD: &[&str] = &[
    "İ",
    "ß",
    "ẞ",
    "Σ",
    "ς",
    "ﬁ",
    "é",
    "e\u{301}",
    "\u{200b}",
    "\u{200d}",
    "\u{feff}",
    "\u{202e}",
    "\u{0}",
    "\u{7}",
    "\u{1b}[31m",
    "\r",
    "\n",
    "\t",
    "\u{85}",
    "\u{2028}",
    "\u{3000}",
    "“",
    "”",
    "„",
    "‘",
    "’",
    "«",
    "»",
    "'",
    "\"",
    "–",
    "—",
    "…",
    "&",
    "/",
    "-",
    "\\",
    "😀",
    "👨‍👩‍👧",
    "東京",
    "١٢",
    "１２",
    "Ⅻ",
    "\u{fffd}",
];

pub const PUNCT: &[&str] = &[
    ",",
    ".",
    ";",
    ":",
    "(",
    ")",
    "[",
    "]",
    "{",
    "}",
    "!",
    "?",
    "\"",
    "'",
    "-",
    "--",
    "...",
    "1.",
    "2)",
    "3 .",
    "10)",
    "0.",
    "-1.",
    "99999999999999999999.",
    "(a)",
    "i.",
    "#",
    "*",
    "%",
    "$",
    "@",
    "|",
];

/// Quoted visible text in any of the quote styles the tokenizer knows (some unterminated).
pub fn quoted() -> BoxedStrategy<String> {
    let text = prop_oneof![
        Just("GOTHAM".to_owned()),
        Just("Joe's Diner".to_owned()),
        Just("OPEN 24/7".to_owned()),
        "[A-Za-z0-9 '.,!&-]{0,40}",
        "\\PC{0,20}",
        Just("x".repeat(600)),
    ];
    let style = select(
        &[
            ("\"", "\""),
            ("“", "”"),
            ("„", "“"),
            ("‘", "’"),
            ("'", "'"),
            ("«", "»"),
            ("\"", ""),
            ("“", ""),
            ("", "\""),
            ("\"", "”"),
        ][..],
    );
    (text, style)
        .prop_map(|(t, (open, close))| format!("{open}{t}{close}"))
        .boxed()
}

/// A head noun: a known noun or synonym, maybe plural, capitalised or a proper name.
pub fn noun() -> BoxedStrategy<String> {
    let known = words(&WORDS.nouns);
    prop_oneof![
        6 => known.clone(),
        2 => known.clone().prop_map(|n| format!("{n}s")),
        1 => known.clone().prop_map(|n| format!("{n}es")),
        1 => known.prop_map(|n| n.to_uppercase()),
        1 => "[A-Z][a-z]{1,8}( [A-Z][a-z]{1,8}){0,2}",
        1 => "[a-zß-ÿ]{1,12}",
        1 => "[a-z][a-zA-ZİΣẞ]{0,90}",
        1 => select(ODD).prop_map(str::to_owned),
    ]
    .boxed()
}

/// A noun phrase: determiner, count, modifiers, head and an optional tail ("with ...",
/// a signage verb and quoted text, "of ...", a parenthetical).
pub fn noun_phrase() -> BoxedStrategy<String> {
    let det = select(&["", "a", "an", "the", "A", "The", "two", "several", "some"][..]);
    let mods = prop::collection::vec(
        prop_oneof![
            4 => words(&WORDS.modifiers),
            1 => words(&WORDS.counts),
            1 => noun(),
        ],
        0..4,
    );
    let simple = (det, mods, noun()).prop_map(|(d, m, n)| {
        let mut parts: Vec<String> = vec![d.to_owned()];
        parts.extend(m);
        parts.push(n);
        parts.retain(|p| !p.is_empty());
        parts.join(" ")
    });
    let tail = prop_oneof![
        3 => Just(String::new()),
        2 => (words(&WORDS.with_words), simple.clone()).prop_map(|(w, np)| format!("{w} {np}")),
        1 => (words(&WORDS.with_words), words(&WORDS.modifiers), words(&WORDS.parts))
            .prop_map(|(w, m, p)| format!("{w} a {m} {p}")),
        2 => (words(&WORDS.signage_verbs), quoted()).prop_map(|(v, q)| format!("{v} {q}")),
        1 => quoted(),
        1 => simple.clone().prop_map(|np| format!("of {np}")),
        1 => (words(&WORDS.collectives), simple.clone())
            .prop_map(|(c, np)| format!("{c} of {np}")),
        1 => simple.clone().prop_map(|np| format!("({np})")),
        1 => simple.clone().prop_map(|np| format!("({np}")),
        1 => words(&WORDS.drop_clauses).prop_map(|d| format!(", {d} the area")),
    ];
    (simple, tail)
        .prop_map(|(np, tail)| {
            if tail.is_empty() {
                np
            } else {
                format!("{np} {tail}")
            }
        })
        .boxed()
}

/// A prose clause: noun phrases joined by relation phrases, commas and conjunctions.
pub fn clause() -> BoxedStrategy<String> {
    let link = prop_oneof![
        6 => words(&WORDS.relations).prop_map(|r| format!(" {r} ")),
        2 => words(&WORDS.relations).prop_map(|r| format!(", {r} ")),
        2 => words(&WORDS.conjunctions).prop_map(|c| format!(" {c} ")),
        1 => select(&[", ", " is ", " are ", " and ", " ; ", " - "][..]).prop_map(str::to_owned),
    ];
    (
        prop_oneof![
            3 => Just(String::new()),
            1 => words(&WORDS.openers).prop_map(|o| format!("{o} ")),
            1 => words(&WORDS.relations).prop_map(|r| format!("{r} it is ")),
        ],
        noun_phrase(),
        prop::collection::vec((link, noun_phrase()), 0..4),
    )
        .prop_map(|(open, first, rest)| {
            let mut s = open + &first;
            for (l, np) in rest {
                s.push_str(&l);
                s.push_str(&np);
            }
            s
        })
        .boxed()
}

/// Operator prose: clauses as sentences.
pub fn prose() -> BoxedStrategy<String> {
    (
        prop::collection::vec(clause(), 1..5),
        select(&[". ", "; ", ".\n", "! ", " ", ", "][..]),
    )
        .prop_map(|(clauses, sep)| clauses.join(sep) + ".")
        .boxed()
}

/// A VLM-style enumeration: optional header, numbered items ("1.", "2)", odd numbers too)
/// separated by semicolons, commas or new lines.
pub fn enumeration() -> BoxedStrategy<String> {
    let header = select(
        &[
            "",
            "From left to right, the features are: ",
            "From right to left: ",
            "The image shows the following static features: ",
            "Features (left to right):\n",
            "From left to right, ",
        ][..],
    );
    let number = prop_oneof![
        4 => Just(None),
        1 => (0u64..1_000_000).prop_map(Some),
    ];
    let mark = select(&[".", ")", " .", ":", "-", ""][..]);
    let sep = select(&["; ", ", ", "\n", " ", "; and ", ", and ", ";\n"][..]);
    (
        header,
        prop::collection::vec((number, mark, clause(), sep), 1..8),
        select(&["", ".", ";", "..."][..]),
    )
        .prop_map(|(header, items, end)| {
            let mut s = header.to_owned();
            for (i, (n, mark, item, sep)) in items.into_iter().enumerate() {
                let n = n.unwrap_or(i as u64 + 1);
                s.push_str(&format!("{n}{mark} {item}{sep}"));
            }
            s + end
        })
        .boxed()
}

/// Any description-like text (prose or enumeration), sometimes with noise spliced in.
pub fn description() -> BoxedStrategy<String> {
    let base = prop_oneof![prose(), enumeration()];
    (
        base,
        prop::collection::vec((any::<prop::sample::Index>(), noise()), 0..3),
    )
        .prop_map(|(text, inserts)| splice(text, inserts))
        .boxed()
}

/// A short run of punctuation, odd characters or arbitrary text.
pub fn noise() -> BoxedStrategy<String> {
    prop_oneof![
        select(PUNCT).prop_map(str::to_owned),
        select(ODD).prop_map(str::to_owned),
        quoted(),
        "\\PC{0,6}",
        any::<char>().prop_map(String::from),
    ]
    .boxed()
}

/// Inserts each piece at a char boundary chosen by its index.
pub fn splice(mut text: String, inserts: Vec<(prop::sample::Index, String)>) -> String {
    for (at, piece) in inserts {
        let boundaries: Vec<usize> = text
            .char_indices()
            .map(|(i, _)| i)
            .chain([text.len()])
            .collect();
        let pos = boundaries[at.index(boundaries.len())];
        text.insert_str(pos, &piece);
    }
    text
}

/// The invariants every graph that left normalisation satisfies: unique non-empty ids,
/// non-empty lower-case labels, no transient label (when `transient_dropped`), edges
/// between existing distinct nodes with a canonical relation and no duplicates, attributes
/// non-empty, distinct and different from the label.
pub fn check_normalised(
    g: &SceneGraph,
    vocab: &Vocabulary,
    transient_dropped: bool,
) -> Result<(), TestCaseError> {
    let mut ids = HashSet::new();
    for n in &g.nodes {
        prop_assert!(!n.id.trim().is_empty(), "empty id in {:?}", n);
        prop_assert!(ids.insert(n.id.as_str()), "duplicate id {:?}", n.id);
        prop_assert!(!n.label.trim().is_empty(), "empty label in {:?}", n);
        prop_assert_eq!(&n.label.to_lowercase(), &n.label, "label not lower-case");
        prop_assert_eq!(&squash(&n.label), &n.label, "label not squashed");
        if transient_dropped {
            prop_assert!(
                !TRANSIENT.contains(&n.label),
                "transient label {:?}",
                n.label
            );
            prop_assert!(
                !vocab.is_transient_label(&n.label),
                "transient label {:?}",
                n.label
            );
        }
        let mut attrs = HashSet::new();
        for a in &n.attributes {
            prop_assert!(!a.trim().is_empty(), "empty attribute in {:?}", n);
            prop_assert!(attrs.insert(a.as_str()), "duplicate attribute in {:?}", n);
            prop_assert!(a != &n.label, "attribute equal to label in {:?}", n);
            if transient_dropped {
                prop_assert!(!vocab.mentions_transient(a), "transient attribute {:?}", a);
            }
        }
    }
    let mut edges = HashSet::new();
    for e in &g.edges {
        prop_assert!(ids.contains(e.source.as_str()), "dangling source {:?}", e);
        prop_assert!(ids.contains(e.target.as_str()), "dangling target {:?}", e);
        prop_assert!(e.source != e.target, "self-loop {:?}", e);
        prop_assert!(
            vocab.relations().contains(&e.relation),
            "relation {:?} not in the closed set",
            e.relation
        );
        prop_assert!(
            edges.insert((&e.source, &e.target, &e.relation)),
            "duplicate edge {:?}",
            e
        );
    }
    prop_assert_eq!(validate(g, &STRUCTURE_ONLY), Ok(()));
    Ok(())
}
