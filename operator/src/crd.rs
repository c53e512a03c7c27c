//! The `MpcController` custom resource: what a user asks for and what the operator reports.

// Several printer columns repeat `type_ = "string"`, which this lint mistakes for a
// repeated attribute.
#![allow(clippy::duplicated_attributes)]

use std::collections::BTreeMap;

use edge_mpc_config::{Duration, MpcParams, UavSpec};
use k8s_openapi::api::core::v1::{Affinity, ResourceRequirements, Toleration};
use k8s_openapi::apimachinery::pkg::apis::meta::v1::{Condition, Time};
use kube::CustomResource;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// API group of the resource.
pub const GROUP: &str = "edgempc.io";
/// Default image of the ROS master pod (built from `images/rosmaster`).
pub const DEFAULT_ROSMASTER_IMAGE: &str = "localhost/edge-mpc/rosmaster:0.1.0";
/// Default image of the MPC pod (built from `controller-image/Containerfile`).
pub const DEFAULT_CONTROLLER_IMAGE: &str = "localhost/edge-mpc/controller:0.1.0";

/// A model predictive controller for one UAV, run on the edge: a ROS master pod and an
/// MPC pod with host networking, rolled back to the last good configuration when its
/// latency objectives are breached.
#[derive(CustomResource, Serialize, Deserialize, Clone, Debug, PartialEq, JsonSchema)]
#[kube(
    group = "edgempc.io",
    version = "v1alpha1",
    kind = "MpcController",
    plural = "mpccontrollers",
    singular = "mpccontroller",
    shortname = "mpc",
    category = "edgempc",
    namespaced,
    status = "MpcControllerStatus",
    printcolumn(
        name = "Ready",
        type_ = "string",
        json_path = ".status.conditions[?(@.type==\"Ready\")].status"
    ),
    printcolumn(name = "Horizon", type_ = "integer", json_path = ".spec.mpc.horizon"),
    printcolumn(
        name = "Rate",
        type_ = "number",
        json_path = ".spec.mpc.rateHz",
        description = "control rate in Hz"
    ),
    printcolumn(
        name = "Exec-P99",
        type_ = "string",
        json_path = ".status.latency.execution.p99",
        description = "p99 execution time of one control step"
    ),
    printcolumn(
        name = "Revision",
        type_ = "string",
        json_path = ".status.currentRevision",
        description = "the revision whose controller commands the UAV"
    ),
    printcolumn(
        name = "Shadow",
        type_ = "string",
        json_path = ".status.shadowRevision",
        description = "a revision running beside it in shadow (pre-flight, or the previous one kept for a hand-back)"
    ),
    printcolumn(
        name = "Stable",
        type_ = "string",
        json_path = ".status.stableRevision",
        description = "the last revision that met its SLOs",
        priority = 1
    ),
    printcolumn(
        name = "Standby",
        type_ = "string",
        json_path = ".status.conditions[?(@.type==\"StandbyReady\")].status",
        description = "whether a hot standby is armed to take command if the commander dies",
        priority = 1
    ),
    printcolumn(name = "Phase", type_ = "string", json_path = ".status.phase", priority = 1),
    printcolumn(name = "Age", type_ = "date", json_path = ".metadata.creationTimestamp")
)]
#[serde(rename_all = "camelCase")]
#[schemars(extend("x-kubernetes-validations" = [
    {"rule": "!has(self.standby) || !has(self.standby.failoverAfter) || double(duration(self.standby.failoverAfter).getMilliseconds()) * (has(self.mpc) && has(self.mpc.rateHz) ? self.mpc.rateHz : 100.0) >= 2000.0",
     "message": "standby.failoverAfter must be at least two control periods (20ms at mpc.rateHz 100): a shorter silence is a late command, not a dead commander"},
    {"rule": "!has(self.controller) || !has(self.controller.metricsPort) || self.controller.metricsPort <= 65530",
     "message": "controller.metricsPort must be at most 65530: the MPC pods take metricsPort to metricsPort + 5 (one port per slot) on the node's network"},
    {"rule": "!has(self.rosMaster) || !has(self.controller) || !self.rosMaster.managed || self.rosMaster.port < self.controller.metricsPort || self.rosMaster.port > self.controller.metricsPort + 5",
     "message": "rosMaster.port must lie outside controller.metricsPort to metricsPort + 5: the MPC pods take those six ports (one per slot) on the node's network, beside the ROS master's"}
]))]
pub struct MpcControllerSpec {
    /// The target UAV: its name, ROS namespace, topics and mass. Defaults to the RotorS hummingbird.
    #[serde(default)]
    pub uav: UavSpec,
    /// The model predictive controller: horizon, rate, weights, constraints, model and solver.
    /// Defaults to the paper's NMPC (N = 100 at 100 Hz).
    #[serde(default)]
    pub mpc: MpcParams,
    /// The ROS master the controller and the UAV register with: a pod the operator manages, or an external one.
    #[serde(default)]
    pub ros_master: RosMasterSpec,
    /// The MPC pod: image, resources, placement and ports.
    #[serde(default)]
    pub controller: ControllerPodSpec,
    /// Latency objectives of the controller, measured by the controller itself.
    #[serde(default)]
    pub slo: SloSpec,
    /// How a configuration change is rolled out and rolled back.
    #[serde(default)]
    pub rollout: RolloutSpec,
    /// A hot standby: a second pod of the commanding revision in shadow that takes
    /// command by itself when the command topic falls silent. Off by default.
    #[serde(default, skip_serializing_if = "StandbySpec::is_default")]
    pub standby: StandbySpec,
}

