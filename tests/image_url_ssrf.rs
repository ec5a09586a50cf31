//! `image_url` frames cannot reach internal addresses (SSRF), in any spelling, through a
//! redirect, or through a DNS answer that changes between check and connect. Every server
//! here listens on loopback (127.0.0.1 and 127.0.0.2, both on `lo`): traffic to any other
//! address never leaves the machine, and the address classifier itself is tested as a unit
//! (`src/fetch/address.rs`) with no connection at all.

mod support;

use std::collections::HashMap;
use std::net::{IpAddr, SocketAddr};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use serde_json::json;
use support::app::TestApp;
use support::openai_server::{OpenAiServer, Reply};
use t2g::fetch::{Allowlist, FetchError, FetchLimits, GuardedFetcher, Resolver};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// Bytes that sniff as PNG.
fn png() -> Vec<u8> {
    let mut bytes = b"\x89PNG\r\n\x1a\n".to_vec();
    bytes.extend(std::iter::repeat_n(3u8, 48));
    bytes
}

/// A loopback HTTP server that counts the connections it accepts: `/img.png` is an image,
/// `/go?to=<url>` a 302 to `<url>`.
struct Listener {
    addr: SocketAddr,
    connections: Arc<AtomicUsize>,
}

impl Listener {
    async fn start(ip: &str) -> Self {
        let listener = tokio::net::TcpListener::bind((ip, 0))
            .await
            .unwrap_or_else(|e| panic!("bind {ip}: {e} (is {ip} on the loopback interface?)"));
        let addr = listener.local_addr().expect("addr");
        let connections = Arc::new(AtomicUsize::new(0));
        let counted = connections.clone();
        tokio::spawn(async move {
            while let Ok((mut socket, _)) = listener.accept().await {
                counted.fetch_add(1, Ordering::SeqCst);
                tokio::spawn(async move {
                    let mut head = Vec::new();
                    let mut buf = [0u8; 1024];
                    while !head.windows(4).any(|w| w == b"\r\n\r\n") {
                        match socket.read(&mut buf).await {
                            Ok(0) | Err(_) => return,
                            Ok(n) => head.extend_from_slice(&buf[..n]),
                        }
                    }
                    let line = String::from_utf8_lossy(&head);
                    let path = line.split_whitespace().nth(1).unwrap_or("/").to_owned();
                    let reply = if let Some(to) = path.strip_prefix("/go?to=") {
                        format!(
                            "HTTP/1.1 302 Found\r\nLocation: {to}\r\nContent-Length: 0\r\n\
                             Connection: close\r\n\r\n"
                        )
                        .into_bytes()
                    } else if path == "/img.png" {
                        let body = png();
                        let mut r = format!(
                            "HTTP/1.1 200 OK\r\nContent-Type: image/png\r\nContent-Length: {}\r\n\
                             Connection: close\r\n\r\n",
                            body.len()
                        )
                        .into_bytes();
                        r.extend(body);
                        r
                    } else {
                        b"HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
                            .to_vec()
                    };
                    let _ = socket.write_all(&reply).await;
                    let _ = socket.shutdown().await;
                });
            }
        });
        Self { addr, connections }
    }

    fn url(&self, path: &str) -> String {
        format!("http://{}{}", self.addr, path)
    }

    fn connections(&self) -> usize {
        self.connections.load(Ordering::SeqCst)
    }
}

/// Names to loopback addresses, answering each name from a list in turn (the last answer
/// repeats): a changing list is a rebinding DNS server.
#[derive(Default)]
struct FakeDns {
    answers: HashMap<String, Vec<Vec<IpAddr>>>,
    asked: std::sync::Mutex<HashMap<String, usize>>,
}

impl FakeDns {
    fn with(mut self, name: &str, answers: &[&[&str]]) -> Self {
        let parsed = answers
            .iter()
            .map(|a| a.iter().map(|ip| ip.parse().expect("ip")).collect())
            .collect();
        self.answers.insert(name.to_owned(), parsed);
        self
    }
}

