//! `limits.image_url_allowlist`: hosts and address ranges an operator opens to `image_url`
//! frames although they are internal (an image store on the LAN, say).
//!
//! Entries, each with an optional port (without one, every port is open):
//! - a host name, `images.internal` or `images.internal:8443`: the name is trusted, and so
//!   is every address it resolves to;
//! - an address or a CIDR range, `10.1.2.3`, `10.1.0.0/16:8080`, `fd12::/16`,
//!   `[fd12::/16]:8080`: addresses in it are open, however the URL spelled them.

use std::net::IpAddr;
use std::str::FromStr;

use ipnet::IpNet;

use super::address::canonical;

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("limits.image_url_allowlist entry {entry:?}: {why}")]
pub struct AllowlistError {
    entry: String,
    why: &'static str,
}

#[derive(Debug, Clone, PartialEq, Eq)]
enum Target {
    Host(String),
    Net(IpNet),
}

#[derive(Debug, Clone, PartialEq, Eq)]
struct Entry {
    target: Target,
    port: Option<u16>,
}

/// Normalised for comparison: lower case, no trailing dot.
fn host_key(host: &str) -> String {
    host.trim_end_matches('.').to_ascii_lowercase()
}

fn net(text: &str) -> Option<IpNet> {
    text.parse::<IpNet>()
        .ok()
        .or_else(|| text.parse::<IpAddr>().ok().map(IpNet::from))
        .map(|n| match n {
            // `::ffff:10.0.0.0/104` and `10.0.0.0/8` open the same addresses.
            IpNet::V6(v6) => match (canonical(IpAddr::V6(v6.network())), v6.prefix_len()) {
                (IpAddr::V4(v4), len) if len >= 96 => {
                    IpNet::V4(ipnet::Ipv4Net::new(v4, len - 96).unwrap_or_else(|_| v4.into()))
                }
                _ => n,
            },
            v4 => v4,
        })
        .map(|n| n.trunc())
}

impl FromStr for Entry {
    type Err = AllowlistError;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let error = |why| AllowlistError {
            entry: text.to_owned(),
            why,
        };
        let text = text.trim();
        if text.is_empty() {
            return Err(error("empty"));
        }
        let port = |p: &str| {
            p.parse::<u16>()
                .map_err(|_| error("the port is not 0-65535"))
        };
        // `[v6 or v6/len]` with an optional `:port`.
        if let Some(rest) = text.strip_prefix('[') {
            let (inner, after) = rest
                .split_once(']')
                .ok_or_else(|| error("no closing ']'"))?;
            let port = match after {
                "" => None,
                p => Some(port(
                    p.strip_prefix(':')
                        .ok_or_else(|| error("expected ':port' after ']'"))?,
                )?),
            };
            let target = Target::Net(net(inner).ok_or_else(|| error("not an IPv6 address"))?);
            return Ok(Self { target, port });
        }
        // A bare address or range, IPv6 included (several colons, no port possible).
        if let Some(n) = net(text) {
            return Ok(Self {
                target: Target::Net(n),
                port: None,
            });
        }
        let (base, port) = match text.rsplit_once(':') {
            Some((base, p)) => (base, Some(port(p)?)),
            None => (text, None),
        };
        if let Some(n) = net(base) {
            return Ok(Self {
                target: Target::Net(n),
                port,
            });
        }
        let valid = !base.is_empty()
            && base.len() <= 253
            && base.split('.').filter(|l| !l.is_empty()).all(|l| {
                l.len() <= 63 && l.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-')
            });
        if !valid || base.contains('/') {
            return Err(error("neither a host name nor an address or CIDR range"));
        }
        Ok(Self {
            target: Target::Host(host_key(base)),
            port,
        })
    }
}

/// The parsed allowlist; empty opens nothing.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Allowlist(Vec<Entry>);

impl Allowlist {
    pub fn parse<S: AsRef<str>>(entries: &[S]) -> Result<Self, AllowlistError> {
        entries
            .iter()
            .map(|e| e.as_ref().parse())
            .collect::<Result<_, _>>()
            .map(Self)
    }

    fn port_open(entry: &Entry, port: u16) -> bool {
        entry.port.is_none_or(|p| p == port)
    }

    /// Whether the host name `host` is trusted on `port`, whatever it resolves to.
    pub fn opens_host(&self, host: &str, port: u16) -> bool {
        let key = host_key(host);
        self.0
            .iter()
            .any(|e| matches!(&e.target, Target::Host(h) if *h == key) && Self::port_open(e, port))
    }

    /// Whether `ip` (in any spelling) is open on `port`.
    pub fn opens_addr(&self, ip: IpAddr, port: u16) -> bool {
        let ip = canonical(ip);
        self.0.iter().any(|e| {
            matches!(&e.target, Target::Net(n) if n.contains(&ip)) && Self::port_open(e, port)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn list(entries: &[&str]) -> Allowlist {
        Allowlist::parse(entries).expect("a valid allowlist")
    }

    fn ip(text: &str) -> IpAddr {
        text.parse().expect("an address")
    }

    #[test]
    fn ranges_open_their_addresses_on_their_ports() {
        let l = list(&[
            "10.1.0.0/16:8080",
            "127.0.0.2/32",
            "[fd12::/16]:443",
            "fd34::1",
        ]);
        assert!(l.opens_addr(ip("10.1.200.3"), 8080));
        assert!(!l.opens_addr(ip("10.1.200.3"), 80));
        assert!(!l.opens_addr(ip("10.2.0.1"), 8080));
        assert!(l.opens_addr(ip("127.0.0.2"), 1));
        assert!(!l.opens_addr(ip("127.0.0.1"), 1));
        // The IPv4-mapped spelling is the same address.
        assert!(l.opens_addr(ip("::ffff:127.0.0.2"), 9));
        assert!(l.opens_addr(ip("fd12::9"), 443));
        assert!(!l.opens_addr(ip("fd12::9"), 80));
        assert!(l.opens_addr(ip("fd34::1"), 80));
        assert!(!l.opens_host("10.1.0.1", 8080));
    }

    #[test]
    fn hosts_match_by_name_and_port() {
        let l = list(&["Images.Internal", "cdn.lan:8443"]);
        assert!(l.opens_host("images.internal", 80));
        assert!(l.opens_host("images.internal.", 443));
        assert!(l.opens_host("cdn.lan", 8443));
        assert!(!l.opens_host("cdn.lan", 443));
        assert!(!l.opens_host("evil.images.internal", 80));
        assert!(!l.opens_addr(ip("10.0.0.1"), 80));
    }

    #[test]
    fn bad_entries_are_named() {
        for bad in ["", "10.0.0.0/33", "host:99999", "[fd00::/8", "a b", "x/y"] {
            let e = Allowlist::parse(&[bad]).expect_err(bad);
            assert!(e.to_string().contains("image_url_allowlist"), "{e}");
        }
    }
}