/// The hot standby (README, "Hot standby").
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default, JsonSchema)]
#[serde(rename_all = "camelCase", default)]
#[schemars(extend("x-kubernetes-validations" = [
    {"rule": "!has(self.failoverAfter) || duration(self.failoverAfter) > duration('0s')", "message": "standby.failoverAfter must be a positive duration such as 30ms"}
]))]
pub struct StandbySpec {
    /// Keep a standby running beside the commanding controller.
    pub enabled: bool,
    /// Silence on the command topic after which the standby takes command. Default: 3
    /// control periods (30ms at 100 Hz); at least 2.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub failover_after: Option<Duration>,
    /// Whether the standby must run on another node than the commander (Required) or
    /// should (Preferred, the default: on one node it runs beside it).
    pub anti_affinity: AntiAffinity,
}

impl StandbySpec {
    fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// The failover silence at `rate_hz`.
    pub fn failover_after_at(&self, rate_hz: f64) -> std::time::Duration {
        self.failover_after
            .map(|d| d.0)
            .unwrap_or_else(|| std::time::Duration::from_secs_f64(3.0 / rate_hz.max(1.0)))
    }
}

/// Placement of the standby against the commander.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Default, JsonSchema)]
pub enum AntiAffinity {
    #[default]
    Preferred,
    Required,
}

/// The ROS master: managed by the operator as a hostNetwork pod, or an external one.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase", default)]
#[schemars(extend("x-kubernetes-validations" = [
    {"rule": "!has(self.resources) || ((!has(self.resources.limits) || self.resources.limits.all(k, isQuantity(string(self.resources.limits[k])))) && (!has(self.resources.requests) || self.resources.requests.all(k, isQuantity(string(self.resources.requests[k])))))",
     "message": "rosMaster.resources: every limit and request must be a quantity such as 500m, 2 or 256Mi"},
    {"rule": "self.managed || has(self.uri)", "message": "rosMaster.uri is required when rosMaster.managed is false"},
    {"rule": "!(self.managed && has(self.uri))", "message": "rosMaster.uri names an external master: set rosMaster.managed to false to use it"},
    {"rule": "!self.shared || self.managed", "message": "rosMaster.shared shares a master the operator manages: set rosMaster.managed to true (an external master named by rosMaster.uri can be shared as it is)"}
]))]
pub struct RosMasterSpec {
    /// Run a ROS master pod (rosmaster --core) for this controller. When false, `uri` names an external master.
    pub managed: bool,
    /// Share one managed master with the other MpcControllers of the namespace that share
    /// the same port: one pod (`shared-rosmaster-PORT`) owned by all of them, which lives
    /// while any of them does. Saves a master pod (about 16 MiB) per controller in a fleet;
    /// the sharers must agree on image, resources and placement.
    pub shared: bool,
    /// TCP port of the managed master on the node's network (hostNetwork).
    #[schemars(range(min = 1024, max = 65535))]
    pub port: u16,
    /// Image of the managed master; any image with `rosmaster` on its PATH works.
    #[schemars(length(min = 1))]
    pub image: String,
    /// URI of an external ROS master, for example http://10.0.0.5:11311.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schemars(regex(pattern = r"^https?://[^\s/:]+(:[0-9]{1,5})?/?$"))]
    pub uri: Option<String>,
    /// Compute resources of the master container.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub resources: Option<ResourceRequirements>,
}

