//! A real `t2g` service on 127.0.0.1:0 over a temporary SQLite directory, for integration
//! tests (in-process: the same router and service `t2g serve` runs).
#![allow(dead_code)]

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde_json::Value;
use t2g::config::Config;
use t2g::service::Service;

pub struct TestApp {
    pub addr: SocketAddr,
    pub base: String,
    pub client: reqwest::Client,
    pub data_dir: PathBuf,
    pub service: Arc<Service>,
    shutdown: Option<tokio::sync::oneshot::Sender<()>>,
    handle: Option<tokio::task::JoinHandle<()>>,
}

pub fn project_path(relative: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(relative)
}

/// The shipped configuration with the project's models and the given data directory.
pub fn test_config(data_dir: &Path) -> Config {
    let mut config = Config::load(Some(&project_path("config/default.toml"))).expect("config");
    config.server.data_dir = data_dir.to_path_buf();
    config.models.encoder_dir = project_path("models/encoder");
    config.models.gat_dir = project_path("models/gat");
    config.models.ranker_dir = project_path("models/ranker");
    config.models.confidence_dir = project_path("models/confidence");
    config.models.encoder_threads = 1;
    config.retention.prune_interval_s = 3600;
    // Shedding queries that waited past `server.max_queue_wait_ms` depends on the machine's
    // speed, which no test may: a slow machine under a parallel test run waits longer. Tests
    // of it set it (the count bound, `server.max_queued`, stays as shipped).
    config.server.max_queue_wait_ms = 0;
    config
}

impl TestApp {
    pub async fn spawn(data_dir: &Path, edit: impl FnOnce(&mut Config)) -> Self {
        let mut config = test_config(data_dir);
        edit(&mut config);
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind");
        let addr = listener.local_addr().expect("addr");
        let service = Service::open(config).await.expect("open service");
        service.start_background();
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let s = service.clone();
        let handle = tokio::spawn(async move {
            t2g::http::serve(s, listener, async {
                let _ = rx.await;
            })
            .await
            .expect("serve");
        });
        let app = Self {
            addr,
            base: format!("http://{addr}"),
            client: reqwest::Client::new(),
            data_dir: data_dir.to_path_buf(),
            service,
            shutdown: Some(tx),
            handle: Some(handle),
        };
        app.wait_ready().await;
        app
    }

    pub async fn wait_ready(&self) {
        let deadline = Instant::now() + Duration::from_secs(180);
        loop {
            if let Ok(r) = self.client.get(self.url("/readyz")).send().await
                && r.status() == 200
            {
                return;
            }
            assert!(Instant::now() < deadline, "service not ready in time");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{}", self.base, path)
    }

    pub async fn post_json(&self, path: &str, body: &Value) -> (u16, Value) {
        let r = self
            .client
            .post(self.url(path))
            .json(body)
            .send()
            .await
            .expect("request");
        let status = r.status().as_u16();
        (status, r.json().await.unwrap_or(Value::Null))
    }

    pub async fn get_json(&self, path: &str) -> (u16, Value) {
        let r = self
            .client
            .get(self.url(path))
            .send()
            .await
            .expect("request");
        let status = r.status().as_u16();
        (status, r.json().await.unwrap_or(Value::Null))
    }

    /// `DELETE path`; returns the status.
    pub async fn delete(&self, path: &str) -> u16 {
        self.client
            .delete(self.url(path))
            .send()
            .await
            .expect("delete")
            .status()
            .as_u16()
    }

    /// Uploads a JSONL traversal and waits until its job finishes; returns the final status.
    pub async fn import(&self, jsonl: &str, traversal: Option<&str>) -> Value {
        let path = match traversal {
            Some(t) => format!("/imports?traversal={t}"),
            None => "/imports".to_owned(),
        };
        let r = self
            .client
            .post(self.url(&path))
            .header("content-type", "application/x-ndjson")
            .body(jsonl.to_owned())
            .send()
            .await
            .expect("import");
        assert_eq!(r.status().as_u16(), 202, "import accepted");
        let accepted: Value = r.json().await.expect("json");
        let id = accepted["job_id"].as_str().expect("job id").to_owned();
        self.wait_job(&id).await
    }

    pub async fn wait_job(&self, id: &str) -> Value {
        let deadline = Instant::now() + Duration::from_secs(300);
        loop {
            let (status, job) = self.get_json(&format!("/imports/{id}")).await;
            assert_eq!(status, 200);
            let s = job["status"].as_str().unwrap_or_default();
            if ["succeeded", "failed", "cancelled"].contains(&s) {
                return job;
            }
            assert!(Instant::now() < deadline, "import did not finish: {job}");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// The `/metrics` text.
    pub async fn metrics(&self) -> String {
        self.client
            .get(self.url("/metrics"))
            .send()
            .await
            .expect("metrics")
            .text()
            .await
            .expect("text")
    }

    /// Stops the server gracefully (as on SIGTERM).
    pub async fn stop(mut self) {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        if let Some(h) = self.handle.take() {
            let _ = h.await;
        }
    }
}

/// The place ids of a `POST /queries` answer, in rank order.
pub fn place_ids(out: &Value) -> Vec<i64> {
    out["candidates"]
        .as_array()
        .expect("candidates")
        .iter()
        .map(|c| c["place_id"].as_i64().expect("place id"))
        .collect()
}

pub fn fixture(name: &str) -> String {
    std::fs::read_to_string(project_path(&format!("tests/fixtures/{name}"))).expect("fixture")
}
