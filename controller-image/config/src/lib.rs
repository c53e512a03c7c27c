//! The parameter schema of edge-mpc, defined once.
//!
//! The same types are the `spec.uav` and `spec.mpc` sections of the `MpcController`
//! custom resource (their doc comments become `kubectl explain` text, their schema
//! attributes become the API server's validation) and the controller's config file,
//! which the operator renders into a ConfigMap. [`ControllerConfig::validate`] checks
//! what the schema cannot express, naming the offending field.
//!
//! Units: SI throughout; thrust is mass-normalised (m/s^2) inside the MPC and in
//! newtons only on the wire to the UAV.

mod duration;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

pub use duration::{DURATION_PATTERN, Duration, ParseDurationError};

/// Number of states of the UAV model: position (3), velocity (3), roll, pitch.
pub const STATE_DIM: usize = 8;
/// Number of inputs of the UAV model: mass-normalised thrust, roll and pitch references.
pub const INPUT_DIM: usize = 3;

/// The UAV this controller flies and the ROS topics it talks on.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase", default, deny_unknown_fields)]
pub struct UavSpec {
    /// Name of the UAV, used in logs, metrics labels and events.
    #[schemars(length(min = 1, max = 63))]
    pub name: String,
    /// ROS namespace of the UAV; relative topic names below are resolved in it.
    #[schemars(regex(pattern = r"^/([A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*)?$"))]
    pub ros_namespace: String,
    /// Topic of the UAV's state, `nav_msgs/Odometry` with the twist in the body frame (as RotorS publishes it).
    #[schemars(length(min = 1), regex(pattern = r"^\S+$"))]
    pub odometry_topic: String,
    /// Topic the controller publishes its command on, `mav_msgs/RollPitchYawrateThrust` (thrust.z in newtons).
    #[schemars(length(min = 1), regex(pattern = r"^\S+$"))]
    pub command_topic: String,
    /// Topic of the reference trajectory, `trajectory_msgs/MultiDOFJointTrajectory`.
    #[schemars(length(min = 1), regex(pattern = r"^\S+$"))]
    pub reference_topic: String,
    /// Topic of a single position setpoint, `geometry_msgs/PoseStamped`.
    #[schemars(length(min = 1), regex(pattern = r"^\S+$"))]
    pub setpoint_topic: String,
    /// Topic on which the UAV side reports when each command arrived (the downlink delay, d3).
    /// Optional: a UAV that does not publish it leaves d3 unmeasured.
    #[schemars(length(min = 1), regex(pattern = r"^\S+$"))]
    pub latency_feedback_topic: String,
    /// Mass of the UAV in kilograms, used to turn mass-normalised thrust into newtons.
    #[schemars(range(min = 0.01, max = 100.0))]
    pub mass_kg: f64,
}

impl Default for UavSpec {
    /// The RotorS hummingbird.
    fn default() -> Self {
        Self {
            name: "hummingbird".into(),
            ros_namespace: "/hummingbird".into(),
            odometry_topic: "odometry_sensor1/odometry".into(),
            command_topic: "command/roll_pitch_yawrate_thrust".into(),
            reference_topic: "command/trajectory".into(),
            setpoint_topic: "command/pose".into(),
            latency_feedback_topic: "command/latency_feedback".into(),
            mass_kg: 0.716,
        }
    }
}

impl UavSpec {
    /// Resolves a topic name in the UAV's namespace, as ROS does for relative names.
    pub fn resolve(&self, topic: &str) -> String {
        if topic.starts_with('/') {
            return topic.to_owned();
        }
        let ns = self.ros_namespace.trim_end_matches('/');
        format!("{ns}/{topic}")
    }
}

