//! Behaviour tests for the rule parser.

use super::*;

fn parse(text: &str) -> SceneGraph {
    RuleParser::builtin().parse(text)
}

fn labels(g: &SceneGraph) -> Vec<&str> {
    g.nodes.iter().map(|n| n.label.as_str()).collect()
}

fn edges(g: &SceneGraph) -> Vec<(String, String, String)> {
    g.edges
        .iter()
        .map(|e| (e.source.clone(), e.target.clone(), e.relation.clone()))
        .collect()
}

fn e(s: &str, t: &str, r: &str) -> (String, String, String) {
    (s.into(), t.into(), r.into())
}

#[test]
fn enumeration_chains_items_left_to_right() {
    let g = parse(
        "From left to right, the features are: 1. A tree with green foliage; 2. A blue construction barrier with the text \"GOTHAM\"; 3. A black lamppost, and 4. A bench.",
    );
    assert_eq!(
        labels(&g),
        vec!["tree", "construction barrier", "street light", "bench"]
    );
    assert_eq!(g.nodes[0].attributes, vec!["green foliage"]);
    assert_eq!(g.nodes[1].attributes, vec!["blue", "text", "\"GOTHAM\""]);
    assert_eq!(
        edges(&g),
        vec![
            e("1", "2", "left of"),
            e("2", "3", "left of"),
            e("3", "4", "left of")
        ]
    );
    let ids: Vec<&str> = g.nodes.iter().map(|n| n.id.as_str()).collect();
    assert_eq!(ids, vec!["1", "2", "3", "4"]);
}

#[test]
fn chain_stays_linked_over_a_dropped_item() {
    let g = parse("From left to right: 1. A church. 2. A yellow taxi. 3. A gas station.");
    assert_eq!(labels(&g), vec!["church", "gas station"]);
    assert_eq!(edges(&g), vec![e("1", "2", "left of")]);
}

#[test]
fn signage_is_kept_as_quoted_attribute() {
    let g = parse("A sign reading GOTHAM above a shop called Joe's.");
    assert_eq!(labels(&g), vec!["sign", "shop"]);
    assert_eq!(g.nodes[0].attributes, vec!["reading", "\"GOTHAM\""]);
    assert_eq!(g.nodes[1].attributes, vec!["called", "\"Joe's\""]);
    assert_eq!(edges(&g), vec![e("1", "2", "above")]);
    let g = parse("A Verizon sign");
    assert_eq!(g.nodes[0].attributes, vec!["\"Verizon\""]);
    let g = parse("A storefront with a blue awning labeled \"SILVER STAR DELI.\"");
    assert_eq!(
        g.nodes[0].attributes,
        vec![
            "storefront",
            "blue awning",
            "labeled",
            "\"SILVER STAR DELI\""
        ]
    );
}

#[test]
fn with_parts_are_attributes_and_objects_are_nodes() {
    let g = parse("A building with a red roof and arched windows");
    assert_eq!(labels(&g), vec!["building"]);
    assert_eq!(g.nodes[0].attributes, vec!["red roof", "arched windows"]);
    let g = parse("A building with a sign reading OPEN");
    assert_eq!(labels(&g), vec!["building", "sign"]);
    assert_eq!(g.nodes[1].attributes, vec!["reading", "\"OPEN\""]);
    assert_eq!(edges(&g), vec![e("2", "1", "on")]);
    let g = parse("A small park with benches");
    assert_eq!(edges(&g), vec![e("2", "1", "in")]);
}

#[test]
fn prose_relation_after_comma_attaches_to_subject() {
    let g = parse("a red brick church next to a small park, across the street from a gas station");
    assert_eq!(labels(&g), vec!["church", "park", "gas station"]);
    // "street" of "across the street from" is evidence about the church.
    assert_eq!(g.nodes[0].attributes, vec!["red", "brick", "street"]);
    assert_eq!(g.nodes[1].attributes, vec!["small"]);
    assert_eq!(
        edges(&g),
        vec![e("1", "2", "next to"), e("1", "3", "across from")]
    );
}

#[test]
fn prose_inversion_and_pronouns() {
    let g = parse("There is a bakery. Behind it is a parking lot.");
    assert_eq!(labels(&g), vec!["bakery", "parking lot"]);
    assert_eq!(edges(&g), vec![e("2", "1", "behind")]);
}

#[test]
fn transient_things_vanish() {
    let g = parse("A parking lot filled with cars");
    assert_eq!(labels(&g), vec!["parking lot"]);
    assert!(g.nodes[0].attributes.is_empty());
    let g = parse("Two individuals standing at the entrance");
    assert_eq!(labels(&g), vec!["door"]);
    let g = parse("From left to right: 1. A white van, 2. A man walking a dog.");
    assert!(labels(&g).is_empty(), "{g:?}");
}

