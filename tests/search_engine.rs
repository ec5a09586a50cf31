//! The ranking engine against an independent brute-force computation of the fused score,
//! fast vs exact agreement, updates, tombstones, filters and the geographic prior.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use t2g::geo::Location;
use t2g::graph::tfidf::{TfidfModel, TfidfOptions, cosine};
use t2g::graph::{Edge, Node, SceneGraph};
use t2g::kernel::sp_kernel;
use t2g::search::engine::lexical_options;
use t2g::search::lexical::graph_text;
use t2g::search::{
    Engine, EngineError, EngineQuery, GeoMode, GeoPrior, IndexedPlace, PlaceMeta, SearchConfig,
    SearchFilter, SearchMode,
};

const DIM: usize = 16;
const LABELS: [&str; 8] = [
    "tree", "building", "road", "sign", "church", "bench", "fence", "lamp",
];
const ATTRS: [&str; 8] = [
    "red", "tall", "white", "brick", "wooden", "\"acme\"", "old", "green",
];

fn unit(rng: &mut ChaCha8Rng) -> Vec<f32> {
    let v: Vec<f32> = (0..DIM).map(|_| rng.random_range(-1.0f32..1.0)).collect();
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    v.into_iter().map(|x| x / n).collect()
}

/// An embedding as the engine stores it: rounded to half precision (`src/search/dense.rs`),
/// so the brute-force scores read the same values the engine does.
fn stored(e: &[f32]) -> Vec<f32> {
    e.iter().map(|&x| half::f16::from_f32(x).to_f32()).collect()
}

fn graph(rng: &mut ChaCha8Rng) -> SceneGraph {
    let n = rng.random_range(2..7);
    let nodes: Vec<Node> = (0..n)
        .map(|i| Node {
            id: i.to_string(),
            label: LABELS[rng.random_range(0..LABELS.len())].into(),
            attributes: (0..rng.random_range(0..3))
                .map(|_| ATTRS[rng.random_range(0..ATTRS.len())].to_string())
                .collect(),
            frames: Vec::new(),
        })
        .collect();
    let edges: Vec<Edge> = (1..n)
        .map(|i| Edge {
            source: (i - 1).to_string(),
            target: i.to_string(),
            relation: "left of".into(),
            frames: Vec::new(),
        })
        .collect();
    SceneGraph { nodes, edges }
}

struct World {
    graphs: Vec<SceneGraph>,
    embeddings: Vec<Vec<f32>>,
    locations: Vec<Location>,
}

fn world(n: usize, seed: u64) -> World {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let graphs = (0..n).map(|_| graph(&mut rng)).collect();
    let embeddings = (0..n).map(|_| unit(&mut rng)).collect();
    let locations = (0..n)
        .map(|i| Location {
            lat: 45.0 + (i as f64) * 1e-4,
            lon: 7.0,
        })
        .collect();
    World {
        graphs,
        embeddings,
        locations,
    }
}

fn places(w: &World) -> Vec<IndexedPlace> {
    (0..w.graphs.len())
        .map(|i| {
            IndexedPlace::new(
                PlaceMeta {
                    id: i as i64 + 1,
                    key: format!("p{i}"),
                    traversal: if i % 2 == 0 { "even" } else { "odd" }.into(),
                    location: w.locations[i],
                },
                &w.graphs[i],
                w.embeddings[i].clone(),
                true,
            )
        })
        .collect()
}

/// The top 10 of fast and of exact search for `query`, and the fast search's statistics.
fn fast_and_exact(
    engine: &Engine,
    query: &EngineQuery,
) -> (
    Vec<t2g::search::Hit>,
    Vec<t2g::search::Hit>,
    t2g::search::engine::SearchStats,
) {
    let f = SearchFilter::default();
    let (exact, _) = engine
        .search(query, 10, SearchMode::Exact, &f)
        .expect("exact");
    let (fast, stats) = engine
        .search(query, 10, SearchMode::Fast, &f)
        .expect("fast");
    (fast, exact, stats)
}

/// The world's place `target` as the query.
fn own_query(w: &World, target: usize, alpha: f64) -> EngineQuery {
    EngineQuery::new(&w.graphs[target], w.embeddings[target].clone(), alpha, true)
}

fn hit_ids(hits: &[t2g::search::Hit]) -> Vec<i64> {
    hits.iter().map(|h| h.meta.id).collect()
}

fn config(lexical_weight: f64) -> SearchConfig {
    SearchConfig {
        lexical_weight,
        // Small test indexes would otherwise always be scored exhaustively.
        exact_below: 0,
        ..SearchConfig::default()
    }
}

/// The fused scores of one query against every place, computed without the engine.
fn brute_force(w: &World, q: &SceneGraph, qe: &[f32], alpha: f64, lambda: f64) -> Vec<f64> {
    let docs: Vec<String> = w.graphs.iter().map(graph_text).collect();
    let (model, rows) = TfidfModel::fit_transform(&docs, lexical_options());
    let qv = model.transform(&graph_text(q));
    (0..w.graphs.len())
        .map(|i| {
            let cos: f64 = qe
                .iter()
                .zip(&stored(&w.embeddings[i]))
                .map(|(a, b)| f64::from(*a) * f64::from(*b))
                .sum();
            let lex = cosine(&qv, &rows[i]);
            let sp = sp_kernel(q, &w.graphs[i], true);
            alpha * ((1.0 - lambda) * cos + lambda * lex) + (1.0 - alpha) * sp
        })
        .collect()
}