/// The model predictive controller: horizon, rate, cost, constraints, model and solver.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase", default, deny_unknown_fields)]
#[schemars(extend("x-kubernetes-validations" = [
    {
        "rule": "!has(self.stepSeconds) || self.stepSeconds * double(self.horizon) <= 60.0",
        "message": "the prediction window (horizon x stepSeconds) must not exceed 60 s: shorten the horizon or the step"
    },
    {
        "rule": "self.constraints.thrust.max > self.model.gravity && self.constraints.thrust.min < self.model.gravity",
        "message": "constraints.thrust must contain model.gravity, the hover thrust: the UAV could not hover otherwise"
    }
]))]
pub struct MpcParams {
    /// Number of prediction steps N of the optimal control problem.
    #[schemars(range(min = 1, max = 2000))]
    pub horizon: u32,
    /// Control rate in hertz: how often a new input is computed and sent.
    #[schemars(range(min = 1.0, max = 1000.0))]
    pub rate_hz: f64,
    /// Prediction step in seconds; when unset it is one control period, 1 / rateHz.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 0.0001, max = 1.0))]
    pub step_seconds: Option<f64>,
    /// Weights of the quadratic cost.
    pub weights: Weights,
    /// Box constraints on the inputs and on their change per step.
    pub constraints: Constraints,
    /// Parameters of the UAV model used for prediction.
    pub model: ModelParams,
    /// Which QP solver runs each real-time iteration, and its budget.
    pub solver: SolverSettings,
    /// Predict the state forward over the measured uplink and downlink delays before
    /// optimising, so the input is computed for the time it will act.
    pub delay_compensation: bool,
}

impl Default for MpcParams {
    /// The paper's NMPC: N = 100 at 100 Hz.
    fn default() -> Self {
        Self {
            horizon: 100,
            rate_hz: 100.0,
            step_seconds: None,
            weights: Weights::default(),
            constraints: Constraints::default(),
            model: ModelParams::default(),
            solver: SolverSettings::default(),
            delay_compensation: true,
        }
    }
}

impl MpcParams {
    /// The prediction step in seconds.
    pub fn step(&self) -> f64 {
        self.step_seconds.unwrap_or(1.0 / self.rate_hz)
    }

    /// The control period.
    pub fn period(&self) -> std::time::Duration {
        std::time::Duration::from_secs_f64(1.0 / self.rate_hz)
    }

    /// The time budget of one solve: the configured one, or 80% of the control period.
    pub fn solve_budget(&self) -> std::time::Duration {
        self.solver
            .time_budget
            .map(|d| d.std())
            .unwrap_or_else(|| self.period().mul_f64(0.8))
    }
}

/// Diagonal weights of the cost (paper, eq. 2).
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase", default, deny_unknown_fields)]
#[schemars(extend("x-kubernetes-validations" = [
    {"rule": "self.state.all(w, w >= 0.0) && self.input.all(w, w >= 0.0) && self.inputRate.all(w, w >= 0.0)",
     "message": "weights must be non-negative"}
]))]
pub struct Weights {
    /// State tracking weights, 8 values for x, y, z, vx, vy, vz, roll, pitch.
    pub state: [f64; STATE_DIM],
    /// Weights on the deviation from the hover input, 3 values for thrust, roll reference, pitch reference.
    pub input: [f64; INPUT_DIM],
    /// Weights on the change of the input between steps, 3 values for thrust, roll reference, pitch reference.
    pub input_rate: [f64; INPUT_DIM],
    /// Multiplier of the state weights at the last step of the horizon (terminal cost).
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub terminal_scale: f64,
}

impl Default for Weights {
    /// The weights published with the paper's NMPC.
    fn default() -> Self {
        Self {
            state: [4.0, 4.0, 40.0, 4.0, 4.0, 3.0, 5.0, 5.0],
            input: [3.0, 7.0, 7.0],
            input_rate: [3.0, 7.0, 7.0],
            terminal_scale: 1.0,
        }
    }
}

/// Box constraints on the inputs.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase", default, deny_unknown_fields)]
pub struct Constraints {
    /// Mass-normalised thrust bounds in m/s^2.
    pub thrust: ThrustBounds,
    /// Roll reference limit.
    pub roll: AngleLimit,
    /// Pitch reference limit.
    pub pitch: AngleLimit,
    /// Largest change of the roll and pitch references from one step to the next, in radians.
    #[schemars(range(min = 0.0001, max = 3.2))]
    pub angle_change_per_step: f64,
}

impl Default for Constraints {
    fn default() -> Self {
        Self {
            thrust: ThrustBounds::default(),
            roll: AngleLimit::default(),
            pitch: AngleLimit::default(),
            angle_change_per_step: 0.1,
        }
    }
}

