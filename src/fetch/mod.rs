//! Fetching what clients name (`image_url` frames) without letting them reach the service's
//! own network (SSRF).
//!
//! For every hop (redirects are followed here, one by one, never by the HTTP client):
//! 1. the URL is parsed the way browsers do, so that every spelling of an address
//!    (`2130706433`, `0x7f000001`, `127.1`, `[::ffff:127.0.0.1]`) is the address itself;
//! 2. a host name is resolved once, by [`Resolver`];
//! 3. each address is judged ([`address::refused`], opened by [`Allowlist`]), and a URL with
//!    no acceptable address is refused;
//! 4. the connection goes to the addresses that were judged, and only to them: the client
//!    of the hop resolves nothing itself, so a second DNS answer (rebinding) is never used,
//!    and no proxy from the environment is involved.
//!
//! The VLM and LLM base URLs are configured by the operator and do not pass through here.

pub mod address;
pub mod allowlist;

use std::net::{IpAddr, SocketAddr};
use std::sync::Arc;
use std::time::Duration;

use futures_util::StreamExt as _;
use reqwest::Url;
use reqwest::header::LOCATION;
use reqwest::redirect::Policy;
use url::Host;

pub use allowlist::{Allowlist, AllowlistError};

/// Redirects followed before a fetch is given up.
pub const MAX_REDIRECTS: usize = 5;

#[derive(Debug, thiserror::Error)]
pub enum FetchError {
    #[error("{0}")]
    BadUrl(String),
    /// The URL names, or its host resolves to, an address clients may not reach.
    #[error(
        "{what} is {why}; client-named URLs may not reach internal addresses \
         (limits.image_url_allowlist opens hosts and ranges)"
    )]
    Forbidden { what: String, why: &'static str },
    #[error("could not resolve {host}: {error}")]
    Resolve { host: String, error: String },
    #[error("the server answered {0}")]
    Status(reqwest::StatusCode),
    #[error("more than {MAX_REDIRECTS} redirects")]
    TooManyRedirects,
    #[error("more than limits.max_image_bytes = {0}")]
    TooLarge(usize),
    #[error("no answer within limits.image_url_timeout_ms = {0}")]
    Timeout(u64),
    #[error("{0}")]
    Transport(String),
}

/// Host names to addresses; injectable so that tests can point names at loopback.
#[async_trait::async_trait]
pub trait Resolver: Send + Sync {
    async fn resolve(&self, host: &str, port: u16) -> std::io::Result<Vec<IpAddr>>;
}

/// The system's resolver (`getaddrinfo`).
#[derive(Debug, Default)]
pub struct SystemResolver;

#[async_trait::async_trait]
impl Resolver for SystemResolver {
    async fn resolve(&self, host: &str, port: u16) -> std::io::Result<Vec<IpAddr>> {
        Ok(tokio::net::lookup_host((host, port))
            .await?
            .map(|a| a.ip())
            .collect())
    }
}

/// The resolver of each hop's client: it never resolves, since the hop's one host is
/// pinned to the addresses already judged.
struct NoResolve;

impl reqwest::dns::Resolve for NoResolve {
    fn resolve(&self, name: reqwest::dns::Name) -> reqwest::dns::Resolving {
        let message = format!("{} was not checked before connecting", name.as_str());
        Box::pin(async move { Err(message.into()) })
    }
}

/// How long a fetch may take and how much it may read.
#[derive(Debug, Clone, Copy)]
pub struct FetchLimits {
    pub timeout: Duration,
    pub max_bytes: usize,
}

pub struct GuardedFetcher {
    allowlist: Allowlist,
    resolver: Arc<dyn Resolver>,
    user_agent: String,
}

impl std::fmt::Debug for GuardedFetcher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GuardedFetcher")
            .field("allowlist", &self.allowlist)
            .finish_non_exhaustive()
    }
}

impl GuardedFetcher {
    pub fn new(allowlist: Allowlist) -> Self {
        Self {
            allowlist,
            resolver: Arc::new(SystemResolver),
            user_agent: concat!("t2g/", env!("CARGO_PKG_VERSION")).to_owned(),
        }
    }

    pub fn with_resolver(mut self, resolver: Arc<dyn Resolver>) -> Self {
        self.resolver = resolver;
        self
    }