#[test]
fn exact_search_ranks_by_the_fused_score() {
    let w = world(300, 1);
    let engine = Engine::build(config(0.7), DIM, true, places(&w)).expect("build");
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    for _ in 0..10 {
        let q = graph(&mut rng);
        let qe = unit(&mut rng);
        let query = EngineQuery::new(&q, qe.clone(), 0.8, true);
        let (hits, stats) = engine
            .search(&query, 10, SearchMode::Exact, &SearchFilter::default())
            .expect("search");
        assert_eq!(stats.scored, 300);
        let expected = brute_force(&w, &q, &qe, 0.8, 0.7);
        let mut order: Vec<usize> = (0..300).collect();
        order.sort_by(|&a, &b| expected[b].total_cmp(&expected[a]).then(a.cmp(&b)));
        assert_eq!(hits.len(), 10);
        for (hit, &want) in hits.iter().zip(&order) {
            assert!(
                (hit.score - expected[want]).abs() < 1e-5,
                "{} vs {}",
                hit.score,
                expected[want]
            );
            let b = &hit.breakdown;
            let parts = b.semantic_part + b.lexical_part + b.structural_part;
            assert_eq!(parts, b.final_score, "parts add up exactly");
            assert_eq!(hit.score, b.final_score);
        }
        for pair in hits.windows(2) {
            assert!(pair[0].score >= pair[1].score);
        }
    }
}

#[test]
fn fast_search_agrees_with_exact_on_the_top_10() {
    let w = world(3000, 2);
    let engine = Engine::build(config(0.7), DIM, true, places(&w)).expect("build");
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut identical = 0;
    let mut scored = Vec::new();
    let queries = 100;
    for i in 0..queries {
        // Queries near an indexed place, as real ones are.
        let target = i * 29 % 3000;
        let mut qe = w.embeddings[target].clone();
        for x in &mut qe {
            *x += rng.random_range(-0.2f32..0.2);
        }
        let n = qe.iter().map(|x| x * x).sum::<f32>().sqrt();
        qe.iter_mut().for_each(|x| *x /= n);
        let query = EngineQuery::new(&w.graphs[target], qe, 0.9, true);
        let (fast, exact, stats) = fast_and_exact(&engine, &query);
        assert_eq!(stats.mode, "fast");
        scored.push(stats.scored);
        if hit_ids(&exact) == hit_ids(&fast) {
            identical += 1;
        }
        // Whatever fast mode returns carries the exact score.
        for h in &fast {
            let s = engine
                .score_place(&query, h.meta.id)
                .expect("indexed")
                .expect("score");
            assert_eq!(s.final_score, h.breakdown.final_score);
        }
    }
    assert_eq!(
        identical, queries,
        "fast mode must return the exact top 10 ({identical}/{queries})"
    );
    scored.sort_unstable();
    let median = scored[scored.len() / 2];
    assert!(
        median < 3000 / 2,
        "fast mode scored a median of {median} of 3000 places"
    );
}

/// `copies` near-copies of each place of `w` (small embedding noise, same graph), ids from
/// `first_id`.
fn copies(w: &World, copies: usize, first_id: i64, seed: u64) -> Vec<IndexedPlace> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    for c in 0..copies {
        for (i, g) in w.graphs.iter().enumerate() {
            let mut e = w.embeddings[i].clone();
            for x in &mut e {
                *x += rng.random_range(-0.02f32..0.02);
            }
            let n = e.iter().map(|x| x * x).sum::<f32>().sqrt();
            e.iter_mut().for_each(|x| *x /= n);
            let id = first_id + (c * w.graphs.len() + i) as i64;
            out.push(IndexedPlace::new(
                PlaceMeta {
                    id,
                    key: format!("c{id}"),
                    traversal: "copies".into(),
                    location: w.locations[i],
                },
                g,
                e,
                true,
            ));
        }
    }
    out
}

#[test]
fn near_duplicates_share_groups_and_fast_stays_exact_through_online_inserts() {
    let w = world(100, 11);
    let mut engine = Engine::build(config(0.7), DIM, true, copies(&w, 10, 1, 1)).expect("build");
    let groups = engine.stats().groups;
    assert!(
        (100..=200).contains(&groups),
        "1000 places, 10 near-copies of 100: {groups} groups"
    );
    for p in copies(&w, 3, 10_000, 2) {
        engine.upsert(p).expect("upsert");
    }
    assert!(engine.needs_refresh());
    engine.refresh();
    assert!(engine.stats().groups <= groups + 100, "inserts join groups");
    let mut opened = Vec::new();
    for target in (0..100).step_by(7) {
        let (fast, exact, stats) = fast_and_exact(&engine, &own_query(&w, target, 0.9));
        assert_eq!(hit_ids(&fast), hit_ids(&exact), "target {target}");
        assert_eq!(stats.groups, engine.stats().groups);
        opened.push(stats.groups_opened);
    }
    opened.sort_unstable();
    let median = opened[opened.len() / 2];
    assert!(
        median * 4 < engine.stats().groups,
        "fast mode opened a median of {median} of {} groups",
        engine.stats().groups
    );
}

