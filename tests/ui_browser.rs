//! The page in a real headless Chromium, over WebDriver, against `t2g serve` on port 0:
//! import a traversal through the page, ask in words, open the first candidate's
//! explanation, download its drawing; by keyboard, at a laptop's and a phone's size, with
//! axe-core's WCAG 2.1 AA rules, no console errors and no request to another origin; and
//! the same with API keys on. Screenshots go to `target/ui-screenshots/`.

mod support;

use std::path::Path;
use std::time::{Duration, Instant};

use fantoccini::key::Key;
use serde_json::Value;
use support::browser::Browser;
use support::serve_process::{self, ServeProcess};

const WAIT: Duration = Duration::from_secs(30);
const ADMIN_KEY: &str = "page-admin-secret";
const READ_KEY: &str = "page-read-secret";

fn fixture() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/traversal-small.jsonl")
        .display()
        .to_string()
}

async fn serve(data: &Path, envs: &[(&str, &str)]) -> (ServeProcess, reqwest::Client) {
    let server = serve_process::start(data, envs);
    let http = reqwest::Client::new();
    server.wait_ready(&http).await;
    (server, http)
}

async fn click(browser: &Browser, css: &str) {
    browser.wait_for(css, 1, WAIT).await[0]
        .click()
        .await
        .unwrap_or_else(|e| panic!("click {css}: {e}"));
}

/// Shows the page's section holding `css`, when the page keeps sections in tabs.
async fn reveal(browser: &Browser, tab: &str, css: &str) {
    let shown = browser
        .client
        .execute(
            "const e = document.querySelector(arguments[0]); return !!e && !!e.offsetParent;",
            vec![Value::from(css)],
        )
        .await
        .unwrap_or(Value::Bool(false));
    if shown != Value::Bool(true) {
        click(browser, &format!("[data-testid=\"tab-{tab}\"]")).await;
    }
}

/// Imports the fixture through the page and waits for its job to succeed.
/// Waits for the page's import job to reach `status` (its `data-status`).
async fn wait_import(browser: &Browser, status: &str) {
    browser
        .wait_until(
            &format!("the import to be {status}"),
            &format!(
                "document.querySelector('[data-testid=\"import-progress\"]')?.dataset.status === '{status}'"
            ),
            WAIT,
        )
        .await;
}

async fn import_through_the_page(browser: &Browser) {
    reveal(browser, "import", "[data-testid=\"import-file\"]").await;
    let input = browser
        .wait_for("[data-testid=\"import-file\"]", 1, WAIT)
        .await;
    input[0]
        .send_keys(&fixture())
        .await
        .expect("choose the file");
    click(browser, "[data-testid=\"import-start\"]").await;
    wait_import(browser, "succeeded").await;
    let progress = browser
        .text("[data-testid=\"import-progress\"]", WAIT)
        .await;
    assert!(
        progress.contains("10 / 10"),
        "the progress says 10 of 10 places: {progress:?}"
    );
}

/// Asks in words (Enter submits) and returns the candidates' place ids.
async fn ask(browser: &Browser, text: &str) -> Vec<i64> {
    reveal(browser, "ask", "[data-testid=\"query-text\"]").await;
    let box_ = browser
        .wait_for("[data-testid=\"query-text\"]", 1, WAIT)
        .await;
    box_[0].clear().await.expect("clear the query");
    box_[0].send_keys(text).await.expect("type the query");
    box_[0]
        .send_keys(&char::from(Key::Enter).to_string())
        .await
        .expect("Enter submits");
    let candidates = browser
        .wait_for("[data-testid=\"candidate\"]", 1, WAIT)
        .await;
    let mut ids = Vec::new();
    for c in &candidates {
        let id = c
            .attr("data-place-id")
            .await
            .expect("attr")
            .expect("data-place-id");
        ids.push(id.parse::<i64>().expect("a numeric place id"));
    }
    ids
}

