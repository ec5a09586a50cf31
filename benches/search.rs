//! Fused search at scale: the validation places replicated and jittered to 10k and 100k
//! synthetic places (embedding noise, a dropped object, a moved location), queried with the
//! validation queries. Reports fast-vs-exact top-10 agreement and memory per place, then
//! times fast and exact top-20 on one core (after encoding).
//!
//! `cargo bench --bench search` (needs ../shared/data and models/; set T2G_BENCH_SIZES=10000
//! to skip the 100k index, whose HNSW build takes a few minutes on 2 cores). The size `train`
//! indexes the 5001 real train places instead, as the service's load check does:
//! `T2G_BENCH_SIZES=train,10000,100000`.

use std::hint::black_box;
use std::path::Path;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use t2g::config::Config;
use t2g::encode::gat::{EncoderFeatures, GatEncoder};
use t2g::encode::{CachedEncoder, OnnxPhraseEncoder};
use t2g::eval::dataset::Side;
use t2g::geo::Location;
use t2g::graph::SceneGraph;
use t2g::place::PlaceBuilder;
use t2g::search::{Engine, EngineQuery, IndexedPlace, PlaceMeta, SearchFilter, SearchMode};

const DATA: &str = "../shared/data/street360loc";

struct Data {
    db_graphs: Vec<SceneGraph>,
    db_views: Vec<Vec<SceneGraph>>,
    db_embeddings: Vec<Vec<f32>>,
    db_locations: Vec<Location>,
    queries: Vec<EngineQuery>,
    /// The train places, indexed as they are (size `train`).
    train: Option<Vec<IndexedPlace>>,
}

fn load(with_train: bool) -> Option<Data> {
    let dir = Path::new(DATA);
    if !dir.exists() {
        eprintln!("search bench: {DATA} not found, skipped");
        return None;
    }
    let config = Config::default();
    let builder = PlaceBuilder::from_config(&config.graph).ok()?;
    let database = Side::load(&dir.join("val-database.jsonl"), &builder).ok()?;
    let queries = Side::load(&dir.join("val-queries.jsonl"), &builder).ok()?;
    let encoder = OnnxPhraseEncoder::load(Path::new("models/encoder"), None, 2).ok()?;
    let features = EncoderFeatures(CachedEncoder::new(encoder, 1_000_000));
    let model = GatEncoder::load_for("models/gat", &features).ok()?;
    let db_embeddings = t2g::train::embed_all(&model, &database.graphs, &features).ok()?;
    let q_embeddings = t2g::train::embed_all(&model, &queries.graphs, &features).ok()?;
    let alpha = config.search.alpha.constant;
    let train = if with_train {
        let side = Side::load(&dir.join("train-all.jsonl"), &builder).ok()?;
        let embeddings = t2g::train::embed_all(&model, &side.graphs, &features).ok()?;
        let locations = side.locations();
        Some(
            side.graphs
                .iter()
                .zip(embeddings)
                .zip(&side.frame_graphs)
                .zip(locations)
                .enumerate()
                .map(|(i, (((g, e), views), location))| {
                    let meta = PlaceMeta {
                        id: i as i64,
                        key: format!("train-{i}"),
                        traversal: "train".into(),
                        location,
                    };
                    IndexedPlace::new(meta, g, e, true).with_views(views)
                })
                .collect(),
        )
    } else {
        None
    };
    Some(Data {
        train,
        db_locations: database.locations(),
        queries: queries
            .graphs
            .iter()
            .zip(q_embeddings)
            .zip(&queries.frame_graphs)
            .map(|((g, e), views)| EngineQuery::new(g, e, alpha, true).with_views(views))
            .collect(),
        db_graphs: database.graphs,
        db_views: database.frame_graphs,
        db_embeddings,
    })
}

/// `n` places: copies of the database places (with their views), each with embedding
/// noise, one object dropped from the place graph (with its relations) and a location moved
/// by up to ~50 m.
/// Made lazily: the engine takes each place as it is made (at 1M places the places' term
/// strings alone would not fit in memory).
fn synthetic(data: &Data, n: usize, seed: u64) -> impl Iterator<Item = IndexedPlace> + '_ {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(move |i| {
        let src = i % data.db_graphs.len();
        let mut graph = data.db_graphs[src].clone();
        let mut embedding = data.db_embeddings[src].clone();
        if i >= data.db_graphs.len() {
            if graph.nodes.len() > 2 {
                let drop = rng.random_range(0..graph.nodes.len());
                let id = graph.nodes.remove(drop).id;
                graph.edges.retain(|e| e.source != id && e.target != id);
            }
            for x in &mut embedding {
                *x += rng.random_range(-0.01f32..0.01);
            }
            let norm = embedding.iter().map(|x| x * x).sum::<f32>().sqrt();
            embedding.iter_mut().for_each(|x| *x /= norm);
        }
        let base = data.db_locations[src];
        IndexedPlace::new(
            PlaceMeta {
                id: i as i64,
                key: format!("synthetic-{i}"),
                traversal: "synthetic".into(),
                location: Location {
                    lat: base.lat + rng.random_range(-4e-4..4e-4),
                    lon: base.lon + rng.random_range(-4e-4..4e-4),
                },
            },
            &graph,
            embedding,
            true,
        )
        .with_views(&data.db_views[src])
    })
}