/// The service's refresh: prepared from a shared borrow while writes go on, then applied.
/// The places written before it was prepared become searchable, exactly as after a full
/// refresh; those written after stay out until the next one; and a refresh prepared before
/// a compaction is refused.
#[test]
fn a_refresh_prepared_beside_writes_shows_what_came_before_it() {
    let w = world(300, 13);
    let all = places(&w);
    let mut engine =
        Engine::build(config(0.7), DIM, true, all[..100].iter().cloned()).expect("build");
    let mut reference =
        Engine::build(config(0.7), DIM, true, all[..260].iter().cloned()).expect("build");
    // Past twice the places the sketch was fitted on: the refresh refits it, and the
    // places written meanwhile get their sketch rows when it is applied.
    for p in &all[100..260] {
        engine.upsert(p.clone()).expect("upsert");
    }
    let mut prepared = engine.prepare_refresh();
    assert!(
        prepared.refits_sketch(),
        "260 places against a sketch fitted on 100"
    );
    // Written while the refresh is computed.
    for p in &all[260..] {
        engine.upsert(p.clone()).expect("upsert");
    }
    assert!(engine.remove(3));
    assert!(engine.apply_refresh(&mut prepared));
    assert_eq!(engine.visible(), 260);
    assert!(engine.needs_refresh(), "the later writes still wait");
    reference.remove(3);
    let f = SearchFilter::default();
    for target in (0..300).step_by(11) {
        let query = own_query(&w, target, 0.8);
        let (fast, exact, _) = fast_and_exact(&engine, &query);
        let (fast, exact) = (hit_ids(&fast), hit_ids(&exact));
        assert_eq!(fast, exact, "target {target}: fast stays exact");
        assert!(
            exact.iter().all(|&id| id != 3 && id <= 260),
            "target {target}: removed and later places stay out: {exact:?}"
        );
        // The removal is not in the idf yet: the scores are the reference's, whose idf
        // still counts place 3.
        let (expected, _) = reference
            .search(&query, 10, SearchMode::Exact, &f)
            .expect("ref");
        assert_eq!(exact, hit_ids(&expected), "target {target}");
    }
    engine.refresh();
    assert_eq!((engine.visible(), engine.needs_refresh()), (300, false));
    for target in (0..300).step_by(7) {
        let (fast, exact, _) = fast_and_exact(&engine, &own_query(&w, target, 0.8));
        assert_eq!(
            hit_ids(&fast),
            hit_ids(&exact),
            "target {target}, after the refresh"
        );
    }
    let query = EngineQuery::new(&w.graphs[280], w.embeddings[280].clone(), 0.9, true);
    let (hits, _) = engine
        .search(&query, 1, SearchMode::Exact, &f)
        .expect("search");
    assert_eq!(
        hits[0].meta.id, 281,
        "a later place, searchable after the refresh"
    );

    let mut stale = engine.prepare_refresh();
    engine.compact();
    assert!(
        !engine.apply_refresh(&mut stale),
        "prepared on the numbering before"
    );
}

