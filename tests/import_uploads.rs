//! Import uploads go at the client's pace: a slow upload outlives the request timeout, a
//! stalled one is refused after the idle timeout, and no upload that did not become a job
//! leaves its chunks in the database. A job an older version spooled to a file is moved into
//! the database at start-up and finishes.

mod support;

use std::path::Path;
use std::time::{Duration, Instant};

use serde_json::Value;
use sqlx::Connection as _;
use support::app::{TestApp, fixture};
use t2g::store::{DB_FILE_NAME, NewJob, Store, StoreConfig};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// Upload chunks stored in the data directory's database, read on a connection of its own.
async fn chunks(data_dir: &Path) -> i64 {
    let url = format!("sqlite://{}?mode=ro", data_dir.join(DB_FILE_NAME).display());
    let mut db = sqlx::SqliteConnection::connect(&url).await.expect("open");
    let (n,): (i64,) = sqlx::query_as("SELECT COUNT(*) FROM import_chunks")
        .fetch_one(&mut db)
        .await
        .expect("count");
    n
}

/// More than one stored chunk's worth (1 MiB) of whole lines.
fn over_a_chunk() -> String {
    let line = format!("{}\n", first_line());
    line.repeat((1 << 20) / line.len() + 10)
}

/// A chunked `POST /imports` on a raw connection, so that the test decides when bytes go.
async fn open_upload(app: &TestApp) -> tokio::net::TcpStream {
    let mut socket = tokio::net::TcpStream::connect(app.addr)
        .await
        .expect("connect");
    socket
        .write_all(
            b"POST /imports HTTP/1.1\r\nHost: t2g\r\nContent-Type: application/x-ndjson\r\n\
              Transfer-Encoding: chunked\r\n\r\n",
        )
        .await
        .expect("head");
    socket
}

async fn send_chunk(socket: &mut tokio::net::TcpStream, data: &str) {
    let chunk = format!("{:x}\r\n{data}\r\n", data.len());
    socket.write_all(chunk.as_bytes()).await.expect("chunk");
}

/// The first place of the small fixture traversal.
fn first_line() -> String {
    fixture("traversal-small.jsonl")
        .lines()
        .next()
        .expect("a line")
        .to_owned()
}

async fn wait_chunks(what: &str, data_dir: &Path, done: impl Fn(i64) -> bool) {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let n = chunks(data_dir).await;
        if done(n) {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "timed out waiting: {what} ({n} chunks)"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slow_upload_outlives_the_request_timeout() {
    let dir = tempfile::tempdir().expect("tmp");
    let app = TestApp::spawn(dir.path(), |c| {
        c.server.request_timeout_ms = 1_000;
        c.limits.import_idle_timeout_ms = 10_000;
    })
    .await;
    let lines: Vec<String> = fixture("traversal-small.jsonl")
        .lines()
        .map(|l| format!("{l}\n"))
        .collect();
    let count = lines.len();
    // One line every 250 ms: about 2.5 s, well past the 1 s request timeout.
    let body = futures_util::stream::unfold(lines.into_iter(), |mut rest| async move {
        let line = rest.next()?;
        tokio::time::sleep(Duration::from_millis(250)).await;
        Some((Ok::<_, std::io::Error>(line), rest))
    });
    let started = Instant::now();
    let r = app
        .client
        .post(app.url("/imports"))
        .header("content-type", "application/x-ndjson")
        .body(reqwest::Body::wrap_stream(body))
        .send()
        .await
        .expect("upload");
    assert!(
        started.elapsed() > Duration::from_millis(2_000),
        "the upload was slow"
    );
    assert_eq!(r.status(), 202);
    let accepted: Value = r.json().await.expect("json");
    assert_eq!(accepted["total"], count);
    let job = app
        .wait_job(accepted["job_id"].as_str().expect("job id"))
        .await;
    assert_eq!(job["status"], "succeeded", "{job}");
    assert_eq!(job["done"], count);
    // Other requests keep their timeout.
    assert_eq!(app.service.config.server.request_timeout_ms, 1_000);
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_upload_is_refused_with_408_and_leaves_nothing() {
    let dir = tempfile::tempdir().expect("tmp");
    let app = TestApp::spawn(dir.path(), |c| {
        c.limits.import_idle_timeout_ms = 300;
    })
    .await;
    let mut socket = open_upload(&app).await;
    send_chunk(&mut socket, &over_a_chunk()).await;
    // Then nothing: the server answers once the idle timeout passes.
    let mut answer = Vec::new();
    tokio::time::timeout(Duration::from_secs(20), socket.read_to_end(&mut answer))
        .await
        .expect("the server answered")
        .expect("read");
    let answer = String::from_utf8_lossy(&answer);
    assert!(answer.starts_with("HTTP/1.1 408"), "{answer}");
    assert!(answer.contains("/problems/upload-idle"), "{answer}");
    assert!(answer.contains("limits.import_idle_timeout_ms"), "{answer}");
    wait_chunks("the stored chunks are removed", dir.path(), |n| n == 0).await;
    let (_, ready) = app.get_json("/readyz").await;
    assert_eq!(ready["places"], 0, "nothing of it was imported: {ready}");
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cut_off_upload_leaves_nothing() {
    let dir = tempfile::tempdir().expect("tmp");
    let app = TestApp::spawn(dir.path(), |_| {}).await;
    let mut socket = open_upload(&app).await;
    send_chunk(&mut socket, &over_a_chunk()).await;
    wait_chunks("a chunk is stored", dir.path(), |n| n > 0).await;
    drop(socket);
    wait_chunks("the cut-off upload's chunks are removed", dir.path(), |n| {
        n == 0
    })
    .await;
    let (status, _) = app.get_json("/healthz").await;
    assert_eq!(status, 200);
    app.stop().await;
}

/// Jobs of versions that spooled uploads to `data_dir/imports`: at start-up the file of an
/// unfinished job moves into the database and the job finishes; the rest of the directory
/// (uploads a crash cut off) is removed.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_spooled_by_an_older_version_is_moved_in_and_finishes() {
    let dir = tempfile::tempdir().expect("tmp");
    let spool = dir.path().join("imports");
    std::fs::create_dir_all(&spool).expect("spool dir");
    for name in ["0123.jsonl.part", "4567.jsonl.part"] {
        std::fs::write(spool.join(name), "{\"place\": \"half").expect("write");
    }
    let file = spool.join("89ab.jsonl");
    let traversal = fixture("traversal-small.jsonl");
    std::fs::write(&file, &traversal).expect("write");
    let store = Store::open(dir.path(), &StoreConfig::default())
        .await
        .expect("store");
    let job = store
        .create_job(&NewJob {
            id: None,
            traversal: None,
            source_path: file.display().to_string(),
            total: Some(traversal.lines().count() as i64),
            lease: None,
        })
        .await
        .expect("job");
    store.close().await;

    let app = TestApp::spawn(dir.path(), |_| {}).await;
    let done = app.wait_job(&job.id).await;
    assert_eq!(done["status"], "succeeded", "{done}");
    assert_eq!(done["done"], 10, "{done}");
    assert!(!spool.exists(), "the spool directory is gone");
    assert_eq!(
        chunks(dir.path()).await,
        0,
        "a finished job keeps no upload"
    );
    app.stop().await;
}
