//! Host names without glibc's NSS: a static binary must not call `getaddrinfo`.
//!
//! A host is an IP literal, `localhost`, or a name found in `/etc/hosts`. ROS peers on
//! other machines should set `ROS_IP` (or a `ROS_HOSTNAME` listed in `/etc/hosts`).

use std::io;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};

/// Resolves `host` to an address without DNS.
pub fn resolve(host: &str, port: u16) -> io::Result<SocketAddr> {
    if let Ok(ip) = host.parse::<IpAddr>() {
        return Ok(SocketAddr::new(ip, port));
    }
    if host.eq_ignore_ascii_case("localhost") {
        return Ok(SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), port));
    }
    let hosts = std::fs::read_to_string("/etc/hosts").unwrap_or_default();
    lookup_hosts(&hosts, host)
        .map(|ip| SocketAddr::new(ip, port))
        .ok_or_else(|| {
            io::Error::new(
                io::ErrorKind::NotFound,
                format!(
                    "cannot resolve host {host:?} without DNS: give the peer a ROS_IP, or list the name in /etc/hosts"
                ),
            )
        })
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
            resolve("10.1.2.3", 5).ok(),
            Some("10.1.2.3:5".parse().unwrap_or_else(|_| unreachable!()))
        );
        assert!(resolve("localhost", 5).is_ok_and(|a| a.ip().is_loopback()));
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