impl Default for RosMasterSpec {
    fn default() -> Self {
        Self {
            managed: true,
            shared: false,
            port: 11311,
            image: DEFAULT_ROSMASTER_IMAGE.into(),
            uri: None,
            resources: None,
        }
    }
}

/// The MPC pod.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase", default)]
#[schemars(extend("x-kubernetes-validations" = [
    {"rule": "duration(self.staleStateAfter) > duration('0s')", "message": "controller.staleStateAfter must be a positive duration such as 100ms"},
    {"rule": "!has(self.resources) || ((!has(self.resources.limits) || self.resources.limits.all(k, isQuantity(string(self.resources.limits[k])))) && (!has(self.resources.requests) || self.resources.requests.all(k, isQuantity(string(self.resources.requests[k])))))",
     "message": "controller.resources: every limit and request must be a quantity such as 500m, 2 or 256Mi"}
]))]
pub struct ControllerPodSpec {
    /// Image of the MPC controller.
    #[schemars(length(min = 1))]
    pub image: String,
    /// Image pull policy; IfNotPresent suits images imported into the node without a registry.
    pub image_pull_policy: PullPolicy,
    /// Compute resources. Requests equal to limits give the pod the Guaranteed QoS class,
    /// which keeps the control loop's CPU from being taken by best-effort pods.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub resources: Option<ResourceRequirements>,
    /// Node labels the MPC pod must be scheduled on. The managed ROS master takes them (and
    /// the tolerations) when it is made; a later change moves the MPC pods only, each
    /// pre-flown on its new node and handed over: a live migration.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub node_selector: Option<BTreeMap<String, String>>,
    /// Tolerations of the MPC and master pods (edge nodes are often tainted).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tolerations: Option<Vec<Toleration>>,
    /// Affinity of the MPC pod.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub affinity: Option<Affinity>,
    /// Port of the controller's HTTP server (/metrics, /status, /healthz, /readyz) on the node's network.
    #[schemars(range(min = 1024, max = 65535))]
    pub metrics_port: u16,
    /// A UAV state older than this is stale: the controller then commands a hover.
    pub stale_state_after: Duration,
    /// Log filter of the controller (RUST_LOG syntax), for example info or edge_mpc_controller=debug.
    pub log_level: String,
}

impl Default for ControllerPodSpec {
    fn default() -> Self {
        Self {
            image: DEFAULT_CONTROLLER_IMAGE.into(),
            image_pull_policy: PullPolicy::IfNotPresent,
            resources: None,
            node_selector: None,
            tolerations: None,
            affinity: None,
            metrics_port: 9100,
            stale_state_after: Duration::from_millis(100),
            log_level: "info".into(),
        }
    }
}

/// Image pull policy of a container.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, JsonSchema)]
pub enum PullPolicy {
    Always,
    IfNotPresent,
    Never,
}

impl PullPolicy {
    pub fn as_str(&self) -> &'static str {
        match self {
            Self::Always => "Always",
            Self::IfNotPresent => "IfNotPresent",
            Self::Never => "Never",
        }
    }
}

