//! The JSON status the controller serves on `/status`, parsed by the operator for its SLO
//! analysis.
//!
//! The schema is stable: fields are only ever added, never renamed or removed.
//!
//! ```json
//! {
//!   "revision": "abc123",            // EDGE_MPC_REVISION of the pod, "" when unset
//!   "uav": "hummingbird",
//!   "window_seconds": 10.0,          // the quantiles below cover the last window_seconds
//!   "uplink":    {"samples": 1000, "p50_ms": 0.21, "p99_ms": 0.48, "max_ms": 0.9},  // d1
//!   "execution": {"samples": 1000, "p50_ms": 0.30, "p99_ms": 0.61, "max_ms": 1.2},  // d2
//!   "downlink":  {"samples": 0, "p50_ms": null, "p99_ms": null, "max_ms": null},    // d3
//!   "solve":     {"samples": 1000, ...},   // the solver's own time, part of d2
//!   "steps": 1000, "deadline_misses": 2, "deadline_miss_ratio": 0.002,   // in the window
//!   "uav_link": {"state_arriving": true, "last_state_age_ms": 3.1},
//!   "ros": {"registered": true, "node": "/hummingbird/edge_mpc_controller",
//!           "connections": [{"topic": "...", "direction": "in", "peer": "...", "nodelay_requested": true, "nodelay": true}]},
//!   "solver": {"last_status": "solved", "last_iterations": 5},
//!   "cpu": {"user_seconds": 12.3, "system_seconds": 1.2},   // of the whole process, since start
//!   "counters": {"steps_total": 123456, ...},               // since start
//!   "role": "active", "term": 3,        // commanding or shadow; the handover term
//!   "last_handover": {"side": "incoming", "term": 3, "peer_revision": "...", "gap_ms": 10.1, "at_ns": ...},
//!   "standby": {"armed": true, "guarded_term": 3, "failover_after_ms": 30.0, "held_for_ms": null,
//!               "last_command_age_ms": 4.2, "unable": null},
//!   "last_failover": {"term": 4, "first_seq": 1204, "last_seen_seq": 1200, "silence_ms": 31.0, ...},
//!   "quality": {"tracking_error": {"samples": 1000, "p50_m": 0.01, "p99_m": 0.03, "max_m": 0.04},
//!               "fallbacks": 0, "fallback_ratio": 0.0, "solver_failures": 0, "solver_failure_ratio": 0.0}
//! }
//! ```
//!
//! Quantiles are exact (nearest rank over every sample in the window, see
//! [`nearest_rank`]) and `null` when the window holds no sample.

use serde::{Deserialize, Serialize};

/// The whole `/status` document.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct StatusReport {
    /// The revision the pod runs, from the `EDGE_MPC_REVISION` environment variable.
    pub revision: String,
    /// Name of the UAV (`uav.name` of the config).
    pub uav: String,
    /// Length of the window the quantiles and windowed counts cover.
    pub window_seconds: f64,
    /// d1: arrival of a state at the controller minus its `header.stamp`.
    pub uplink: DelaySummary,
    /// d2: start of a control step to the publication of its command.
    pub execution: DelaySummary,
    /// d3: arrival of a command at the UAV minus its `header.stamp`, from the latency feedback topic.
    pub downlink: DelaySummary,
    /// Time the solver took, part of d2.
    pub solve: DelaySummary,
    /// Control steps in the window.
    pub steps: u64,
    /// Steps in the window whose command was published after the step's deadline
    /// (its scheduled start plus one control period).
    pub deadline_misses: u64,
    /// `deadline_misses / steps`, 0 when there was no step.
    pub deadline_miss_ratio: f64,
    /// Whether the UAV's state is arriving.
    pub uav_link: UavLink,
    /// Registration with the ROS master.
    pub ros: RosLink,
    /// The last solve.
    pub solver: SolverSummary,
    /// CPU time of the controller process since it started.
    pub cpu: CpuTime,
    /// Counters since the process started.
    pub counters: Counters,
    /// Whether it commands the UAV (`active`) or runs in shadow (`shadow`).
    #[serde(default)]
    pub role: crate::handover::Role,
    /// The highest command term it has taken part in (0: none yet).
    #[serde(default)]
    pub term: u64,
    /// The last handover it took part in.
    #[serde(default)]
    pub last_handover: Option<crate::handover::HandoverRecord>,
    /// Control quality over the window: the distance between the state and the
    /// reference at the state's time, and the share of steps that did not send a fresh
    /// solution.
    #[serde(default)]
    pub quality: Quality,
    /// Its standby side: armed or not, and whether it could take command now.
    #[serde(default)]
    pub standby: crate::standby::StandbyState,
    /// The last failover it made (it took command as the armed standby).
    #[serde(default)]
    pub last_failover: Option<crate::standby::FailoverRecord>,
}

