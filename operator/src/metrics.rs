//! Prometheus metrics of the operator.

use std::collections::HashMap;
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use k8s_openapi::apimachinery::pkg::apis::meta::v1::Condition;
use kube::ResourceExt;
use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;

use crate::crd::{MpcController, MpcControllerStatus};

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

/// One request of the operator to the API server.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct ApiRequestLabels {
    /// get, list, watch, create, update, patch, delete or the HTTP method otherwise.
    pub verb: String,
    /// The resource (`pods`, `mpccontrollers`, `mpccontrollers/status`, `leases` ...).
    pub resource: String,
}

/// Where a reconcile read an object from.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct ReadLabels {
    /// `mpccontrollers`, `pods` or `controllerrevisions`.
    pub resource: String,
    /// `cache` (the watch cache showed this operator's last writes) or `api` (read fresh).
    pub source: String,
}

impl ApiRequestLabels {
    /// The verb and resource of a request to the API server, from its method and URI
    /// (`/api/v1/namespaces/NS/pods/NAME`, `/apis/GROUP/VERSION/RESOURCE?watch=true`).
    pub fn of(method: &str, path: &str, query: Option<&str>) -> Self {
        let segments: Vec<&str> = path.split('/').filter(|s| !s.is_empty()).collect();
        // after /api/VERSION or /apis/GROUP/VERSION
        let rest: &[&str] = match segments.first() {
            Some(&"api") => segments.get(2..).unwrap_or(&[]),
            Some(&"apis") => segments.get(3..).unwrap_or(&[]),
            _ => &[],
        };
        // namespaces/NS/RESOURCE... is namespaced; namespaces or namespaces/NAME itself is not
        let rest = match rest {
            ["namespaces", _, _, ..] => &rest[2..],
            r => r,
        };
        let (resource, named) = match rest {
            [] => (segments.last().copied().unwrap_or("").to_owned(), false),
            [r] => ((*r).to_owned(), false),
            [r, _] => ((*r).to_owned(), true),
            [r, _, sub, ..] => (format!("{r}/{sub}"), true),
        };
        let watch = query.is_some_and(|q| q.split('&').any(|kv| kv == "watch=true" || kv == "watch=1"));
        let verb = match (method, named, watch) {
            (_, _, true) => "watch",
            ("GET", true, _) => "get",
            ("GET", false, _) => "list",
            ("POST", _, _) => "create",
            ("PUT", _, _) => "update",
            ("PATCH", _, _) => "patch",
            ("DELETE", _, _) => "delete",
            (m, _, _) => {
                return Self {
                    verb: m.to_ascii_lowercase(),
                    resource,
                };
            }
        };
        Self {
            verb: verb.into(),
            resource,
        }
    }
}

/// One condition of one MpcController, as its last written status has it.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct ConditionLabels {
    /// The MpcController's namespace (scrape it with `honorLabels`, or Prometheus renames
    /// this to `exported_namespace`).
    pub namespace: String,
    pub mpccontroller: String,
    /// The condition's type: Ready, Progressing, Degraded, RolledBack, SLOsMet, StandbyReady.
    pub condition: String,
    /// True, False or Unknown.
    pub status: String,
    pub reason: String,
}

/// How long the condition series of an MpcController outlive its last status write. The
/// operator writes the status of every MpcController at least every 300 s (the longest
/// requeue), so only one that is no longer reconciled (deleted) loses its series.
pub const CONDITION_SERIES_TTL: Duration = Duration::from_secs(600);

