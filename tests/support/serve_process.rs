//! `t2g serve` as a real child process on 127.0.0.1:0, killed and reaped on drop, with its
//! log (stderr) kept for the test to read.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::child::ChildGuard;

pub struct ServeProcess {
    pub child: ChildGuard,
    /// `http://127.0.0.1:PORT`.
    pub base: String,
    log: Arc<Mutex<Vec<String>>>,
}

/// Starts `t2g serve` on `data_dir` with `envs` set and waits for the address it logs.
pub fn start(data_dir: &Path, envs: &[(&str, &str)]) -> ServeProcess {
    let mut command = Command::new(env!("CARGO_BIN_EXE_t2g"));
    command
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["serve", "--addr", "127.0.0.1:0", "--data-dir"])
        .arg(data_dir)
        .env("T2G_LOG", "info")
        .env("T2G_MODELS__ENCODER_THREADS", "1")
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    for (k, v) in envs {
        command.env(k, v);
    }
    let mut child = ChildGuard::new(command.spawn().expect("start t2g serve"));
    let stderr = child.child_mut().stderr.take().expect("stderr");
    let log = Arc::new(Mutex::new(Vec::new()));
    let lines = log.clone();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            lines.lock().unwrap_or_else(|p| p.into_inner()).push(line);
        }
    });
    let server = ServeProcess {
        child,
        base: String::new(),
        log,
    };
    let line = server
        .wait_log("addr=", Duration::from_secs(60))
        .unwrap_or_else(|| panic!("the server logs its address: {:?}", server.log()));
    let addr = line
        .split("addr=")
        .nth(1)
        .and_then(|rest| rest.split_whitespace().next())
        .expect("an address after addr=")
        .to_owned();
    ServeProcess {
        base: format!("http://{addr}"),
        ..server
    }
}

impl ServeProcess {
    pub fn url(&self, path: &str) -> String {
        format!("{}{}", self.base, path)
    }

    /// Every log line so far.
    pub fn log(&self) -> Vec<String> {
        self.log.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// The first log line containing `needle`, waiting up to `timeout` for it.
    pub fn wait_log(&self, needle: &str, timeout: Duration) -> Option<String> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(line) = self.log().into_iter().find(|l| l.contains(needle)) {
                return Some(line);
            }
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Polls `/readyz` until 200 (models loaded, index rebuilt).
    pub async fn wait_ready(&self, client: &reqwest::Client) {
        let deadline = Instant::now() + Duration::from_secs(180);
        while Instant::now() < deadline {
            if let Ok(r) = client.get(self.url("/readyz")).send().await
                && r.status() == 200
            {
                return;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        panic!("not ready: {:?}", self.log());
    }
}