/// Control quality over the window.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct Quality {
    /// Steps in the window that had a fresh state to solve for: the samples of both ratios.
    #[serde(default)]
    pub steps_with_state: u64,
    /// Euclidean distance between each state's position and the reference at its stamp.
    pub tracking_error: DistanceSummary,
    /// Steps in the window with a fresh state that sent the previous plan's input or a hover.
    pub fallbacks: u64,
    /// `fallbacks / steps_with_state`, 0 without such steps.
    pub fallback_ratio: f64,
    /// Steps in the window whose solve did not end `solved` (failed, or hit a limit).
    pub solver_failures: u64,
    /// `solver_failures / steps_with_state`, 0 without such steps.
    pub solver_failure_ratio: f64,
}

/// Exact quantiles of a distance over the window, in metres.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct DistanceSummary {
    pub samples: u64,
    pub p50_m: Option<f64>,
    pub p99_m: Option<f64>,
    pub max_m: Option<f64>,
}

impl DistanceSummary {
    /// Summarises samples given in metres.
    pub fn from_metres(samples: &[f64]) -> Self {
        let mut sorted: Vec<f64> = samples.iter().copied().filter(|v| !v.is_nan()).collect();
        sorted.sort_by(f64::total_cmp);
        Self {
            samples: sorted.len() as u64,
            p50_m: nearest_rank(&sorted, 0.5),
            p99_m: nearest_rank(&sorted, 0.99),
            max_m: nearest_rank(&sorted, 1.0),
        }
    }
}

/// Exact quantiles of one delay over the window, in milliseconds.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct DelaySummary {
    /// Number of samples in the window.
    pub samples: u64,
    /// Median, `null` without samples.
    pub p50_ms: Option<f64>,
    /// 99th percentile (nearest rank), `null` without samples.
    pub p99_ms: Option<f64>,
    /// Largest sample, `null` without samples.
    pub max_ms: Option<f64>,
}

impl DelaySummary {
    /// Summarises samples given in seconds.
    pub fn from_seconds(samples: &[f64]) -> Self {
        let mut sorted: Vec<f64> = samples.iter().copied().filter(|v| !v.is_nan()).collect();
        sorted.sort_by(f64::total_cmp);
        let ms = |q: f64| nearest_rank(&sorted, q).map(|s| s * 1e3);
        Self {
            samples: sorted.len() as u64,
            p50_ms: ms(0.5),
            p99_ms: ms(0.99),
            max_ms: ms(1.0),
        }
    }
}

/// The nearest-rank quantile of sorted samples: the smallest sample with at least a
/// fraction `q` of the samples at or below it. `None` for no samples.
pub fn nearest_rank(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let rank = (q * sorted.len() as f64).ceil() as usize;
    Some(sorted[rank.clamp(1, sorted.len()) - 1])
}

/// Whether the UAV's state is arriving.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct UavLink {
    /// A state arrived within the stale-state age (`runtime.staleStateAfter`).
    pub state_arriving: bool,
    /// Time since the last state arrived, `null` before the first.
    pub last_state_age_ms: Option<f64>,
}

/// Registration with the ROS master.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct RosLink {
    /// Registered with a reachable master.
    pub registered: bool,
    /// The node's ROS name.
    pub node: String,
    /// The TCPROS connections open now.
    #[serde(default)]
    pub connections: Vec<RosConnection>,
}

/// One TCPROS connection of the controller.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct RosConnection {
    /// The topic.
    pub topic: String,
    /// `in` (the controller subscribes) or `out` (it publishes).
    pub direction: String,
    /// The peer: its caller id (out) or its XML-RPC URI (in).
    pub peer: String,
    /// TCP_NODELAY was asked for in the connection header (by the peer for `out`, by the controller for `in`).
    pub nodelay_requested: bool,
    /// TCP_NODELAY as read back from the controller's socket.
    pub nodelay: bool,
}

/// The last solve.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct SolverSummary {
    /// `solved`, `max_iterations`, `time_limit`, `infeasible`, `numerical_error`, `error`, or `none` before the first.
    pub last_status: String,
    /// Iterations of the last solve.
    pub last_iterations: u32,
}