/// The condition series of each MpcController (namespace, name) and when they were set.
type ConditionSeries = HashMap<(String, String), (Instant, Vec<ConditionLabels>)>;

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
    /// Requests to the API server, by verb and resource.
    pub api_requests: Family<ApiRequestLabels, Counter>,
    /// A reconcile's reads of its MpcController and children, by where they came from.
    pub reads: Family<ReadLabels, Counter>,
    /// 1 for each condition of each MpcController, labelled with its status and reason.
    pub conditions: Family<ConditionLabels, Gauge>,
    condition_series: Mutex<ConditionSeries>,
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
        let conditions = Family::<ConditionLabels, Gauge>::default();
        registry.register(
            "condition",
            "Conditions of each MpcController as its last status has them: 1 for each, with its status and reason",
            conditions.clone(),
        );
        let api_requests = Family::<ApiRequestLabels, Counter>::default();
        registry.register(
            "api_requests",
            "Requests to the Kubernetes API server, by verb and resource",
            api_requests.clone(),
        );
        let reads = Family::<ReadLabels, Counter>::default();
        registry.register(
            "reconcile_reads",
            "Reads of an MpcController, its pods and its ControllerRevisions by the reconciler: from the watch cache, or fresh from the API server while the cache lags the operator's own writes",
            reads.clone(),
        );
        Self {
            api_requests,
            reads,
            conditions,
            condition_series: Mutex::default(),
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

    pub fn observe_read(&self, resource: &str, cached: bool) {
        self.reads
            .get_or_create(&ReadLabels {
                resource: resource.to_owned(),
                source: if cached { "cache" } else { "api" }.to_owned(),
            })
            .inc();
    }

    pub fn observe_evaluation(&self, verdict: &str) {
        self.slo_evaluations
            .get_or_create(&VerdictLabel {
                verdict: verdict.to_owned(),
            })
            .inc();
    }

    /// Sets the condition series of an MpcController to those of the status just written.
    pub fn observe_status(&self, mpc: &MpcController, status: &MpcControllerStatus) {
        let namespace = mpc.namespace().unwrap_or_default();
        self.observe_conditions(&namespace, &mpc.name_any(), &status.conditions);
    }

    /// Sets the condition series of one MpcController to the conditions of the status just
    /// written: one series per condition; a condition whose status or reason changed, or
    /// that is gone (StandbyReady once the standby is off), loses its old series.
    pub fn observe_conditions(&self, namespace: &str, name: &str, conditions: &[Condition]) {
        self.observe_conditions_at(namespace, name, conditions, Instant::now());
    }

    fn observe_conditions_at(&self, namespace: &str, name: &str, conditions: &[Condition], now: Instant) {
        let labels: Vec<ConditionLabels> = conditions
            .iter()
            .map(|c| ConditionLabels {
                namespace: namespace.to_owned(),
                mpccontroller: name.to_owned(),
                condition: c.type_.clone(),
                status: c.status.clone(),
                reason: c.reason.clone(),
            })
            .collect();
        let mut series = self.series();
        let key = (namespace.to_owned(), name.to_owned());
        if let Some((_, old)) = series.get(&key) {
            for gone in old.iter().filter(|l| !labels.contains(l)) {
                self.conditions.remove(gone);
            }
        }
        for l in &labels {
            self.conditions.get_or_create(l).set(1);
        }
        series.insert(key, (now, labels));
    }

    /// Drops the condition series of the MpcControllers whose status was not written for
    /// [`CONDITION_SERIES_TTL`].
    fn forget_stale_conditions(&self, now: Instant) {
        self.series().retain(|_, (at, labels)| {
            let keep = now.saturating_duration_since(*at) <= CONDITION_SERIES_TTL;
            if !keep {
                for l in labels.iter() {
                    self.conditions.remove(l);
                }
            }
            keep
        });
    }

    fn series(&self) -> MutexGuard<'_, ConditionSeries> {
        self.condition_series.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The metrics in the Prometheus text format.
    pub fn encode(&self) -> String {
        self.forget_stale_conditions(Instant::now());
        let mut out = String::new();
        if prometheus_client::encoding::text::encode(&mut out, &self.registry).is_err() {
            out.clear();
        }
        out
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn api_requests_are_labelled_by_verb_and_resource() {
        let l = |m: &str, p: &str, q: Option<&str>| {
            let a = ApiRequestLabels::of(m, p, q);
            (a.verb, a.resource)
        };
        let s = |a: &str, b: &str| (a.to_owned(), b.to_owned());
        assert_eq!(l("GET", "/api/v1/namespaces/ns/pods/p", None), s("get", "pods"));
        assert_eq!(
            l("GET", "/api/v1/namespaces/ns/pods", Some("labelSelector=a%3Db")),
            s("list", "pods")
        );
        assert_eq!(
            l(
                "GET",
                "/apis/edgempc.io/v1alpha1/mpccontrollers",
                Some("watch=true&timeoutSeconds=290")
            ),
            s("watch", "mpccontrollers")
        );
        assert_eq!(
            l(
                "PATCH",
                "/apis/edgempc.io/v1alpha1/namespaces/ns/mpccontrollers/m/status",
                None
            ),
            s("patch", "mpccontrollers/status")
        );
        assert_eq!(l("GET", "/api/v1/namespaces/ns", None), s("get", "namespaces"));
        assert_eq!(l("GET", "/api/v1/namespaces", None), s("list", "namespaces"));
        assert_eq!(l("GET", "/api/v1/nodes", None), s("list", "nodes"));
        assert_eq!(l("POST", "/api/v1/namespaces/ns/events", None), s("create", "events"));
        assert_eq!(
            l(
                "PUT",
                "/apis/coordination.k8s.io/v1/namespaces/ns/leases/edge-mpc-operator",
                None
            ),
            s("update", "leases")
        );
        assert_eq!(l("DELETE", "/api/v1/namespaces/ns/pods/p", None), s("delete", "pods"));
        assert_eq!(l("GET", "/version", None), s("list", "version"));
        assert_eq!(l("OPTIONS", "/api/v1/pods", None), s("options", "pods"));
    }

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

    fn condition(type_: &str, status: &str, reason: &str) -> Condition {
        Condition {
            type_: type_.into(),
            status: status.into(),
            reason: reason.into(),
            message: String::new(),
            observed_generation: Some(1),
            last_transition_time: k8s_openapi::apimachinery::pkg::apis::meta::v1::Time(jiff::Timestamp::UNIX_EPOCH),
        }
    }

    #[test]
    fn conditions_follow_the_last_status_of_each_mpccontroller() {
        let m = Metrics::default();
        let t0 = Instant::now();
        let series = |namespace: &str, name: &str, c: &str, status: &str, reason: &str| {
            format!(
                "edge_mpc_operator_condition{{namespace=\"{namespace}\",mpccontroller=\"{name}\",condition=\"{c}\",status=\"{status}\",reason=\"{reason}\"}} 1"
            )
        };
        m.observe_conditions_at(
            "flight",
            "hb",
            &[
                condition("SLOsMet", "True", "SLOsMet"),
                condition("StandbyReady", "False", "Starting"),
            ],
            t0,
        );
        m.observe_conditions_at("lab", "hb", &[condition("SLOsMet", "Unknown", "NotEvaluated")], t0);
        let text = m.encode();
        for want in [
            series("flight", "hb", "SLOsMet", "True", "SLOsMet"),
            series("flight", "hb", "StandbyReady", "False", "Starting"),
            series("lab", "hb", "SLOsMet", "Unknown", "NotEvaluated"),
        ] {
            assert!(text.contains(&want), "{want} in {text}");
        }

        // A breach replaces the SLOsMet series; the standby turned off drops its condition.
        let t1 = t0 + Duration::from_secs(5);
        m.observe_conditions_at(
            "flight",
            "hb",
            &[condition("SLOsMet", "False", "LatencySLOBreached")],
            t1,
        );
        let text = m.encode();
        assert!(
            text.contains(&series("flight", "hb", "SLOsMet", "False", "LatencySLOBreached")),
            "{text}"
        );
        assert!(!text.contains("reason=\"SLOsMet\""), "{text}");
        assert!(!text.contains("StandbyReady"), "{text}");
        assert!(
            text.contains(&series("lab", "hb", "SLOsMet", "Unknown", "NotEvaluated")),
            "{text}"
        );

        // An MpcController not reconciled any more (deleted) loses its series after the TTL.
        m.forget_stale_conditions(t0 + CONDITION_SERIES_TTL + Duration::from_secs(1));
        let text = m.encode();
        assert!(!text.contains("namespace=\"lab\""), "{text}");
        assert!(text.contains("namespace=\"flight\""), "{text}");
        m.forget_stale_conditions(t1 + CONDITION_SERIES_TTL + Duration::from_secs(1));
        assert!(!m.encode().contains("edge_mpc_operator_condition{"), "{}", m.encode());
    }
}