/// Latency objectives. Each threshold is optional; an unset one is not evaluated.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase")]
#[schemars(extend("x-kubernetes-validations" = [
    {"rule": "duration(self.window) > duration('0s')", "message": "slo.window must be a positive duration such as 10s"},
    {"rule": "duration(self.interval) > duration('0s')", "message": "slo.interval must be a positive duration such as 2s"},
    {"rule": "duration(self.interval) <= duration(self.window)", "message": "slo.interval must not be longer than slo.window"},
    {"rule": "!has(self.executionP99) || duration(self.executionP99) > duration('0s')", "message": "slo.executionP99 must be positive"},
    {"rule": "!has(self.uplinkP99) || duration(self.uplinkP99) > duration('0s')", "message": "slo.uplinkP99 must be positive"},
    {"rule": "!has(self.downlinkP99) || duration(self.downlinkP99) > duration('0s')", "message": "slo.downlinkP99 must be positive"},
    {"rule": "!has(self.trackingErrorP99) || self.trackingErrorP99 > 0.0", "message": "slo.trackingErrorP99 must be a positive distance in metres"}
]))]
pub struct SloSpec {
    /// Largest allowed p99 of the execution time of one control step (d2: step start to publish).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub execution_p99: Option<Duration>,
    /// Largest allowed p99 of the uplink delay (d1: odometry stamp to arrival at the controller).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uplink_p99: Option<Duration>,
    /// Largest allowed p99 of the downlink delay (d3: command stamp to arrival at the UAV).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub downlink_p99: Option<Duration>,
    /// Largest allowed share of control steps that miss their period, from 0 to 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub deadline_miss_ratio: Option<f64>,
    /// Largest allowed p99 of the tracking error, metres: the Euclidean distance between
    /// the UAV's position and the reference at the state's time. Judged while the revision
    /// commands (a shadow measures the UAV that another controller flies). Default 0.5,
    /// also when other objectives are set (the control quality objectives are on unless
    /// turned off: a large value turns this one off).
    #[serde(
        default = "SloSpec::default_tracking_error_p99",
        skip_serializing_if = "Option::is_none"
    )]
    pub tracking_error_p99: Option<f64>,
    /// Largest allowed share of control steps that sent the previous plan's input or a
    /// hover instead of a fresh solution, from 0 to 1. Default 0.05, also when other
    /// objectives are set; 1 turns it off.
    #[serde(default = "SloSpec::default_fallback_ratio", skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub fallback_ratio: Option<f64>,
    /// Largest allowed share of control steps whose solve did not end solved (failed, or
    /// hit its iteration or time limit), from 0 to 1. Default 0.05, also when other
    /// objectives are set; 1 turns it off.
    #[serde(
        default = "SloSpec::default_solver_failure_ratio",
        skip_serializing_if = "Option::is_none"
    )]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub solver_failure_ratio: Option<f64>,
    /// Window over which the quantiles of one evaluation are computed.
    #[serde(default = "SloSpec::default_window")]
    pub window: Duration,
    /// Fewest samples in a window for an evaluation to count; fewer is Inconclusive.
    #[serde(default = "SloSpec::default_min_samples")]
    #[schemars(range(min = 1, max = 1000000))]
    pub min_samples: u32,
    /// Failed evaluations in a row that make a breach.
    #[serde(default = "SloSpec::default_consecutive_breaches")]
    #[schemars(range(min = 1, max = 100))]
    pub consecutive_breaches: u32,
    /// Time between two evaluations.
    #[serde(default = "SloSpec::default_interval")]
    pub interval: Duration,
    /// What a missing measurement (too few samples, endpoint unreachable) means.
    #[serde(default)]
    pub no_data: NoDataPolicy,
}

impl SloSpec {
    fn default_tracking_error_p99() -> Option<f64> {
        Some(0.5)
    }

    fn default_fallback_ratio() -> Option<f64> {
        Some(0.05)
    }

    fn default_solver_failure_ratio() -> Option<f64> {
        Some(0.05)
    }

    fn default_window() -> Duration {
        Duration::from_secs(10)
    }
    fn default_min_samples() -> u32 {
        200
    }
    fn default_consecutive_breaches() -> u32 {
        3
    }
    fn default_interval() -> Duration {
        Duration::from_secs(2)
    }
}

impl Default for SloSpec {
    /// The objectives for N = 100 at 100 Hz on an edge node.
    fn default() -> Self {
        Self {
            execution_p99: Some(Duration::from_millis(5)),
            uplink_p99: Some(Duration::from_millis(30)),
            downlink_p99: Some(Duration::from_millis(30)),
            deadline_miss_ratio: Some(0.01),
            // The paper's flights stay within 0.4 m per axis; the simulated ones track
            // within centimetres, with no fallback and no failed solve.
            tracking_error_p99: Self::default_tracking_error_p99(),
            fallback_ratio: Self::default_fallback_ratio(),
            solver_failure_ratio: Self::default_solver_failure_ratio(),
            window: Self::default_window(),
            min_samples: Self::default_min_samples(),
            consecutive_breaches: Self::default_consecutive_breaches(),
            interval: Self::default_interval(),
            no_data: NoDataPolicy::Inconclusive,
        }
    }
}

/// What an evaluation without enough data counts as.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, JsonSchema, Default)]
pub enum NoDataPolicy {
    /// Neither a pass nor a failure: the analysis waits for data.
    #[default]
    Inconclusive,
    /// Counts as a failed evaluation.
    Breach,
    /// Counts as a passed evaluation.
    Pass,
}

