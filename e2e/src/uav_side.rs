//! What the UAV saw, read from a flight's report directory, and what each controller says
//! of its handovers: the measurements behind every claim about commands.

use std::net::{IpAddr, SocketAddr};
use std::path::Path;

use kube::ResourceExt;
use serde_json::Value;

use crate::{TestNamespace, http, mpc_pods};

/// One command as it arrived on the UAV (a row of `commands.csv`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Arrival {
    /// Flight time of the arrival, s.
    pub t: f64,
    pub seq: u64,
    /// The command's header stamp, s since the Unix epoch.
    pub stamp: f64,
}

/// The commands as they arrived on the UAV, in order.
pub fn arrivals(report: &Path) -> anyhow::Result<Vec<Arrival>> {
    let text = std::fs::read_to_string(report.join("commands.csv"))?;
    Ok(text
        .lines()
        .skip(1)
        .filter_map(|l| {
            let mut f = l.split(',');
            Some(Arrival {
                t: f.next()?.parse().ok()?,
                seq: f.next()?.parse().ok()?,
                stamp: f.next()?.parse().ok()?,
            })
        })
        .collect())
}

/// The flight's t = 0, s since the Unix epoch, from its log.
pub fn flight_start(report: &Path) -> anyhow::Result<f64> {
    let log: Value = serde_json::from_str(&std::fs::read_to_string(report.join("log.json"))?)?;
    let started = log["meta"]["started_unix_s"].as_f64().unwrap_or(f64::NAN);
    anyhow::ensure!(started.is_finite() && started > 0.0, "log.json has no start time");
    Ok(started)
}

/// The gap at the UAV where command changed hands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Switch {
    /// Between the last arrival before the switch and the first after it, ms.
    pub gap_ms: f64,
    pub seq_before: u64,
    pub seq_after: u64,
    /// Flight time of the first arrival after the switch, s.
    pub t: f64,
}

/// The switch at `at_unix`: before the first arrival stamped at or after it (the
/// incoming's first command carries exactly that stamp; a reclaim publishes right after
/// it).
pub fn switch_at(arrivals: &[Arrival], at_unix: f64) -> Option<Switch> {
    let i = arrivals.iter().position(|a| a.stamp >= at_unix - 0.000_5)?;
    let (prev, next) = (arrivals.get(i.checked_sub(1)?)?, arrivals[i]);
    Some(Switch {
        gap_ms: ((next.t - prev.t) * 1e6).round() / 1e3,
        seq_before: prev.seq,
        seq_after: next.seq,
        t: next.t,
    })
}

/// What each MPC pod of MpcController `name` says on `/status` (pod, revision, report),
/// read at the node's address and the pod's slot port; pods that do not answer have
/// `Value::Null`.
pub async fn controller_reports(
    ns: &TestNamespace,
    name: &str,
    node: IpAddr,
    metrics_port: u16,
) -> anyhow::Result<Vec<(String, String, Value)>> {
    let mut out = Vec::new();
    for pod in mpc_pods(ns, name).await? {
        let rev = pod.labels().get("edgempc.io/revision").cloned().unwrap_or_default();
        let slot: Option<u16> = pod.labels().get("edgempc.io/slot").and_then(|v| v.parse().ok());
        let running = pod.status.as_ref().and_then(|st| st.phase.as_deref()) == Some("Running");
        // The pod's own node (a second node has its own address), else `node`.
        let host: IpAddr = pod
            .status
            .as_ref()
            .and_then(|st| st.host_ip.as_deref())
            .and_then(|h| h.parse().ok())
            .unwrap_or(node);
        let report = match slot {
            Some(slot) if running && pod.metadata.deletion_timestamp.is_none() => {
                let addr = SocketAddr::new(host, metrics_port + slot);
                match http(addr, "GET", "/status", "text/plain", "").await {
                    Ok((200, body)) => serde_json::from_str(&body).unwrap_or(Value::Null),
                    _ => Value::Null,
                }
            }
            _ => Value::Null,
        };
        out.push((pod.name_any(), rev, report));
    }
    Ok(out)
}

/// When a controller's `/status` says its last handover (at `term` or later, of `side`:
/// incoming, outgoing, reclaimed) happened, s since the Unix epoch.
pub fn handover_at(report: &Value, side: &str, term: u64) -> Option<f64> {
    let h = &report["last_handover"];
    (h["side"] == side && h["term"].as_u64().is_some_and(|t| t >= term))
        .then(|| h["at_ns"].as_i64().map(|ns| ns as f64 / 1e9))
        .flatten()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arr(rows: &[(f64, u64, f64)]) -> Vec<Arrival> {
        rows.iter().map(|&(t, seq, stamp)| Arrival { t, seq, stamp }).collect()
    }

    #[test]
    fn the_switch_is_before_the_first_command_stamped_at_it() {
        let a = arr(&[
            (1.000, 7, 100.000),
            (1.010, 8, 100.010),
            (1.031, 9, 100.030),
            (1.040, 10, 100.040),
        ]);
        let s = switch_at(&a, 100.030).expect("a switch");
        assert_eq!((s.gap_ms, s.seq_before, s.seq_after, s.t), (21.0, 8, 9, 1.031));
        assert_eq!(switch_at(&a, 100.000), None, "no arrival before the first");
        assert_eq!(switch_at(&a, 101.0), None, "nothing stamped after the flight");
    }

    #[test]
    fn handover_at_reads_the_side_and_term() {
        let r = serde_json::json!({"last_handover": {"side": "incoming", "term": 3, "at_ns": 1_500_000_000i64}});
        assert_eq!(handover_at(&r, "incoming", 3), Some(1.5));
        assert_eq!(handover_at(&r, "incoming", 2), Some(1.5));
        assert_eq!(handover_at(&r, "incoming", 4), None);
        assert_eq!(handover_at(&r, "reclaimed", 3), None);
    }
}