/// Past 1024 places, a refresh after a few writes weighs only the places written since the
/// last full one: fast stays exact (the groups' maxima are raised for them), rankings stay
/// close to a fresh build's, a new word is searchable at once, and a settle gives exactly
/// what a fresh build on the same places gives. Past 1/32 of the places written, the
/// refresh is a full one again.
#[test]
fn incremental_refreshes_weigh_the_new_places_and_settle_to_a_fresh_build() {
    let w = world(1200, 17);
    let views = views_of(&w, 18);
    let mut all: Vec<IndexedPlace> = places(&w)
        .into_iter()
        .zip(&views)
        .map(|(p, v)| p.with_views(v))
        .collect();
    // A place with words no other place has, and a view position no other place has.
    let lighthouse = SceneGraph {
        nodes: vec![Node {
            id: "0".into(),
            label: "lighthouse".into(),
            attributes: vec!["striped".into()],
            frames: Vec::new(),
        }],
        edges: Vec::new(),
    };
    let mut four = views[1110].clone();
    four.push(lighthouse.clone());
    all[1110] = IndexedPlace::new(
        PlaceMeta {
            id: 1111,
            key: "lighthouse".into(),
            traversal: "even".into(),
            location: w.locations[1110],
        },
        &lighthouse,
        w.embeddings[1110].clone(),
        true,
    )
    .with_views(&four);
    let mut engine =
        Engine::build(config(0.7), DIM, true, all[..1100].iter().cloned()).expect("build");
    assert_eq!(engine.idf_behind(), 0);
    let f = SearchFilter::default();

    for p in &all[1100..1120] {
        engine.upsert(p.clone()).expect("upsert");
    }
    assert!(engine.remove(6));
    let mut prepared = engine.prepare_refresh();
    assert!(!prepared.is_full(), "21 writes on 1100 places");
    let mut twin = engine.prepare_refresh();
    assert!(engine.apply_refresh(&mut prepared));
    assert!(
        !engine.apply_refresh(&mut twin),
        "an increment of weights no longer in use"
    );
    assert!(!engine.needs_refresh());
    assert_eq!((engine.visible(), engine.idf_behind()), (1120, 21));
    assert!(engine.needs_settle());

    let kept: Vec<IndexedPlace> = all[..1120]
        .iter()
        .filter(|p| p.meta.id != 6)
        .cloned()
        .collect();
    let fresh = Engine::build(config(0.7), DIM, true, kept).expect("build");
    let mut same_top = 0;
    let mut targets = 0;
    for target in (0..1120).step_by(37).chain(1100..1120) {
        let query = own_query(&w, target, 0.8).with_views(&views[target]);
        let (fast, exact, _) = fast_and_exact(&engine, &query);
        let (fast, exact) = (hit_ids(&fast), hit_ids(&exact));
        assert_eq!(fast, exact, "target {target}: fast stays exact");
        assert!(
            !exact.contains(&6),
            "target {target}: the removed place is out"
        );
        // Within the idf's drift of a fresh build: the older places' weights are those of
        // the last full refresh.
        let (_, expected, _) = fast_and_exact(&fresh, &query);
        assert_eq!(
            exact[0], expected[0].meta.id,
            "target {target}: the same first"
        );
        same_top += usize::from(exact == hit_ids(&expected));
        targets += 1;
    }
    assert!(
        same_top * 10 >= targets * 8,
        "the same top 10 as a fresh build for {same_top} of {targets} targets"
    );
    // Another place's embedding: the words have to carry it.
    let words = EngineQuery::new(&lighthouse, w.embeddings[3].clone(), 1.0, true)
        .with_views(std::slice::from_ref(&lighthouse));
    for mode in [SearchMode::Fast, SearchMode::Exact] {
        let (hits, _) = engine.search(&words, 1, mode, &f).expect("search");
        assert_eq!(hits[0].meta.id, 1111, "{mode:?}: its new words find it");
    }

    engine.settle();
    assert_eq!((engine.idf_behind(), engine.needs_settle()), (0, false));
    for target in (0..1120).step_by(29).chain(1100..1120) {
        let query = own_query(&w, target, 0.8).with_views(&views[target]);
        let (_, settled, _) = fast_and_exact(&engine, &query);
        let (_, expected, _) = fast_and_exact(&fresh, &query);
        assert_eq!(hit_ids(&settled), hit_ids(&expected), "target {target}");
        for (a, b) in settled.iter().zip(&expected) {
            assert!(
                (a.score - b.score).abs() < 1e-12,
                "target {target}: {} against {}",
                a.score,
                b.score
            );
        }
    }

    for p in &all[1120..1160] {
        engine.upsert(p.clone()).expect("upsert");
    }
    assert!(
        engine.prepare_refresh().is_full(),
        "40 writes on 1119 places: past 1/32"
    );
}

#[test]
fn upsert_replaces_remove_hides_and_compact_keeps_rankings() {
    let w = world(200, 3);
    let mut engine = Engine::build(config(0.5), DIM, true, places(&w)).expect("build");
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let q = graph(&mut rng);
    let query = EngineQuery::new(&q, w.embeddings[10].clone(), 0.8, true);
    let top = |e: &Engine| {
        e.search(&query, 5, SearchMode::Exact, &SearchFilter::default())
            .expect("search")
            .0
            .iter()
            .map(|h| h.meta.id)
            .collect::<Vec<_>>()
    };
    assert_eq!(
        top(&engine)[0],
        11,
        "the place with the query's own embedding wins"
    );

    // Replace place 11 with a very different embedding: it falls out of first place.
    let mut replaced = places(&w).swap_remove(10);
    replaced.embedding = w.embeddings[50].iter().map(|x| -x).collect();
    engine.upsert(replaced).expect("upsert");
    // Until the refresh, the derived weights miss the new slot: searches leave it out (and
    // the version it replaced is gone at once), rather than read past the weights.
    assert!(engine.needs_refresh());
    assert!(
        !top(&engine).contains(&11),
        "neither version before the refresh"
    );
    assert!(engine.score_place(&query, 11).is_none());
    engine.refresh();
    assert!(!engine.needs_refresh());
    assert_eq!(engine.len(), 200);
    assert_eq!(engine.stats().tombstones, 1);
    assert_ne!(top(&engine)[0], 11);

    assert!(engine.remove(12));
    assert!(!engine.remove(12));
    engine.refresh();
    let before = top(&engine);
    assert!(!before.contains(&12));
    let scores_before: Vec<f64> = before
        .iter()
        .map(|&id| {
            engine
                .score_place(&query, id)
                .expect("id")
                .expect("s")
                .final_score
        })
        .collect();
    // The copy built beside the engine (what the service swaps in) holds what compacting in
    // place gives, and says it saw the same changes.
    let changes = engine.changes();
    assert_eq!(changes, 2, "1 replaced and 1 removed since the build");
    let copy = engine.compacted();
    assert_eq!(copy.changes(), changes);
    assert!(!copy.needs_refresh(), "the copy is ready for queries");
    assert_eq!((copy.stats().tombstones, copy.len()), (0, 199));
    assert_eq!(top(&copy), before);
    assert_eq!(engine.stats().tombstones, 2, "the original is untouched");
    engine.compact();
    assert_eq!(engine.changes(), changes);
    assert_eq!(engine.stats().tombstones, 0);
    assert_eq!(engine.len(), 199);
    for &id in &before {
        let a = copy.score_place(&query, id).expect("id").expect("s");
        let b = engine.score_place(&query, id).expect("id").expect("s");
        assert_eq!(a.final_score, b.final_score, "place {id}");
    }
    assert_eq!(top(&engine), before);
    let scores_after: Vec<f64> = before
        .iter()
        .map(|&id| {
            engine
                .score_place(&query, id)
                .expect("id")
                .expect("s")
                .final_score
        })
        .collect();
    assert_eq!(scores_before, scores_after);
}