/// Rollout and rollback settings.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase", default)]
#[schemars(extend("x-kubernetes-validations" = [
    {"rule": "duration(self.analysis) > duration('0s')", "message": "rollout.analysis must be a positive duration such as 30s"},
    {"rule": "!has(self.preflight) || duration(self.preflight) > duration('0s')", "message": "rollout.preflight must be a positive duration such as 10s"},
    {"rule": "duration(self.progressDeadline) > duration('0s')", "message": "rollout.progressDeadline must be a positive duration such as 2m"},
    {"rule": "!has(self.keepPrevious) || duration(self.keepPrevious) >= duration('0s')", "message": "rollout.keepPrevious must not be negative"}
]))]
pub struct RolloutSpec {
    /// Put the last revision that met its SLOs back when a new one breaches them.
    pub auto_rollback: bool,
    /// How long a new revision must meet its SLOs, commanding, before it becomes stable.
    pub analysis: Duration,
    /// How many old revisions (ControllerRevisions) to keep.
    #[schemars(range(min = 1, max = 100))]
    pub revision_history_limit: u32,
    /// How long a new revision flies in shadow (live state, no commands) and must meet its
    /// SLOs before it takes command. Default: `slo.window`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub preflight: Option<Duration>,
    /// How long a new revision's pod may take to become ready (scheduled, image pulled,
    /// registered with the ROS master) before its pre-flight fails.
    pub progress_deadline: Duration,
    /// How long the previous revision keeps running in shadow after a handover, ready to
    /// take command back at once on a breach. Default: `rollout.analysis`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub keep_previous: Option<Duration>,
}

impl RolloutSpec {
    /// The pre-flight period under `slo`.
    pub fn preflight_for(&self, slo: &SloSpec) -> Duration {
        self.preflight.unwrap_or(slo.window)
    }

    /// How long the previous revision is kept in shadow after a handover.
    pub fn keep_previous(&self) -> Duration {
        self.keep_previous.unwrap_or(self.analysis)
    }
}

impl Default for RolloutSpec {
    fn default() -> Self {
        Self {
            auto_rollback: true,
            analysis: Duration::from_secs(30),
            revision_history_limit: 10,
            preflight: None,
            progress_deadline: Duration::from_secs(120),
            keep_previous: None,
        }
    }
}

/// What the operator observed and did.
#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct MpcControllerStatus {
    /// The generation of the spec this status describes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observed_generation: Option<i64>,
    /// Ready, Progressing and Degraded (metav1.Condition).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    #[schemars(extend("x-kubernetes-list-type" = "map", "x-kubernetes-list-map-keys" = ["type"]))]
    pub conditions: Vec<Condition>,
    /// One word for `kubectl get`: Pending, Progressing, Preflight, HandingOver, Analyzing,
    /// Running, Degraded or RolledBack.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub phase: Option<String>,
    /// URI of the ROS master the controller is registered with.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ros_master_uri: Option<String>,
    /// The revision (configuration hash) of the controller that commands the UAV.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub current_revision: Option<String>,
    /// A revision running in shadow beside it: under pre-flight, or the previous one kept
    /// for a hand-back.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shadow_revision: Option<String>,
    /// The revision the spec asks for.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub update_revision: Option<String>,
    /// The ROS master pod.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ros_master: Option<PodStatusSummary>,
    /// The MPC pod that commands the UAV.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub controller: Option<PodStatusSummary>,
    /// The MPC pod in shadow, when there is one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shadow: Option<PodStatusSummary>,
    /// Live latency summary of the controller.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub latency: Option<LatencySummary>,
    /// The last revision that met its SLOs for a whole analysis period: what a rollback puts back.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stable_revision: Option<String>,
    /// The revision the spec asks for that breached its SLOs and was rolled back; it is not
    /// run again until the spec changes or the `edgempc.io/retry` annotation asks for it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failed_revision: Option<String>,
    /// The SLO analysis of the running revision: under analysis until it becomes stable, then watched.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub analysis: Option<AnalysisStatus>,
    /// The last automatic rollback: when, from and to which revision, why, and what was measured.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_rollback: Option<RollbackRecord>,
    /// The value of the `edgempc.io/retry` annotation the operator last acted on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observed_retry: Option<String>,
    /// The value of the `edgempc.io/promote` annotation the operator last acted on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observed_promote: Option<String>,
    /// The value of the `edgempc.io/abort` annotation the operator last acted on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observed_abort: Option<String>,
    /// The highest command term the operator has handed out; every takeover carries a
    /// larger one, so a stale request cannot move command.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub term: u64,
    /// The controller that commands: its pod, revision, term and since when.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub commanding: Option<CommanderStatus>,
    /// The pre-flight of a revision in shadow before it may take command.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preflight: Option<PreflightStatus>,
    /// The previous commander, kept in shadow after a handover until `until`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub previous: Option<CommanderStatus>,
    /// A handover asked for and not yet seen complete.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub handover: Option<HandoverStatus>,
    /// The last completed handover.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_handover: Option<HandoverStatus>,
    /// Handovers completed.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub handovers: u64,
    /// The hot standby: its pod, and whether it is armed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub standby: Option<StandbyStatus>,
    /// The last failover: the standby took command by itself.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_failover: Option<FailoverStatus>,
    /// Failovers seen.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub failovers: u64,
}

