//! The store against both backends: real temporary SQLite files, and a real PostgreSQL
//! (Debian's server, started per test by `support::postgres`). Each test written with
//! `on_both_backends!` runs once on each; the rest hold what only SQLite has.

mod support;

use std::collections::HashSet;
use std::path::Path;
use std::time::Instant;

use serde_json::{Value, json};
use sqlx::Connection as _;
use sqlx::postgres::PgConnection;
use sqlx::sqlite::SqliteConnection;
use support::postgres::Postgres;
use t2g::geo::Location;
use t2g::geo::haversine_m;
use t2g::graph::SceneGraph;
use t2g::store::{
    CaptionKey, DatabaseUrl, FrameKind, JobStatus, Lease, MATCH_GRAPH_SLACK_MS, MatchGraph,
    NewFrame, NewJob, NewMatch, NewPlace, NewQuery, PlaceFilter, Store, StoreConfig, StoreError,
    UPLOAD_IN_DATABASE, UploadChunk, UpsertOutcome, now_ms,
};
use tempfile::TempDir;

async fn open(dir: &Path) -> Store {
    Store::open(dir, &StoreConfig::default()).await.unwrap()
}

/// A side connection to the database file, for what the API deliberately cannot do
/// (inspect pragmas, damage rows).
async fn raw(dir: &Path) -> SqliteConnection {
    let url = format!("sqlite://{}", dir.join("t2g.sqlite").display());
    SqliteConnection::connect(&url).await.unwrap()
}

/// One test's database: a SQLite file in a temporary directory, or a PostgreSQL server of
/// its own (the directory then only holds spooled files).
struct TestDb {
    tmp: TempDir,
    pg: Option<Postgres>,
}

impl TestDb {
    fn sqlite() -> Self {
        Self {
            tmp: TempDir::new().unwrap(),
            pg: None,
        }
    }

    fn postgres() -> Self {
        Self {
            tmp: TempDir::new().unwrap(),
            pg: Some(Postgres::start()),
        }
    }

    fn config(&self) -> StoreConfig {
        StoreConfig {
            url: self.pg.as_ref().map(|pg| DatabaseUrl::new(pg.url.clone())),
            ..StoreConfig::default()
        }
    }

    async fn open(&self) -> Store {
        Store::open(self.tmp.path(), &self.config()).await.unwrap()
    }

    fn is_postgres(&self) -> bool {
        self.pg.is_some()
    }

    /// A side connection, for what the API deliberately cannot do (count rows, damage them).
    async fn raw(&self) -> Raw {
        match &self.pg {
            Some(pg) => Raw::Postgres(PgConnection::connect(&pg.url).await.unwrap()),
            None => Raw::Sqlite(raw(self.tmp.path()).await),
        }
    }
}

enum Raw {
    Sqlite(SqliteConnection),
    Postgres(PgConnection),
}

impl Raw {
    /// The one integer `sql` selects.
    async fn int(&mut self, sql: &str) -> i64 {
        let (n,): (i64,) = match self {
            Raw::Sqlite(c) => sqlx::query_as(sql).fetch_one(c).await,
            Raw::Postgres(c) => sqlx::query_as(sql).fetch_one(c).await,
        }
        .unwrap_or_else(|e| panic!("{sql}: {e}"));
        n
    }

    /// The row of `(integer, integer, text)` that `sql` selects.
    async fn row(&mut self, sql: &str) -> (i64, i64, String) {
        match self {
            Raw::Sqlite(c) => sqlx::query_as(sql).fetch_one(c).await,
            Raw::Postgres(c) => sqlx::query_as(sql).fetch_one(c).await,
        }
        .unwrap_or_else(|e| panic!("{sql}: {e}"))
    }

    /// Runs `sql` with integer parameters `$1…`.
    async fn exec(&mut self, sql: &str, binds: &[i64]) {
        let result = match self {
            Raw::Sqlite(c) => {
                let mut q = sqlx::query(sql);
                for b in binds {
                    q = q.bind(b);
                }
                q.execute(c).await.map(|_| ())
            }
            Raw::Postgres(c) => {
                let mut q = sqlx::query(sql);
                for b in binds {
                    q = q.bind(b);
                }
                q.execute(c).await.map(|_| ())
            }
        };
        result.unwrap_or_else(|e| panic!("{sql}: {e}"));
    }

    /// Runs `sql` with one byte-string parameter `$1`.
    async fn exec_bytes(&mut self, sql: &str, bytes: &[u8]) {
        match self {
            Raw::Sqlite(c) => sqlx::query(sql).bind(bytes).execute(c).await.map(|_| ()),
            Raw::Postgres(c) => sqlx::query(sql).bind(bytes).execute(c).await.map(|_| ()),
        }
        .unwrap_or_else(|e| panic!("{sql}: {e}"));
    }
}