#[test]
fn interpretive_clauses_are_one_phrase_and_picture_words_are_dropped() {
    let g = parse(
        "A tree providing shade, a prominent sign indicating local commerce in the background",
    );
    assert_eq!(labels(&g), vec!["tree", "sign"]);
    // "providing shade" mentions a transient thing (shade): dropped with it.
    assert!(g.nodes[0].attributes.is_empty(), "{g:?}");
    assert_eq!(g.nodes[1].attributes, vec!["indicating local commerce"]);
}

#[test]
fn written_heads_verbs_and_relation_words_stay_on_their_object() {
    let g = parse("A cafe next to a roadway, and palm trees lining the street.");
    assert_eq!(labels(&g), vec!["restaurant", "road", "tree", "road"]);
    assert_eq!(g.nodes[0].attributes, vec!["cafe"]);
    assert_eq!(g.nodes[1].attributes, vec!["roadway"]);
    assert_eq!(g.nodes[2].attributes, vec!["palm", "lining"]);
    assert_eq!(
        edges(&g),
        vec![e("1", "2", "next to"), e("3", "4", "along")]
    );
    let g = parse("A bridge arching over the river. A sign displaying parking information.");
    assert_eq!(g.nodes[0].attributes, vec!["arching"]);
    assert_eq!(edges(&g), vec![e("1", "2", "above")]);
    assert_eq!(
        g.nodes[2].attributes,
        vec!["displaying parking information"]
    );
    // What is said about a transient object leaves with it.
    let g = parse("A car parked near the sidewalk.");
    assert_eq!(labels(&g), vec!["sidewalk"]);
    assert!(g.nodes[0].attributes.is_empty(), "{g:?}");
}

#[test]
fn prepositions_and_motion_are_never_heads() {
    let g = parse("A flag mounted above. Vehicles in motion driving down the road.");
    assert_eq!(labels(&g), vec!["flag", "road"]);
    assert_eq!(g.nodes[0].attributes, vec!["mounted"]);
    assert!(parse("Heavy traffic").nodes.is_empty());
}

#[test]
fn plurals_synonyms_and_collections() {
    let g = parse("A row of palm trees and two decorative streetlamps");
    assert_eq!(labels(&g), vec!["tree", "street light"]);
    assert_eq!(g.nodes[0].attributes, vec!["row", "palm"]);
    assert_eq!(
        g.nodes[1].attributes,
        vec!["two", "decorative", "streetlamp"]
    );
}

#[test]
fn garbage_input_never_panics() {
    for text in [
        "",
        "1. 2. 3.",
        "\"",
        "“",
        ",,,;;;",
        "with with with",
        "of of of the the",
        "From left to right:",
        "1) 2) 3)",
        "It. Them. It.",
    ] {
        let g = parse(text);
        assert!(g.nodes.len() <= rules::builder::MAX_NODES, "{text}");
    }
    assert!(parse("").nodes.is_empty());
    assert!(parse("1. 2. 3.").nodes.is_empty());
}

#[test]
fn long_random_input_is_capped_and_fast_enough() {
    // 100 KB of pseudo-random words, punctuation and quotes (deterministic LCG).
    let words = [
        "a", "the", "tree", "sign", "with", "next", "to", "\"", "1.", ",", "reading", "GOTHAM",
        "of", "and", "red", "building", ";", "é", "“", "it",
    ];
    let mut state: u64 = 42;
    let mut text = String::new();
    while text.len() < 100_000 {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        text.push_str(words[(state >> 33) as usize % words.len()]);
        text.push(' ');
    }
    let started = std::time::Instant::now();
    let g = parse(&text);
    assert!(!g.nodes.is_empty());
    assert!(g.nodes.len() <= rules::builder::MAX_NODES);
    assert!(
        g.nodes
            .iter()
            .all(|n| n.attributes.len() <= rules::builder::MAX_ATTRIBUTES)
    );
    assert!(started.elapsed().as_secs() < 10, "parse must stay linear");
}

/// Found by `tests/fuzz_parser.rs`: irregular plurals of people were kept as objects.
#[test]
fn irregular_plurals_of_people_vanish() {
    assert_eq!(labels(&parse("a car above a men")), Vec::<&str>::new());
    assert_eq!(labels(&parse("Two men walking past a shop.")), vec!["shop"]);
    // Signage keeps its text.
    let g = parse("A store called \"Men's Wearhouse\"");
    assert_eq!(
        g.nodes[0].attributes,
        vec!["store", "called", "\"Men's Wearhouse\""]
    );
    assert_eq!(
        labels(&parse(
            "Two women and three children standing near a bench."
        )),
        vec!["bench"]
    );
}

/// Found by `tests/fuzz_parser.rs`: the verb of "towers over" was read as the noun "tower".
#[test]
fn relation_phrase_starting_with_a_noun_is_a_relation() {
    let g = parse("A skyscraper towers over a park.");
    assert_eq!(labels(&g), vec!["skyscraper", "park"]);
    assert_eq!(edges(&g), vec![e("1", "2", "above")]);
    assert!(parse("a car towers over a car").nodes.is_empty());
    // A plain noun still works.
    assert_eq!(
        labels(&parse("Two towers next to a park.")),
        vec!["tower", "park"]
    );
}