#[async_trait::async_trait]
impl Resolver for FakeDns {
    async fn resolve(&self, host: &str, _port: u16) -> std::io::Result<Vec<IpAddr>> {
        let n = {
            let mut asked = self.asked.lock().expect("lock");
            let n = asked.entry(host.to_owned()).or_default();
            *n += 1;
            *n - 1
        };
        let answers = self.answers.get(host).ok_or_else(|| {
            std::io::Error::new(std::io::ErrorKind::NotFound, format!("{host}: unknown"))
        })?;
        Ok(answers[n.min(answers.len() - 1)].clone())
    }
}

const LIMITS: FetchLimits = FetchLimits {
    timeout: Duration::from_secs(10),
    max_bytes: 1 << 20,
};

fn fetcher(allow: &[String], dns: Arc<FakeDns>) -> GuardedFetcher {
    GuardedFetcher::new(Allowlist::parse(allow).expect("allowlist")).with_resolver(dns)
}

#[tokio::test]
async fn a_redirect_from_an_allowed_host_to_a_refused_one_is_not_followed() {
    let refused = Listener::start("127.0.0.1").await;
    let allowed = Listener::start("127.0.0.2").await;
    let f = fetcher(&["127.0.0.2/32".into()], Arc::new(FakeDns::default()));

    let bytes = f
        .fetch(&allowed.url("/img.png"), LIMITS)
        .await
        .expect("an allowlisted address is fetched");
    assert_eq!(bytes, png());

    // Redirect hops are judged like the first: to 127.0.0.1 directly, to it through a
    // second redirect, and to its other spellings.
    for target in [
        refused.url("/img.png"),
        allowed.url(&format!("/go?to={}", refused.url("/img.png"))),
        format!("http://2130706433:{}/img.png", refused.addr.port()),
        format!("http://[::ffff:127.0.0.1]:{}/img.png", refused.addr.port()),
    ] {
        let err = f
            .fetch(&allowed.url(&format!("/go?to={target}")), LIMITS)
            .await
            .expect_err("the redirect must be refused");
        assert!(
            matches!(err, FetchError::Forbidden { .. }),
            "{target}: {err}"
        );
        assert!(err.to_string().contains("a loopback address"), "{err}");
    }
    assert_eq!(refused.connections(), 0, "no connection reached 127.0.0.1");
    assert!(allowed.connections() >= 5);
}

#[tokio::test]
async fn names_connect_only_to_the_addresses_that_were_judged() {
    let refused = Listener::start("127.0.0.1").await;
    let allowed = Listener::start("127.0.0.2").await;
    let port = allowed.addr.port();
    let dns = Arc::new(
        FakeDns::default()
            .with("images.test", &[&["127.0.0.2"]])
            .with("internal.test", &[&["127.0.0.1"]])
            // Rebinding: checked as 127.0.0.2, then answering 127.0.0.1.
            .with("rebind.test", &[&["127.0.0.2"], &["127.0.0.1"]])
            .with("mixed.test", &[&["127.0.0.1", "127.0.0.2"]]),
    );
    let f = fetcher(&["127.0.0.2/32".into()], dns.clone());

    let err = f
        .fetch(
            &format!("http://internal.test:{}/img.png", refused.addr.port()),
            LIMITS,
        )
        .await
        .expect_err("a name resolving to loopback is refused");
    assert!(
        err.to_string()
            .contains("internal.test (resolved to 127.0.0.1)"),
        "{err}"
    );

    for name in ["images.test", "rebind.test", "mixed.test"] {
        let bytes = f
            .fetch(&format!("http://{name}:{port}/img.png"), LIMITS)
            .await
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(bytes, png(), "{name}");
    }
    assert_eq!(refused.connections(), 0, "no connection reached 127.0.0.1");
    assert_eq!(allowed.connections(), 3);
    let asked = dns.asked.lock().expect("lock").clone();
    assert!(
        asked.values().all(|&n| n == 1),
        "each hop resolves once: {asked:?}"
    );
}