/// CPU time of the process.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct CpuTime {
    /// User-mode CPU seconds.
    pub user_seconds: f64,
    /// Kernel-mode CPU seconds.
    pub system_seconds: f64,
}

/// Counters since the process started.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct Counters {
    /// Control steps run.
    pub steps_total: u64,
    /// Steps that missed their deadline.
    pub deadline_misses_total: u64,
    /// Commands published.
    pub commands_total: u64,
    /// States (odometry messages) accepted.
    pub states_total: u64,
    /// Steps that found the state stale (or absent) and commanded a hover.
    pub stale_states_total: u64,
    /// Steps that commanded a hover for any reason (stale or non-finite state, no usable plan).
    pub hover_commands_total: u64,
    /// Steps that sent the previous plan's next input because the solve failed or overran.
    pub fallbacks_total: u64,
    /// Solves that failed (error, infeasible, numerical error) or hit the time limit.
    pub solver_failures_total: u64,
    /// Solves that took longer than the solve budget.
    pub solve_overruns_total: u64,
    /// Messages that could not be decoded, dropped.
    pub malformed_messages_total: u64,
    /// Messages with NaN or infinite numbers, dropped.
    pub non_finite_messages_total: u64,
    /// Reference messages (trajectory or setpoint) accepted.
    pub references_total: u64,
    /// Latency feedback messages accepted.
    pub latency_feedback_total: u64,
    /// Latency feedback for a command this controller did not send recently, ignored.
    pub latency_feedback_unmatched_total: u64,
    /// Times the controller registered again with a restarted master.
    pub master_reregistrations_total: u64,
    /// Registrations it made again on behalf of the peers it is linked to (the UAV's
    /// publisher and subscriber), after master restarts.
    #[serde(default)]
    pub peer_registrations_restored_total: u64,
    /// States whose stamp was unset or more than a second off the controller's clock
    /// (simulation time, an unsynchronised UAV): taken, but without a d1 sample, and aged
    /// from their arrival.
    pub unsynchronised_stamps_total: u64,
    /// Commands seen on the command topic that this controller did not send.
    #[serde(default)]
    pub foreign_commands_total: u64,
    /// Handovers in which it took command.
    #[serde(default)]
    pub takeovers_total: u64,
    /// Handovers in which it gave command up.
    #[serde(default)]
    pub yields_total: u64,
    /// Times it took command back after yielding because the incoming controller sent nothing.
    #[serde(default)]
    pub reclaims_total: u64,
    /// Times it stopped commanding because it saw a later command of another controller.
    #[serde(default)]
    pub fenced_total: u64,
    /// Times it took command as the armed standby, the command topic silent.
    #[serde(default)]
    pub failovers_total: u64,
    /// Times it was commanding, stalled for more than 3 periods, and listened to the
    /// topic before it published again.
    #[serde(default)]
    pub stalls_total: u64,
    /// Times it took command back by itself after its container restarted while it commanded.
    #[serde(default)]
    pub resumes_total: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_quantiles() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(nearest_rank(&v, 0.5), Some(50.0));
        assert_eq!(nearest_rank(&v, 0.99), Some(99.0));
        assert_eq!(nearest_rank(&v, 1.0), Some(100.0));
        assert_eq!(nearest_rank(&[7.0], 0.5), Some(7.0));
        assert_eq!(nearest_rank(&[], 0.5), None);
    }

    #[test]
    fn summary_is_in_milliseconds_and_null_when_empty() {
        let s = DelaySummary::from_seconds(&[0.003, 0.001, 0.002]);
        assert_eq!(s.samples, 3);
        assert_eq!(s.p50_ms, Some(2.0));
        assert_eq!(s.max_ms, Some(3.0));
        let json = serde_json::to_value(DelaySummary::from_seconds(&[])).unwrap_or_default();
        assert_eq!(
            json,
            serde_json::json!({"samples": 0, "p50_ms": null, "p99_ms": null, "max_ms": null})
        );
    }

    #[test]
    fn report_has_the_documented_top_level_fields() {
        let json = serde_json::to_value(StatusReport::default()).unwrap_or_default();
        for key in [
            "revision",
            "window_seconds",
            "uplink",
            "execution",
            "downlink",
            "deadline_misses",
            "steps",
            "deadline_miss_ratio",
            "uav_link",
            "cpu",
            "counters",
        ] {
            assert!(json.get(key).is_some(), "missing {key}");
        }
        assert!(json["uav_link"].get("state_arriving").is_some());
        assert!(json["cpu"].get("system_seconds").is_some());
    }
}