/// Lower and upper bound of the mass-normalised thrust, in m/s^2.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase", default, deny_unknown_fields)]
#[schemars(extend("x-kubernetes-validations" = [
    {"rule": "self.min < self.max", "message": "thrust.min must be less than thrust.max"}
]))]
pub struct ThrustBounds {
    /// Smallest mass-normalised thrust, in m/s^2.
    #[schemars(range(min = 0.0, max = 100.0))]
    pub min: f64,
    /// Largest mass-normalised thrust, in m/s^2 (hummingbird: 24 N / 0.716 kg is about 33).
    #[schemars(range(min = 0.0, max = 100.0))]
    pub max: f64,
}

impl Default for ThrustBounds {
    fn default() -> Self {
        Self { min: 3.0, max: 15.5 }
    }
}

/// A symmetric limit on an angle reference.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase", default, deny_unknown_fields)]
pub struct AngleLimit {
    /// Largest magnitude of the angle reference, in radians.
    #[schemars(range(min = 0.0001, max = 1.5))]
    pub max: f64,
}

impl Default for AngleLimit {
    fn default() -> Self {
        Self { max: 0.4 }
    }
}

/// Parameters of the UAV model (paper, eq. 1).
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase", default, deny_unknown_fields)]
pub struct ModelParams {
    /// Gravitational acceleration in m/s^2.
    #[schemars(range(min = 0.1, max = 30.0))]
    pub gravity: f64,
    /// Linear drag coefficients Ax, Ay, Az, in 1/s.
    #[schemars(inner(range(min = 0.0, max = 10.0)))]
    pub drag: [f64; 3],
    /// Time constants of the roll and pitch response, in seconds.
    #[schemars(inner(range(min = 0.001, max = 10.0)))]
    pub tau: [f64; 2],
    /// Gains of the roll and pitch response (dimensionless).
    #[schemars(inner(range(min = 0.01, max = 10.0)))]
    pub gain: [f64; 2],
}

impl Default for ModelParams {
    fn default() -> Self {
        Self {
            gravity: 9.81,
            drag: [0.1, 0.1, 0.2],
            tau: [0.2, 0.2],
            gain: [1.0, 1.0],
        }
    }
}

/// The QP solver of each real-time iteration.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, JsonSchema, Default)]
#[serde(rename_all = "camelCase")]
pub enum QpSolverKind {
    /// Structure-exploiting interior-point solver (Riccati recursion over the stages).
    #[default]
    Riccati,
    /// Clarabel, a general sparse conic solver: the reference.
    Clarabel,
}

/// Solver choice, accuracy and budget.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase", default, deny_unknown_fields)]
pub struct SolverSettings {
    /// Which QP solver to use: riccati (fast, default) or clarabel (reference).
    pub kind: QpSolverKind,
    /// Convergence tolerance of the interior-point method (gap and residuals).
    #[schemars(range(min = 1e-12, max = 1.0))]
    pub tolerance: f64,
    /// Largest number of interior-point iterations of one solve.
    #[schemars(range(min = 1, max = 1000))]
    pub max_iterations: u32,
    /// Wall-clock budget of one solve (for example 5ms); when unset, 80% of the control period.
    /// A solve that overruns it is abandoned and the previous plan's next input is sent.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub time_budget: Option<Duration>,
}

impl Default for SolverSettings {
    fn default() -> Self {
        Self {
            kind: QpSolverKind::Riccati,
            tolerance: 1e-5,
            max_iterations: 30,
            time_budget: None,
        }
    }
}

/// The controller's config file: what the operator renders into the MPC pod's ConfigMap.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, JsonSchema, Default)]
#[serde(rename_all = "camelCase", default, deny_unknown_fields)]
pub struct ControllerConfig {
    /// The UAV and its topics.
    pub uav: UavSpec,
    /// The MPC.
    pub mpc: MpcParams,
    /// The controller's own runtime settings.
    pub runtime: RuntimeSettings,
}

