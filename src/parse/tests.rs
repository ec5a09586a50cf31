//! Behaviour tests for the rule parser.

use super::*;

fn labels(g: &SceneGraph) -> Vec<&str> {
    g.nodes.iter().map(|n| n.label.as_str()).collect()
}

#[test]
fn smoke() {
    let g = RuleParser::builtin().parse("a red brick church next to a small park");
    assert_eq!(labels(&g), vec!["church", "park"]);
}

#[test]
fn zz_debug_dump() {
    let Ok(path) = std::env::var("T2G_DUMP") else {
        return;
    };
    let text = std::fs::read_to_string(path).unwrap_or_default();
    for line in text.lines() {
        let g = RuleParser::builtin().parse(line);
        println!("\n>> {line}");
        for n in &g.nodes {
            println!("  {} {} {:?}", n.id, n.label, n.attributes);
        }
        for e in &g.edges {
            println!("  {} -{}-> {}", e.source, e.relation, e.target);
        }
    }
}

#[test]
fn zz_debug_np() {
    let Ok(s) = std::env::var("T2G_NP") else {
        return;
    };
    let p = RuleParser::builtin();
    let ctx = p.context();
    let toks = rules::tokens::tokenize(&s);
    println!("{:?}", ctx.noun_phrase(&toks, 0, 0));
    println!("{:?}", ctx.noun_phrase(&toks, 3, 0));
}
