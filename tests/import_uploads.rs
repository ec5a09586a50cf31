//! Import uploads go at the client's pace: a slow upload outlives the request timeout, a
//! stalled one is refused after the idle timeout, and no upload that did not become a job
//! leaves a spool file behind, whether cut off now or by a crash before start-up.

mod support;

use std::path::Path;
use std::time::{Duration, Instant};

use serde_json::Value;
use support::app::{TestApp, fixture};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

fn spooled(data_dir: &Path) -> Vec<String> {
    match std::fs::read_dir(data_dir.join("imports")) {
        Ok(entries) => entries
            .filter_map(Result::ok)
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect(),
        Err(_) => Vec::new(),
    }
}

fn parts(data_dir: &Path) -> Vec<String> {
    spooled(data_dir)
        .into_iter()
        .filter(|n| n.ends_with(".part"))
        .collect()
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

async fn wait_for(what: &str, mut done: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(20);
    while !done() {
        assert!(Instant::now() < deadline, "timed out waiting: {what}");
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
async fn a_stalled_upload_is_refused_with_408_and_leaves_no_file() {
    let dir = tempfile::tempdir().expect("tmp");
    let app = TestApp::spawn(dir.path(), |c| {
        c.limits.import_idle_timeout_ms = 300;
    })
    .await;
    let first = first_line();
    let mut socket = open_upload(&app).await;
    send_chunk(&mut socket, &format!("{first}\n")).await;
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
    wait_for("the spool file is removed", || {
        spooled(dir.path()).is_empty()
    })
    .await;
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cut_off_upload_leaves_no_file() {
    let dir = tempfile::tempdir().expect("tmp");
    let app = TestApp::spawn(dir.path(), |_| {}).await;
    let first = first_line();
    let mut socket = open_upload(&app).await;
    send_chunk(&mut socket, &format!("{first}\n")).await;
    let data_dir = dir.path().to_path_buf();
    wait_for("the upload is spooled", || !parts(&data_dir).is_empty()).await;
    drop(socket);
    wait_for("the cut-off upload's file is removed", || {
        spooled(&data_dir).is_empty()
    })
    .await;
    let (status, _) = app.get_json("/healthz").await;
    assert_eq!(status, 200);
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn start_up_sweeps_uploads_a_crash_cut_off() {
    let dir = tempfile::tempdir().expect("tmp");
    let spool = dir.path().join("imports");
    std::fs::create_dir_all(&spool).expect("spool dir");
    for name in ["0123.jsonl.part", "4567.jsonl.part"] {
        std::fs::write(spool.join(name), "{\"place\": \"half").expect("write");
    }
    let app = TestApp::spawn(dir.path(), |_| {}).await;
    assert_eq!(parts(dir.path()), Vec::<String>::new());
    app.stop().await;
}