    fn judge(&self, ip: IpAddr, port: u16) -> Result<(), &'static str> {
        if self.allowlist.opens_addr(ip, port) {
            return Ok(());
        }
        address::refused(ip).map_or(Ok(()), Err)
    }

    fn admit_literal(&self, ip: IpAddr, port: u16) -> Result<Vec<SocketAddr>, FetchError> {
        match self.judge(ip, port) {
            Ok(()) => Ok(vec![SocketAddr::new(ip, port)]),
            Err(why) => Err(FetchError::Forbidden {
                what: ip.to_string(),
                why,
            }),
        }
    }

    /// The addresses `url` may be fetched from, or why it may not: steps 1–3 of the module
    /// docs. Connects nowhere.
    pub async fn admit(&self, url: &Url) -> Result<Vec<SocketAddr>, FetchError> {
        if !matches!(url.scheme(), "http" | "https") {
            return Err(FetchError::BadUrl(format!(
                "only http(s) URLs are fetched, not {}:",
                url.scheme()
            )));
        }
        let port = url
            .port_or_known_default()
            .ok_or_else(|| FetchError::BadUrl("the URL has no port".into()))?;
        let host = url
            .host()
            .ok_or_else(|| FetchError::BadUrl("the URL has no host".into()))?;
        let name = match host {
            Host::Domain(name) => name,
            Host::Ipv4(a) => return self.admit_literal(IpAddr::V4(a), port),
            Host::Ipv6(a) => return self.admit_literal(IpAddr::V6(a), port),
        };
        let resolved =
            self.resolver
                .resolve(name, port)
                .await
                .map_err(|e| FetchError::Resolve {
                    host: name.to_owned(),
                    error: e.to_string(),
                })?;
        if resolved.is_empty() {
            return Err(FetchError::Resolve {
                host: name.to_owned(),
                error: "no addresses".into(),
            });
        }
        let trusted = self.allowlist.opens_host(name, port);
        let mut refusal = None;
        let mut open = Vec::with_capacity(resolved.len());
        for ip in resolved {
            match self.judge(ip, port) {
                Err(why) if !trusted => refusal = refusal.or(Some((ip, why))),
                _ => open.push(SocketAddr::new(ip, port)),
            }
        }
        match (open.is_empty(), refusal) {
            (true, Some((ip, why))) => Err(FetchError::Forbidden {
                what: format!("{name} (resolved to {ip})"),
                why,
            }),
            _ => Ok(open),
        }
    }

    /// The body at `url` after at most [`MAX_REDIRECTS`] redirects, each hop admitted.
    pub async fn fetch(&self, url: &str, limits: FetchLimits) -> Result<Vec<u8>, FetchError> {
        let url = Url::parse(url).map_err(|e| FetchError::BadUrl(format!("not a URL: {e}")))?;
        tokio::time::timeout(limits.timeout, self.follow(url, limits.max_bytes))
            .await
            .map_err(|_| FetchError::Timeout(limits.timeout.as_millis() as u64))?
    }

    async fn follow(&self, mut url: Url, max_bytes: usize) -> Result<Vec<u8>, FetchError> {
        let transport = |e: reqwest::Error| FetchError::Transport(e.without_url().to_string());
        for _ in 0..=MAX_REDIRECTS {
            let addrs = self.admit(&url).await?;
            let mut client = reqwest::Client::builder()
                .user_agent(&self.user_agent)
                .redirect(Policy::none())
                .no_proxy()
                .dns_resolver(Arc::new(NoResolve));
            if let Some(Host::Domain(name)) = url.host() {
                client = client.resolve_to_addrs(name, &addrs);
            }
            let client = client.build().map_err(transport)?;
            let response = client.get(url.clone()).send().await.map_err(transport)?;
            let status = response.status();
            if status.is_redirection() {
                let location = response
                    .headers()
                    .get(LOCATION)
                    .and_then(|v| v.to_str().ok())
                    .ok_or(FetchError::Status(status))?;
                url = url.join(location).map_err(|e| {
                    FetchError::BadUrl(format!("redirect to {location:?}: not a URL: {e}"))
                })?;
                continue;
            }
            if !status.is_success() {
                return Err(FetchError::Status(status));
            }
            if response
                .content_length()
                .is_some_and(|n| n > max_bytes as u64)
            {
                return Err(FetchError::TooLarge(max_bytes));
            }
            let mut bytes = Vec::new();
            let mut stream = response.bytes_stream();
            while let Some(chunk) = stream.next().await {
                let chunk = chunk.map_err(transport)?;
                if bytes.len() + chunk.len() > max_bytes {
                    return Err(FetchError::TooLarge(max_bytes));
                }
                bytes.extend_from_slice(&chunk);
            }
            return Ok(bytes);
        }
        Err(FetchError::TooManyRedirects)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A resolver that must not be asked: literal addresses are judged as they are.
    struct Unreachable;

    #[async_trait::async_trait]
    impl Resolver for Unreachable {
        async fn resolve(&self, host: &str, _: u16) -> std::io::Result<Vec<IpAddr>> {
            panic!("{host} was resolved, but it is a literal address")
        }
    }

    fn fetcher(allow: &[&str]) -> GuardedFetcher {
        GuardedFetcher::new(Allowlist::parse(allow).expect("allowlist"))
            .with_resolver(Arc::new(Unreachable))
    }

    async fn verdict(f: &GuardedFetcher, url: &str) -> Result<Vec<SocketAddr>, FetchError> {
        f.admit(&Url::parse(url).expect("a URL")).await
    }

    /// Every spelling of an internal address is refused without a connection or a lookup.
    #[tokio::test]
    async fn every_spelling_of_an_internal_address_is_refused() {
        let f = fetcher(&[]);
        for (url, addr) in [
            ("http://127.0.0.1/x.png", "127.0.0.1"),
            ("http://[::1]:8080/x.png", "::1"),
            ("http://0.0.0.0/", "0.0.0.0"),
            ("http://2130706433/", "127.0.0.1"),
            ("http://127.1/", "127.0.0.1"),
            ("http://0x7f000001/", "127.0.0.1"),
            ("http://0x7f.0.0.1/", "127.0.0.1"),
            ("http://017700000001/", "127.0.0.1"),
            ("http://[::ffff:127.0.0.1]/", "::ffff:127.0.0.1"),
            ("http://127.0.0.1./", "127.0.0.1"),
            (
                "http://169.254.169.254/latest/meta-data/",
                "169.254.169.254",
            ),
            ("http://2852039166/", "169.254.169.254"),
            ("http://[::ffff:a9fe:a9fe]/", "::ffff:169.254.169.254"),
            ("http://10.0.0.1/", "10.0.0.1"),
            ("http://012.0.0.1/", "10.0.0.1"),
            ("http://[fd00::1]/", "fd00::1"),
            ("http://100.64.0.1/", "100.64.0.1"),
            ("https://[fe80::1]/", "fe80::1"),
        ] {
            match verdict(&f, url).await {
                Err(FetchError::Forbidden { what, .. }) => assert_eq!(what, addr, "{url}"),
                other => panic!("{url}: {other:?}"),
            }
        }
    }

    #[tokio::test]
    async fn schemes_other_than_http_are_refused() {
        let f = fetcher(&[]);
        for url in [
            "file:///etc/passwd",
            "ftp://93.184.216.34/x",
            "gopher://127.0.0.1:70/",
        ] {
            assert!(
                matches!(verdict(&f, url).await, Err(FetchError::BadUrl(_))),
                "{url}"
            );
        }
    }

    #[tokio::test]
    async fn the_allowlist_opens_ranges_on_their_ports() {
        let f = fetcher(&["127.0.0.2/32", "10.9.0.0/16:8080"]);
        assert!(verdict(&f, "http://127.0.0.2:9/x").await.is_ok());
        assert!(verdict(&f, "http://[::ffff:127.0.0.2]:9/x").await.is_ok());
        assert!(verdict(&f, "http://10.9.1.1:8080/x").await.is_ok());
        assert!(matches!(
            verdict(&f, "http://10.9.1.1/x").await,
            Err(FetchError::Forbidden { .. })
        ));
        assert!(matches!(
            verdict(&f, "http://127.0.0.1:9/x").await,
            Err(FetchError::Forbidden { .. })
        ));
        // A public literal passes with no lookup.
        let ok = verdict(&f, "https://93.184.216.34/x")
            .await
            .expect("public");
        assert_eq!(ok, vec!["93.184.216.34:443".parse().expect("addr")]);
    }
}