/// The hot standby as the operator last saw it.
#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct StandbyStatus {
    /// Its pod and revision (none while it is being made).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pod: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub revision: Option<String>,
    /// The node it runs on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub node: Option<String>,
    /// Armed for the commander's term: it takes command if the topic falls silent.
    #[serde(default)]
    pub armed: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub guarded_term: Option<u64>,
    /// Why it is not armed, in one word (the StandbyReady reason), and in words.
    pub reason: String,
    #[serde(default)]
    pub message: String,
    /// Its last SLO evaluation in shadow: a standby failing its SLOs is disarmed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_evaluation: Option<SloEvaluation>,
}

/// A failover: the standby took command by itself when the commander fell silent.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct FailoverStatus {
    /// The pod that commanded before (as the operator last saw it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub from_pod: Option<String>,
    pub to_pod: String,
    pub revision: String,
    /// The term the standby took command with.
    pub term: u64,
    /// Its first command's stamp minus the last command's stamp it saw, milliseconds: the
    /// gap at the UAV, give or take the links' jitter.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gap_ms: Option<f64>,
    /// The silence it saw before it commanded, milliseconds.
    #[serde(default)]
    pub silence_ms: f64,
    /// Seq of the last command it saw, and of its first.
    #[serde(default)]
    pub last_seen_seq: u32,
    #[serde(default)]
    pub first_seq: u32,
    /// When it took command (the controller's clock).
    pub at: Time,
    /// When the operator saw it.
    pub observed_at: Time,
}

fn is_zero(v: &u64) -> bool {
    *v == 0
}

/// One controller in command (or kept after it).
#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct CommanderStatus {
    pub revision: String,
    pub pod: String,
    /// The term it took command at.
    #[serde(default)]
    pub term: u64,
    /// When it took command.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub since: Option<Time>,
    /// For the previous commander: when it is let go.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub until: Option<Time>,
}

/// The pre-flight of one revision.
#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct PreflightStatus {
    pub revision: String,
    /// Why it flies: Rollout (a new revision), Rollback (the stable revision, known good,
    /// after a breach) or Restore.
    pub reason: String,
    /// Starting (pod not ready yet), Analyzing, Passed or Failed.
    pub phase: String,
    /// When the pre-flight began (its pod was asked for).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub started_at: Option<Time>,
    /// When its pod became ready: the pre-flight period counts from here.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ready_at: Option<Time>,
    #[serde(default)]
    pub consecutive_failures: u32,
    #[serde(default)]
    pub passed: u64,
    #[serde(default)]
    pub failed: u64,
    #[serde(default)]
    pub inconclusive: u64,
    /// The most recent evaluation, with every measurement.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_evaluation: Option<SloEvaluation>,
    /// Why it failed, with the numbers, once it has.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub message: Option<String>,
    /// Promoted by hand (the `edgempc.io/promote` annotation): it passes as soon as its
    /// pod is ready and standing by, whatever the rest of the period would have shown.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub promoted: bool,
}

/// One handover: who gave command to whom, at which term, and what the incoming
/// controller measured.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct HandoverStatus {
    /// The outgoing revision and pod (none when no controller commanded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub from: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub from_pod: Option<String>,
    pub to: String,
    pub to_pod: String,
    pub term: u64,
    /// Rollout (a pre-flown revision takes command), Rollback (command back to the
    /// previous or stable revision after a breach) or Restore (no controller commanded).
    pub reason: String,
    /// When the operator asked for it.
    pub requested_at: Time,
    /// When it completed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub completed_at: Option<Time>,
    /// Time between the outgoing controller's last command and the incoming one's first,
    /// as the incoming controller measured it, milliseconds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gap_ms: Option<f64>,
    /// yielded (the outgoing controller handed over) or silence (no outgoing controller, or
    /// it could not be reached and the command topic was silent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub how: Option<String>,
    /// Calls made for it, and the last refusal.
    #[serde(default)]
    pub attempts: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_error: Option<String>,
}

