//! Headless Chromium driven over WebDriver (Debian's `chromium` and `chromium-driver`),
//! for the browser tests of the page. The driver is a child process killed on drop; each
//! browser gets its own profile and download directory.
//!
//! A hook injected before any page script (through the DevTools protocol) collects console
//! errors and warnings, uncaught exceptions, failed resource loads and CSP violations in
//! `window.__t2gProblems`; the browser's own console log is read as well.
#![allow(dead_code)]

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use fantoccini::wd::WebDriverCompatibleCommand;
use fantoccini::{Client, ClientBuilder, Locator};
use serde_json::{Value, json};

use super::child::ChildGuard;

const HOOK: &str = r#"
window.__t2gProblems = [];
(() => {
  const note = (what) => window.__t2gProblems.push(String(what));
  window.addEventListener('error', (e) => {
    const t = e.target;
    if (t && t !== window && (t.src || t.href)) note('failed to load ' + (t.src || t.href));
    else note('uncaught: ' + e.message);
  }, true);
  window.addEventListener('unhandledrejection', (e) => note('unhandled rejection: ' + e.reason));
  document.addEventListener('securitypolicyviolation',
    (e) => note('CSP ' + e.violatedDirective + ' blocked ' + e.blockedURI));
  for (const level of ['error', 'warn']) {
    const original = console[level];
    console[level] = (...args) => { note('console.' + level + ': ' + args.join(' ')); original.apply(console, args); };
  }
})();
"#;