/// Settings of the controller process that are not part of the MPC.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, JsonSchema)]
#[serde(rename_all = "camelCase", default, deny_unknown_fields)]
pub struct RuntimeSettings {
    /// URI of the ROS master; the `ROS_MASTER_URI` environment variable overrides it.
    pub ros_master_uri: String,
    /// Port of the HTTP server with /metrics, /status, /healthz and /readyz.
    pub metrics_port: u16,
    /// A state older than this is stale: the controller then commands a hover.
    pub stale_state_after: Duration,
    /// Window of the quantiles in the JSON status.
    pub status_window: Duration,
    /// What starts a control step: `timer` (every period, on the newest state) or
    /// `state` (as soon as a new state arrives, and at the latest one and a half periods
    /// after the last step, so a silent UAV still gets its hover command).
    pub trigger: ControlTrigger,
}

/// What starts a control step.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, JsonSchema, Default)]
#[serde(rename_all = "camelCase")]
pub enum ControlTrigger {
    /// A fixed-rate timer at `mpc.rateHz`, using the newest state.
    #[default]
    Timer,
    /// Each new state, with the timer as a watchdog.
    State,
}

impl Default for RuntimeSettings {
    fn default() -> Self {
        Self {
            ros_master_uri: "http://127.0.0.1:11311".into(),
            metrics_port: 9100,
            stale_state_after: Duration::from_millis(100),
            status_window: Duration::from_secs(10),
            trigger: ControlTrigger::Timer,
        }
    }
}

/// A field that failed validation, named by its path in the config file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct InvalidField {
    /// Dotted path of the field, for example `mpc.weights.state[2]`.
    pub field: String,
    /// What is wrong and what to write instead.
    pub message: String,
}

fn invalid(field: impl Into<String>, message: impl Into<String>) -> InvalidField {
    InvalidField {
        field: field.into(),
        message: message.into(),
    }
}

fn check_range(field: &str, value: f64, min: f64, max: f64) -> Result<(), InvalidField> {
    if !value.is_finite() || value < min || value > max {
        return Err(invalid(
            field,
            format!("must be a number from {min} to {max}, got {value}"),
        ));
    }
    Ok(())
}

fn check_all(field: &str, values: &[f64], min: f64, max: f64) -> Result<(), InvalidField> {
    values
        .iter()
        .enumerate()
        .try_for_each(|(i, v)| check_range(&format!("{field}[{i}]"), *v, min, max))
}

impl UavSpec {
    /// Checks the rules of the CRD's schema on a value read from a file.
    pub fn validate(&self, path: &str) -> Result<(), InvalidField> {
        if self.name.is_empty() || self.name.chars().count() > 63 {
            return Err(invalid(format!("{path}.name"), "must be 1 to 63 characters"));
        }
        // The schema's pattern: ^/([A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*)?$
        let ros_name = |n: &str| {
            n.chars().next().is_some_and(|c| c.is_ascii_alphabetic())
                && n.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
        };
        let absolute = self
            .ros_namespace
            .strip_prefix('/')
            .is_some_and(|rest| rest.is_empty() || rest.split('/').all(ros_name));
        if !absolute {
            return Err(invalid(
                format!("{path}.rosNamespace"),
                "must be an absolute ROS namespace such as /hummingbird (names start with a letter)",
            ));
        }
        for (name, topic) in [
            ("odometryTopic", &self.odometry_topic),
            ("commandTopic", &self.command_topic),
            ("referenceTopic", &self.reference_topic),
            ("setpointTopic", &self.setpoint_topic),
            ("latencyFeedbackTopic", &self.latency_feedback_topic),
        ] {
            if topic.is_empty() || topic.contains(char::is_whitespace) {
                return Err(invalid(
                    format!("{path}.{name}"),
                    "must be a ROS topic name without spaces",
                ));
            }
        }
        check_range(&format!("{path}.massKg"), self.mass_kg, 0.01, 100.0)
    }
}