#[test]
fn filters_and_geographic_prior() {
    let w = world(400, 4);
    let engine = Engine::build(config(0.7), DIM, true, places(&w)).expect("build");
    let query = EngineQuery::new(&w.graphs[0], w.embeddings[0].clone(), 0.8, true);
    for mode in [SearchMode::Exact, SearchMode::Fast] {
        let odd = SearchFilter {
            traversal: Some("odd".into()),
            geo: None,
            exclude: vec![],
        };
        let (hits, _) = engine.search(&query, 20, mode, &odd).expect("search");
        assert_eq!(hits.len(), 20);
        assert!(hits.iter().all(|h| h.meta.traversal == "odd"));

        // Places are 1e-4 degrees (11.1 m) apart along a meridian: 50 m around place 100
        // admits places 96..=104 (9 places).
        let near = SearchFilter {
            traversal: None,
            geo: Some(GeoPrior {
                lat: w.locations[100].lat,
                lon: 7.0,
                radius_m: 50.0,
                mode: GeoMode::Restrict,
                weight: 0.1,
            }),
            exclude: vec![],
        };
        let (hits, _) = engine.search(&query, 20, mode, &near).expect("search");
        let mut ids: Vec<i64> = hits.iter().map(|h| h.meta.id).collect();
        ids.sort_unstable();
        assert_eq!(ids, (97..=105).collect::<Vec<i64>>());
        assert!(hits.iter().all(|h| h.geo.expect("geo").distance_m <= 50.0));
    }
    // Weight mode: every place stays eligible and the bonus is a separate part of the score.
    let weighted = SearchFilter {
        traversal: None,
        geo: Some(GeoPrior {
            lat: w.locations[300].lat,
            lon: 7.0,
            radius_m: 30.0,
            mode: GeoMode::Weight,
            weight: 1.0,
        }),
        exclude: vec![],
    };
    let (hits, _) = engine
        .search(&query, 400, SearchMode::Exact, &weighted)
        .expect("search");
    assert_eq!(hits.len(), 400);
    for h in &hits {
        let g = h.geo.expect("geo evidence");
        assert_eq!(h.score, h.breakdown.final_score + g.part);
        assert!((g.prior - (-0.5 * (g.distance_m / 30.0).powi(2)).exp()).abs() < 1e-12);
    }
    assert_eq!(
        hits[0].meta.id, 301,
        "the prior pulls the place at the position to the top"
    );
}

#[test]
fn bad_embeddings_are_errors() {
    let w = world(10, 5);
    let mut engine = Engine::build(config(0.7), DIM, true, places(&w)).expect("build");
    let mut p = places(&w).swap_remove(0);
    p.embedding = vec![0.0; DIM + 1];
    assert_eq!(
        engine.upsert(p.clone()),
        Err(EngineError::Dimension {
            expected: DIM,
            actual: DIM + 1
        })
    );
    p.embedding = vec![f32::NAN; DIM];
    assert_eq!(engine.upsert(p), Err(EngineError::NonFinite));
    let q = EngineQuery::new(&w.graphs[0], vec![0.0; 3], 0.8, true);
    assert!(
        engine
            .search(&q, 5, SearchMode::Fast, &SearchFilter::default())
            .is_err()
    );
    let _ = TfidfOptions::default();
}

/// Three views per place (the place graph stays independent of them: the engine does not care
/// how it was merged).
fn views_of(w: &World, seed: u64) -> Vec<Vec<SceneGraph>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..w.graphs.len())
        .map(|_| (0..3).map(|_| graph(&mut rng)).collect())
        .collect()
}

/// The view-aligned lexical score computed without the engine: per view position a TF-IDF
/// fitted on that position's frames, the mean over the query's views.
fn brute_force_views(views: &[Vec<SceneGraph>], q: &[SceneGraph]) -> Vec<f64> {
    let mut out = vec![0.0; views.len()];
    for (i, qv) in q.iter().enumerate() {
        let docs: Vec<String> = views.iter().map(|v| graph_text(&v[i])).collect();
        let (model, rows) = TfidfModel::fit_transform(&docs, lexical_options());
        let qt = model.transform(&graph_text(qv));
        for (o, row) in out.iter_mut().zip(&rows) {
            *o += cosine(&qt, row) / q.len() as f64;
        }
    }
    out
}

