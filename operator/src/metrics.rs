//! Prometheus metrics of the operator.

use std::time::Duration;

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct ResultLabel {
    /// `ok` or the error's metric label.
    pub result: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct VerdictLabel {
    /// Pass, Fail or Inconclusive, as measured (before `slo.noData`).
    pub verdict: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct ReasonLabel {
    /// Rollout, Rollback or Restore.
    pub reason: String,
}

/// The operator's metrics, registered once.
#[derive(Debug)]
pub struct Metrics {
    pub registry: Registry,
    pub reconciles: Family<ResultLabel, Counter>,
    pub reconcile_failures: Counter,
    pub reconcile_duration: Histogram,
    pub leader: Gauge,
    pub slo_evaluations: Family<VerdictLabel, Counter>,
    pub rollbacks: Counter,
    pub promotions: Counter,
    pub slo_breaches: Counter,
    pub rollback_recovery: Histogram,
    pub handovers: Family<ReasonLabel, Counter>,
    pub handover_gap: Histogram,
    pub handover_refusals: Counter,
    pub preflights: Family<ResultLabel, Counter>,
    pub failovers: Counter,
    pub resumes: Counter,
    pub failover_gap: Histogram,
    pub standby_calls_failed: Counter,
}

impl Default for Metrics {
    fn default() -> Self {
        let mut registry = Registry::with_prefix("edge_mpc_operator");
        let reconciles = Family::<ResultLabel, Counter>::default();
        let reconcile_failures = Counter::default();
        let reconcile_duration = Histogram::new(exponential_buckets(0.001, 2.0, 14));
        let leader = Gauge::default();
        registry.register("reconciles", "Reconcile passes by result", reconciles.clone());
        registry.register(
            "reconcile_failures",
            "Reconcile passes that failed and were requeued",
            reconcile_failures.clone(),
        );
        registry.register(
            "reconcile_duration_seconds",
            "Duration of one reconcile pass",
            reconcile_duration.clone(),
        );
        registry.register("leader", "1 while this replica holds the leader lease", leader.clone());
        let slo_evaluations = Family::<VerdictLabel, Counter>::default();
        registry.register(
            "slo_evaluations",
            "SLO evaluations of MPC controllers by verdict",
            slo_evaluations.clone(),
        );
        let rollbacks = Counter::default();
        registry.register(
            "rollbacks",
            "Automatic rollbacks to the stable revision after an SLO breach",
            rollbacks.clone(),
        );
        let promotions = Counter::default();
        registry.register(
            "promotions",
            "Revisions that met their SLOs for the analysis period and became stable",
            promotions.clone(),
        );
        let slo_breaches = Counter::default();
        registry.register(
            "slo_breaches",
            "SLO breaches without a rollback (of the stable revision, or with nothing to roll back to)",
            slo_breaches.clone(),
        );
        let rollback_recovery = Histogram::new(exponential_buckets(0.5, 1.5, 14));
        registry.register(
            "rollback_recovery_seconds",
            "Time from the first failed evaluation of a breach to the stable revision's pod being ready",
            rollback_recovery.clone(),
        );
        let handovers = Family::<ReasonLabel, Counter>::default();
        registry.register(
            "handovers",
            "Handovers of command between MPC pods, by reason",
            handovers.clone(),
        );
        let handover_gap = Histogram::new(exponential_buckets(0.001, 1.5, 16));
        registry.register(
            "handover_gap_seconds",
            "Time between the outgoing controller's last command and the incoming one's first, as the incoming controller measured it",
            handover_gap.clone(),
        );
        let handover_refusals = Counter::default();
        registry.register(
            "handover_refusals",
            "Takeover calls that failed or were refused (asked again)",
            handover_refusals.clone(),
        );
        let preflights = Family::<ResultLabel, Counter>::default();
        registry.register(
            "preflights",
            "Pre-flights of revisions in shadow by result (passed, failed)",
            preflights.clone(),
        );
        let failovers = Counter::default();
        registry.register(
            "failovers",
            "Failovers seen: the armed standby took command by itself, the command topic silent",
            failovers.clone(),
        );
        let resumes = Counter::default();
        registry.register(
            "resumes",
            "Commanding controllers whose container restarted and took command back by themselves",
            resumes.clone(),
        );
        let failover_gap = Histogram::new(exponential_buckets(0.001, 1.5, 16));
        registry.register(
            "failover_gap_seconds",
            "Time between the last command before a failover and the standby's first, as the standby measured it",
            failover_gap.clone(),
        );
        let standby_calls_failed = Counter::default();
        registry.register(
            "standby_calls_failed",
            "Arm, hold and disarm calls to standby controllers that failed or were refused",
            standby_calls_failed.clone(),
        );
        Self {
            failovers,
            resumes,
            failover_gap,
            standby_calls_failed,
            handovers,
            handover_gap,
            handover_refusals,
            preflights,
            registry,
            reconciles,
            reconcile_failures,
            reconcile_duration,
            leader,
            slo_evaluations,
            rollbacks,
            promotions,
            slo_breaches,
            rollback_recovery,
        }
    }
}

impl Metrics {
    pub fn observe_reconcile(&self, took: Duration, error: Option<&str>) {
        self.reconcile_duration.observe(took.as_secs_f64());
        let result = error.unwrap_or("ok").to_owned();
        self.reconciles.get_or_create(&ResultLabel { result }).inc();
    }

    pub fn observe_evaluation(&self, verdict: &str) {
        self.slo_evaluations
            .get_or_create(&VerdictLabel {
                verdict: verdict.to_owned(),
            })
            .inc();
    }

    /// The metrics in the Prometheus text format.
    pub fn encode(&self) -> String {
        let mut out = String::new();
        if prometheus_client::encoding::text::encode(&mut out, &self.registry).is_err() {
            out.clear();
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reconciles_are_counted_by_result() {
        let m = Metrics::default();
        m.observe_reconcile(Duration::from_millis(3), None);
        m.observe_reconcile(Duration::from_millis(3), Some("api"));
        m.observe_reconcile(Duration::from_millis(3), Some("api"));
        let text = m.encode();
        assert!(
            text.contains("edge_mpc_operator_reconciles_total{result=\"ok\"} 1"),
            "{text}"
        );
        assert!(
            text.contains("edge_mpc_operator_reconciles_total{result=\"api\"} 2"),
            "{text}"
        );
        assert!(
            text.contains("edge_mpc_operator_reconcile_duration_seconds_count 3"),
            "{text}"
        );
    }
}