#[tokio::test]
async fn a_trusted_host_name_opens_what_it_resolves_to_on_its_port() {
    let inside = Listener::start("127.0.0.1").await;
    let port = inside.addr.port();
    let dns = Arc::new(FakeDns::default().with("images.lan", &[&["127.0.0.1"]]));
    let f = fetcher(&[format!("images.lan:{port}")], dns);
    let bytes = f
        .fetch(&format!("http://images.lan:{port}/img.png"), LIMITS)
        .await
        .expect("the trusted name is fetched");
    assert_eq!(bytes, png());
    assert_eq!(inside.connections(), 1);
    // The trust is the name's, on its port: the literal address and other ports stay shut.
    for url in [
        format!("http://127.0.0.1:{port}/img.png"),
        format!("http://images.lan:{}/img.png", port.wrapping_add(1).max(1)),
    ] {
        let err = f.fetch(&url, LIMITS).await.expect_err(&url);
        assert!(matches!(err, FetchError::Forbidden { .. }), "{url}: {err}");
    }
    assert_eq!(inside.connections(), 1);
}

/// Through the service: every spelling of loopback is a 422
/// `/problems/image-url-forbidden` naming the frame, nothing connects, and the VLM is never
/// asked; an allowlisted address is fetched and captioned.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_service_refuses_internal_image_urls_with_a_problem() {
    let target = Listener::start("127.0.0.1").await;
    let image_host = Listener::start("127.0.0.2").await;
    let (vlm, base_url) = OpenAiServer::start().await;
    vlm.respond_with(|_| Reply::chat("A red brick church with a white steeple."));
    let dir = tempfile::tempdir().expect("tmp");
    let app = TestApp::spawn(dir.path(), |c| {
        c.vlm.base_url = base_url.clone();
        c.vlm.model = "test-vlm".into();
        c.vlm.max_retries = 0;
        c.limits.image_url_allowlist = vec!["127.0.0.2/32".into()];
    })
    .await;
    let port = target.addr.port();
    for host in [
        "127.0.0.1".to_owned(),
        "localhost".to_owned(),
        "[::1]".to_owned(),
        "0.0.0.0".to_owned(),
        "2130706433".to_owned(),
        "127.1".to_owned(),
        "0x7f000001".to_owned(),
        "[::ffff:127.0.0.1]".to_owned(),
    ] {
        let url = format!("http://{host}:{port}/img.png");
        let (status, body) = app
            .post_json(
                "/queries",
                &json!({"frames": [{"description": "a church"}, {"image_url": url}]}),
            )
            .await;
        assert_eq!(status, 422, "{url}: {body}");
        assert_eq!(body["type"], "/problems/image-url-forbidden", "{body}");
        let detail = body["detail"].as_str().unwrap_or_default();
        assert!(detail.starts_with("frames[1].image_url: "), "{detail}");
    }
    // Through a redirect from the allowlisted host as well.
    let (status, body) = app
        .post_json(
            "/places",
            &json!({"key": "p", "location": {"lat": 1.0, "lon": 1.0}, "frames": [
                {"image_url": image_host.url(&format!("/go?to={}", target.url("/img.png")))}]}),
        )
        .await;
    assert_eq!(status, 422, "{body}");
    assert_eq!(body["type"], "/problems/image-url-forbidden", "{body}");
    assert_eq!(
        target.connections(),
        0,
        "nothing reached the refused listener"
    );
    assert_eq!(vlm.request_count(), 0, "refused frames are never captioned");

    let (status, place) = app
        .post_json(
            "/places",
            &json!({"key": "p", "location": {"lat": 1.0, "lon": 1.0},
                    "frames": [{"image_url": image_host.url("/img.png")}]}),
        )
        .await;
    assert_eq!(status, 201, "{place}");
    assert_eq!(place["frames"][0]["kind"], "image");
    assert_eq!(vlm.request_count(), 1);
    app.stop().await;
}