#[test]
fn views_enter_the_lexical_score_side_by_side() {
    let w = world(400, 11);
    let views = views_of(&w, 12);
    let mu = 0.5;
    let cfg = SearchConfig {
        view_weight: mu,
        ..config(0.7)
    };
    let indexed: Vec<IndexedPlace> = places(&w)
        .into_iter()
        .zip(&views)
        .map(|(p, v)| p.with_views(v))
        .collect();
    let engine = Engine::build(cfg, DIM, true, indexed).expect("build");
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let mut identical = 0;
    for i in 0..40 {
        let target = i * 7 % 400;
        // The target's own views, one of them replaced: the query is that place seen again.
        let mut qviews = views[target].clone();
        qviews[i % 3] = graph(&mut rng);
        let q = &w.graphs[target];
        let qe = unit(&mut rng);
        let query = EngineQuery::new(q, qe.clone(), 0.9, true).with_views(&qviews);
        let (hits, _) = engine
            .search(&query, 10, SearchMode::Exact, &SearchFilter::default())
            .expect("search");
        let plain = brute_force(&w, q, &qe, 0.9, 0.7);
        let place_lex = brute_force(&w, q, &qe, 1.0, 1.0);
        let view_lex = brute_force_views(&views, &qviews);
        let expected: Vec<f64> = (0..400)
            .map(|p| {
                let lex = (1.0 - mu) * place_lex[p] + mu * view_lex[p];
                // Swap the place-only lexical part for the combined one.
                plain[p] + 0.9 * 0.7 * (lex - place_lex[p])
            })
            .collect();
        let mut order: Vec<usize> = (0..400).collect();
        order.sort_by(|&a, &b| expected[b].total_cmp(&expected[a]).then(a.cmp(&b)));
        assert_eq!(hits[0].meta.id as usize, order[0] + 1);
        for (hit, &want) in hits.iter().zip(&order) {
            assert!((hit.score - expected[want]).abs() < 1e-5);
            let b = &hit.breakdown;
            let v = b.views.expect("a three-view query has view evidence");
            assert_eq!(v.views, 3);
            assert!((v.mean - view_lex[want]).abs() < 1e-9);
            assert_eq!(b.lexical, v.combined());
            assert_eq!(
                b.semantic_part + b.lexical_part + b.structural_part,
                b.final_score
            );
        }
        let (fast, _) = engine
            .search(&query, 10, SearchMode::Fast, &SearchFilter::default())
            .expect("fast");
        if fast
            .iter()
            .map(|h| h.meta.id)
            .eq(hits.iter().map(|h| h.meta.id))
        {
            identical += 1;
        }
    }
    assert_eq!(
        identical, 40,
        "fast mode's bound includes the view evidence"
    );

    // One description as an operator's text: no view evidence, the merged graphs alone.
    let q = &w.graphs[3];
    let camera = EngineQuery::new(q, w.embeddings[3].clone(), 0.9, true).with_views(&views[3][..1]);
    let text = camera.clone().as_text();
    let (hits, _) = engine
        .search(&text, 5, SearchMode::Exact, &SearchFilter::default())
        .expect("search");
    assert!(hits.iter().all(|h| h.breakdown.views.is_none()));
    // The same from a camera: the first of the capture order, compared with the places'
    // first views, and fast mode's bound includes it.
    let (exact, _) = engine
        .search(&camera, 10, SearchMode::Exact, &SearchFilter::default())
        .expect("search");
    let (fast, _) = engine
        .search(&camera, 10, SearchMode::Fast, &SearchFilter::default())
        .expect("search");
    let ids = |h: &[t2g::search::Hit]| h.iter().map(|h| h.meta.id).collect::<Vec<_>>();
    assert_eq!(ids(&fast), ids(&exact));
    let first_views = brute_force_views(&views, &views[3][..1]);
    for h in &exact {
        let v = h.breakdown.views.expect("view evidence");
        assert_eq!(v.views, 1);
        assert_eq!(v.weight, mu);
        assert!((v.mean - first_views[h.meta.id as usize - 1]).abs() < 1e-9);
    }
}

/// Embeddings wider than the sketch's rank (so its bounds are truncated), inserted one by one
/// into an empty engine past the sketch's first fit and its refit: fast mode stays exact all
/// along, and the sketch lets it score a fraction of the index.
#[test]
fn fast_stays_exact_across_sketch_fits_on_embeddings_wider_than_the_sketch() {
    const WIDE: usize = 96;
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let wide = |rng: &mut ChaCha8Rng| {
        // Mostly a 10-d signal, with isotropic noise the sketch cannot hold.
        let latent: Vec<f32> = (0..10).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        let v: Vec<f32> = (0..WIDE)
            .map(|d| latent[d % 10] * (1.0 + (d / 10) as f32 * 0.1) + rng.random_range(-0.15..0.15))
            .collect();
        let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        v.into_iter().map(|x| x / n).collect::<Vec<f32>>()
    };
    let mut engine = Engine::new(config(0.7), WIDE, true);
    let mut graphs = Vec::new();
    let mut embeddings = Vec::new();
    let f = SearchFilter::default();
    for i in 0..600 {
        let g = graph(&mut rng);
        let e = wide(&mut rng);
        let meta = PlaceMeta {
            id: i as i64,
            key: format!("w{i}"),
            traversal: "wide".into(),
            location: Location {
                lat: 45.0,
                lon: 7.0,
            },
        };
        engine
            .upsert(IndexedPlace::new(meta, &g, e.clone(), true))
            .expect("upsert");
        graphs.push(g);
        embeddings.push(e);
        if ![100, 255, 256, 400, 511, 512, 599].contains(&i) {
            continue;
        }
        if engine.needs_refresh() {
            engine.refresh();
        }
        let mut scored = Vec::new();
        for target in (0..graphs.len()).step_by(graphs.len() / 12) {
            for alpha in [0.5, 0.9, 1.0] {
                let query =
                    EngineQuery::new(&graphs[target], embeddings[target].clone(), alpha, true);
                let (exact, _) = engine
                    .search(&query, 10, SearchMode::Exact, &f)
                    .expect("exact");
                let (fast, stats) = engine
                    .search(&query, 10, SearchMode::Fast, &f)
                    .expect("fast");
                let ids = |h: &[t2g::search::Hit]| h.iter().map(|h| h.meta.id).collect::<Vec<_>>();
                assert_eq!(
                    ids(&fast),
                    ids(&exact),
                    "{} places, target {target}, α {alpha}",
                    i + 1
                );
                for (a, b) in fast.iter().zip(&exact) {
                    assert_eq!(
                        a.score.to_bits(),
                        b.score.to_bits(),
                        "fast scores are exact"
                    );
                }
                scored.push(stats.scored);
            }
        }
        scored.sort_unstable();
        if i == 599 {
            let median = scored[scored.len() / 2];
            // 19 when written.
            assert!(
                median * 10 < 600,
                "fast mode scored a median of {median} of 600 places"
            );
        }
    }
}