/// The SLO analysis of one revision.
#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct AnalysisStatus {
    /// The revision being evaluated.
    pub revision: String,
    /// Analyzing (a new revision, not yet stable) or Watching (the stable revision).
    pub phase: String,
    /// When the analysis period started: the revision's pod became ready (or it recovered from a breach).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub started_at: Option<Time>,
    /// Failed evaluations in a row (inconclusive ones neither count nor break the run).
    #[serde(default)]
    pub consecutive_failures: u32,
    /// Passed evaluations in a row.
    #[serde(default)]
    pub consecutive_passes: u32,
    /// Time of the first failed evaluation of the current run of failures.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failing_since: Option<Time>,
    /// Set while the revision is in breach (consecutiveBreaches failures in a row, not yet recovered).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub breached_since: Option<Time>,
    /// Evaluations of this revision by verdict.
    #[serde(default)]
    pub passed: u64,
    #[serde(default)]
    pub failed: u64,
    #[serde(default)]
    pub inconclusive: u64,
    /// The most recent evaluation, with every measurement.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_evaluation: Option<SloEvaluation>,
    /// The latest evaluations before it, newest first (at most 10): time, verdict and numbers.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub recent_evaluations: Vec<EvaluationRecord>,
}

/// One earlier evaluation, in short.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct EvaluationRecord {
    pub time: Time,
    /// What it counted as after `slo.noData`: Pass, Fail or Inconclusive.
    pub counted_as: String,
    /// One line with the numbers.
    pub message: String,
}

/// One evaluation of the SLOs against the controller's measurements.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct SloEvaluation {
    /// When it was made.
    pub time: Time,
    /// Pass, Fail or Inconclusive, as measured.
    pub verdict: String,
    /// What it counted as after `slo.noData`: Pass, Fail or Inconclusive.
    pub counted_as: String,
    /// One line with the numbers.
    pub message: String,
    /// Each evaluated SLO: measured against threshold.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub measurements: Vec<SloMeasurement>,
}

/// One SLO measured against its threshold.
#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct SloMeasurement {
    /// executionP99, uplinkP99, downlinkP99, deadlineMissRatio, trackingErrorP99,
    /// fallbackRatio or solverFailureRatio.
    pub slo: String,
    /// The measured value (a Go duration or a ratio), unset without enough samples.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub measured: Option<String>,
    /// The objective (a Go duration or a ratio).
    pub threshold: String,
    /// Samples (for the ratio: control steps) in the window.
    pub samples: u64,
    /// Pass, Fail, Inconclusive, or NotMeasured (an objective a shadow cannot measure).
    pub verdict: String,
}

/// What an automatic rollback did.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct RollbackRecord {
    /// When the operator decided it.
    pub time: Time,
    /// The revision that breached its SLOs.
    pub from: String,
    /// The stable revision put back.
    pub to: String,
    /// Why: LatencySLOBreached.
    pub reason: String,
    /// One line with the numbers.
    pub message: String,
    /// The first failed evaluation of the breach.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub breach_started_at: Option<Time>,
    /// When the stable revision's pod was ready again.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stable_ready_at: Option<Time>,
    /// The measurements of the evaluation that completed the breach.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub measurements: Vec<SloMeasurement>,
}

/// A child pod as seen by the operator.
#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct PodStatusSummary {
    /// Name of the pod.
    pub name: String,
    /// Pod phase: Pending, Running, Succeeded, Failed or Unknown.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub phase: Option<String>,
    /// Whether all its containers are ready.
    pub ready: bool,
    /// IP of the node it runs on (its own IP, with host networking).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub host_ip: Option<String>,
    /// Node it runs on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub node_name: Option<String>,
    /// Container restarts.
    pub restarts: i32,
    /// Why it is not ready, when the kubelet says (for example ImagePullBackOff, CrashLoopBackOff).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub waiting_reason: Option<String>,
}