/// Writes `async fn name(db: TestDb) { … }` as a module `name` with two tests, `sqlite` and
/// `postgres`, each running the body on a database of its own.
macro_rules! on_both_backends {
    (#[$attr:meta] $(#[doc = $doc:literal])* async fn $name:ident($db:ident: TestDb) $body:block) => {
        $(#[doc = $doc])*
        mod $name {
            use super::*;

            async fn run($db: TestDb) $body

            #[$attr]
            async fn sqlite() {
                run(TestDb::sqlite()).await
            }

            #[$attr]
            async fn postgres() {
                run(TestDb::postgres()).await
            }
        }
    };
}

/// A merged-place-like graph of `n` nodes in a chain.
fn graph(n: usize, label: &str) -> Value {
    let nodes: Vec<Value> = (0..n)
        .map(|i| {
            json!({"id": format!("n{i}"), "label": format!("{label} {i}"),
                   "attributes": ["red", "brick"], "frames": ["f1", "f2"]})
        })
        .collect();
    let edges: Vec<Value> = (1..n)
        .map(|i| {
            json!({"source": format!("n{}", i - 1), "target": format!("n{i}"),
                   "relation": "next to", "frames": ["f1"]})
        })
        .collect();
    json!({"nodes": nodes, "edges": edges})
}

fn frame(text: &str) -> NewFrame {
    NewFrame {
        kind: FrameKind::Description,
        image_sha256: None,
        description: Some(text.to_string()),
        graph: graph(1, text),
        captioner: None,
        parser: "t2g-parse/1".into(),
    }
}

fn place(traversal: &str, key: &str, lat: f64, lon: f64) -> NewPlace {
    NewPlace {
        traversal: traversal.into(),
        key: key.into(),
        lat,
        lon,
        graph: graph(3, "church"),
        stats: json!({"nodes": 3, "edges": 2}),
        frames: vec![frame("a church"), frame("a park")],
        embedding: Some(("gat-1".into(), vec![0.25, -1.0, 3.5])),
    }
}

fn all(limit: u32) -> PlaceFilter {
    PlaceFilter {
        traversal: None,
        near: None,
        radius_m: None,
        limit,
        cursor: None,
    }
}

#[tokio::test]
async fn open_creates_the_file_in_wal_mode() {
    let tmp = TempDir::new().unwrap();
    let dir = tmp.path().join("nested/data");
    let store = open(&dir).await;
    assert!(dir.join("t2g.sqlite").is_file());
    assert_eq!(store.db_path(), Some(dir.join("t2g.sqlite")));
    assert_eq!(store.backend_name(), "sqlite");
    let (mode,): (String,) = sqlx::query_as("PRAGMA journal_mode")
        .fetch_one(&mut raw(&dir).await)
        .await
        .unwrap();
    assert_eq!(mode, "wal");
    assert_eq!(store.integrity_check().await.unwrap(), "ok");
    assert_eq!(store.count_places().await.unwrap(), 0);
    store.close().await;
}

#[tokio::test]
async fn zero_read_connections_is_refused() {
    let tmp = TempDir::new().unwrap();
    let config = StoreConfig {
        read_connections: 0,
        ..StoreConfig::default()
    };
    let err = Store::open(tmp.path(), &config).await.unwrap_err();
    assert!(matches!(err, StoreError::Invalid(_)), "{err}");
}

#[test]
fn config_defaults_and_rejects_unknown_keys() {
    let c: StoreConfig = serde_json::from_str("{}").unwrap();
    assert_eq!(c, StoreConfig::default());
    assert_eq!((c.busy_timeout_ms, c.read_connections), (5000, 4));
    let c: StoreConfig = serde_json::from_str(r#"{"read_connections": 2}"#).unwrap();
    assert_eq!((c.busy_timeout_ms, c.read_connections), (5000, 2));
    assert_eq!(c.job_lease_ms, 10_000);
    assert!(serde_json::from_str::<StoreConfig>(r#"{"readers": 2}"#).is_err());
    let c: StoreConfig = serde_json::from_str(r#"{"url": "postgres://t2g:pw@db/t2g"}"#).unwrap();
    let url = c.url.expect("a url");
    assert_eq!(url.expose(), "postgres://t2g:pw@db/t2g");
    assert!(!format!("{url:?} {url}").contains("pw"));
}

/// A URL that is not PostgreSQL's, or a server that is not there, is an error that names
/// the server without its password.
#[tokio::test]
async fn a_bad_or_unreachable_url_is_refused_without_its_password() {
    let tmp = TempDir::new().unwrap();
    for (url, unavailable) in [
        ("mysql://u:hunter2@localhost/db", false),
        ("postgres://u:hunter2@127.0.0.1:1/db", true),
    ] {
        let config = StoreConfig {
            url: Some(DatabaseUrl::new(url)),
            busy_timeout_ms: 1000,
            ..StoreConfig::default()
        };
        let err = Store::open(tmp.path(), &config).await.unwrap_err();
        let text = format!("{err} {err:?}");
        assert!(!text.contains("hunter2"), "{text}");
        assert_eq!(err.is_unavailable(), unavailable, "{text}");
    }
}

on_both_backends! {
    #[tokio::test]
    async fn reopen_keeps_data_and_does_not_rerun_migrations(db: TestDb) {
        let store = db.open().await;
        let (stored, _) = store
            .upsert_place(&place("t", "k", 47.0, 8.0))
            .await
            .unwrap();
        let job = store
            .create_job(&NewJob {
                id: None,
                traversal: None,
                source_path: "x.jsonl".into(),
                total: None,
                lease: None,
            })
            .await
            .unwrap();
        store.close().await;

        for _ in 0..2 {
            let store = db.open().await;
            assert_eq!(
                store.get_place(stored.id).await.unwrap(),
                Some(stored.clone())
            );
            assert_eq!(
                store.get_embedding(stored.id, "gat-1").await.unwrap(),
                Some(vec![0.25, -1.0, 3.5])
            );
            assert_eq!(store.get_job(&job.id).await.unwrap(), Some(job.clone()));
            store.close().await;
        }
        let applied = db.raw().await.int("SELECT COUNT(*) FROM _sqlx_migrations").await;
        let dir = if db.is_postgres() { "postgres" } else { "sqlite" };
        let migrations = std::fs::read_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("migrations").join(dir))
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .is_ok_and(|e| e.path().extension().is_some_and(|x| x == "sql"))
            })
            .count();
        assert_eq!(applied, migrations as i64, "each migration applied once");
    }
}

/// A database written before migration 0003 (matches indexed by their graph's hash) gets
/// each kept graph's `used_at` from its newest match, and loses the two match indexes.
#[tokio::test]
async fn migration_0003_dates_kept_graphs_by_their_newest_match() {
    let tmp = TempDir::new().unwrap();
    let old = tmp.path().join("migrations");
    std::fs::create_dir(&old).unwrap();
    for name in ["0001_initial.sql", "0002_lazy_explanations.sql"] {
        let from = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("migrations/sqlite")
            .join(name);
        std::fs::copy(from, old.join(name)).unwrap();
    }
    let url = format!(
        "sqlite://{}?mode=rwc",
        tmp.path().join("t2g.sqlite").display()
    );
    let mut conn = SqliteConnection::connect(&url).await.unwrap();
    sqlx::migrate::Migrator::new(old.as_path())
        .await
        .unwrap()
        .run(&mut conn)
        .await
        .unwrap();
    sqlx::raw_sql(
        "INSERT INTO queries VALUES ('q1', 100, '{}', '{}'), ('q2', 300, '{}', '{}');
         INSERT INTO match_graphs VALUES ('used', '{}', 50), ('unused', '{}', 70);
         INSERT INTO matches (id, query_id, place_id, rank, explanation_json, created_at, graph_hash)
         VALUES ('m1', 'q1', 1, 1, '{}', 100, 'used'), ('m2', 'q2', 1, 1, '{}', 300, 'used');",
    )
    .execute(&mut conn)
    .await
    .unwrap();
    conn.close().await.unwrap();

    open(tmp.path()).await.close().await;
    let mut conn = raw(tmp.path()).await;
    let used: Vec<(String, i64)> =
        sqlx::query_as("SELECT content_hash, used_at FROM match_graphs ORDER BY content_hash")
            .fetch_all(&mut conn)
            .await
            .unwrap();
    assert_eq!(used, vec![("unused".into(), 70), ("used".into(), 300)]);
    let indexes: Vec<(String,)> =
        sqlx::query_as("SELECT name FROM sqlite_master WHERE type = 'index' AND tbl_name = 'matches' ORDER BY name")
            .fetch_all(&mut conn)
            .await
            .unwrap();
    let names: Vec<&str> = indexes.iter().map(|(n,)| n.as_str()).collect();
    assert!(names.contains(&"matches_query_id"), "{names:?}");
    assert!(!names.contains(&"matches_graph_hash"), "{names:?}");
    assert!(!names.contains(&"matches_created_at"), "{names:?}");
}

on_both_backends! {
    #[tokio::test]
    async fn upsert_inserts_then_is_unchanged_then_updates(db: TestDb) {
        let store = db.open().await;
        let p = place("drive-1", "p1", 47.37, 8.54);

        let (first, outcome) = store.upsert_place(&p).await.unwrap();
        assert_eq!(outcome, UpsertOutcome::Inserted);
        assert_eq!(
            (first.traversal.as_str(), first.key.as_str()),
            ("drive-1", "p1")
        );
        assert_eq!((first.lat, first.lon), (47.37, 8.54));
        assert_eq!(first.graph, p.graph);
        assert_eq!(first.stats, p.stats);
        assert_eq!(first.frames.len(), 2);
        assert_eq!(first.frames[1].idx, 1);
        assert_eq!(first.frames[1].description.as_deref(), Some("a park"));
        assert_eq!(first.frames[1].parser, "t2g-parse/1");
        assert_eq!(first.created_at, first.updated_at);

        let (again, outcome) = store.upsert_place(&p).await.unwrap();
        assert_eq!(outcome, UpsertOutcome::Unchanged);
        assert_eq!(again, first);
        assert_eq!(store.count_places().await.unwrap(), 1);

        // Same content written with its keys in another order is still unchanged.
        let mut reordered = p.clone();
        reordered.stats = serde_json::from_str(r#"{"edges": 2, "nodes": 3}"#).unwrap();
        let (_, outcome) = store.upsert_place(&reordered).await.unwrap();
        assert_eq!(outcome, UpsertOutcome::Unchanged);

        store
            .put_embedding(first.id, "other-model", &[1.0])
            .await
            .unwrap();
        let mut changed = p.clone();
        changed.graph = graph(5, "tower");
        changed.lat = 47.38;
        changed.frames = vec![NewFrame {
            kind: FrameKind::Image,
            image_sha256: Some("ab".repeat(32)),
            description: Some("a tower".into()),
            graph: graph(2, "tower"),
            captioner: Some("qwen2-vl".into()),
            parser: "t2g-parse/1".into(),
        }];
        changed.embedding = Some(("gat-1".into(), vec![9.0, 8.0]));
        let (updated, outcome) = store.upsert_place(&changed).await.unwrap();
        assert_eq!(outcome, UpsertOutcome::Updated);
        assert_eq!(updated.id, first.id);
        assert_eq!(updated.created_at, first.created_at);
        assert!(updated.updated_at >= first.updated_at);
        assert_eq!(updated.lat, 47.38);
        assert_eq!(updated.graph, changed.graph);
        assert_eq!(updated.frames.len(), 1);
        assert_eq!(updated.frames[0].kind, FrameKind::Image);
        assert_eq!(updated.frames[0].captioner.as_deref(), Some("qwen2-vl"));
        assert_eq!(updated.frames[0].graph, graph(2, "tower"));
        assert_eq!(store.count_places().await.unwrap(), 1);
        assert_eq!(
            store.get_embedding(first.id, "gat-1").await.unwrap(),
            Some(vec![9.0, 8.0])
        );
        // The other model's vector described the old graph.
        assert_eq!(
            store.get_embedding(first.id, "other-model").await.unwrap(),
            None
        );
        let summary = store.list_places(&all(10)).await.unwrap().places;
        assert_eq!((summary[0].nodes, summary[0].edges), (5, 4));

        let by_key = store.get_place_by_key("drive-1", "p1").await.unwrap();
        assert_eq!(by_key, Some(updated));
        assert_eq!(store.get_place_by_key("drive-2", "p1").await.unwrap(), None);
    }
}

on_both_backends! {
    #[tokio::test]
    async fn unchanged_upsert_still_stores_a_given_embedding(db: TestDb) {
        let store = db.open().await;
        let mut p = place("t", "k", 1.0, 2.0);
        let (stored, _) = store.upsert_place(&p).await.unwrap();
        p.embedding = Some(("gat-2".into(), vec![4.0]));
        let (_, outcome) = store.upsert_place(&p).await.unwrap();
        assert_eq!(outcome, UpsertOutcome::Unchanged);
        assert_eq!(
            store.get_embedding(stored.id, "gat-2").await.unwrap(),
            Some(vec![4.0])
        );
        assert_eq!(
            store.get_embedding(stored.id, "gat-1").await.unwrap(),
            Some(vec![0.25, -1.0, 3.5])
        );
    }
}

on_both_backends! {
    #[tokio::test]
    async fn invalid_places_are_refused(db: TestDb) {
        let store = db.open().await;
        for bad in [
            place("t", "k", 91.0, 0.0),
            place("t", "k", f64::NAN, 0.0),
            place("", "k", 0.0, 0.0),
            place("t", "", 0.0, 0.0),
        ] {
            let err = store.upsert_place(&bad).await.unwrap_err();
            assert!(matches!(err, StoreError::Invalid(_)), "{err}");
        }
        assert_eq!(store.count_places().await.unwrap(), 0);
        // The failed transactions left the writer usable.
        store
            .upsert_place(&place("t", "k", 0.0, 0.0))
            .await
            .unwrap();
    }
}

on_both_backends! {
    #[tokio::test]
    async fn delete_cascades_to_frames_and_embeddings(db: TestDb) {
        let store = db.open().await;
        let (a, _) = store
            .upsert_place(&place("t", "a", 1.0, 1.0))
            .await
            .unwrap();
        let (b, _) = store
            .upsert_place(&place("t", "b", 1.0, 1.0))
            .await
            .unwrap();
        assert!(store.delete_place(a.id).await.unwrap());
        assert!(!store.delete_place(a.id).await.unwrap());
        assert_eq!(store.get_place(a.id).await.unwrap(), None);
        assert_eq!(store.get_embedding(a.id, "gat-1").await.unwrap(), None);
        let mut conn = db.raw().await;
        for table in ["frames", "embeddings"] {
            let n = conn
                .int(&format!("SELECT COUNT(*) FROM {table} WHERE place_id = {}", a.id))
                .await;
            assert_eq!(n, 0, "{table}");
        }
        assert_eq!(
            store.get_place(b.id).await.unwrap().unwrap().frames.len(),
            2
        );
        assert_eq!(store.count_places().await.unwrap(), 1);
        let err = store
            .put_embedding(a.id, "gat-1", &[1.0])
            .await
            .unwrap_err();
        assert!(matches!(err, StoreError::NotFound { .. }), "{err}");
    }
}

on_both_backends! {
    #[tokio::test]
    async fn list_filters_by_traversal_and_pages_without_gaps(db: TestDb) {
        let store = db.open().await;
        for i in 0..23 {
            let traversal = if i % 3 == 0 { "a" } else { "b" };
            store
                .upsert_place(&place(
                    traversal,
                    &format!("p{i}"),
                    0.0,
                    f64::from(i) * 0.001,
                ))
                .await
                .unwrap();
        }
        let unpaged = store.list_places(&all(1000)).await.unwrap();
        assert_eq!(unpaged.places.len(), 23);
        assert_eq!(unpaged.next_cursor, None);
        let ids: Vec<i64> = unpaged.places.iter().map(|p| p.id).collect();
        let mut sorted = ids.clone();
        sorted.sort_unstable();
        assert_eq!(ids, sorted);
        assert_eq!((unpaged.places[0].nodes, unpaged.places[0].edges), (3, 2));

        for traversal in [None, Some("a"), Some("b")] {
            let want: Vec<i64> = unpaged
                .places
                .iter()
                .filter(|p| traversal.is_none_or(|t| p.traversal == t))
                .map(|p| p.id)
                .collect();
            for limit in [1, 4, 7, 8] {
                let mut filter = all(limit);
                filter.traversal = traversal.map(str::to_string);
                let mut got = Vec::new();
                let mut pages = 0;
                loop {
                    let page = store.list_places(&filter).await.unwrap();
                    assert!(page.places.len() <= limit as usize);
                    got.extend(page.places.iter().map(|p| p.id));
                    pages += 1;
                    match page.next_cursor {
                        Some(c) => filter.cursor = Some(c),
                        None => break,
                    }
                }
                assert_eq!(got, want, "traversal {traversal:?} limit {limit}");
                assert_eq!(pages, want.len().div_ceil(limit as usize).max(1));
            }
        }
        let err = store.list_places(&all(0)).await.unwrap_err();
        assert!(matches!(err, StoreError::Invalid(_)));
    }
}

on_both_backends! {
    #[tokio::test]
    async fn list_near_uses_the_exact_inclusive_haversine_radius(db: TestDb) {
        let store = db.open().await;
        let centre = Location {
            lat: 47.3769,
            lon: 8.5417,
        };
        // A grid of places around the centre, ~0..2 km away, plus some far away.
        let mut points = Vec::new();
        for i in -6..=6 {
            for j in -6..=6 {
                points.push(Location {
                    lat: centre.lat + f64::from(i) * 0.003,
                    lon: centre.lon + f64::from(j) * 0.004,
                });
            }
        }
        points.push(Location {
            lat: -33.86,
            lon: 151.2,
        });
        for (i, p) in points.iter().enumerate() {
            let traversal = if i % 2 == 0 { "even" } else { "odd" };
            store
                .upsert_place(&place(traversal, &format!("g{i}"), p.lat, p.lon))
                .await
                .unwrap();
        }
        // The radius is exactly the distance of one grid point: it must be included.
        let edge = points[3 * 13 + 10];
        let radius = haversine_m(centre, edge);
        let expected: Vec<String> = points
            .iter()
            .enumerate()
            .filter(|(_, p)| haversine_m(centre, **p) <= radius)
            .map(|(i, _)| format!("g{i}"))
            .collect();
        assert!(expected.contains(&"g49".to_string()));
        assert!(expected.len() > 10 && expected.len() < points.len() - 10);

        for limit in [3, 1000] {
            let mut filter = all(limit);
            filter.near = Some((centre.lat, centre.lon));
            filter.radius_m = Some(radius);
            let mut got = Vec::new();
            loop {
                let page = store.list_places(&filter).await.unwrap();
                got.extend(page.places.into_iter().map(|p| p.key));
                match page.next_cursor {
                    Some(c) => filter.cursor = Some(c),
                    None => break,
                }
            }
            assert_eq!(got, expected, "limit {limit}");
        }

        let mut filter = all(1000);
        filter.near = Some((centre.lat, centre.lon));
        filter.radius_m = Some(radius);
        filter.traversal = Some("odd".into());
        let odd = store.list_places(&filter).await.unwrap().places;
        assert!(odd.iter().all(|p| p.traversal == "odd"));
        assert_eq!(
            odd.len(),
            expected
                .iter()
                .filter(|k| k[1..].parse::<usize>().unwrap() % 2 == 1)
                .count()
        );

        filter.traversal = None;
        filter.radius_m = Some(0.0);
        let exact = store.list_places(&filter).await.unwrap().places;
        assert_eq!(exact.len(), 1);
        assert_eq!((exact[0].lat, exact[0].lon), (centre.lat, centre.lon));

        filter.radius_m = None;
        assert!(matches!(
            store.list_places(&filter).await,
            Err(StoreError::Invalid(_))
        ));
    }
}

on_both_backends! {
    #[tokio::test]
    async fn phrase_cache_round_trips_bit_exact_in_large_batches(db: TestDb) {
        let store = db.open().await;
        let entries: Vec<(String, Vec<f32>)> = (0..1500)
            .map(|i| {
                let x = i as f32;
                (
                    format!("phrase {i}"),
                    vec![x, -x / 3.0, f32::MIN_POSITIVE, 1e-40, f32::NAN, -0.0],
                )
            })
            .collect();
        store.put_phrase_vectors("minilm", &entries).await.unwrap();
        // INSERT OR IGNORE: a second put of the same phrase keeps the first vector.
        store
            .put_phrase_vectors("minilm", &[("phrase 0".into(), vec![42.0])])
            .await
            .unwrap();

        let mut query: Vec<String> = entries.iter().map(|(p, _)| p.clone()).collect();
        query.push("never seen".into());
        query.push("phrase 7".into()); // duplicate
        let found = store.phrase_vectors("minilm", &query).await.unwrap();
        assert_eq!(found.len(), 1500);
        assert!(!found.contains_key("never seen"));
        for (phrase, v) in &entries {
            let bits = |xs: &[f32]| xs.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&found[phrase]), bits(v), "{phrase}");
        }
        assert!(
            store
                .phrase_vectors("other-encoder", &query)
                .await
                .unwrap()
                .is_empty()
        );
        assert!(
            store
                .phrase_vectors("minilm", &[])
                .await
                .unwrap()
                .is_empty()
        );
        store.put_phrase_vectors("minilm", &[]).await.unwrap();
    }
}

on_both_backends! {
    #[tokio::test]
    async fn caption_cache_round_trips(db: TestDb) {
        let store = db.open().await;
        let key = CaptionKey {
            image_sha256: "ab".repeat(32),
            model: "qwen2-vl".into(),
            prompt_hash: "p1".into(),
        };
        assert_eq!(store.get_caption(&key).await.unwrap(), None);
        store.put_caption(&key, "a red church").await.unwrap();
        assert_eq!(
            store.get_caption(&key).await.unwrap().as_deref(),
            Some("a red church")
        );
        let other_prompt = CaptionKey {
            prompt_hash: "p2".into(),
            ..key.clone()
        };
        assert_eq!(store.get_caption(&other_prompt).await.unwrap(), None);
        store.put_caption(&key, "a white church").await.unwrap();
        assert_eq!(
            store.get_caption(&key).await.unwrap().as_deref(),
            Some("a white church")
        );
    }
}

fn new_job(path: &str) -> NewJob {
    NewJob {
        id: None,
        traversal: Some("drive-7".into()),
        source_path: path.into(),
        total: None,
        lease: Some(worker()),
    }
}

/// The lease the jobs of `new_job` are created with.
fn worker() -> Lease {
    lease("test#1", 60_000)
}

fn lease(owner: &str, ms: i64) -> Lease {
    Lease {
        owner: owner.into(),
        ms,
    }
}

on_both_backends! {
    #[tokio::test]
    async fn job_lifecycle(db: TestDb) {
        let store = db.open().await;
        let job = store.create_job(&new_job("up/1.jsonl")).await.unwrap();
        assert_eq!(job.status, JobStatus::Queued);
        assert_eq!(uuid::Uuid::parse_str(&job.id).unwrap().get_version_num(), 4);
        assert_eq!(job.traversal.as_deref(), Some("drive-7"));
        assert_eq!(job.source_path, "up/1.jsonl");
        assert_eq!(
            (job.total, job.done, job.failed, job.next_line),
            (None, 0, 0, 0)
        );
        assert_eq!(
            (job.started_at, job.finished_at, job.error.as_deref()),
            (None, None, None)
        );
        assert_eq!(store.get_job(&job.id).await.unwrap(), Some(job.clone()));
        assert_eq!(store.get_job("nope").await.unwrap(), None);

        store.set_job_total(&job.id, 10).await.unwrap();
        let running = store
            .set_job_status(&job.id, JobStatus::Running, None)
            .await
            .unwrap();
        assert_eq!(running.status, JobStatus::Running);
        assert_eq!(running.total, Some(10));
        let started = running.started_at.unwrap();
        assert!(started >= job.created_at);
        assert_eq!(running.finished_at, None);
        // Resuming keeps the first start time.
        let again = store
            .set_job_status(&job.id, JobStatus::Running, None)
            .await
            .unwrap();
        assert_eq!(again.started_at, Some(started));

        let failed = store
            .set_job_status(&job.id, JobStatus::Failed, Some("source file vanished"))
            .await
            .unwrap();
        assert_eq!(failed.status, JobStatus::Failed);
        assert_eq!(failed.error.as_deref(), Some("source file vanished"));
        assert!(failed.finished_at.unwrap() >= started);
        // Terminal is final.
        let after = store
            .set_job_status(&job.id, JobStatus::Succeeded, None)
            .await
            .unwrap();
        assert_eq!(after, failed);

        assert!(matches!(
            store.set_job_status("nope", JobStatus::Running, None).await,
            Err(StoreError::NotFound { .. })
        ));
        assert!(matches!(
            store.set_job_total("nope", 1).await,
            Err(StoreError::NotFound { .. })
        ));
        assert_eq!(
            "cancelled".parse::<JobStatus>().unwrap(),
            JobStatus::Cancelled
        );
        assert_eq!(JobStatus::Succeeded.to_string(), "succeeded");
        assert_eq!(
            serde_json::to_string(&JobStatus::Queued).unwrap(),
            "\"queued\""
        );
        assert!("done".parse::<JobStatus>().is_err());
    }
}

on_both_backends! {
    #[tokio::test]
    async fn cancel_changes_only_unfinished_jobs(db: TestDb) {
        let store = db.open().await;
        let queued = store.create_job(&new_job("a")).await.unwrap();
        let running = store.create_job(&new_job("b")).await.unwrap();
        store
            .set_job_status(&running.id, JobStatus::Running, None)
            .await
            .unwrap();
        let done = store.create_job(&new_job("c")).await.unwrap();
        let done = store
            .set_job_status(&done.id, JobStatus::Succeeded, None)
            .await
            .unwrap();

        for id in [&queued.id, &running.id] {
            let job = store.cancel_job(id).await.unwrap().unwrap();
            assert_eq!(job.status, JobStatus::Cancelled);
            assert!(job.finished_at.is_some());
        }
        assert_eq!(
            store.cancel_job(&done.id).await.unwrap(),
            Some(done.clone())
        );
        assert_eq!(store.cancel_job("missing").await.unwrap(), None);
        assert!(store.unfinished_jobs().await.unwrap().is_empty());
    }
}

on_both_backends! {
    #[tokio::test]
    async fn unfinished_jobs_are_queued_and_running_oldest_first(db: TestDb) {
        let store = db.open().await;
        let mut ids = Vec::new();
        for i in 0..5 {
            ids.push(
                store
                    .create_job(&new_job(&format!("j{i}")))
                    .await
                    .unwrap()
                    .id,
            );
        }
        store
            .set_job_status(&ids[1], JobStatus::Running, None)
            .await
            .unwrap();
        store
            .set_job_status(&ids[2], JobStatus::Succeeded, None)
            .await
            .unwrap();
        store.cancel_job(&ids[3]).await.unwrap();
        let unfinished: Vec<String> = store
            .unfinished_jobs()
            .await
            .unwrap()
            .into_iter()
            .map(|j| j.id)
            .collect();
        assert_eq!(
            unfinished,
            vec![ids[0].clone(), ids[1].clone(), ids[4].clone()]
        );
    }
}

on_both_backends! {
    #[tokio::test]
    async fn job_batches_count_once_and_resume_exactly_once(db: TestDb) {
        let store = db.open().await;
        let job = store.create_job(&new_job("lines.jsonl")).await.unwrap();
        let line = |n: usize| (n, place("drive-7", &format!("k{n}"), 0.0, n as f64 * 0.01));

        // Lines 1..=4: 1, 2 and 4 import, 3 fails.
        let batch1 = vec![line(1), line(2), line(4)];
        let errors1 = vec![(3, "invalid JSON".to_string())];
        let out = store
            .upsert_places_for_job(&job.id, &worker(), &batch1, &errors1, 4)
            .await
            .unwrap();
        assert_eq!(out.len(), 3);
        assert!(out.iter().all(|(_, o)| *o == UpsertOutcome::Inserted));
        let j = store.get_job(&job.id).await.unwrap().unwrap();
        assert_eq!((j.done, j.failed, j.next_line), (3, 1, 4));

        // The process died after committing batch 1 but before learning it had: the resumed
        // worker replays the same lines. Nothing is duplicated or double-counted.
        let replay = store
            .upsert_places_for_job(&job.id, &worker(), &batch1, &errors1, 4)
            .await
            .unwrap();
        assert!(replay.iter().all(|(_, o)| *o == UpsertOutcome::Unchanged));
        assert_eq!(
            replay.iter().map(|(id, _)| *id).collect::<Vec<_>>(),
            out.iter().map(|(id, _)| *id).collect::<Vec<_>>()
        );
        let j = store.get_job(&job.id).await.unwrap().unwrap();
        assert_eq!((j.done, j.failed, j.next_line), (3, 1, 4));
        assert_eq!(store.count_places().await.unwrap(), 3);

        // Lines 5..=7 after a restart (reopen the file).
        store.close().await;
        let store = db.open().await;
        let resumed = store.unfinished_jobs().await.unwrap();
        assert_eq!(resumed.len(), 1);
        assert_eq!(resumed[0].next_line, 4);
        let batch2 = vec![line(5), line(7)];
        let errors2 = vec![(6, "no frames".to_string())];
        store
            .upsert_places_for_job(&job.id, &worker(), &batch2, &errors2, 7)
            .await
            .unwrap();
        let j = store.get_job(&job.id).await.unwrap().unwrap();
        assert_eq!((j.done, j.failed, j.next_line), (5, 2, 7));
        assert_eq!(store.count_places().await.unwrap(), 5);

        let errors = store.job_errors(&job.id, 10, 0).await.unwrap();
        assert_eq!(
            errors
                .iter()
                .map(|e| (e.line, e.message.as_str()))
                .collect::<Vec<_>>(),
            vec![(3, "invalid JSON"), (6, "no frames")]
        );
        let page = store.job_errors(&job.id, 1, 1).await.unwrap();
        assert_eq!(page.len(), 1);
        assert_eq!(page[0].line, 6);

        // next_line never moves backwards.
        store
            .upsert_places_for_job(&job.id, &worker(), &[], &[], 2)
            .await
            .unwrap();
        assert_eq!(store.get_job(&job.id).await.unwrap().unwrap().next_line, 7);

        let err = store
            .upsert_places_for_job("missing", &worker(), &batch2, &[], 9)
            .await
            .unwrap_err();
        assert!(matches!(err, StoreError::NotFound { .. }), "{err}");
    }
}

on_both_backends! {
    #[tokio::test]
    async fn a_job_is_worked_on_by_its_lease_holder_only(db: TestDb) {
        let store = db.open().await;
        let mut unclaimed = new_job("db");
        unclaimed.lease = None;
        let job = store.create_job(&unclaimed).await.unwrap();
        let (a, b) = (lease("a#1", 60_000), lease("b#1", 60_000));

        let claimed = store.claim_job(&a).await.unwrap().expect("a free job is claimed");
        assert_eq!(claimed.id, job.id);
        assert_eq!(claimed.lease_owner.as_deref(), Some("a#1"));
        assert!(claimed.lease_until.unwrap() > now_ms() + 50_000);
        assert_eq!(store.claim_job(&b).await.unwrap(), None, "a live lease is not taken");
        assert!(store.renew_lease(&job.id, &a).await.unwrap());
        assert!(!store.renew_lease(&job.id, &b).await.unwrap());

        // b's batch is refused while a holds the job: nothing written.
        let line = |n: usize| (n, place("drive-7", &format!("k{n}"), 0.0, n as f64 * 0.01));
        let err = store
            .upsert_places_for_job(&job.id, &b, &[line(1)], &[], 1)
            .await
            .unwrap_err();
        assert!(matches!(&err, StoreError::LeaseLost(m) if m.contains("a#1")), "{err}");
        assert_eq!(store.count_places().await.unwrap(), 0);
        store
            .upsert_places_for_job(&job.id, &a, &[line(1)], &[], 1)
            .await
            .unwrap();

        // a stops renewing (a lease that has run out): b takes the job over where a left
        // it, and a's late batch is refused.
        let short = lease("a#1", -1);
        assert!(store.renew_lease(&job.id, &short).await.unwrap());
        let taken = store.claim_job(&b).await.unwrap().expect("an expired lease is taken");
        assert_eq!((taken.id.as_str(), taken.next_line, taken.done), (job.id.as_str(), 1, 1));
        assert_eq!(taken.lease_owner.as_deref(), Some("b#1"));
        assert!(matches!(
            store.upsert_places_for_job(&job.id, &a, &[line(2)], &[], 2).await,
            Err(StoreError::LeaseLost(_))
        ));
        assert!(!store.renew_lease(&job.id, &a).await.unwrap());
        store
            .upsert_places_for_job(&job.id, &b, &[line(2)], &[], 2)
            .await
            .unwrap();
        let j = store.get_job(&job.id).await.unwrap().unwrap();
        assert_eq!((j.done, j.next_line), (2, 2));

        // Given up (a shutdown), the lease is free at once; the owner stays on record.
        store.release_lease(&job.id, &b).await.unwrap();
        let j = store.get_job(&job.id).await.unwrap().unwrap();
        assert_eq!((j.lease_owner.as_deref(), j.lease_until), (Some("b#1"), None));
        let c = lease("c#1", 60_000);
        assert_eq!(store.claim_job(&c).await.unwrap().unwrap().id, job.id);
        assert_eq!(store.release_all_leases().await.unwrap(), 1);
        assert!(store.claim_job(&a).await.unwrap().is_some());

        // Cancelled, the job refuses its holder's batches and heartbeat, and is claimed by
        // nobody.
        store.cancel_job(&job.id).await.unwrap();
        assert!(!store.renew_lease(&job.id, &a).await.unwrap());
        assert!(matches!(
            store.upsert_places_for_job(&job.id, &a, &[line(3)], &[], 3).await,
            Err(StoreError::LeaseLost(m)) if m.contains("cancelled")
        ));
        store.release_all_leases().await.unwrap();
        assert_eq!(store.claim_job(&b).await.unwrap(), None);
        assert_eq!(store.count_places().await.unwrap(), 2);
    }
}

on_both_backends! {
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn servers_claiming_at_once_get_distinct_jobs(db: TestDb) {
        let store = db.open().await;
        let mut ids = HashSet::new();
        for i in 0..3 {
            let mut job = new_job(&format!("j{i}"));
            job.lease = None;
            ids.insert(store.create_job(&job).await.unwrap().id);
        }
        let claims: Vec<_> = (0..12)
            .map(|i| {
                let store = store.clone();
                tokio::spawn(async move { store.claim_job(&lease(&format!("s{i}#1"), 60_000)).await })
            })
            .collect();
        let mut won = Vec::new();
        for c in claims {
            if let Some(job) = c.await.unwrap().unwrap() {
                won.push(job.id);
            }
        }
        won.sort();
        let mut want: Vec<_> = ids.into_iter().collect();
        want.sort();
        assert_eq!(won, want, "each job claimed exactly once");
    }
}

on_both_backends! {
    #[tokio::test]
    async fn an_upload_is_kept_in_chunks_until_its_job_ends(db: TestDb) {
        let store = db.open().await;
        let chunk = |first_line: i64, text: &str| UploadChunk {
            first_line,
            lines: text.matches('\n').count() as i64,
            data: text.as_bytes().to_vec(),
        };
        let id = "3f0c5a3e-0000-4000-8000-000000000001";
        store.put_upload_chunk(id, 0, &chunk(0, "a\nb\n")).await.unwrap();
        store.put_upload_chunk(id, 1, &chunk(2, "c\n")).await.unwrap();
        store.put_upload_chunk(id, 2, &chunk(3, "d\ne\nf\n")).await.unwrap();
        assert!(matches!(
            store.put_upload_chunk(id, 1, &chunk(2, "c\n")).await,
            Err(StoreError::Conflict { .. })
        ));
        let at = |line| {
            let store = store.clone();
            async move { store.upload_chunk(id, line).await.unwrap().map(|c| c.first_line) }
        };
        assert_eq!(at(0).await, Some(0));
        assert_eq!(at(1).await, Some(0), "the chunk holding line 1");
        assert_eq!(at(2).await, Some(2));
        assert_eq!(at(4).await, Some(3));
        assert_eq!(at(6).await, None, "past the end");
        assert_eq!(store.upload_chunk(id, 3).await.unwrap(), Some(chunk(3, "d\ne\nf\n")));

        // No job yet: an upload still streaming in is kept, one gone quiet is swept.
        assert_eq!(store.sweep_uploads(now_ms() - 60_000).await.unwrap(), 0);
        let other = "3f0c5a3e-0000-4000-8000-000000000002";
        store.put_upload_chunk(other, 0, &chunk(0, "x\n")).await.unwrap();
        let mut job = new_job(UPLOAD_IN_DATABASE);
        job.id = Some(id.to_owned());
        let job = store.create_job(&job).await.unwrap();
        assert_eq!(job.id, id);
        assert_eq!(store.sweep_uploads(now_ms() + 1).await.unwrap(), 1, "only the orphan");
        assert_eq!(store.upload_chunk(other, 0).await.unwrap(), None);
        assert!(store.upload_chunk(id, 0).await.unwrap().is_some());

        // Running keeps it; ending the job removes it.
        store.set_job_status(id, JobStatus::Running, None).await.unwrap();
        assert!(store.upload_chunk(id, 0).await.unwrap().is_some());
        store.set_job_status(id, JobStatus::Succeeded, None).await.unwrap();
        assert_eq!(store.upload_chunk(id, 0).await.unwrap(), None);

        store.put_upload_chunk(other, 0, &chunk(0, "x\n")).await.unwrap();
        assert_eq!(store.delete_upload(other).await.unwrap(), 1);
        store.set_job_source(id, "elsewhere").await.unwrap();
        assert_eq!(store.get_job(id).await.unwrap().unwrap().source_path, "elsewhere");
        assert!(matches!(
            store.set_job_source("missing", "x").await,
            Err(StoreError::NotFound { .. })
        ));
    }
}

on_both_backends! {
    #[tokio::test]
    async fn the_change_log_numbers_writes_in_order_and_names_their_writer(db: TestDb) {
        let store = db.open().await;
        let named = store.clone().with_origin("replica-a");
        assert_eq!(store.latest_change().await.unwrap(), 0);
        let (a, _) = named.upsert_place(&place("t", "a", 1.0, 1.0)).await.unwrap();
        let (b, _) = store.upsert_place(&place("t", "b", 2.0, 2.0)).await.unwrap();
        assert!(named.delete_place(b.id).await.unwrap());
        let changes = store.changes_since(0, 10).await.unwrap();
        let seen: Vec<(i64, Option<&str>)> = changes
            .iter()
            .map(|c| (c.place_id, c.origin.as_deref()))
            .collect();
        assert_eq!(
            seen,
            vec![(a.id, Some("replica-a")), (b.id, None), (b.id, Some("replica-a"))]
        );
        assert!(changes.windows(2).all(|w| w[0].seq < w[1].seq));
        assert_eq!(store.latest_change().await.unwrap(), changes[2].seq);
        assert_eq!(store.changes_since(changes[1].seq, 10).await.unwrap(), changes[2..]);
    }
}

on_both_backends! {
    #[tokio::test]
    async fn a_failing_batch_commits_nothing(db: TestDb) {
        let store = db.open().await;
        let job = store.create_job(&new_job("x")).await.unwrap();
        let batch = vec![
            (1, place("t", "good", 0.0, 0.0)),
            (2, place("t", "bad", 95.0, 0.0)),
        ];
        let err = store
            .upsert_places_for_job(&job.id, &worker(), &batch, &[], 2)
            .await
            .unwrap_err();
        assert!(
            matches!(&err, StoreError::Invalid(m) if m.contains("line 2")),
            "{err}"
        );
        assert_eq!(store.count_places().await.unwrap(), 0);
        let j = store.get_job(&job.id).await.unwrap().unwrap();
        assert_eq!((j.done, j.failed, j.next_line), (0, 0, 0));
    }
}

on_both_backends! {
    #[tokio::test]
    async fn matches_are_stored_explained_and_pruned(db: TestDb) {
        let store = db.open().await;
        let (p, _) = store
            .upsert_place(&place("t", "k", 0.0, 0.0))
            .await
            .unwrap();
        let query = NewQuery {
            id: "q1".into(),
            request_json: json!({"text": "a church"}).into(),
            query_graph: graph(2, "church").into(),
        };
        let matches = vec![
            NewMatch {
                id: "m1".into(),
                place_id: p.id,
                rank: 1,
                explanation: json!({"score": 0.9, "matched": ["church"]}).into(),
                graph_hash: None,
            },
            NewMatch {
                id: "m2".into(),
                place_id: 999,
                rank: 2,
                explanation: json!({"score": 0.1}).into(),
                graph_hash: None,
            },
        ];
        let before = now_ms();
        store.put_query_matches(&query, &matches).await.unwrap();
        let m1 = store.get_match("m1").await.unwrap().unwrap();
        assert_eq!(
            (m1.query_id.as_str(), m1.place_id, m1.rank),
            ("q1", p.id, 1)
        );
        assert_eq!(m1.explanation, json!({"score": 0.9, "matched": ["church"]}));
        assert_eq!(m1.query_graph, graph(2, "church"));
        assert!(m1.created_at >= before);
        assert_eq!(store.get_match("nope").await.unwrap(), None);

        // A match outlives its place.
        store.delete_place(p.id).await.unwrap();
        assert_eq!(store.get_match("m1").await.unwrap().unwrap().place_id, p.id);

        // Reusing the query id conflicts and stores nothing.
        let again = vec![NewMatch {
            id: "m3".into(),
            ..matches[0].clone()
        }];
        let err = store.put_query_matches(&query, &again).await.unwrap_err();
        assert!(matches!(err, StoreError::Conflict { .. }), "{err}");
        assert_eq!(store.get_match("m3").await.unwrap(), None);

        assert_eq!(store.prune_matches(m1.created_at).await.unwrap(), 0);
        assert!(store.get_match("m1").await.unwrap().is_some());
        assert_eq!(store.prune_matches(m1.created_at + 1).await.unwrap(), 2);
        assert_eq!(store.get_match("m1").await.unwrap(), None);
        assert_eq!(store.get_match("m2").await.unwrap(), None);
        let n = db.raw().await.int("SELECT COUNT(*) FROM queries").await;
        assert_eq!(n, 0);
    }
}

on_both_backends! {
    #[tokio::test]
    /// A match refers to its place graph by content hash; each graph is kept once, outlives
    /// its place, and goes with the last match that refers to it.
    async fn match_graphs_are_kept_once_and_pruned_with_their_last_match(db: TestDb) {
        let store = db.open().await;
        let (p, _) = store
            .upsert_place(&place("t", "k", 0.0, 0.0))
            .await
            .unwrap();
        let hashes = store.place_hashes(&[p.id, 999]).await.unwrap();
        assert_eq!(hashes.len(), 1);
        let texts = store.place_graph_texts(&[p.id]).await.unwrap();
        let (hash, text) = &texts[&p.id];
        assert_eq!(hash, &hashes[&p.id]);
        assert_eq!(
            serde_json::from_str::<serde_json::Value>(text).unwrap(),
            p.graph
        );
        let kept = MatchGraph {
            content_hash: hash.clone(),
            graph_json: text.as_str().into(),
        };
        let query = |id: &str| NewQuery {
            id: id.into(),
            request_json: json!({"text": "a church"}).into(),
            query_graph: graph(2, "church").into(),
        };
        let matched = |id: &str| NewMatch {
            id: id.into(),
            place_id: p.id,
            rank: 1,
            explanation: json!({"score": 0.5}).into(),
            graph_hash: Some(hash.clone()),
        };
        let (q1, q2) = (query("q1"), query("q2"));
        let (m1, m2) = ([matched("m1")], [matched("m2")]);
        store
            .put_query_batch(&[(&q1, &m1)], std::slice::from_ref(&kept))
            .await
            .unwrap();
        // Storing the same graph again is no error and keeps one copy.
        store
            .put_query_batch(&[(&q2, &m2)], std::slice::from_ref(&kept))
            .await
            .unwrap();
        let count = || async { db.raw().await.int("SELECT COUNT(*) FROM match_graphs").await };
        assert_eq!(count().await, 1);
        store.delete_place(p.id).await.unwrap();
        let got = store.get_match("m2").await.unwrap().unwrap();
        assert_eq!(got.graph_hash.as_deref(), Some(hash.as_str()));
        assert_eq!(got.place_graph, Some(p.graph.clone()));

        // Pruning q1 keeps the graph (m2 refers to it); pruning q2 too removes it.
        let created = got.created_at;
        db.raw()
            .await
            .exec("UPDATE queries SET created_at = $1 WHERE id = 'q1'", &[created - 10])
            .await;
        assert_eq!(store.prune_matches(created - 5).await.unwrap(), 1);
        assert_eq!(count().await, 1);
        assert!(
            store
                .get_match("m2")
                .await
                .unwrap()
                .unwrap()
                .place_graph
                .is_some()
        );
        // Pruning q2 too keeps the graph for the margin of its `used_at` refresh, then it goes.
        assert_eq!(store.prune_matches(created + 1).await.unwrap(), 1);
        assert_eq!(count().await, 1);
        assert_eq!(
            store
                .prune_matches(created + MATCH_GRAPH_SLACK_MS + 1_000)
                .await
                .unwrap(),
            0
        );
        assert_eq!(count().await, 0);
    }
}

on_both_backends! {
    #[tokio::test]
    /// Passing a kept graph again moves its `used_at` (what pruning goes by) and nothing else.
    async fn storing_a_kept_graph_again_refreshes_when_it_was_used(db: TestDb) {
        let store = db.open().await;
        let kept = MatchGraph {
            content_hash: "h1".into(),
            graph_json: r#"{"nodes":[],"edges":[]}"#.into(),
        };
        store
            .put_query_batch(&[], std::slice::from_ref(&kept))
            .await
            .unwrap();
        let used = || async {
            db.raw()
                .await
                .row("SELECT created_at, used_at, graph_json FROM match_graphs")
                .await
        };
        let (created, first, _) = used().await;
        assert_eq!(first, created);
        db.raw()
            .await
            .exec(
                "UPDATE match_graphs SET used_at = used_at - 500000, created_at = created_at - 500000",
                &[],
            )
            .await;
        let changed = MatchGraph {
            graph_json: r#"{"nodes":[{"id":"x"}],"edges":[]}"#.into(),
            ..kept.clone()
        };
        store
            .put_query_batch(&[], std::slice::from_ref(&changed))
            .await
            .unwrap();
        let (created_again, refreshed, json) = used().await;
        assert_eq!(created_again, created - 500_000, "created_at is kept");
        assert!(
            refreshed >= first,
            "used_at moved to now: {refreshed} < {first}"
        );
        assert_eq!(
            json, r#"{"nodes":[],"edges":[]}"#,
            "the kept graph is not rewritten"
        );
        // Pruning right after keeps it: it was just used.
        assert_eq!(store.prune_matches(refreshed).await.unwrap(), 0);
        let n = db.raw().await.int("SELECT COUNT(*) FROM match_graphs").await;
        assert_eq!(n, 1);
    }
}

on_both_backends! {
    #[tokio::test]
    async fn corrupt_vector_blobs_are_errors_not_panics(db: TestDb) {
        let store = db.open().await;
        let (p, _) = store
            .upsert_place(&place("t", "k", 0.0, 0.0))
            .await
            .unwrap();
        store
            .put_phrase_vectors("enc", &[("church".into(), vec![1.0, 2.0])])
            .await
            .unwrap();
        let mut conn = db.raw().await;
        conn.exec_bytes("UPDATE embeddings SET vector = $1", &[1, 2, 3, 4, 5])
            .await;
        conn.exec_bytes("UPDATE phrase_cache SET vector = $1", &[1, 2, 3])
            .await;
        let err = store.get_embedding(p.id, "gat-1").await.unwrap_err();
        assert!(
            matches!(&err, StoreError::Corrupt { what } if what.contains("5 bytes")),
            "{err}"
        );
        let err = store.index_rows("gat-1").await.unwrap_err();
        assert!(matches!(err, StoreError::Corrupt { .. }), "{err}");
        let err = store
            .phrase_vectors("enc", &["church".into()])
            .await
            .unwrap_err();
        assert!(matches!(err, StoreError::Corrupt { .. }), "{err}");

        conn.exec("UPDATE places SET graph_json = '{not json'", &[]).await;
        let err = store.get_place(p.id).await.unwrap_err();
        assert!(matches!(err, StoreError::Corrupt { .. }), "{err}");
    }
}

on_both_backends! {
    #[tokio::test(flavor = "multi_thread", worker_threads = 4)]
    async fn concurrent_writers_do_not_hit_database_is_locked(db: TestDb) {
        let store = db.open().await;
        let mut tasks = Vec::new();
        for t in 0..8 {
            let store = store.clone();
            tasks.push(tokio::spawn(async move {
                for i in 0..25 {
                    let key = format!("t{t}-{i}");
                    store.upsert_place(&place("c", &key, 0.0, 0.0)).await?;
                    store
                        .put_phrase_vectors("enc", &[(key.clone(), vec![i as f32])])
                        .await?;
                    let job = store.create_job(&new_job(&key)).await?;
                    store
                        .set_job_status(&job.id, JobStatus::Running, None)
                        .await?;
                    // Reads interleave with the writes.
                    store.list_places(&all(5)).await?;
                    store.count_places().await?;
                }
                Ok::<_, StoreError>(())
            }));
        }
        for task in tasks {
            task.await.unwrap().unwrap();
        }
        assert_eq!(store.count_places().await.unwrap(), 200);
        assert_eq!(store.unfinished_jobs().await.unwrap().len(), 200);
        assert_eq!(store.integrity_check().await.unwrap(), "ok");
    }
}

on_both_backends! {
    #[tokio::test]
    async fn two_stores_on_one_file_wait_for_each_other(db: TestDb) {
        // Another process (say a CLI import) holding the file: BEGIN IMMEDIATE plus the busy
        // timeout make the writers queue rather than fail.
        let a = db.open().await;
        let b = db.open().await;
        let (ra, rb) = tokio::join!(
            async {
                for i in 0..50 {
                    a.upsert_place(&place("x", &format!("a{i}"), 0.0, 0.0))
                        .await?;
                }
                Ok::<_, StoreError>(())
            },
            async {
                for i in 0..50 {
                    b.upsert_place(&place("x", &format!("b{i}"), 0.0, 0.0))
                        .await?;
                }
                Ok::<_, StoreError>(())
            }
        );
        ra.unwrap();
        rb.unwrap();
        assert_eq!(a.count_places().await.unwrap(), 100);
    }
}

on_both_backends! {
    #[tokio::test]
    /// Rows for the start-up index rebuild; `T2G_STORE_INDEX_ROWS` overrides the count, e.g.
    /// `T2G_STORE_INDEX_ROWS=100000 cargo test --release --test store index_rows -- --nocapture`.
    async fn index_rows_returns_every_place_quickly(db: TestDb) {
        let n: usize = std::env::var("T2G_STORE_INDEX_ROWS")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(if db.is_postgres() { 5_000 } else { 20_000 });
        const DIM: usize = 1024;
        let store = db.open().await;
        let job = store.create_job(&new_job("bulk")).await.unwrap();
        let template = graph(12, "building");
        let started = Instant::now();
        let mut line = 0;
        while line < n {
            let batch: Vec<(usize, NewPlace)> = (line..(line + 1000).min(n))
                .map(|i| {
                    let mut p = place("bulk", &format!("p{i}"), 0.0, 0.0);
                    p.graph = template.clone();
                    p.frames = vec![frame("x")];
                    // Every tenth place lacks an embedding (LEFT JOIN).
                    p.embedding = (i % 10 != 0).then(|| ("gat-1".into(), vec![i as f32; DIM]));
                    (i + 1, p)
                })
                .collect();
            line += batch.len();
            store
                .upsert_places_for_job(&job.id, &worker(), &batch, &[], line)
                .await
                .unwrap();
        }
        let insert_time = started.elapsed();

        let started = Instant::now();
        let rows = store.index_rows("gat-1").await.unwrap();
        let read_time = started.elapsed();
        eprintln!(
            "index_rows: {n} places ({DIM}-d embeddings, 12-node graphs): insert {insert_time:.2?}, \
             index_rows {read_time:.2?}"
        );
        assert_eq!(rows.len(), n);
        let ids: HashSet<i64> = rows.iter().map(|r| r.id).collect();
        assert_eq!(ids.len(), n);
        assert!(rows.windows(2).all(|w| w[0].id < w[1].id));
        for (i, row) in rows.iter().enumerate().step_by(997) {
            assert_eq!(row.key, format!("p{i}"));
            assert_eq!(row.graph, template);
            match &row.embedding {
                None => assert_eq!(i % 10, 0),
                Some(v) => {
                    assert_eq!(v.len(), DIM);
                    assert_eq!(v[0], i as f32);
                }
            }
        }
        assert!(
            store
                .index_rows("no-such-model")
                .await
                .unwrap()
                .iter()
                .all(|r| r.embedding.is_none())
        );

        let started = Instant::now();
        let typed = store.index_rows_as::<SceneGraph>("gat-1").await.unwrap();
        eprintln!(
            "index_rows_as::<SceneGraph>: {n} places in {:.2?}",
            started.elapsed()
        );
        assert_eq!(typed.len(), n);
        assert_eq!(typed[1].graph.nodes.len(), 12);
        assert_eq!(typed[1].graph.edges[0].relation, "next to");
        assert_eq!(typed[1].embedding, rows[1].embedding);
    }
}