/// A re-ranker with a weight on every feature, for the tests.
fn test_ranker() -> t2g::search::rerank::RankerModel {
    use t2g::search::rerank::{FEATURES, FORMAT, RankerModel, ShapeWeights};
    let weights: Vec<f64> = (0..FEATURES.len())
        .map(|i| 0.05 + 0.01 * i as f64)
        .collect();
    RankerModel {
        format: FORMAT,
        features: FEATURES.iter().map(|s| s.to_string()).collect(),
        views: ShapeWeights {
            weights: weights.clone(),
            scale: 30.0,
        },
        frame: None,
        single: ShapeWeights {
            weights: weights.iter().rev().copied().collect(),
            scale: 20.0,
        },
        candidates: 40,
        neighbour_radius_m: 25.0,
        training: serde_json::Value::Null,
        refine: None,
    }
}

/// The learned ranking re-scores the first stage's candidates: every score is exactly the
/// sum of its named parts, the list is in score order, the features are the evidence they
/// claim to be (checked against independent computations), and fast and exact first stages
/// give the same result.
#[test]
fn learned_ranking_scores_candidates_by_named_parts() {
    use t2g::search::Ranking;
    let w = world(300, 31);
    let views = views_of(&w, 33);
    let indexed: Vec<IndexedPlace> = places(&w)
        .into_iter()
        .zip(&views)
        .map(|(p, v)| p.with_views(v))
        .collect();
    let engine = Engine::build(config(0.7), DIM, true, indexed).expect("build");
    let model = test_ranker();
    let docs: Vec<String> = w.graphs.iter().map(graph_text).collect();
    let (chars, char_rows) = TfidfModel::fit_transform(&docs, TfidfOptions::char_grams());
    let (words, word_rows) = TfidfModel::fit_transform(&docs, TfidfOptions::bigram_baseline());
    let mut rng = ChaCha8Rng::seed_from_u64(35);
    for i in 0..15 {
        let target = i * 19 % 300;
        let mut qviews = views[target].clone();
        qviews[i % 3] = graph(&mut rng);
        let q = &w.graphs[target];
        let qe = unit(&mut rng);
        let query = EngineQuery::new(q, qe.clone(), 0.9, true).with_views(&qviews);
        let filter = SearchFilter::default();
        let ranked = engine
            .rank(
                &query,
                10,
                SearchMode::Exact,
                &filter,
                Ranking::Learned,
                Some(&model),
                0,
            )
            .expect("rank");
        let fast = engine
            .rank(
                &query,
                10,
                SearchMode::Fast,
                &filter,
                Ranking::Learned,
                Some(&model),
                0,
            )
            .expect("rank");
        assert_eq!(ranked.hits.len(), 10);
        let ids = |h: &[t2g::search::Hit]| h.iter().map(|h| h.meta.id).collect::<Vec<_>>();
        assert_eq!(
            ids(&fast.hits),
            ids(&ranked.hits),
            "fast first stage, same result"
        );
        let (first, _) = engine
            .search(&query, 40, SearchMode::Exact, &filter)
            .expect("first stage");
        let pool: Vec<i64> = first.iter().map(|h| h.meta.id).collect();
        let qchars = chars.transform(&graph_text(q));
        let qwords = words.transform(&graph_text(q));
        let mut previous = f64::INFINITY;
        for hit in &ranked.hits {
            assert!(
                pool.contains(&hit.meta.id),
                "only the first stage's candidates"
            );
            let r = hit.rank.as_ref().expect("learned parts");
            assert_eq!(r.parts.iter().map(|p| p.part).sum::<f64>(), r.final_score);
            assert_eq!(hit.score, r.final_score);
            assert!(hit.score <= previous);
            previous = hit.score;
            let value = |name: &str| r.parts.iter().find(|p| p.name == name).map(|p| p.value);
            let slot = hit.meta.id as usize - 1;
            let brute_chars = cosine(&qchars, &char_rows[slot]);
            assert!((value("chars").unwrap() - brute_chars).abs() < 1e-9);
            let brute_words = cosine(&qwords, &word_rows[slot]);
            assert!((value("words").unwrap() - brute_words).abs() < 1e-9);
            let cos: f64 = qe
                .iter()
                .zip(&stored(&w.embeddings[slot]))
                .map(|(a, b)| f64::from(*a) * f64::from(*b))
                .sum();
            assert!((value("semantic").unwrap() - cos.clamp(0.0, 1.0)).abs() < 1e-6);
            let sp = sp_kernel(q, &w.graphs[slot], true);
            assert!((value("structural").unwrap() - sp).abs() < 1e-9);
            let aligned = brute_force_views(&views, &qviews)[slot];
            assert!((value("views").unwrap() - aligned).abs() < 1e-9);
            // Places are 11.1 m apart: the neighbours within 25 m are the two on either side.
            let place_lex = brute_force(&w, q, &qe, 1.0, 1.0);
            let all_views = brute_force_views(&views, &qviews);
            let neighbour = [
                slot.wrapping_sub(2),
                slot.wrapping_sub(1),
                slot + 1,
                slot + 2,
            ]
            .into_iter()
            .filter(|&n| n < 300)
            .map(|n| 0.5 * (place_lex[n] + all_views[n]))
            .fold(0.0, f64::max);
            assert!((value("neighbours").unwrap() - neighbour).abs() < 1e-9);
        }
    }
    // One camera frame compares with the places' first view (the `frame` weights); the same
    // description sent as an operator's text has no position (the `single` weights).
    let mut model = model;
    model.frame = Some(t2g::search::rerank::ShapeWeights {
        weights: (0..t2g::search::rerank::N_FEATURES)
            .map(|i| 0.02 * (i + 1) as f64)
            .collect(),
        scale: 25.0,
    });
    for target in [5usize, 140, 277] {
        let first = &views[target][..1];
        let qe = w.embeddings[target].clone();
        let camera = EngineQuery::new(&first[0], qe.clone(), 0.9, true).with_views(first);
        let text = camera.clone().as_text();
        let filter = SearchFilter::default();
        let rank = |q: &EngineQuery| {
            engine
                .rank(
                    q,
                    10,
                    SearchMode::Exact,
                    &filter,
                    Ranking::Learned,
                    Some(&model),
                    0,
                )
                .expect("rank")
                .hits
        };
        let aligned = brute_force_views(&views, first);
        for hit in rank(&camera) {
            let r = hit.rank.as_ref().expect("learned parts");
            assert_eq!(r.shape, t2g::search::rerank::Shape::Frame);
            let value = |name: &str| r.parts.iter().find(|p| p.name == name).unwrap().value;
            let slot = hit.meta.id as usize - 1;
            assert!((value("views") - aligned[slot]).abs() < 1e-9);
            assert_eq!(r.parts[0].weight, 0.02, "the frame weights");
        }
        for hit in rank(&text) {
            let r = hit.rank.as_ref().expect("learned parts");
            assert_eq!(r.shape, t2g::search::rerank::Shape::Single);
            let value = |name: &str| r.parts.iter().find(|p| p.name == name).unwrap().value;
            assert_eq!(value("views"), 0.0, "a text aligns with no view");
            assert_eq!(value("char_views"), 0.0);
        }
    }

    // Without a model the learned ranking is refused; the fusions need none.
    let q = EngineQuery::new(&w.graphs[0], w.embeddings[0].clone(), 0.9, true);
    let filter = SearchFilter::default();
    assert!(matches!(
        engine.rank(&q, 5, SearchMode::Exact, &filter, Ranking::Learned, None, 0),
        Err(EngineError::NoRanker)
    ));
    let fusion = engine
        .rank(&q, 5, SearchMode::Exact, &filter, Ranking::Fusion, None, 0)
        .expect("fusion");
    assert!(fusion.hits.iter().all(|h| h.rank.is_none()));
    assert_eq!(fusion.rerank_ms, 0.0);
}