/// p50, p99 and max of one delay over the status window, as Go durations.
#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct Quantiles {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p50: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p99: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max: Option<String>,
    pub samples: u64,
}

/// Latency of the control loop, measured by the controller.
#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct LatencySummary {
    /// d1: odometry stamp to arrival at the controller.
    pub uplink: Quantiles,
    /// d2: control step start to command published.
    pub execution: Quantiles,
    /// d3: command stamp to arrival at the UAV.
    pub downlink: Quantiles,
    /// Share of control steps that missed their period.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub deadline_miss_ratio: Option<f64>,
    /// Window of these numbers.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window: Option<String>,
}

/// The longest MpcController name: it is the value of the `edgempc.io/mpccontroller`
/// label on every child, and a label value has at most 63 characters.
pub const MAX_NAME_LENGTH: usize = 63;
/// The most resources a pod's limits or requests may name, and the longest quantity.
pub const MAX_RESOURCES: usize = 16;
pub const MAX_QUANTITY_LENGTH: usize = 64;

/// The CustomResourceDefinition, as `crds/mpccontroller.yaml` holds it: the derived one
/// with the rules the derive cannot place.
///
/// - The root refuses a name longer than [`MAX_NAME_LENGTH`].
/// - Every number with a fractional `minimum` gets the CEL rule `self >= minimum` too: the
///   API server checks an integer value against the minimum truncated to an integer, so
///   without it `tau: [0, 0]` passes a minimum of 0.001.
pub fn definition() -> k8s_openapi::apiextensions_apiserver::pkg::apis::apiextensions::v1::CustomResourceDefinition {
    use kube::CustomResourceExt;
    let mut crd = MpcController::crd();
    for version in &mut crd.spec.versions {
        let Some(schema) = version.schema.as_mut().and_then(|s| s.open_api_v3_schema.as_mut()) else {
            continue;
        };
        let mut value = serde_json::to_value(&*schema).unwrap_or_default();
        fractional_minimums(&mut value);
        // Bounds that let the API server price the quantity rules of the two pods'
        // resources (a rule over a map of unknown size is refused as too costly).
        for pod in ["controller", "rosMaster"] {
            for part in ["limits", "requests"] {
                let map =
                    &mut value["properties"]["spec"]["properties"][pod]["properties"]["resources"]["properties"][part];
                if let Some(o) = map.as_object_mut() {
                    o.insert("maxProperties".into(), serde_json::json!(MAX_RESOURCES));
                    if let Some(item) = o.get_mut("additionalProperties").and_then(|v| v.as_object_mut()) {
                        item.insert("maxLength".into(), serde_json::json!(MAX_QUANTITY_LENGTH));
                    }
                }
            }
        }
        let rules = value.as_object_mut().map(|o| {
            o.entry("x-kubernetes-validations")
                .or_insert_with(|| serde_json::json!([]))
        });
        if let Some(serde_json::Value::Array(rules)) = rules {
            rules.push(serde_json::json!({
                "rule": format!("self.metadata.name.size() <= {MAX_NAME_LENGTH}"),
                "message": format!("metadata.name must be at most {MAX_NAME_LENGTH} characters: it is the value of the edgempc.io/mpccontroller label on every pod, ConfigMap and ControllerRevision the operator makes"),
            }));
        }
        if let Ok(patched) = serde_json::from_value(value) {
            *schema = patched;
        }
    }
    crd
}

/// Adds `self >= minimum` to every number schema whose minimum is not an integer.
fn fractional_minimums(schema: &mut serde_json::Value) {
    use serde_json::Value;
    match schema {
        Value::Object(o) => {
            let number = o.get("type").and_then(Value::as_str) == Some("number");
            if let (true, Some(min)) = (number, o.get("minimum").and_then(Value::as_f64))
                && min.fract() != 0.0
            {
                let rule = serde_json::json!({
                    "rule": format!("self >= {min}"),
                    "message": format!("must be at least {min}"),
                });
                match o
                    .entry("x-kubernetes-validations")
                    .or_insert_with(|| serde_json::json!([]))
                {
                    Value::Array(rules) => rules.push(rule),
                    other => *other = serde_json::json!([rule]),
                }
            }
            for (key, v) in o.iter_mut() {
                if key != "default" && key != "x-kubernetes-validations" {
                    fractional_minimums(v);
                }
            }
        }
        Value::Array(items) => items.iter_mut().for_each(fractional_minimums),
        _ => {}
    }
}