impl MpcParams {
    /// Checks the rules of the CRD's schema and CEL validations on a value read from a file.
    pub fn validate(&self, path: &str) -> Result<(), InvalidField> {
        let f = |name: &str| format!("{path}.{name}");
        if !(1..=2000).contains(&self.horizon) {
            return Err(invalid(
                f("horizon"),
                format!("must be from 1 to 2000 steps, got {}", self.horizon),
            ));
        }
        check_range(&f("rateHz"), self.rate_hz, 1.0, 1000.0)?;
        if let Some(step) = self.step_seconds {
            check_range(&f("stepSeconds"), step, 0.0001, 1.0)?;
            if step * f64::from(self.horizon) > 60.0 {
                return Err(invalid(
                    f("stepSeconds"),
                    "the prediction window (horizon x stepSeconds) must not exceed 60 s",
                ));
            }
        }
        let w = &self.weights;
        check_all(&f("weights.state"), &w.state, 0.0, f64::MAX)?;
        check_all(&f("weights.input"), &w.input, 0.0, f64::MAX)?;
        check_all(&f("weights.inputRate"), &w.input_rate, 0.0, f64::MAX)?;
        check_range(&f("weights.terminalScale"), w.terminal_scale, 0.0, 1000.0)?;
        let c = &self.constraints;
        check_range(&f("constraints.thrust.min"), c.thrust.min, 0.0, 100.0)?;
        check_range(&f("constraints.thrust.max"), c.thrust.max, 0.0, 100.0)?;
        if c.thrust.min >= c.thrust.max {
            return Err(invalid(
                f("constraints.thrust"),
                "thrust.min must be less than thrust.max",
            ));
        }
        check_range(&f("constraints.roll.max"), c.roll.max, 0.0001, 1.5)?;
        check_range(&f("constraints.pitch.max"), c.pitch.max, 0.0001, 1.5)?;
        check_range(
            &f("constraints.angleChangePerStep"),
            c.angle_change_per_step,
            0.0001,
            3.2,
        )?;
        let m = &self.model;
        check_range(&f("model.gravity"), m.gravity, 0.1, 30.0)?;
        check_all(&f("model.drag"), &m.drag, 0.0, 10.0)?;
        check_all(&f("model.tau"), &m.tau, 0.001, 10.0)?;
        check_all(&f("model.gain"), &m.gain, 0.01, 10.0)?;
        if !(c.thrust.min < m.gravity && m.gravity < c.thrust.max) {
            return Err(invalid(
                f("constraints.thrust"),
                "must contain model.gravity, the hover thrust: the UAV could not hover otherwise",
            ));
        }
        check_range(&f("solver.tolerance"), self.solver.tolerance, 1e-12, 1.0)?;
        if !(1..=1000).contains(&self.solver.max_iterations) {
            return Err(invalid(f("solver.maxIterations"), "must be from 1 to 1000"));
        }
        if self.solver.time_budget.is_some_and(|d| d.is_zero()) {
            return Err(invalid(f("solver.timeBudget"), "must be positive"));
        }
        Ok(())
    }
}

