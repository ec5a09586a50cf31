//! Which IP addresses a client-named URL may never reach: everything that is not a public
//! unicast address. A service that fetches what clients name would otherwise be a proxy into
//! its own network: its loopback admin ports, the LAN behind it, and the cloud metadata
//! endpoint that hands out credentials.

use std::net::{IpAddr, Ipv4Addr, Ipv6Addr};
use std::sync::LazyLock;

use ipnet::IpNet;

/// Ranges refused, most specific first (the first match names the reason). Sources: the
/// IANA IPv4 and IPv6 special-purpose address registries (RFC 6890 and successors), plus
/// the cloud providers' metadata addresses.
const REFUSED: &[(&str, &str)] = &[
    // Cloud metadata: AWS, GCP, Azure, OpenStack; Alibaba; Oracle; AWS over IPv6.
    ("169.254.169.254/32", "a cloud metadata address"),
    ("100.100.100.200/32", "a cloud metadata address"),
    ("192.0.0.192/32", "a cloud metadata address"),
    ("fd00:ec2::254/128", "a cloud metadata address"),
    ("0.0.0.0/8", "an unspecified (\"this network\") address"),
    ("127.0.0.0/8", "a loopback address"),
    ("10.0.0.0/8", "a private address"),
    ("172.16.0.0/12", "a private address"),
    ("192.168.0.0/16", "a private address"),
    ("100.64.0.0/10", "a carrier-grade NAT (shared) address"),
    ("169.254.0.0/16", "a link-local address"),
    ("192.0.0.0/24", "a reserved (IETF protocol) address"),
    ("192.0.2.0/24", "a documentation address"),
    ("198.51.100.0/24", "a documentation address"),
    ("203.0.113.0/24", "a documentation address"),
    ("198.18.0.0/15", "a benchmarking address"),
    ("192.88.99.0/24", "a reserved (6to4 relay) address"),
    ("224.0.0.0/4", "a multicast address"),
    ("255.255.255.255/32", "the broadcast address"),
    ("240.0.0.0/4", "a reserved address"),
    ("::/128", "an unspecified address"),
    ("::1/128", "a loopback address"),
    // IPv4-compatible addresses (deprecated) can spell any IPv4 address, loopback included.
    ("::/96", "a reserved (IPv4-compatible) address"),
    ("64:ff9b:1::/48", "a private (local NAT64) address"),
    ("100::/64", "a reserved (discard) address"),
    // Teredo tunnels to an address nobody here can check.
    ("2001::/32", "a reserved (Teredo) address"),
    ("2001:db8::/32", "a documentation address"),
    ("2001:10::/28", "a reserved (ORCHID) address"),
    ("fc00::/7", "a unique-local address"),
    ("fe80::/10", "a link-local address"),
    ("fec0::/10", "a site-local address"),
    ("ff00::/8", "a multicast address"),
];

static TABLE: LazyLock<Vec<(IpNet, &'static str)>> = LazyLock::new(|| {
    REFUSED
        .iter()
        .map(|(net, why)| (net.parse().expect("the table's ranges parse"), *why))
        .collect()
});

/// The IPv4 address an IPv6 address stands for, where connecting to it reaches that IPv4
/// address: IPv4-mapped (`::ffff:a.b.c.d`), NAT64 (`64:ff9b::a.b.c.d`) and 6to4
/// (`2002:aabb:ccdd::`).
pub fn embedded_ipv4(ip: Ipv6Addr) -> Option<Ipv4Addr> {
    if let Some(v4) = ip.to_ipv4_mapped() {
        return Some(v4);
    }
    let s = ip.segments();
    let [a, b, c, d] = ip.octets()[12..16] else {
        return None;
    };
    if s[..6] == [0x64, 0xff9b, 0, 0, 0, 0] {
        return Some(Ipv4Addr::new(a, b, c, d));
    }
    if s[0] == 0x2002 {
        let [_, _, a, b, c, d, ..] = ip.octets();
        return Some(Ipv4Addr::new(a, b, c, d));
    }
    None
}

/// The address itself, or the IPv4 address it embeds (see [`embedded_ipv4`]): what a
/// connection to `ip` reaches, and what allowlists and the refusal table are matched on.
pub fn canonical(ip: IpAddr) -> IpAddr {
    match ip {
        IpAddr::V6(v6) => embedded_ipv4(v6).map_or(ip, IpAddr::V4),
        v4 => v4,
    }
}

/// Why a client-named URL may not reach `ip`, or `None` for a public unicast address.
pub fn refused(ip: IpAddr) -> Option<&'static str> {
    let ip = canonical(ip);
    TABLE
        .iter()
        .find(|(net, _)| net.contains(&ip))
        .map(|(_, why)| *why)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn why(text: &str) -> Option<&'static str> {
        refused(text.parse().expect("an address"))
    }

    #[test]
    fn internal_addresses_are_refused() {
        for (addr, reason) in [
            ("169.254.169.254", "a cloud metadata address"),
            ("100.100.100.200", "a cloud metadata address"),
            ("fd00:ec2::254", "a cloud metadata address"),
            ("10.0.0.1", "a private address"),
            ("172.31.255.255", "a private address"),
            ("192.168.1.1", "a private address"),
            ("127.0.0.1", "a loopback address"),
            ("127.255.0.9", "a loopback address"),
            ("::1", "a loopback address"),
            ("0.0.0.0", "an unspecified (\"this network\") address"),
            ("::", "an unspecified address"),
            ("100.64.0.1", "a carrier-grade NAT (shared) address"),
            ("169.254.10.1", "a link-local address"),
            ("fe80::1", "a link-local address"),
            ("fd00::1", "a unique-local address"),
            ("fc00::1", "a unique-local address"),
            ("224.0.0.251", "a multicast address"),
            ("ff02::1", "a multicast address"),
            ("255.255.255.255", "the broadcast address"),
            ("240.0.0.1", "a reserved address"),
        ] {
            assert_eq!(why(addr), Some(reason), "{addr}");
        }
    }

    #[test]
    fn ipv6_spellings_of_ipv4_are_judged_as_ipv4() {
        assert_eq!(why("::ffff:127.0.0.1"), Some("a loopback address"));
        assert_eq!(why("::ffff:7f00:1"), Some("a loopback address"));
        assert_eq!(
            why("::ffff:169.254.169.254"),
            Some("a cloud metadata address")
        );
        assert_eq!(why("64:ff9b::10.0.0.1"), Some("a private address"));
        assert_eq!(why("2002:7f00:1::"), Some("a loopback address"));
        assert_eq!(
            why("::127.0.0.1"),
            Some("a reserved (IPv4-compatible) address")
        );
        // A public IPv4 address behind NAT64 or mapped stays public.
        assert_eq!(why("::ffff:93.184.216.34"), None);
        assert_eq!(why("64:ff9b::93.184.216.34"), None);
    }

    #[test]
    fn public_addresses_pass() {
        for addr in [
            "93.184.216.34",
            "8.8.8.8",
            "1.1.1.1",
            "100.128.0.1",
            "172.32.0.1",
            "2606:4700:4700::1111",
            "2a00:1450:4001::200e",
        ] {
            assert_eq!(why(addr), None, "{addr}");
        }
    }
}
