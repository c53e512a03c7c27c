//! Host names without glibc's NSS: a static binary must not call `getaddrinfo`.
//!
//! A host is an IP literal, `localhost`, a name in `/etc/hosts`, or a name the DNS
//! servers of `/etc/resolv.conf` know (search domains and `ndots` as the file says, so a
//! pod's `rosmaster.lab.svc` resolves as in any other program). The DNS client is
//! hickory's, in Rust, so the binary stays static.

use std::io;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::OnceLock;

use hickory_resolver::config::{NameServerConfigGroup, ResolverConfig};
use hickory_resolver::name_server::TokioConnectionProvider;
use hickory_resolver::{Resolver, TokioResolver};

static DNS: OnceLock<Result<TokioResolver, String>> = OnceLock::new();

fn dns() -> Result<&'static TokioResolver, io::Error> {
    DNS.get_or_init(|| {
        Resolver::builder_tokio()
            .map(|b| b.build())
            .map_err(|e| format!("no DNS configuration in /etc/resolv.conf: {e}"))
    })
    .as_ref()
    .map_err(|e| io::Error::new(io::ErrorKind::NotFound, e.clone()))
}

/// Sends the DNS queries of this process to `servers` instead of `/etc/resolv.conf`'s
/// (no search domains). Only before the first name is resolved; false if too late.
pub fn use_nameservers(servers: &[SocketAddr]) -> bool {
    let mut group = NameServerConfigGroup::new();
    for s in servers {
        group.merge(NameServerConfigGroup::from_ips_clear(&[s.ip()], s.port(), true));
    }
    let config = ResolverConfig::from_parts(None, vec![], group);
    let resolver = Resolver::builder_with_config(config, TokioConnectionProvider::default()).build();
    DNS.set(Ok(resolver)).is_ok()
}

/// Resolves `host` without NSS: a literal, `localhost`, `/etc/hosts`, then DNS.
pub async fn resolve(host: &str, port: u16) -> io::Result<SocketAddr> {
    if let Some(addr) = resolve_locally(host, port) {
        return Ok(addr);
    }
    let not_found = |why: String| {
        io::Error::new(
            io::ErrorKind::NotFound,
            format!("cannot resolve host {host:?}: {why}; give the peer a ROS_IP, or list the name in /etc/hosts"),
        )
    };
    let answer = dns()
        .map_err(|e| not_found(e.to_string()))?
        .lookup_ip(host)
        .await
        .map_err(|e| not_found(e.to_string()))?;
    let mut ips: Vec<IpAddr> = answer.iter().collect();
    ips.sort_by_key(|ip| !ip.is_ipv4());
    ips.first()
        .map(|ip| SocketAddr::new(*ip, port))
        .ok_or_else(|| not_found("no address in the answer".into()))
}

/// What resolves without a DNS query: IP literals, `localhost`, `/etc/hosts`.
pub fn resolve_locally(host: &str, port: u16) -> Option<SocketAddr> {
    if let Ok(ip) = host.parse::<IpAddr>() {
        return Some(SocketAddr::new(ip, port));
    }
    if host.eq_ignore_ascii_case("localhost") {
        return Some(SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), port));
    }
    let hosts = std::fs::read_to_string("/etc/hosts").unwrap_or_default();
    lookup_hosts(&hosts, host).map(|ip| SocketAddr::new(ip, port))
}

/// Finds `name` in the text of an `/etc/hosts` file, preferring IPv4.
pub fn lookup_hosts(hosts: &str, name: &str) -> Option<IpAddr> {
    let mut found: Vec<IpAddr> = hosts
        .lines()
        .filter_map(|l| {
            let l = l.split('#').next().unwrap_or("");
            let mut words = l.split_whitespace();
            let ip: IpAddr = words.next()?.parse().ok()?;
            words.any(|w| w.eq_ignore_ascii_case(name)).then_some(ip)
        })
        .collect();
    found.sort_by_key(|ip| !ip.is_ipv4());
    found.into_iter().next()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn literals_localhost_and_hosts_file() {
        assert_eq!(
            resolve_locally("10.1.2.3", 5),
            Some("10.1.2.3:5".parse().unwrap_or_else(|_| unreachable!()))
        );
        assert!(resolve_locally("localhost", 5).is_some_and(|a| a.ip().is_loopback()));
        let hosts = "127.0.0.1 localhost\n::1 uav1\n10.0.0.7 uav1 uav1.lan # the UAV\n";
        assert_eq!(
            lookup_hosts(hosts, "uav1"),
            Some("10.0.0.7".parse().unwrap_or_else(|_| unreachable!()))
        );
        assert_eq!(
            lookup_hosts(hosts, "UAV1.lan"),
            Some("10.0.0.7".parse().unwrap_or_else(|_| unreachable!()))
        );
        assert_eq!(lookup_hosts(hosts, "nope"), None);
    }
}