impl ControllerConfig {
    /// Builds a config from a parsed file, naming the field at fault.
    pub fn from_json_value(value: serde_json::Value) -> Result<Self, InvalidField> {
        let config: Self = serde_json::from_value(value).map_err(|e| invalid("config", e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    /// Checks every section.
    pub fn validate(&self) -> Result<(), InvalidField> {
        self.uav.validate("uav")?;
        self.mpc.validate("mpc")?;
        let r = &self.runtime;
        if r.metrics_port == 0 {
            return Err(invalid("runtime.metricsPort", "must be a port from 1 to 65535"));
        }
        if !(r.ros_master_uri.starts_with("http://") || r.ros_master_uri.starts_with("https://")) {
            return Err(invalid(
                "runtime.rosMasterUri",
                "must be an http:// URI such as http://10.0.0.5:11311",
            ));
        }
        if r.stale_state_after.is_zero() {
            return Err(invalid("runtime.staleStateAfter", "must be positive"));
        }
        if r.status_window.is_zero() {
            return Err(invalid("runtime.statusWindow", "must be positive"));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_fly_the_hummingbird_and_validate() {
        let c = ControllerConfig::default();
        assert_eq!(c.uav.mass_kg, 0.716);
        assert_eq!(c.mpc.horizon, 100);
        assert!((c.mpc.step() - 0.01).abs() < 1e-12);
        assert_eq!(c.mpc.solve_budget(), std::time::Duration::from_millis(8));
        c.validate().unwrap_or_else(|e| panic!("{e}"));
    }

    #[test]
    fn an_empty_file_gets_every_default() {
        let c: ControllerConfig = serde_yaml_ng::from_str("{}").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(c, ControllerConfig::default());
    }

    #[test]
    fn partial_sections_keep_their_other_defaults() {
        let c: ControllerConfig = serde_yaml_ng::from_str("mpc: {horizon: 50, constraints: {thrust: {max: 20}}}")
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(c.mpc.horizon, 50);
        assert_eq!(c.mpc.constraints.thrust.max, 20.0);
        assert_eq!(c.mpc.constraints.thrust.min, 3.0);
        assert_eq!(c.mpc.weights, Weights::default());
    }

    #[test]
    fn wrong_weight_length_is_refused() {
        let err = serde_yaml_ng::from_str::<ControllerConfig>("mpc: {weights: {state: [1, 2, 3]}}")
            .expect_err("short weights");
        assert!(err.to_string().contains("length 8"), "{err}");
    }

    #[test]
    fn unknown_fields_are_refused() {
        let err = serde_yaml_ng::from_str::<ControllerConfig>("mpc: {horizn: 50}").expect_err("typo");
        assert!(err.to_string().contains("horizn"), "{err}");
    }

    #[test]
    fn validation_names_the_field() {
        type Breaker = fn(&mut ControllerConfig);
        let cases: Vec<(Breaker, &str)> = vec![
            (|c| c.mpc.horizon = 0, "mpc.horizon"),
            (|c| c.mpc.horizon = 2001, "mpc.horizon"),
            (|c| c.mpc.rate_hz = 0.5, "mpc.rateHz"),
            (|c| c.mpc.rate_hz = f64::NAN, "mpc.rateHz"),
            (|c| c.mpc.weights.state[2] = -1.0, "mpc.weights.state[2]"),
            (
                |c| c.mpc.weights.input_rate[0] = f64::INFINITY,
                "mpc.weights.inputRate[0]",
            ),
            (
                |c| c.mpc.constraints.thrust = ThrustBounds { min: 10.0, max: 5.0 },
                "mpc.constraints.thrust",
            ),
            (
                |c| c.mpc.constraints.thrust = ThrustBounds { min: 10.0, max: 15.0 },
                "mpc.constraints.thrust",
            ),
            (|c| c.mpc.model.tau[1] = 0.0, "mpc.model.tau[1]"),
            (|c| c.mpc.step_seconds = Some(0.9), "mpc.stepSeconds"),
            (
                |c| c.mpc.solver.time_budget = Some(Duration::default()),
                "mpc.solver.timeBudget",
            ),
            (|c| c.uav.mass_kg = 0.0, "uav.massKg"),
            (|c| c.uav.ros_namespace = "hummingbird".into(), "uav.rosNamespace"),
            (|c| c.runtime.metrics_port = 0, "runtime.metricsPort"),
            (
                |c| c.runtime.ros_master_uri = "localhost:11311".into(),
                "runtime.rosMasterUri",
            ),
        ];
        for (break_it, field) in cases {
            let mut c = ControllerConfig::default();
            break_it(&mut c);
            let err = c.validate().expect_err(field);
            assert_eq!(err.field, field, "{err}");
        }
    }

    #[test]
    fn control_trigger_defaults_to_the_timer() {
        assert_eq!(ControllerConfig::default().runtime.trigger, ControlTrigger::Timer);
        let c: ControllerConfig =
            serde_yaml_ng::from_str("runtime: {trigger: state}").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(c.runtime.trigger, ControlTrigger::State);
        assert!(serde_yaml_ng::from_str::<ControllerConfig>("runtime: {trigger: sometimes}").is_err());
    }

    #[test]
    fn topics_resolve_in_the_uav_namespace() {
        let uav = UavSpec::default();
        assert_eq!(
            uav.resolve(&uav.odometry_topic),
            "/hummingbird/odometry_sensor1/odometry"
        );
        assert_eq!(uav.resolve("/abs/topic"), "/abs/topic");
        let root = UavSpec {
            ros_namespace: "/".into(),
            ..UavSpec::default()
        };
        assert_eq!(root.resolve("cmd"), "/cmd");
    }

    #[test]
    fn schema_carries_bounds_and_cel_rules() {
        let schema = serde_json::to_value(schemars::schema_for!(MpcParams)).unwrap_or_default();
        let text = schema.to_string();
        assert!(text.contains("x-kubernetes-validations"), "{text}");
        assert_eq!(schema["properties"]["horizon"]["maximum"], 2000);
    }
}