/// Finds an executable on `PATH` (or at one of `fallbacks`).
fn executable(name: &str, fallbacks: &[&str]) -> Option<PathBuf> {
    let path = std::env::var_os("PATH").unwrap_or_default();
    std::env::split_paths(&path)
        .map(|dir| dir.join(name))
        .chain(fallbacks.iter().map(PathBuf::from))
        .find(|p| p.is_file())
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

/// A DevTools command sent through chromedriver (`goog/cdp/execute`).
#[derive(Debug)]
struct Cdp {
    cmd: &'static str,
    params: Value,
}

impl WebDriverCompatibleCommand for Cdp {
    fn endpoint(
        &self,
        base: &url::Url,
        session: Option<&str>,
    ) -> Result<url::Url, url::ParseError> {
        base.join(&format!(
            "session/{}/goog/cdp/execute",
            session.unwrap_or("")
        ))
    }

    fn method_and_body(&self, _: &url::Url) -> (axum::http::Method, Option<String>) {
        (
            axum::http::Method::POST,
            Some(json!({ "cmd": self.cmd, "params": self.params }).to_string()),
        )
    }
}

/// The browser's console log (Selenium's `se/log`, which chromedriver serves).
#[derive(Debug)]
struct BrowserLog;

impl WebDriverCompatibleCommand for BrowserLog {
    fn endpoint(
        &self,
        base: &url::Url,
        session: Option<&str>,
    ) -> Result<url::Url, url::ParseError> {
        base.join(&format!("session/{}/se/log", session.unwrap_or("")))
    }

    fn method_and_body(&self, _: &url::Url) -> (axum::http::Method, Option<String>) {
        (
            axum::http::Method::POST,
            Some(json!({ "type": "browser" }).to_string()),
        )
    }
}

pub struct Browser {
    pub client: Client,
    pub downloads: PathBuf,
    _profile: tempfile::TempDir,
    _driver: ChildGuard,
}

impl Browser {
    /// Starts chromedriver and a headless Chromium with a `width`×`height` window. Panics,
    /// saying what to install, when either is missing: the browser tests never skip.
    pub async fn start(width: u32, height: u32) -> Self {
        let missing = "the browser tests need Debian's chromium and chromium-driver: \
                       apt-get install chromium chromium-driver (scripts/test.sh does it as root)";
        let driver_bin = executable("chromedriver", &["/usr/bin/chromedriver"]).expect(missing);
        let chromium = executable("chromium", &["/usr/bin/chromium"]).expect(missing);
        let port = free_port();
        let driver = ChildGuard::new(
            Command::new(driver_bin)
                .arg(format!("--port={port}"))
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .expect("start chromedriver"),
        );
        let base = format!("http://127.0.0.1:{port}");
        let http = reqwest::Client::new();
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            let ready = match http.get(format!("{base}/status")).send().await {
                Ok(r) => r
                    .json::<Value>()
                    .await
                    .is_ok_and(|v| v["value"]["ready"] == true),
                Err(_) => false,
            };
            if ready {
                break;
            }
            assert!(
                Instant::now() < deadline,
                "chromedriver did not start within 30 s"
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let profile = tempfile::tempdir().expect("profile dir");
        let downloads = profile.path().join("downloads");
        std::fs::create_dir_all(&downloads).expect("downloads dir");
        let mut caps = fantoccini::wd::Capabilities::new();
        caps.insert(
            "goog:chromeOptions".into(),
            json!({
                "binary": chromium,
                "args": [
                    // As root, Chromium needs --no-sandbox.
                    "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                    "--disable-background-networking", "--disable-component-update",
                    "--disable-default-apps", "--disable-sync", "--no-first-run",
                    "--disable-extensions", "--mute-audio",
                    format!("--user-data-dir={}", profile.path().join("chrome").display()),
                    format!("--window-size={width},{height}"),
                ],
                "prefs": {
                    "download.default_directory": downloads,
                    "download.prompt_for_download": false,
                },
            }),
        );
        caps.insert("goog:loggingPrefs".into(), json!({ "browser": "ALL" }));
        let client = ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
            .capabilities(caps)
            .connect(&base)
            .await
            .expect("a WebDriver session with headless Chromium");
        client
            .issue_cmd(Cdp {
                cmd: "Page.addScriptToEvaluateOnNewDocument",
                params: json!({ "source": HOOK }),
            })
            .await
            .expect("inject the error hook");
        client
            .issue_cmd(Cdp {
                cmd: "Browser.setDownloadBehavior",
                params: json!({ "behavior": "allow", "downloadPath": downloads }),
            })
            .await
            .expect("allow downloads");
        // The viewport, not the window, is what the page gets.
        client
            .issue_cmd(Cdp {
                cmd: "Emulation.setDeviceMetricsOverride",
                params: json!({ "width": width, "height": height, "deviceScaleFactor": 1, "mobile": false }),
            })
            .await
            .expect("set the viewport");
        Self {
            client,
            downloads,
            _profile: profile,
            _driver: driver,
        }
    }

    /// The viewport size, as a phone or a laptop would have it.
    pub async fn set_viewport(&self, width: u32, height: u32, mobile: bool) {
        self.client
            .issue_cmd(Cdp {
                cmd: "Emulation.setDeviceMetricsOverride",
                params: json!({ "width": width, "height": height, "deviceScaleFactor": 1, "mobile": mobile }),
            })
            .await
            .expect("set the viewport");
    }

    /// Waits up to `timeout` for `css` to match at least `n` elements.
    pub async fn wait_for(
        &self,
        css: &str,
        n: usize,
        timeout: Duration,
    ) -> Vec<fantoccini::elements::Element> {
        let deadline = Instant::now() + timeout;
        loop {
            let found = self
                .client
                .find_all(Locator::Css(css))
                .await
                .unwrap_or_default();
            if found.len() >= n {
                return found;
            }
            if Instant::now() >= deadline {
                let shot = self.screenshot("timeout").await;
                panic!(
                    "waited {timeout:?} for {n} × {css:?}, found {} (screenshot {}); problems: {:?}",
                    found.len(),
                    shot.display(),
                    self.problems().await
                );
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// The text of the first element matching `css`, once there is one.
    pub async fn text(&self, css: &str, timeout: Duration) -> String {
        self.wait_for(css, 1, timeout).await[0]
            .text()
            .await
            .unwrap_or_else(|e| panic!("the text of {css}: {e}"))
    }

    /// Waits up to `timeout` until the script (a JS expression) is truthy.
    pub async fn wait_until(&self, what: &str, expression: &str, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        loop {
            let value = self
                .client
                .execute(&format!("return !!({expression});"), vec![])
                .await
                .unwrap_or(Value::Bool(false));
            if value == Value::Bool(true) {
                return;
            }
            if Instant::now() >= deadline {
                let shot = self.screenshot("timeout").await;
                panic!(
                    "waited {timeout:?} for {what} (screenshot {}); problems: {:?}",
                    shot.display(),
                    self.problems().await
                );
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// Everything that went wrong in the page so far: the hook's list, and the console
    /// log's warnings and errors (failed loads, CSP reports and the like).
    pub async fn problems(&self) -> Vec<String> {
        let mut problems: Vec<String> = match self
            .client
            .execute(
                "return window.__t2gProblems || ['the error hook is missing'];",
                vec![],
            )
            .await
        {
            Ok(Value::Array(items)) => items.into_iter().map(|v| v.to_string()).collect(),
            other => vec![format!("reading the error hook: {other:?}")],
        };
        match self.client.issue_cmd(BrowserLog).await {
            Ok(Value::Array(entries)) => problems.extend(
                entries
                    .into_iter()
                    .filter(|e| matches!(e["level"].as_str(), Some("SEVERE" | "WARNING")))
                    .map(|e| format!("console log: {}", e["message"])),
            ),
            other => problems.push(format!("reading the console log: {other:?}")),
        }
        problems
    }

    /// Every resource the page loaded that is not on `origin` (nor `data:`/`blob:`).
    pub async fn foreign_requests(&self, origin: &str) -> Vec<String> {
        let names = self
            .client
            .execute(
                "return performance.getEntriesByType('resource').map(e => e.name)\
                 .concat(performance.getEntriesByType('navigation').map(e => e.name));",
                vec![],
            )
            .await
            .expect("resource timing");
        names
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(Value::as_str)
            .filter(|n| {
                !(n.starts_with(origin) || n.starts_with("data:") || n.starts_with("blob:"))
            })
            .map(str::to_owned)
            .collect()
    }

    /// Saves a PNG of the viewport to `target/ui-screenshots/<name>.png`.
    pub async fn screenshot(&self, name: &str) -> PathBuf {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/ui-screenshots");
        let _ = std::fs::create_dir_all(&dir);
        let path = dir.join(format!("{name}.png"));
        if let Ok(png) = self.client.screenshot().await {
            let _ = std::fs::write(&path, png);
        }
        path
    }

    /// Saves a PNG of the whole page, beyond the viewport, to
    /// `target/ui-screenshots/<name>.png` (the README's screenshot is one).
    pub async fn full_page_screenshot(&self, name: &str) -> PathBuf {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/ui-screenshots");
        let _ = std::fs::create_dir_all(&dir);
        let path = dir.join(format!("{name}.png"));
        let shot = self
            .client
            .issue_cmd(Cdp {
                cmd: "Page.captureScreenshot",
                params: json!({ "format": "png", "captureBeyondViewport": true }),
            })
            .await
            .expect("a full-page screenshot");
        let data = shot["data"].as_str().expect("base64 PNG data");
        use base64::Engine as _;
        let png = base64::engine::general_purpose::STANDARD
            .decode(data)
            .expect("base64");
        std::fs::write(&path, png).expect("write the screenshot");
        path
    }

    /// Runs axe-core (vendored for the tests in `tests/assets/`) against WCAG 2.1 A and
    /// AA, returning each violation as `id: help (n nodes: targets)`.
    pub async fn axe_violations(&self) -> Vec<String> {
        let axe = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/assets/axe-core/axe.min.js"),
        )
        .expect("tests/assets/axe-core/axe.min.js (vendored axe-core)");
        self.client
            .execute(&axe, vec![])
            .await
            .expect("load axe-core");
        let result = self
            .client
            .execute_async(
                "const done = arguments[arguments.length - 1];\
                 axe.run(document, { runOnly: { type: 'tag', values: ['wcag2a', 'wcag2aa', 'wcag21a', 'wcag21aa'] } })\
                 .then(r => done(r.violations.map(v => v.id + ': ' + v.help + ' (' + v.nodes.length + ' nodes: '\
                   + v.nodes.slice(0, 3).map(n => n.target.join(' ')).join(', ') + ')')))\
                 .catch(e => done(['axe failed: ' + e]));",
                vec![],
            )
            .await
            .expect("run axe-core");
        result
            .as_array()
            .into_iter()
            .flatten()
            .map(|v| v.as_str().unwrap_or_default().to_owned())
            .collect()
    }

    pub async fn close(self) {
        let _ = self.client.close().await;
    }
}