/// The process's resident set size (`VmRSS` of /proc/self/status), in bytes.
fn rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Whether the environment variable `name` is unset or not "0".
fn enabled(name: &str) -> bool {
    std::env::var(name).map_or(true, |v| v != "0")
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn bench(c: &mut Criterion) {
    // `cargo test --all-targets` runs benches as smoke tests, in the debug profile: building
    // a 100k-place index there would take most of an hour. Only `cargo bench` measures.
    if !std::env::args().any(|a| a == "--bench") {
        eprintln!("search bench: not run as a test (use cargo bench --bench search)");
        return;
    }
    // 0 stands for the train places.
    let sizes: Vec<usize> = std::env::var("T2G_BENCH_SIZES")
        .ok()
        .map(|s| {
            s.split(',')
                .filter_map(|x| match x.trim() {
                    "train" => Some(0),
                    x => x.parse().ok(),
                })
                .collect()
        })
        .unwrap_or_else(|| vec![10_000, 100_000]);
    let Some(mut data) = load(sizes.contains(&0)) else {
        return;
    };
    // The single pass runs exact mode too (a third of a second per query at 100k):
    // T2G_BENCH_QUERIES=50 checks agreement on the first 50 queries only, e.g. for profiling.
    let agreement_queries = std::env::var("T2G_BENCH_QUERIES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(data.queries.len());
    // The shipped configuration, with T2G_SEARCH__* overrides (e.g. T2G_SEARCH__CANDIDATES=20).
    let config = Config::load(None).expect("configuration").search;
    for &n in &sizes {
        // The RSS growth from here to the built engine (the generated places are consumed by
        // the build): what the index costs the process, allocator slack included.
        let rss_before = rss_bytes();
        let places: Box<dyn Iterator<Item = IndexedPlace> + '_> = match n {
            0 => Box::new(data.train.take().expect("train places").into_iter()),
            n => Box::new(synthetic(&data, n, 1)),
        };
        // The engine's build, each place's terms made as it takes them: the service's
        // start-up after reading SQLite (which builds its places as lazily).
        let started = std::time::Instant::now();
        let mut engine = Engine::build(config.clone(), 1024, true, places).expect("engine");
        let build_s = started.elapsed().as_secs_f64();
        let n = engine.len();
        // Both kinds number their places 0..n.
        let ids: Vec<i64> = (0..n as i64).collect();
        let rss_per_place = match (rss_before, rss_bytes()) {
            (Some(a), Some(b)) => format!("{}", b.saturating_sub(a) / n.max(1) as u64),
            _ => "unknown".to_owned(),
        };
        let f = SearchFilter::default();
        let mut identical = 0;
        let mut scored = Vec::new();
        let mut opened = Vec::new();
        let mut bounded = Vec::new();
        let mut entries = Vec::new();
        let mut groups = 0;
        let mut fast_ms = Vec::new();
        let mut exact_ms = Vec::new();
        for q in data.queries.iter().take(agreement_queries) {
            let t = std::time::Instant::now();
            let (exact, _) = engine.search(q, 10, SearchMode::Exact, &f).expect("exact");
            exact_ms.push(t.elapsed().as_secs_f64() * 1e3);
            let t = std::time::Instant::now();
            let (fast, s) = engine.search(q, 10, SearchMode::Fast, &f).expect("fast");
            fast_ms.push(t.elapsed().as_secs_f64() * 1e3);
            scored.push(s.scored as f64);
            opened.push(s.groups_opened as f64);
            bounded.push(s.groups_bounded as f64);
            entries.push(s.bound_entries as f64);
            groups = s.groups;
            if exact
                .iter()
                .map(|h| h.meta.id)
                .eq(fast.iter().map(|h| h.meta.id))
            {
                identical += 1;
            }
        }
        let stats = engine.stats();
        let parts: Vec<String> = engine
            .memory()
            .iter()
            .map(|(name, b)| format!("{name} {b}"))
            .collect();
        eprintln!(
            "search bench: {n} places, B/place by part: {}",
            parts.join(", ")
        );
        eprintln!(
            "search bench: {n} places, build {build_s:.1} s, {} B/place counted, RSS growth \
             {rss_per_place} B/place; fast vs exact top-10 \
             identical for {identical}/{} queries ({:.1}%); median places scored in fast mode \
             {:.0} (groups bounded {:.0} and opened {:.0} of {groups}, term maxima summed {:.0}); \
             single-pass medians \
             fast {:.3} ms, exact {:.3} ms",
            stats.bytes_per_place,
            agreement_queries.min(data.queries.len()),
            100.0 * identical as f64 / agreement_queries.clamp(1, data.queries.len()) as f64,
            median(scored),
            median(bounded),
            median(opened),
            median(entries),
            median(fast_ms),
            median(exact_ms),
        );
        let mut group = c.benchmark_group(format!("search-{n}"));
        group.sample_size(30);
        // T2G_BENCH_EXACT=0 leaves out criterion's exact top-20 (seconds per query at 1M).
        let modes = [
            ("fast top-20", SearchMode::Fast),
            ("exact top-20", SearchMode::Exact),
        ];
        let modes = &modes[..if enabled("T2G_BENCH_EXACT") { 2 } else { 1 }];
        for &(name, mode) in modes {
            group.bench_with_input(BenchmarkId::new(name, n), &mode, |b, &mode| {
                let mut i = 0;
                b.iter(|| {
                    i = (i + 1) % data.queries.len();
                    black_box(
                        engine
                            .search(&data.queries[i], 20, mode, &f)
                            .expect("search"),
                    )
                });
            });
        }
        group.finish();

        // An import batch: 64 new places written, then the index refreshed so that they are
        // searchable. The service prepares the refresh beside the queries (read hold) and
        // applies it under a write hold. Past 1024 places a refresh weighs only the places
        // written since the last one while the writes since the last full refresh stay
        // within 1/32 of the places; the full refresh (every place re-weighed) is timed
        // beside it each round.
        let mut write_ms = Vec::new();
        let mut full_ms = Vec::new();
        let mut prepare_ms = Vec::new();
        let mut apply_us = Vec::new();
        let mut incremental = 0;
        let rounds = 5u64;
        for round in 0..rounds {
            let first = (n + 64 * round as usize) as i64;
            let t = std::time::Instant::now();
            for (i, mut place) in synthetic(&data, 64, 100 + round).enumerate() {
                place.meta.id = first + i as i64;
                place.meta.key = format!("batch-{}", place.meta.id);
                engine.upsert(place).expect("upsert");
            }
            write_ms.push(t.elapsed().as_secs_f64() * 1e3);
            let t = std::time::Instant::now();
            drop(black_box(engine.prepare_full_refresh()));
            full_ms.push(t.elapsed().as_secs_f64() * 1e3);
            let t = std::time::Instant::now();
            let mut refresh = black_box(engine.prepare_refresh());
            prepare_ms.push(t.elapsed().as_secs_f64() * 1e3);
            incremental += usize::from(!refresh.is_full());
            let t = std::time::Instant::now();
            assert!(engine.apply_refresh(&mut refresh), "refresh applied");
            apply_us.push(t.elapsed().as_secs_f64() * 1e6);
            drop(refresh);
            assert!(!engine.needs_refresh(), "the batch is visible");
        }
        eprintln!(
            "search bench: {n} places, a batch of 64 new places: written in a median {:.1} ms; \
             a full refresh prepared (beside the queries) in {:.1} ms; the refresh chosen \
             ({incremental} of {rounds} incremental) in {:.2} ms, applied under the write \
             hold in {:.1} µs",
            median(write_ms),
            median(full_ms),
            median(prepare_ms),
            median(apply_us),
        );
        let mut before: Vec<Vec<i64>> = Vec::new();
        for q in data.queries.iter().take(agreement_queries) {
            let (hits, _) = engine.search(q, 10, SearchMode::Fast, &f).expect("fast");
            before.push(hits.iter().map(|h| h.meta.id).collect());
        }
        let t = std::time::Instant::now();
        engine.settle();
        let settle_ms = t.elapsed().as_secs_f64() * 1e3;
        let same = data
            .queries
            .iter()
            .take(agreement_queries)
            .zip(&before)
            .filter(|(q, ids)| {
                let (hits, _) = engine.search(q, 10, SearchMode::Fast, &f).expect("fast");
                hits.iter().map(|h| h.meta.id).eq(ids.iter().copied())
            })
            .count();
        eprintln!(
            "search bench: {n} places, settled (a full refresh) in {settle_ms:.0} ms; top-10 \
             as before it for {same}/{} queries",
            before.len()
        );
        // T2G_BENCH_COMPACTION=0 leaves out the compaction (three rebuilds: long at 1M).
        if !enabled("T2G_BENCH_COMPACTION") {
            continue;
        }

        // Compaction after deleting a quarter of the places. The service builds the copy
        // from a read hold (queries go on) and swaps it in; compacting in place held the
        // write lock, and every query waited, for the whole rebuild.
        for id in ids.iter().step_by(4) {
            engine.remove(*id);
        }
        engine.refresh();
        let mut build_ms = Vec::new();
        let mut swap_us = Vec::new();
        for _ in 0..3 {
            let t = std::time::Instant::now();
            let copy = black_box(engine.compacted());
            build_ms.push(t.elapsed().as_secs_f64() * 1e3);
            let mut held = engine.compacted();
            let t = std::time::Instant::now();
            let old = std::mem::replace(&mut held, copy);
            swap_us.push(t.elapsed().as_secs_f64() * 1e6);
            drop(old);
        }
        eprintln!(
            "search bench: {n} places, {} removed: compaction built beside the queries in a \
             median {:.0} ms (the write hold compacting in place took as long); the swap holds \
             the write lock {:.1} µs",
            ids.len().div_ceil(4),
            median(build_ms),
            median(swap_us),
        );
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