/// `ranking: paper` is `α·cosine + (1−α)·kernel`, whatever λ and μ the configuration has.
#[test]
fn paper_ranking_is_the_two_term_fusion() {
    use t2g::search::Ranking;
    let w = world(200, 41);
    let engine = Engine::build(config(0.7), DIM, true, places(&w)).expect("build");
    let mut rng = ChaCha8Rng::seed_from_u64(43);
    for _ in 0..5 {
        let q = graph(&mut rng);
        let qe = unit(&mut rng);
        let query = EngineQuery::new(&q, qe.clone(), 0.8, true);
        let ranked = engine
            .rank(
                &query,
                10,
                SearchMode::Fast,
                &SearchFilter::default(),
                Ranking::Paper,
                None,
                0,
            )
            .expect("paper");
        let expected = brute_force(&w, &q, &qe, 0.8, 0.0);
        for hit in &ranked.hits {
            let slot = hit.meta.id as usize - 1;
            assert!((hit.score - expected[slot]).abs() < 1e-6);
            assert_eq!(hit.breakdown.lexical_part, 0.0);
        }
        let mut order: Vec<usize> = (0..200).collect();
        order.sort_by(|&a, &b| expected[b].total_cmp(&expected[a]).then(a.cmp(&b)));
        assert_eq!(ranked.hits[0].meta.id as usize, order[0] + 1);
    }
}