/// Opens the first candidate by keyboard (focus + Enter) and waits for its explanation.
async fn open_first_explanation(browser: &Browser) -> usize {
    let opened = browser
        .client
        .execute(
            "const c = document.querySelector('[data-testid=\"candidate\"]');\
             const target = c.matches('button, a, [tabindex]') ? c : c.querySelector('button, a, [tabindex]');\
             target.focus(); return document.activeElement === target;",
            vec![],
        )
        .await
        .expect("focus the first candidate");
    assert_eq!(
        opened,
        Value::Bool(true),
        "the first candidate takes keyboard focus"
    );
    browser
        .client
        .active_element()
        .await
        .expect("the focused candidate")
        .send_keys(&char::from(Key::Enter).to_string())
        .await
        .expect("Enter opens it");
    browser
        .wait_for("[data-testid=\"explanation\"]", 1, WAIT)
        .await;
    let matched = browser
        .wait_for("[data-testid=\"matched-node\"]", 2, WAIT)
        .await;
    let summary = browser
        .text("[data-testid=\"explanation-summary\"]", WAIT)
        .await;
    assert!(
        summary.starts_with("Matched"),
        "the summary sentence is shown: {summary:?}"
    );
    matched.len()
}

/// Waits for a downloaded file ending in `suffix` and returns its text.
async fn downloaded(browser: &Browser, suffix: &str) -> String {
    let deadline = Instant::now() + WAIT;
    loop {
        let found = std::fs::read_dir(&browser.downloads)
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| e.path())
            .find(|p| p.to_string_lossy().ends_with(suffix));
        if let Some(path) = found
            && let Ok(text) = std::fs::read_to_string(&path)
            && !text.is_empty()
        {
            return text;
        }
        assert!(
            Instant::now() < deadline,
            "no *{suffix} in {}: {:?}",
            browser.downloads.display(),
            std::fs::read_dir(&browser.downloads)
                .map(|d| d.flatten().map(|e| e.path()).collect::<Vec<_>>())
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

async fn assert_clean(browser: &Browser, origin: &str, when: &str) {
    let problems = browser.problems().await;
    assert!(
        problems.is_empty(),
        "{when}: console errors or failed loads: {problems:#?}"
    );
    let foreign = browser.foreign_requests(origin).await;
    assert!(
        foreign.is_empty(),
        "{when}: requests to another origin: {foreign:?}"
    );
    let violations = browser.axe_violations().await;
    assert!(
        violations.is_empty(),
        "{when}: axe-core WCAG 2.1 AA violations: {violations:#?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_operator_imports_asks_and_sees_why_in_the_browser() {
    let data = tempfile::tempdir().expect("data dir");
    let (server, http) = serve(data.path(), &[]).await;
    let browser = Browser::start(1280, 800).await;
    browser
        .client
        .goto(&server.url("/"))
        .await
        .expect("open the page");
    browser
        .wait_for("[data-testid=\"query-text\"]", 1, WAIT)
        .await;
    browser.screenshot("page-empty-1280").await;

    import_through_the_page(&browser).await;
    let listed = http
        .get(server.url("/places?limit=100"))
        .send()
        .await
        .expect("list")
        .json::<Value>()
        .await
        .expect("json");
    assert_eq!(
        listed["places"].as_array().map(Vec::len),
        Some(10),
        "the page imported 10 places"
    );
    browser.screenshot("import-1280").await;

    // Browse: the imported places are listed, and one opens with its graph.
    let rows = browser
        .wait_for("[data-testid=\"place-row\"]", 10, WAIT)
        .await;
    assert_eq!(
        rows.len(),
        10,
        "the browse list shows the 10 imported places"
    );
    click(&browser, "[data-testid=\"place-open\"]").await;
    browser
        .wait_for(
            "[data-testid=\"place-detail\"] [data-testid=\"graph-node\"]",
            3,
            WAIT,
        )
        .await;

    let ids = ask(
        &browser,
        "a red brick church with a white steeple next to a small park",
    )
    .await;
    assert!(
        !ids.is_empty() && ids.len() <= 10,
        "candidates are listed: {ids:?}"
    );
    browser.wait_for("[data-testid=\"map\"]", 1, WAIT).await;
    let confidence = browser
        .text("[data-testid=\"confidence\"][data-confidence]", WAIT)
        .await;
    assert!(
        confidence.contains("Confidence") && confidence.contains('%'),
        "the answer's confidence is shown: {confidence:?}"
    );
    // Each listed candidate (the page asks for ten at most) carries its own confidence.
    let each = browser
        .wait_for("[data-testid=\"candidate-confidence\"]", ids.len(), WAIT)
        .await;
    for e in &each {
        let t = e.text().await.expect("text");
        assert!(t.contains("% likely here"), "{t:?}");
    }
    browser.screenshot("candidates-1280").await;
    let matched = open_first_explanation(&browser).await;
    assert!(
        matched >= 2,
        "matched nodes are highlighted in both graphs: {matched}"
    );
    let answer = browser
        .text(
            "[data-testid=\"explanation-confidence\"][data-in-map=\"true\"]",
            WAIT,
        )
        .await;
    let pct = confidence
        .split_whitespace()
        .find(|w| w.chars().all(|c| c.is_ascii_digit()))
        .unwrap_or("none");
    assert!(
        answer.contains(&format!("{pct} %")),
        "the explanation shows the answer's confidence ({pct} %): {answer:?}"
    );
    browser.screenshot("explanation-1280").await;

    // The drawing downloads through fetch + Blob.
    click(&browser, "[data-testid=\"download-svg\"]").await;
    let svg = downloaded(&browser, ".svg").await;
    assert!(
        svg.contains("<svg") && svg.contains("<title>"),
        "an SVG drawing: {}",
        &svg[..svg.len().min(200)]
    );

    assert_clean(&browser, &server.base, "at 1280×800").await;
    browser.full_page_screenshot("page-full-1280").await;
    // The detector itself works: a console error is caught.
    browser
        .client
        .execute("console.error('probe');", vec![])
        .await
        .expect("probe");
    assert!(
        browser.problems().await.iter().any(|p| p.contains("probe")),
        "console errors are detected"
    );

    // A phone: stacked, no horizontal scrolling, still accessible.
    browser.set_viewport(390, 844, true).await;
    browser.client.refresh().await.expect("reload");
    ask(&browser, "a gas station with a red canopy").await;
    open_first_explanation(&browser).await;
    let overflow = browser
        .client
        .execute(
            "return document.documentElement.scrollWidth - document.documentElement.clientWidth;",
            vec![],
        )
        .await
        .expect("widths");
    assert!(
        overflow.as_f64().unwrap_or(f64::MAX) <= 1.0,
        "no horizontal scroll at 390 px: {overflow}"
    );
    browser.screenshot("explanation-390").await;
    assert_clean(&browser, &server.base, "at 390×844").await;
    browser.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_keys_on_the_page_asks_for_one_and_keeps_it_for_the_session() {
    let data = tempfile::tempdir().expect("data dir");
    let (server, http) = serve(
        data.path(),
        &[
            ("T2G_AUTH__READ_KEY", READ_KEY),
            ("T2G_AUTH__ADMIN_KEY", ADMIN_KEY),
        ],
    )
    .await;
    // The page and its assets are open; the API is not.
    for path in [
        "/",
        "/ui/app.js",
        "/ui/app.css",
        "/ui/favicon.svg",
        "/ui/config.json",
    ] {
        let r = http.get(server.url(path)).send().await.expect("get");
        assert_eq!(r.status(), 200, "{path} is open without a key");
        let csp = r
            .headers()
            .get("content-security-policy")
            .and_then(|v| v.to_str().ok())
            .unwrap_or("");
        assert!(
            csp.contains("default-src 'none'") && csp.contains("connect-src 'self'"),
            "{path}: CSP {csp:?}"
        );
    }
    let config: Value = http
        .get(server.url("/ui/config.json"))
        .send()
        .await
        .expect("get")
        .json()
        .await
        .expect("json");
    assert_eq!(config["keys"]["read"], true);
    assert_eq!(config["keys"]["admin"], true);
    assert_eq!(
        http.get(server.url("/places"))
            .send()
            .await
            .expect("get")
            .status(),
        401
    );

    let browser = Browser::start(1280, 800).await;
    browser
        .client
        .goto(&server.url("/"))
        .await
        .expect("open the page");
    let key = browser.wait_for("[data-testid=\"api-key\"]", 1, WAIT).await;
    key[0].send_keys(ADMIN_KEY).await.expect("type the key");
    click(&browser, "[data-testid=\"api-key-submit\"]").await;
    let stored = browser
        .client
        .execute(
            "return [Object.values(sessionStorage).includes(arguments[0]), \
             Object.values(localStorage).includes(arguments[0]), document.cookie];",
            vec![Value::from(ADMIN_KEY)],
        )
        .await
        .expect("storage");
    assert_eq!(
        stored,
        serde_json::json!([true, false, ""]),
        "the key is in session storage only"
    );

    import_through_the_page(&browser).await;
    ask(&browser, "a black lamppost next to a wooden bench").await;
    open_first_explanation(&browser).await;
    click(&browser, "[data-testid=\"download-json\"]").await;
    let json: Value =
        serde_json::from_str(&downloaded(&browser, ".json").await).expect("a JSON download");
    assert!(
        json["explanation"]["summary"].is_string(),
        "the explanation JSON, fetched with the key"
    );
    browser.screenshot("explanation-keys-1280").await;

    // A long import is cancelled from the page: 400 places (the fixture's, under new keys)
    // take seconds to embed, the click takes milliseconds.
    let long = tempfile::NamedTempFile::with_suffix(".jsonl").expect("temp file");
    let lines: Vec<Value> = std::fs::read_to_string(fixture())
        .expect("fixture")
        .lines()
        .map(|l| serde_json::from_str(l).expect("json"))
        .collect();
    let mut body = String::new();
    for i in 0..400 {
        let mut place = lines[i % lines.len()].clone();
        place["traversal"] = Value::from("cancel-me");
        place["place"] = Value::from(format!("long-{i}"));
        body.push_str(&place.to_string());
        body.push('\n');
    }
    std::fs::write(long.path(), body).expect("write");
    let input = browser
        .wait_for("[data-testid=\"import-file\"]", 1, WAIT)
        .await;
    input[0]
        .send_keys(&long.path().display().to_string())
        .await
        .expect("choose the file");
    click(&browser, "[data-testid=\"import-start\"]").await;
    browser
        .wait_until(
            "the import to run",
            "['queued', 'running'].includes(document.querySelector('[data-testid=\"import-progress\"]')?.dataset.status)",
            WAIT,
        )
        .await;
    click(&browser, "[data-testid=\"import-cancel\"]").await;
    wait_import(&browser, "cancelled").await;
    assert_clean(&browser, &server.base, "with keys on").await;
    browser.close().await;
}

/// What `scripts/ui-timing.sh` runs in release (ignored in the suite: speed is measured,
/// not asserted). 500 validation places are imported over HTTP; then, `T2G_UI_RUNS` times
/// (default 10), the page is opened, a novel validation query (its first frame) is typed
/// and submitted, and the first candidate is clicked. Each delay is measured inside the
/// page (`performance.now()`), from navigation start to the controls being usable, from
/// the click on submit to the first candidate in the DOM, and from the click on a
/// candidate to its explanation drawn (`data-state="ready"`). Prints medians and maxima.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "a measurement: scripts/ui-timing.sh runs it in release"]
async fn ui_timing() {
    let shared = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/street360loc");
    let database = std::fs::read_to_string(shared.join("val-database.jsonl"))
        .expect("../shared/data/street360loc/val-database.jsonl");
    let queries = std::fs::read_to_string(shared.join("val-queries.jsonl"))
        .expect("../shared/data/street360loc/val-queries.jsonl");
    let places: String = database
        .lines()
        .take(500)
        .map(|l| format!("{l}\n"))
        .collect();
    let runs: usize = std::env::var("T2G_UI_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10);
    let keys = std::env::var("T2G_UI_KEYS").is_ok_and(|v| v == "1");
    let mut envs = vec![];
    if keys {
        envs = vec![
            ("T2G_AUTH__READ_KEY", READ_KEY),
            ("T2G_AUTH__ADMIN_KEY", ADMIN_KEY),
        ];
    }
    let data = tempfile::tempdir().expect("data dir");
    let (server, http) = serve(data.path(), &envs).await;
    let job: Value = http
        .post(server.url("/imports"))
        .bearer_auth(ADMIN_KEY)
        .header("content-type", "application/x-ndjson")
        .body(places)
        .send()
        .await
        .expect("import")
        .json()
        .await
        .expect("json");
    let job_id = job["job_id"].as_str().expect("a job id").to_owned();
    loop {
        let status: Value = http
            .get(server.url(&format!("/imports/{job_id}")))
            .bearer_auth(ADMIN_KEY)
            .send()
            .await
            .expect("status")
            .json()
            .await
            .expect("json");
        match status["status"].as_str() {
            Some("succeeded") => break,
            Some("failed" | "cancelled") => panic!("import: {status}"),
            _ => tokio::time::sleep(Duration::from_millis(200)).await,
        }
    }
    let texts: Vec<String> = queries
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter_map(|q| q["frames"][0]["description"].as_str().map(str::to_owned))
        .take(runs)
        .collect();
    assert_eq!(texts.len(), runs, "enough validation queries");

    let browser = Browser::start(1280, 800).await;
    let (mut load, mut first, mut explain) = (vec![], vec![], vec![]);
    for (run, text) in texts.iter().enumerate() {
        browser.client.goto(&server.url("/")).await.expect("open");
        browser
            .wait_for("[data-testid=\"query-text\"]", 1, WAIT)
            .await;
        if keys && run == 0 {
            let key = browser.wait_for("[data-testid=\"api-key\"]", 1, WAIT).await;
            key[0].send_keys(ADMIN_KEY).await.expect("key");
            click(&browser, "[data-testid=\"api-key-submit\"]").await;
        }
        // Usable: the page's config has loaded and its handlers are attached, which the
        // page marks (`t2g:ready`, in ms since navigation start).
        browser
            .wait_until(
                "the page to be usable",
                "document.documentElement.dataset.ready === 'true'",
                WAIT,
            )
            .await;
        let nav = browser
            .client
            .execute(
                "return performance.getEntriesByName('t2g:ready')[0].startTime;",
                vec![],
            )
            .await
            .expect("the t2g:ready mark");
        load.push(nav.as_f64().expect("ms"));
        let box_ = browser
            .wait_for("[data-testid=\"query-text\"]", 1, WAIT)
            .await;
        box_[0].send_keys(text).await.expect("type");
        let ms = |v: Value| {
            v.as_f64()
                .unwrap_or_else(|| panic!("a delay in ms, got {v}"))
        };
        first.push(ms(browser
            .client
            .execute_async(
                "const [submit, done] = [arguments[0], arguments[arguments.length - 1]];\
                 const t0 = performance.now();\
                 const seen = () => document.querySelector('[data-testid=\"candidate\"]');\
                 new MutationObserver((_, o) => { if (seen()) { o.disconnect(); done(performance.now() - t0); } })\
                   .observe(document.body, { childList: true, subtree: true });\
                 document.querySelector(submit).click();",
                vec![Value::from("[data-testid=\"query-submit\"]")],
            )
            .await
            .expect("time the first candidates")));
        explain.push(ms(browser
            .client
            .execute_async(
                "const done = arguments[arguments.length - 1];\
                 const t0 = performance.now();\
                 const seen = () => document.querySelector('[data-testid=\"explanation\"][data-state=\"ready\"]');\
                 new MutationObserver((_, o) => { if (seen()) { o.disconnect(); done(performance.now() - t0); } })\
                   .observe(document.body, { childList: true, subtree: true, attributes: true });\
                 const c = document.querySelector('[data-testid=\"candidate\"]');\
                 (c.matches('button') ? c : c.querySelector('button') || c).click();",
                vec![],
            )
            .await
            .expect("time the explanation")));
    }
    let report = |name: &str, target: f64, v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        let median = v[v.len() / 2];
        let max = v[v.len() - 1];
        println!(
            "ui-timing: {name}: median {median:.1} ms, max {max:.1} ms over {} runs (target ≤ {target} ms){}",
            v.len(),
            if keys { ", keys on" } else { "" }
        );
    };
    report("GET / to interactive", 300.0, &mut load);
    report("submit to first candidates", 1000.0, &mut first);
    report("click to explanation drawn", 500.0, &mut explain);
    assert!(
        browser.problems().await.is_empty(),
        "{:?}",
        browser.problems().await
    );
    browser.close().await;
}
