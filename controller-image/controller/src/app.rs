//! The controller service: config, the ROS node, the control thread, the HTTP server
//! and shutdown.

use std::collections::VecDeque;
use std::net::{IpAddr, Ipv4Addr, SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use edge_mpc_config::{ControlTrigger, ControllerConfig};
use tokio::sync::oneshot;
use tracing::{debug, info, warn};

use crate::command::{self, Change, FirstCommand, Handover, How, LastCommand, Now, Refused, Stamped, TakeoverStart};
use crate::control::{Controller, Reference, StateSample, StepKind, StepSettings, input_of, odometry_to_state};
use crate::handover::{Refusal, Role, TakeoverRequest, TakeoverResponse, YieldRequest, YieldResponse};
use crate::law::{self, LawKind};
use crate::standby::Arm;
use crate::status::{RosConnection, RosLink, StatusReport, UavLink};
use crate::telemetry::{StepMarks, Telemetry};
use edge_mpc_api::standby::{ArmRequest, HOLD_PATH, HoldRequest, STANDBY_PATH};
use edge_mpc_ros::msgs::{
    CommandLatency, MultiDofTrajectory, Odometry, PoseStamped, RollPitchYawrateThrust, RosMessage,
};
use edge_mpc_ros::wire::Time;
use edge_mpc_ros::{NodeOptions, Publisher, RosNode, http, net};

/// Command-line arguments.
#[derive(Debug, Clone, clap::Parser)]
#[command(
    name = "edge-mpc-controller",
    version,
    about = "edge-mpc's MPC controller: a ROS1 node that flies a UAV and measures every delay"
)]
pub struct Args {
    /// Config file (YAML, the ControllerConfig schema); without it every default applies.
    #[arg(long, env = "EDGE_MPC_CONFIG")]
    pub config: Option<PathBuf>,
    /// ROS name of the node, resolved in the UAV's namespace.
    #[arg(long, default_value = "edge_mpc_controller")]
    pub node_name: String,
    /// Control law: the MPC, or a position PD law (for tests and comparisons).
    #[arg(long, value_enum, default_value_t = LawKind::Mpc)]
    pub law: LawKind,
    /// Address of the HTTP server (/metrics, /status, /healthz, /readyz); default 0.0.0.0:runtime.metricsPort.
    #[arg(long)]
    pub listen: Option<SocketAddr>,
    /// Check the config (after environment overrides), print it as JSON and exit.
    #[arg(long)]
    pub check_config: bool,
    /// Role at start: `active` publishes its commands, `shadow` runs every step without
    /// publishing until a takeover (`POST /v1/takeover`). Pods made by the operator start
    /// in shadow.
    #[arg(long, env = "EDGE_MPC_ROLE", default_value = "active", value_parser = parse_role)]
    pub role: Role,
    /// Abort the process (like `kill -9`) at a point of the handover protocol, or stop it
    /// (`stop-before-command`), for fault tests.
    #[arg(long, value_enum, env = "EDGE_MPC_FAILPOINT")]
    pub failpoint: Option<Failpoint>,
    /// Keep the record of its last command in this file (on a memory-backed volume that
    /// outlives the container), and take command back by itself at start when the record
    /// says it commanded a moment ago and nobody commands now (README, the restart path).
    #[arg(long, env = "EDGE_MPC_COMMAND_RECORD")]
    pub command_record: Option<PathBuf>,
    /// How often to ask the ROS master again for the subscriptions' publishers and who
    /// uses the node's topics (it is asked for a restart every 500 ms either way), e.g.
    /// 5s or 500ms.
    #[arg(long, env = "EDGE_MPC_ROS_REFRESH_INTERVAL", default_value = "5s", value_parser = parse_interval)]
    pub ros_refresh_interval: Duration,
}

fn parse_interval(s: &str) -> Result<Duration, String> {
    let d: edge_mpc_config::Duration = s.parse().map_err(|e| format!("{e}"))?;
    let d = d.std();
    if d < Duration::from_millis(100) {
        return Err(format!("{s} is too short: 100ms at least"));
    }
    Ok(d)
}

fn parse_role(s: &str) -> Result<Role, String> {
    match s {
        "active" => Ok(Role::Active),
        "shadow" => Ok(Role::Shadow),
        other => Err(format!("role must be `active` or `shadow`, not `{other}`")),
    }
}

/// A point of the handover protocol where the process aborts (no cleanup, no
/// unregistering), to test what the other controller does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Failpoint {
    /// Outgoing: after its last command and the switch to shadow, before the yield answer.
    YieldBeforeAnswer,
    /// Incoming: after the yield answer arrived, before it becomes active.
    TakeoverAfterYield,
    /// Incoming: after its first command, before the takeover answer.
    TakeoverAfterFirstCommand,
    /// Commanding: after SIGUSR1, its next step planned to publish stops the whole process
    /// (SIGSTOP to itself) after the solve, before the command goes out: the worst moment
    /// for a stall. SIGCONT resumes it there. It does not abort.
    StopBeforeCommand,
}

/// Reads the config file and applies the environment (`ROS_MASTER_URI`); the error names the field.
pub fn load_config(
    path: Option<&std::path::Path>,
    env: impl Fn(&str) -> Option<String>,
) -> anyhow::Result<ControllerConfig> {
    let value: serde_json::Value = match path {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("cannot read config file {}", p.display()))?;
            if text.trim().is_empty() {
                serde_json::json!({})
            } else {
                serde_yaml_ng::from_str(&text).with_context(|| format!("config file {} is not YAML", p.display()))?
            }
        }
        None => serde_json::json!({}),
    };
    let mut config = ControllerConfig::from_json_value(value).map_err(|e| anyhow::anyhow!("invalid config: {e}"))?;
    if let Some(uri) = env("ROS_MASTER_URI").filter(|u| !u.is_empty()) {
        config.runtime.ros_master_uri = uri;
        config
            .validate()
            .map_err(|e| anyhow::anyhow!("invalid config (ROS_MASTER_URI): {e}"))?;
    }
    Ok(config)
}

/// The host other nodes reach this one by: `ROS_IP`, else `ROS_HOSTNAME`, else the local
/// address of the route to the master (found without sending anything).
pub async fn advertise_host(master_uri: &str, env: impl Fn(&str) -> Option<String>) -> anyhow::Result<String> {
    if let Some(h) = env("ROS_IP").or_else(|| env("ROS_HOSTNAME")).filter(|h| !h.is_empty()) {
        return Ok(h);
    }
    let master = http::Endpoint::parse(master_uri)?;
    let master = net::resolve(&master.host, master.port).await?;
    if master.ip().is_loopback() {
        return Ok(master.ip().to_string());
    }
    let probe = UdpSocket::bind((Ipv4Addr::UNSPECIFIED, 0))?;
    probe.connect(master)?;
    Ok(probe.local_addr()?.ip().to_string())
}

/// How long a restarted commander waits for its command subscription to connect to every
/// publisher the master lists before it counts silence anyway (one that cannot be reached).
const RESUME_SETTLE: Duration = Duration::from_secs(2);

/// Largest difference between a state's stamp and its arrival taken as a delay, seconds.
const MAX_CLOCK_OFFSET: f64 = 1.0;

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// What the ROS callbacks, the control thread and the HTTP server share.
#[derive(Debug)]
pub struct Shared {
    pub telemetry: Telemetry,
    latest: Mutex<(u64, Option<StateSample>)>,
    new_state: Condvar,
    reference: Mutex<Option<Arc<Reference>>>,
    /// (seq, stamp) of recent commands, to match latency feedback.
    sent: Mutex<VecDeque<(u32, Time)>>,
    /// Median-free running estimate of d3 (EWMA, in f64 bits) for delay compensation.
    downlink_estimate: AtomicU64,
    stop: AtomicBool,
    solver_ready: AtomicBool,
    stale_after: Duration,
    /// Role, term and the handover in progress.
    handover: Mutex<Handover>,
    /// The yield call waiting for the last command.
    pending_yield: Mutex<Option<oneshot::Sender<Result<LastCommand, Refused>>>>,
    /// The takeover call waiting for the first command.
    pending_takeover: Mutex<Option<oneshot::Sender<Result<FirstCommand, Refused>>>>,
    /// Wakes a timer-driven control thread for a step due off its beat.
    wake: Condvar,
    wake_lock: Mutex<()>,
    /// Mass of the UAV, to read the input back from another controller's command.
    mass_kg: f64,
    failpoint: Option<Failpoint>,
    /// SIGUSR1 arrived: the `stop-before-command` failpoint stops the process at the next
    /// step that publishes.
    stop_requested: AtomicBool,
    /// The commanding pod the standby was armed for, for the status.
    armed_for: Mutex<Option<String>>,
}

fn now() -> Now {
    Now {
        at: Instant::now(),
        wall_ns: Time::now().as_nanos(),
    }
}

fn refused(r: Refused) -> axum::response::Response {
    use axum::response::IntoResponse as _;
    let code = axum::http::StatusCode::from_u16(r.status).unwrap_or(axum::http::StatusCode::INTERNAL_SERVER_ERROR);
    (code, axum::Json(r.refusal)).into_response()
}

impl Shared {
    pub fn new(telemetry: Telemetry, stale_after: Duration) -> Self {
        Self {
            telemetry,
            latest: Mutex::new((0, None)),
            new_state: Condvar::new(),
            reference: Mutex::new(None),
            sent: Mutex::new(VecDeque::with_capacity(1024)),
            downlink_estimate: AtomicU64::new(0f64.to_bits()),
            stop: AtomicBool::new(false),
            solver_ready: AtomicBool::new(false),
            stale_after,
            handover: Mutex::new(Handover::new(Role::Active, Duration::from_millis(10), Instant::now())),
            pending_yield: Mutex::new(None),
            pending_takeover: Mutex::new(None),
            wake: Condvar::new(),
            wake_lock: Mutex::new(()),
            mass_kg: 0.716,
            failpoint: None,
            stop_requested: AtomicBool::new(false),
            armed_for: Mutex::new(None),
        }
    }

    /// Sets the role machine, the UAV's mass and the failpoint.
    pub fn with_handover(mut self, handover: Handover, mass_kg: f64, failpoint: Option<Failpoint>) -> Self {
        self.handover = Mutex::new(handover);
        self.mass_kg = mass_kg;
        self.failpoint = failpoint;
        self
    }

    /// Tells the control thread that the role machine may have a step due sooner.
    fn wake_control(&self) {
        // Taking the lock orders this after the thread's read of the due time, or before it.
        drop(lock(&self.wake_lock));
        self.wake.notify_all();
    }

    /// Sleeps until `next` or until a step the role machine wants falls due, whichever
    /// comes first; returns the time the step is scheduled for and whether it is off the beat.
    fn wait_for_step(&self, next: Instant) -> (Instant, bool) {
        let mut guard = lock(&self.wake_lock);
        loop {
            let due = lock(&self.handover).step_due().filter(|d| *d < next);
            let at = due.unwrap_or(next);
            let now = Instant::now();
            if at <= now || self.stopped() {
                return (at, due.is_some());
            }
            guard = self
                .wake
                .wait_timeout(guard, at - now)
                .map(|(g, _)| g)
                .unwrap_or_else(|p| p.into_inner().0);
        }
    }

    fn failpoint(&self, at: Failpoint) {
        if self.failpoint == Some(at) {
            eprintln!("edge-mpc-controller: failpoint {at:?} reached: abort");
            std::process::abort();
        }
    }

    /// The `stop-before-command` failpoint, if SIGUSR1 asked for it: stops the process
    /// here; it goes on when SIGCONT comes.
    fn stop_point(&self) {
        if self.failpoint == Some(Failpoint::StopBeforeCommand) && self.stop_requested.swap(false, Ordering::AcqRel) {
            eprintln!("edge-mpc-controller: failpoint StopBeforeCommand reached: SIGSTOP to itself");
            if let Err(e) = rustix::process::kill_process(rustix::process::getpid(), rustix::process::Signal::STOP) {
                eprintln!("edge-mpc-controller: failpoint StopBeforeCommand: cannot stop: {e}");
            }
            // A signal to the process stops its threads a moment later, this one too: it
            // must not go on to the command before it is stopped. The sleep is where it
            // stops; it returns when SIGCONT comes and the rest of the sleep has passed.
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Whether the UAV's state is arriving.
    fn state_arriving(&self) -> bool {
        lock(&self.latest)
            .1
            .is_some_and(|s| s.arrived.elapsed() <= self.stale_after)
    }

    /// Whether no state has ever arrived: the UAV sends none (on the ground, its link not
    /// up yet), so every controller commands hover and there is no plan to carry over.
    fn never_had_state(&self) -> bool {
        lock(&self.latest).1.is_none()
    }

    /// Acts on a change of the role machine: counts it, logs it, answers the call waiting for it.
    fn apply(&self, change: Change) {
        let c = &self.telemetry.counters;
        match change {
            Change::Yielded(last) => {
                c.yields.inc();
                info!(
                    term = last.term,
                    last_seq = last.seq,
                    "yielded: shadow after the last command"
                );
                self.failpoint(Failpoint::YieldBeforeAnswer);
                if let Some(tx) = lock(&self.pending_yield).take() {
                    let _ = tx.send(Ok(last));
                }
            }
            Change::TookOver(first) if first.how == How::Failover => {
                c.failovers.inc();
                warn!(
                    term = first.term,
                    first_seq = first.seq,
                    gap_ms = ?first.gap_ms,
                    "failover: the command topic fell silent, took command as the standby"
                );
            }
            Change::TookOver(first) if first.how == How::Resumed => {
                c.resumes.inc();
                warn!(
                    term = first.term,
                    first_seq = first.seq,
                    "resumed: it commanded before its restart and nobody commands: took command back"
                );
            }
            Change::TookOver(first) => {
                c.takeovers.inc();
                if let Some(gap) = first.gap_ms {
                    self.telemetry.handover_gap(gap / 1e3);
                }
                info!(term = first.term, first_seq = first.seq, gap_ms = ?first.gap_ms, how = first.how.as_str(), "took command");
                self.failpoint(Failpoint::TakeoverAfterFirstCommand);
                if let Some(tx) = lock(&self.pending_takeover).take() {
                    let _ = tx.send(Ok(first));
                }
            }
            Change::Reclaimed { term, last_seq } => {
                c.reclaims.inc();
                warn!(
                    term,
                    last_seq, "the incoming controller sent no command: took command back"
                );
            }
            Change::Fenced { term, by } => {
                c.fenced.inc();
                warn!(
                    term,
                    seq = by.seq,
                    "another controller commands with a later seq: shadow now"
                );
                let refusal = |what: &str| Refused {
                    status: 409,
                    refusal: Refusal {
                        error: format!("{what}: another controller's command with seq {} arrived", by.seq),
                        role: Role::Shadow,
                        term,
                    },
                };
                if let Some(tx) = lock(&self.pending_yield).take() {
                    let _ = tx.send(Err(refusal("fenced before its last command")));
                }
                if let Some(tx) = lock(&self.pending_takeover).take() {
                    let _ = tx.send(Err(refusal("fenced before its first command")));
                }
            }
            Change::Stalled { term, gap } => {
                c.stalls.inc();
                warn!(
                    term,
                    gap_ms = gap.as_secs_f64() * 1e3,
                    "its own steps stalled: reads the command topic before it publishes again"
                );
            }
            Change::ResumedAfterStall { term } => {
                info!(term, "nobody commanded while it stalled: commands again");
            }
            Change::SilenceRefused { term, last, quiet_ms } => {
                warn!(term, last_seq = ?last.map(|l| l.seq), "takeover refused: commands keep coming");
                let error = format!(
                    "another controller still commands: last command seq {} {:.1} ms ago",
                    last.map_or_else(|| "none".into(), |l| l.seq.to_string()),
                    quiet_ms.unwrap_or(f64::NAN)
                );
                if let Some(tx) = lock(&self.pending_takeover).take() {
                    let _ = tx.send(Err(Refused {
                        status: 502,
                        refusal: Refusal {
                            error,
                            role: Role::Shadow,
                            term,
                        },
                    }));
                }
            }
        }
    }

    /// Takes a command seen on the command topic: its own are ignored, another
    /// controller's go to the role machine (the applied input, fencing, the handover).
    pub fn on_command(&self, topic: &str, msg: Result<RollPitchYawrateThrust, edge_mpc_ros::wire::DecodeError>) {
        let arrived = now();
        let cmd = match msg {
            Ok(m) => m,
            Err(e) => {
                debug!(topic, error = %e, "malformed command dropped");
                return self.telemetry.malformed(topic);
            }
        };
        let (seq, stamp) = (cmd.header.seq, cmd.header.stamp);
        if lock(&self.sent).iter().rev().any(|(s, t)| *s == seq && *t == stamp) {
            return;
        }
        self.telemetry.counters.foreign_commands.inc();
        let input = cmd.is_finite().then(|| {
            let yaw = lock(&self.latest).1.map(|s| s.state.yaw).unwrap_or(0.0);
            input_of(&cmd, yaw, self.mass_kg)
        });
        let seen = Stamped {
            seq,
            stamp_ns: stamp.as_nanos(),
        };
        let change = lock(&self.handover).foreign_command(seen, input, arrived);
        if let Some(c) = change {
            self.apply(c);
        }
    }

    /// Takes an odometry message.
    pub fn on_odometry(&self, topic: &str, msg: Result<Odometry, edge_mpc_ros::wire::DecodeError>, received: Time) {
        let arrived = Instant::now();
        let odom = match msg {
            Ok(m) if m.is_finite() => m,
            Ok(_) => return self.telemetry.non_finite(topic),
            Err(e) => {
                debug!(topic, error = %e, "malformed odometry dropped");
                return self.telemetry.malformed(topic);
            }
        };
        let state = odometry_to_state(&odom);
        let d1 = received.seconds_since(odom.header.stamp);
        // A stamp on another clock (Gazebo's simulation time, an unsynchronised UAV) gives
        // no delay: the state is then aged from its arrival.
        let stamp = if odom.header.stamp.is_zero() || d1.abs() > MAX_CLOCK_OFFSET {
            self.telemetry.counters.unsynchronised_stamps.inc();
            received
        } else {
            self.telemetry.uplink(arrived, d1);
            odom.header.stamp
        };
        self.telemetry.counters.states.inc();
        {
            let mut reference = lock(&self.reference);
            let p = [state.x[0], state.x[1], state.x[2]];
            let r = reference.get_or_insert_with(|| {
                Arc::new(Reference::Hold {
                    position: p,
                    yaw: state.yaw,
                })
            });
            let (want, _, _) = r.at(stamp.as_nanos());
            let error = (0..3).map(|i| (p[i] - want[i]).powi(2)).sum::<f64>().sqrt();
            drop(reference);
            self.telemetry.tracking_error(arrived, error);
        }
        let mut latest = lock(&self.latest);
        latest.0 += 1;
        latest.1 = Some(StateSample {
            state,
            stamp,
            received,
            arrived,
        });
        drop(latest);
        self.new_state.notify_all();
    }

    /// Takes a reference message.
    pub fn on_reference(&self, topic: &str, reference: Result<Option<Reference>, ()>) {
        match reference {
            Ok(Some(r)) => {
                *lock(&self.reference) = Some(Arc::new(r));
                self.telemetry.counters.references.inc();
            }
            Ok(None) => self.telemetry.non_finite(topic),
            Err(()) => self.telemetry.malformed(topic),
        }
    }

    /// Takes a latency feedback message: d3 of a command this controller sent.
    pub fn on_latency(&self, topic: &str, msg: Result<CommandLatency, edge_mpc_ros::wire::DecodeError>) {
        let Ok(m) = msg else {
            return self.telemetry.malformed(topic);
        };
        let known = lock(&self.sent)
            .iter()
            .any(|(seq, stamp)| *seq == m.command_seq && *stamp == m.command_stamp);
        if !known {
            self.telemetry.counters.latency_feedback_unmatched.inc();
            return;
        }
        let d3 = m.received.seconds_since(m.command_stamp);
        let old = f64::from_bits(self.downlink_estimate.load(Ordering::Relaxed));
        let new = if self.telemetry.counters.latency_feedback.get() == 0 {
            d3
        } else {
            0.9 * old + 0.1 * d3
        };
        self.downlink_estimate.store(new.to_bits(), Ordering::Relaxed);
        self.telemetry.downlink(Instant::now(), d3);
    }

    fn record_sent(&self, seq: u32, stamp: Time) {
        let mut sent = lock(&self.sent);
        if sent.len() >= 1024 {
            sent.pop_front();
        }
        sent.push_back((seq, stamp));
    }

    /// `POST /v1/standby`: arms it as the standby; answers its standby state.
    pub fn arm_standby(&self, req: &ArmRequest) -> axum::response::Response {
        let failover_after = Duration::from_secs_f64(req.failover_after_ms.max(0.0) / 1e3);
        if !req.failover_after_ms.is_finite() {
            return refused(self.refusal(400, "failover_after_ms must be a finite number of milliseconds".into()));
        }
        let arm = Arm {
            term: req.term,
            failover_after,
        };
        let result = lock(&self.handover).arm_standby(arm, Instant::now());
        match result {
            Ok(()) => {
                *lock(&self.armed_for) = req.active_pod.clone();
                info!(
                    term = req.term,
                    failover_after_ms = req.failover_after_ms,
                    active = ?req.active_pod,
                    "armed as the standby"
                );
                self.wake_control();
                self.standby_answer()
            }
            Err(r) => refused(r),
        }
    }

    /// `POST /v1/standby/hold`.
    pub fn hold_standby(&self, req: &HoldRequest) -> axum::response::Response {
        let result = lock(&self.handover).hold_standby(req.term, Duration::from_millis(req.for_ms), Instant::now());
        match result {
            Ok(_) => {
                debug!(term = req.term, for_ms = req.for_ms, "standby held");
                self.wake_control();
                self.standby_answer()
            }
            Err(r) => refused(r),
        }
    }

    /// `DELETE /v1/standby`.
    pub fn disarm_standby(&self) -> axum::response::Response {
        let was = lock(&self.handover).standby_state(Instant::now(), true).armed;
        lock(&self.handover).disarm_standby();
        *lock(&self.armed_for) = None;
        if was {
            info!("disarmed: an ordinary shadow again");
        }
        self.wake_control();
        self.standby_answer()
    }

    fn standby_answer(&self) -> axum::response::Response {
        use axum::response::IntoResponse as _;
        let fresh = self.state_arriving();
        let mut state = lock(&self.handover).standby_state(Instant::now(), fresh);
        state.active_pod = lock(&self.armed_for).clone().filter(|_| state.armed);
        axum::Json(state).into_response()
    }

    fn refusal(&self, status: u16, error: String) -> Refused {
        let h = lock(&self.handover);
        Refused {
            status,
            refusal: Refusal {
                error,
                role: h.role(),
                term: h.term(),
            },
        }
    }

    /// Asks the control thread to stop.
    pub fn stop(&self) {
        self.stop.store(true, Ordering::Release);
        self.new_state.notify_all();
        self.wake_control();
    }

    fn stopped(&self) -> bool {
        self.stop.load(Ordering::Acquire)
    }

    /// The JSON status, without identity fields.
    pub fn report(&self, node: &RosNode) -> StatusReport {
        let now = Instant::now();
        let re = node.reregistrations();
        let counted = self.telemetry.counters.master_reregistrations.get();
        if re > counted {
            self.telemetry.counters.master_reregistrations.inc_by(re - counted);
        }
        let restored = node.peer_registrations_restored();
        let counted = self.telemetry.counters.peer_registrations_restored.get();
        if restored > counted {
            self.telemetry
                .counters
                .peer_registrations_restored
                .inc_by(restored - counted);
        }
        let mut r = self.telemetry.report(now);
        let age = lock(&self.latest).1.map(|s| now.saturating_duration_since(s.arrived));
        r.uav_link = UavLink {
            state_arriving: age.is_some_and(|a| a <= self.stale_after),
            last_state_age_ms: age.map(|a| a.as_secs_f64() * 1e3),
        };
        let connections = node
            .connections()
            .into_iter()
            .map(|(topic, direction, l)| RosConnection {
                topic,
                direction: direction.into(),
                peer: l.peer,
                nodelay_requested: l.nodelay_requested,
                nodelay: l.nodelay_on_socket,
            })
            .collect();
        r.ros = RosLink {
            registered: node.is_registered(),
            node: node.name().to_owned(),
            connections,
        };
        self.fill_role(&mut r);
        r
    }

    /// The role fields of the status (and the role gauges).
    fn fill_role(&self, r: &mut StatusReport) {
        let fresh = self.state_arriving();
        let h = lock(&self.handover);
        r.role = h.role();
        r.term = h.term();
        r.last_handover = h.last_handover().cloned();
        r.standby = h.standby_state(Instant::now(), fresh);
        r.last_failover = h.last_failover().cloned();
        drop(h);
        r.standby.active_pod = lock(&self.armed_for).clone().filter(|_| r.standby.armed);
        self.telemetry.set_role(r.role == Role::Active, r.term);
    }
}

/// Where the control loop's commands go: the ROS1 publisher here; a ROS 2 transport
/// would implement it too, leaving the loop untouched.
pub trait CommandSink {
    /// The next `header.seq`.
    fn next_seq(&self) -> u32;
    /// Makes `seq` the next `header.seq`.
    fn set_next_seq(&self, seq: u32);
    /// Sends a command without blocking.
    fn send(&self, cmd: &RollPitchYawrateThrust);
}

impl CommandSink for Publisher<RollPitchYawrateThrust> {
    fn next_seq(&self) -> u32 {
        Publisher::next_seq(self)
    }
    fn set_next_seq(&self, seq: u32) {
        Publisher::set_next_seq(self, seq)
    }
    fn send(&self, cmd: &RollPitchYawrateThrust) {
        self.publish(cmd);
    }
}

/// Runs the control loop on the calling thread until [`Shared::stop`]. Every step runs
/// alike in both roles (the same timing and measurements); the role machine decides
/// whether its command is published, and in shadow which input was actually applied.
pub fn control_loop(
    shared: &Shared,
    mut controller: Controller,
    publisher: &dyn CommandSink,
    period: Duration,
    trigger: ControlTrigger,
) {
    let t = &shared.telemetry;
    t.set_period(period);
    let mut next = Instant::now() + period;
    let mut seen = 0u64;
    let mut last_step = Instant::now();
    while !shared.stopped() {
        let scheduled = match trigger {
            ControlTrigger::Timer => {
                let (s, off_beat) = shared.wait_for_step(next);
                // A step due off the beat (a takeover's first command, a reclaim) moves
                // the beat with it: the commands keep one period apart.
                next = if off_beat { s + period } else { next + period };
                let now = Instant::now();
                if next <= now {
                    // Fell behind by more than a period: skip the missed ticks (they count as misses below).
                    next = now + period;
                }
                s
            }
            ControlTrigger::State => {
                // The watchdog waits half a period longer than the rate, so a UAV publishing at
                // the control rate triggers every step itself despite its jitter.
                let deadline = last_step + period.mul_f64(1.5);
                let mut latest = lock(&shared.latest);
                while latest.0 == seen && !shared.stopped() {
                    let now = Instant::now();
                    if now >= deadline {
                        break;
                    }
                    latest = shared
                        .new_state
                        .wait_timeout(latest, deadline - now)
                        .map(|(g, _)| g)
                        .unwrap_or_else(|p| p.into_inner().0);
                }
                let arrived = latest.1.map(|s| s.arrived);
                let fresh = latest.0 != seen;
                seen = latest.0;
                drop(latest);
                match arrived {
                    Some(a) if fresh => a,
                    _ => deadline,
                }
            }
        };
        if shared.stopped() {
            break;
        }
        let start = Instant::now();
        last_step = start;
        let wall = Time::now();
        let state = lock(&shared.latest).1;
        let reference = lock(&shared.reference).clone();
        let reference = reference.unwrap_or_else(|| {
            Arc::new(Reference::Hold {
                position: [0.0; 3],
                yaw: 0.0,
            })
        });
        let d3 = f64::from_bits(shared.downlink_estimate.load(Ordering::Relaxed));
        let fresh = state.is_some_and(|s| start.saturating_duration_since(s.arrived) <= shared.stale_after);
        let (plan, change) = lock(&shared.handover).plan_step_with(
            Now {
                at: start,
                wall_ns: wall.as_nanos(),
            },
            fresh,
        );
        if let Some(c) = change {
            shared.apply(c);
        }
        if let Some((stamp_ns, input)) = plan.applied {
            controller.applied(stamp_ns, input);
        }
        controller.set_publishing(plan.publish);
        let result = controller.step(state.as_ref(), &reference, start, wall, d3);
        // The plan was made before the solve: the last word is had just before the write.
        let publish = plan.publish && {
            shared.stop_point();
            let (publish, change) = lock(&shared.handover).may_publish(Instant::now());
            if let Some(c) = change {
                shared.apply(c);
            }
            publish
        };
        let published = if publish {
            let mut cmd = result.command;
            if let Some(seq) = plan.next_seq {
                publisher.set_next_seq(seq);
            }
            cmd.header.seq = publisher.next_seq();
            cmd.header.stamp = Time::now();
            shared.record_sent(cmd.header.seq, cmd.header.stamp);
            publisher.send(&cmd);
            let published = Instant::now();
            t.command_published(published);
            let change = lock(&shared.handover).published(
                cmd.header.seq,
                cmd.header.stamp.as_nanos(),
                result.input,
                Now {
                    at: published,
                    wall_ns: cmd.header.stamp.as_nanos(),
                },
            );
            if let Some(c) = change {
                shared.apply(c);
            }
            published
        } else {
            // In shadow the step ends where it would have published.
            Instant::now()
        };
        match result.kind {
            StepKind::Solved => {}
            StepKind::Fallback => {
                t.counters.fallbacks.inc();
            }
            StepKind::HoverStale => {
                t.counters.stale_states.inc();
                t.counters.hover_commands.inc();
            }
            StepKind::HoverNoInput => {
                t.counters.hover_commands.inc();
            }
        }
        if result.solver_failed {
            t.counters.solver_failures.inc();
        }
        if result.overrun {
            t.counters.solve_overruns.inc();
        }
        let marks = StepMarks {
            missed: published > scheduled + period,
            // A step without a fresh state has nothing to solve for: it is judged by the
            // link objectives (stale states), not counted as a fallback.
            with_state: result.kind != StepKind::HoverStale,
            fallback: result.kind != StepKind::Solved && result.kind != StepKind::HoverStale,
            solver_failed: result.solver_failed,
        };
        let solve = result
            .solve_time
            .map(|d| (d.as_secs_f64(), result.iterations, result.status));
        t.step(published, published.duration_since(start).as_secs_f64(), marks, solve);
    }
}

/// Keeps the record of the last command in `path` (see [`crate::resume`]) every 10 ms,
/// off the control thread: while it commands, and once when it stops commanding (a
/// controller that yielded or was fenced must not take command back after a restart). A
/// record it found at start is left as it is until this process commands.
fn keep_command_record(shared: &Shared, path: &std::path::Path) {
    let mut written: Option<crate::resume::CommandRecord> = None;
    while !shared.stopped() {
        let record = {
            let h = lock(&shared.handover);
            h.own_last().map(|(seq, stamp_ns, _)| crate::resume::CommandRecord {
                role: h.role(),
                term: h.term(),
                seq,
                stamp_ns,
            })
        };
        if let Some(r) = record.filter(|r| Some(*r) != written && (r.role == Role::Active || written.is_some())) {
            match crate::resume::write(path, &r) {
                Ok(()) => written = Some(r),
                Err(e) => {
                    warn!(path = %path.display(), error = %e, "cannot write the command record");
                    std::thread::sleep(Duration::from_secs(1));
                }
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Posts `body` as JSON to `base` (`http://host:port`) + `path`: the status code and the
/// body of the answer. Connection refused, a reset or no answer within `timeout` is an error.
pub async fn post_json(
    base: &str,
    path: &str,
    body: &impl serde::Serialize,
    timeout: Duration,
) -> anyhow::Result<(u16, Vec<u8>)> {
    let body = serde_json::to_vec(body)?;
    let answer = http::post(
        &format!("{base}{path}"),
        "application/json",
        body,
        timeout,
        http::MAX_RESPONSE,
    )
    .await?;
    Ok((answer.status, answer.body.to_vec()))
}

/// `POST /v1/takeover`: take command at the request's term, from the outgoing
/// controller it names (yield) or, without one or when it cannot be reached, after
/// silence on the command topic. Answers after the first command.
///
/// The handover runs in a task of its own: a caller that goes away mid-call (an operator
/// killed after it sent the request) drops this handler's future, and the handover must
/// still complete or fail between the two controllers. Dropped half-way, it would stay
/// in progress for good and every later takeover would be refused (409).
async fn takeover(
    shared: Arc<Shared>,
    ready: bool,
    revision: String,
    req: TakeoverRequest,
) -> axum::response::Response {
    use axum::response::IntoResponse as _;
    match tokio::spawn(run_takeover(shared, ready, revision, req)).await {
        Ok(response) => response,
        Err(e) => (
            axum::http::StatusCode::INTERNAL_SERVER_ERROR,
            format!("takeover failed: {e}"),
        )
            .into_response(),
    }
}

async fn run_takeover(
    shared: Arc<Shared>,
    ready: bool,
    revision: String,
    req: TakeoverRequest,
) -> axum::response::Response {
    use axum::response::IntoResponse as _;
    let started = now();
    let (rx, start, period, wait) = {
        let mut h = lock(&shared.handover);
        let start = match h.takeover(&req, ready, started) {
            Ok(s) => s,
            Err(r) => return refused(r),
        };
        // Registered before the lock goes, so the control thread cannot finish first.
        let (tx, rx) = oneshot::channel();
        *lock(&shared.pending_takeover) = Some(tx);
        let wait = h.silence_timeout(req.silence_periods) + h.first_command_timeout();
        (rx, start, h.period(), wait)
    };
    info!(term = req.term, from = ?req.from, "takeover requested");
    if let TakeoverStart::CallOutgoing { url, term } = start {
        let timeout = period * command::YIELD_CALL_PERIODS;
        let body = YieldRequest {
            term,
            to_revision: Some(revision).filter(|r| !r.is_empty()),
            sent_at_ns: started.wall_ns,
            timeout_ms: timeout.as_secs_f64() * 1e3,
        };
        let sent = Instant::now();
        let answer = post_json(&url, crate::handover::YIELD_PATH, &body, timeout).await;
        let round_trip = sent.elapsed();
        let failed = |why: String| {
            warn!(term, outgoing = %url, why, "yield call failed: taking command only after silence on the topic");
            lock(&shared.handover).yield_failed(term, Instant::now());
        };
        match answer {
            Ok((200, body)) => match serde_json::from_slice::<YieldResponse>(&body) {
                Ok(answer) => {
                    shared.failpoint(Failpoint::TakeoverAfterYield);
                    let accepted = lock(&shared.handover).yield_answered(term, &answer, round_trip, now());
                    shared.wake_control();
                    if let Err(r) = accepted {
                        lock(&shared.pending_takeover).take();
                        warn!(term, error = %r.refusal.error, "yield answer refused");
                        return refused(r);
                    }
                }
                Err(e) => failed(format!("malformed yield answer: {e}")),
            },
            Ok((409, body)) => {
                lock(&shared.handover).yield_refused(term);
                lock(&shared.pending_takeover).take();
                let theirs = serde_json::from_slice::<Refusal>(&body)
                    .map(|r| r.error)
                    .unwrap_or_else(|_| String::from_utf8_lossy(&body).into_owned());
                let h = lock(&shared.handover);
                return refused(Refused {
                    status: 409,
                    refusal: Refusal {
                        error: format!("the outgoing controller refused to yield: {theirs}"),
                        role: h.role(),
                        term: h.term(),
                    },
                });
            }
            Ok((code, body)) => failed(format!("status {code}: {}", String::from_utf8_lossy(&body))),
            Err(e) => failed(format!("{e:#}")),
        }
    }
    shared.wake_control();
    match tokio::time::timeout(wait, rx).await {
        Ok(Ok(Ok(first))) => axum::Json(TakeoverResponse {
            role: Role::Active,
            term: first.term,
            first_seq: first.seq,
            gap_ms: first.gap_ms,
            how: first.how.as_str().into(),
        })
        .into_response(),
        Ok(Ok(Err(r))) => refused(r),
        Ok(Err(_)) | Err(_) => {
            let h = lock(&shared.handover);
            refused(Refused {
                status: 504,
                refusal: Refusal {
                    error: format!("no first command within {wait:?}"),
                    role: h.role(),
                    term: h.term(),
                },
            })
        }
    }
}

/// `POST /v1/yield`: publish one more command, switch to shadow, answer with it.
async fn yield_command(shared: Arc<Shared>, req: YieldRequest) -> axum::response::Response {
    use axum::response::IntoResponse as _;
    let (mut rx, timeout, period) = {
        let mut h = lock(&shared.handover);
        let at = now();
        if let Err(r) = h.yield_requested(&req, at) {
            return refused(r);
        }
        if let Some(last) = h.yield_if_idle(at) {
            let period = h.period();
            drop(h);
            info!(term = req.term, to = ?req.to_revision, "yield requested: not commanding, yielded at once");
            let answer = YieldResponse {
                idle: true,
                ..command::yield_response(&last, period, Instant::now())
            };
            return axum::Json(answer).into_response();
        }
        let (tx, rx) = oneshot::channel();
        *lock(&shared.pending_yield) = Some(tx);
        (rx, h.yield_answer_timeout(), h.period())
    };
    info!(term = req.term, to = ?req.to_revision, "yield requested");
    let last = match tokio::time::timeout(timeout, &mut rx).await {
        Ok(Ok(r)) => r,
        Ok(Err(_)) | Err(_) => {
            lock(&shared.handover).yield_abandoned(req.term);
            // It may have yielded just now, between the timeout and the line above.
            match rx.try_recv() {
                Ok(r) => r,
                Err(_) => {
                    lock(&shared.pending_yield).take();
                    let h = lock(&shared.handover);
                    return refused(Refused {
                        status: 503,
                        refusal: Refusal {
                            error: format!("no command published within {timeout:?}: not yielded"),
                            role: h.role(),
                            term: h.term(),
                        },
                    });
                }
            }
        }
    };
    match last {
        Ok(last) => axum::Json(command::yield_response(&last, period, Instant::now())).into_response(),
        Err(r) => refused(r),
    }
}

async fn serve_http(
    listener: tokio::net::TcpListener,
    shared: Arc<Shared>,
    node: RosNode,
    revision: String,
    uav: String,
) -> std::io::Result<()> {
    use axum::http::{StatusCode, header};
    use axum::routing::{get, post};
    let takeover_route = {
        let (shared, node, revision) = (shared.clone(), node.clone(), revision.clone());
        move |body: axum::body::Bytes| {
            let set_up = node.is_registered() && shared.solver_ready.load(Ordering::Acquire);
            // No state ever (the UAV sends none: on the ground, its link not up yet), or
            // nobody commands: every controller would command hover, there is no plan to
            // carry over, so no state is needed.
            let state = shared.state_arriving()
                || shared.never_had_state()
                || lock(&shared.handover).topic_quiet(Instant::now());
            let (shared, revision) = (shared.clone(), revision.clone());
            async move {
                match serde_json::from_slice::<TakeoverRequest>(&body) {
                    // Taking over from a commanding controller needs a current plan, so the
                    // UAV's state must be arriving; with no commander at all, a controller
                    // that commands hover until the state arrives beats none.
                    Ok(req) => {
                        let ready = set_up && (state || req.from.is_none());
                        takeover(shared, ready, revision, req).await
                    }
                    Err(e) => bad_request(&shared, e),
                }
            }
        }
    };
    let yield_route = {
        let shared = shared.clone();
        move |body: axum::body::Bytes| {
            let shared = shared.clone();
            async move {
                match serde_json::from_slice::<YieldRequest>(&body) {
                    Ok(req) => yield_command(shared, req).await,
                    Err(e) => bad_request(&shared, e),
                }
            }
        }
    };
    let arm_route = {
        let shared = shared.clone();
        move |body: axum::body::Bytes| {
            let shared = shared.clone();
            async move {
                match serde_json::from_slice::<ArmRequest>(&body) {
                    Ok(req) => shared.arm_standby(&req),
                    Err(e) => bad_request(&shared, e),
                }
            }
        }
    };
    let hold_route = {
        let shared = shared.clone();
        move |body: axum::body::Bytes| {
            let shared = shared.clone();
            async move {
                match serde_json::from_slice::<HoldRequest>(&body) {
                    Ok(req) => shared.hold_standby(&req),
                    Err(e) => bad_request(&shared, e),
                }
            }
        }
    };
    let disarm_route = {
        let shared = shared.clone();
        move || {
            let shared = shared.clone();
            async move { shared.disarm_standby() }
        }
    };
    let status = {
        let (shared, node) = (shared.clone(), node.clone());
        move || {
            let mut r = shared.report(&node);
            r.revision = revision.clone();
            r.uav = uav.clone();
            async move { axum::Json(r) }
        }
    };
    let metrics = {
        let (shared, node) = (shared.clone(), node.clone());
        move || {
            let _ = shared.report(&node);
            let text = shared.telemetry.prometheus_text();
            async move {
                (
                    [(
                        header::CONTENT_TYPE,
                        "application/openmetrics-text; version=1.0.0; charset=utf-8",
                    )],
                    text,
                )
            }
        }
    };
    let ready = move || {
        let ok = node.is_registered() && shared.solver_ready.load(Ordering::Acquire);
        async move {
            if ok {
                (StatusCode::OK, "ready\n")
            } else {
                (
                    StatusCode::SERVICE_UNAVAILABLE,
                    "not registered with the ROS master, or the solver is not set up\n",
                )
            }
        }
    };
    let app = axum::Router::new()
        .route("/status", get(status))
        .route("/metrics", get(metrics))
        .route("/healthz", get(|| async { "ok\n" }))
        .route("/readyz", get(ready))
        .route(crate::handover::TAKEOVER_PATH, post(takeover_route))
        .route(crate::handover::YIELD_PATH, post(yield_route))
        .route(STANDBY_PATH, post(arm_route).delete(disarm_route))
        .route(HOLD_PATH, post(hold_route));
    axum::serve(listener, app).await
}

fn bad_request(shared: &Shared, e: serde_json::Error) -> axum::response::Response {
    let h = lock(&shared.handover);
    refused(Refused {
        status: 400,
        refusal: Refusal {
            error: format!("not a valid request: {e}"),
            role: h.role(),
            term: h.term(),
        },
    })
}

async fn wait_for_stop(node: &RosNode) -> &'static str {
    use tokio::signal::unix::{SignalKind, signal};
    let mut term = match signal(SignalKind::terminate()) {
        Ok(s) => s,
        Err(e) => {
            warn!(error = %e, "cannot watch SIGTERM");
            return std::future::pending().await;
        }
    };
    let mut kill = node.kill_requested();
    tokio::select! {
        _ = term.recv() => "SIGTERM",
        _ = tokio::signal::ctrl_c() => "SIGINT",
        _ = kill.wait_for(|k| *k) => "shutdown request from ROS",
    }
}

/// Runs the controller until SIGTERM, SIGINT or a ROS shutdown request.
pub async fn run(args: Args) -> anyhow::Result<()> {
    let env = |k: &str| std::env::var(k).ok();
    let config = load_config(args.config.as_deref(), env)?;
    if args.check_config {
        println!("{}", serde_json::to_string_pretty(&config)?);
        return Ok(());
    }
    let uav = &config.uav;
    let rt = &config.runtime;
    let law = law::build(args.law, &config.mpc).map_err(|e| anyhow::anyhow!("cannot set up the control law: {e}"))?;
    info!(
        law = law.name(),
        horizon = law.horizon(),
        rate_hz = config.mpc.rate_hz,
        "control law ready"
    );
    let mut handover = Handover::new(args.role, config.mpc.period(), Instant::now());
    // The record of a command given before a restart of the container: its seq is the
    // floor of every command from now on; the resume waits until the command topic can be
    // seen (below).
    let record = args.command_record.as_deref().and_then(crate::resume::read);
    let resume = record
        .and_then(|r| crate::resume::resume_from(&r, Time::now().as_nanos(), config.mpc.period()))
        .filter(|_| args.role == Role::Shadow);
    if let Some(r) = resume {
        handover.seed_seq_floor(r.seq_floor, r.last_stamp_ns);
    }
    if record.is_some() && resume.is_none() {
        debug!(record = ?record, "no command to resume");
    }
    let shared = Arc::new(
        Shared::new(Telemetry::new(rt.status_window.std()), rt.stale_state_after.std()).with_handover(
            handover,
            uav.mass_kg,
            args.failpoint,
        ),
    );
    match args.failpoint {
        Some(Failpoint::StopBeforeCommand) => {
            use tokio::signal::unix::{SignalKind, signal};
            let mut usr1 = signal(SignalKind::user_defined1()).context("cannot watch SIGUSR1")?;
            let shared = shared.clone();
            tokio::spawn(async move {
                while usr1.recv().await.is_some() {
                    shared.stop_requested.store(true, Ordering::Release);
                }
            });
            warn!("failpoint armed: after SIGUSR1, the process stops itself before its next command");
        }
        Some(f) => warn!(failpoint = ?f, "failpoint armed: the process aborts there"),
        None => {}
    }

    let host = advertise_host(&rt.ros_master_uri, env)
        .await
        .context("cannot tell which address to advertise: set ROS_IP")?;
    let name = uav.resolve(&args.node_name);
    let opts = NodeOptions {
        name,
        master_uri: rt.ros_master_uri.clone(),
        advertise_host: host,
        bind_ip: IpAddr::V4(Ipv4Addr::UNSPECIFIED),
        call_timeout: Duration::from_secs(2),
        master_check_interval: Duration::from_millis(500),
        refresh_interval: args.ros_refresh_interval,
        register_again: true,
        restore_peers: true,
    };
    let node = RosNode::start(opts).await.context("cannot open the ROS node's ports")?;

    let listen = args
        .listen
        .unwrap_or(SocketAddr::from((Ipv4Addr::UNSPECIFIED, rt.metrics_port)));
    let listener = tokio::net::TcpListener::bind(listen)
        .await
        .with_context(|| format!("cannot listen on {listen}"))?;
    info!(addr = %listener.local_addr()?, "serving /metrics, /status, /healthz, /readyz");
    let revision = std::env::var("EDGE_MPC_REVISION").unwrap_or_default();
    tokio::spawn(serve_http(
        listener,
        shared.clone(),
        node.clone(),
        revision,
        uav.name.clone(),
    ));

    // Advertised in both roles, so the UAV is connected before this controller ever
    // publishes; subscribed too, to see the commands actually applied (and other commanders).
    let command_topic = uav.resolve(&uav.command_topic);
    let command = node.advertise::<RollPitchYawrateThrust>(&command_topic, true).await;
    let s = shared.clone();
    let topic = command_topic.clone();
    node.subscribe::<RollPitchYawrateThrust>(&command_topic, move |m, _| s.on_command(&topic, m))
        .await;
    if let Some(r) = resume {
        // Silence counts only once this controller can see the commands: connected to
        // every publisher of the topic the master lists (a standby that took over is one).
        let (s, n, topic) = (shared.clone(), node.clone(), command_topic.clone());
        let after = config.mpc.period() * command::DEFAULT_SILENCE_PERIODS;
        tokio::spawn(async move {
            let deadline = Instant::now() + RESUME_SETTLE;
            while !(n.is_registered() && n.subscription_settled(&topic)) && Instant::now() < deadline {
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
            let result = lock(&s.handover).resume(r, after, Instant::now());
            match result {
                Ok(()) => {
                    warn!(
                        term = r.term,
                        since_ms = r.since.as_secs_f64() * 1e3,
                        "restarted while commanding: takes command back if the topic stays silent"
                    );
                    s.wake_control();
                }
                Err(e) => warn!(error = %e.refusal.error, "cannot resume"),
            }
        });
    }
    let topic = uav.resolve(&uav.odometry_topic);
    let s = shared.clone();
    node.subscribe::<Odometry>(&topic.clone(), move |m, t| s.on_odometry(&topic, m, t))
        .await;
    let topic = uav.resolve(&uav.reference_topic);
    let s = shared.clone();
    node.subscribe::<MultiDofTrajectory>(&topic.clone(), move |m, t| {
        let r = m.map_err(drop).map(|m| {
            if m.is_finite() {
                Reference::from_trajectory(&m, t)
            } else {
                None
            }
        });
        s.on_reference(&topic, r);
    })
    .await;
    let topic = uav.resolve(&uav.setpoint_topic);
    let s = shared.clone();
    node.subscribe::<PoseStamped>(&topic.clone(), move |m, _| {
        let r = m
            .map_err(drop)
            .map(|m| m.is_finite().then(|| Reference::from_setpoint(&m)));
        s.on_reference(&topic, r);
    })
    .await;
    let topic = uav.resolve(&uav.latency_feedback_topic);
    let s = shared.clone();
    node.subscribe::<CommandLatency>(&topic.clone(), move |m, _| s.on_latency(&topic, m))
        .await;

    let settings = StepSettings {
        mass_kg: uav.mass_kg,
        stale_after: rt.stale_state_after.std(),
        solve_budget: config.mpc.solve_budget(),
        delay_compensation: config.mpc.delay_compensation,
    };
    let controller = Controller::new(law, settings);
    let (period, trigger) = (config.mpc.period(), rt.trigger);
    let s = shared.clone();
    let control = std::thread::Builder::new()
        .name("control".into())
        .spawn(move || control_loop(&s, controller, &command, period, trigger))
        .context("cannot start the control thread")?;
    shared.solver_ready.store(true, Ordering::Release);
    if let Some(path) = args.command_record.clone() {
        let s = shared.clone();
        std::thread::Builder::new()
            .name("command-record".into())
            .spawn(move || keep_command_record(&s, &path))
            .context("cannot start the command record's thread")?;
    }
    info!(node = node.name(), role = %args.role, "controller running");

    let why = wait_for_stop(&node).await;
    info!(reason = why, "shutting down: stop publishing, unregister");
    shared.stop();
    let joined = tokio::task::spawn_blocking(move || control.join().is_ok());
    let _ = tokio::time::timeout(Duration::from_millis(500), joined).await;
    if tokio::time::timeout(Duration::from_millis(3000), node.shutdown())
        .await
        .is_err()
    {
        warn!("unregistering from the master timed out");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn no_env(_: &str) -> Option<String> {
        None
    }

    #[test]
    fn a_bad_config_names_its_field() {
        let dir = std::env::temp_dir().join(format!("edge-mpc-ctl-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap_or_default();
        let file = dir.join("bad.yaml");
        std::fs::write(&file, "mpc: {horizon: 0}\n").unwrap_or_default();
        let err = load_config(Some(&file), no_env).expect_err("horizon 0");
        assert!(err.to_string().contains("mpc.horizon"), "{err}");
        std::fs::write(&file, "runtime: {metricsPort: 9200}\n").unwrap_or_default();
        let ok = load_config(Some(&file), |k| {
            (k == "ROS_MASTER_URI").then(|| "http://10.0.0.9:11311".to_owned())
        });
        let ok = ok.unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            (ok.runtime.metrics_port, ok.runtime.ros_master_uri.as_str()),
            (9200, "http://10.0.0.9:11311")
        );
        let err = load_config(Some(&file), |k| {
            (k == "ROS_MASTER_URI").then(|| "10.0.0.9:11311".to_owned())
        })
        .expect_err("no scheme");
        assert!(err.to_string().contains("runtime.rosMasterUri"), "{err}");
        assert!(load_config(Some(&dir.join("missing.yaml")), no_env).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[tokio::test]
    async fn advertised_host_follows_ros_ip_then_hostname_then_route() {
        let env = |k: &str| match k {
            "ROS_HOSTNAME" => Some("uav-edge".to_owned()),
            _ => None,
        };
        assert_eq!(
            advertise_host("http://127.0.0.1:11311", env).await.ok().as_deref(),
            Some("uav-edge")
        );
        let env = |k: &str| (k == "ROS_IP").then(|| "10.0.0.3".to_owned());
        assert_eq!(
            advertise_host("http://127.0.0.1:11311", env).await.ok().as_deref(),
            Some("10.0.0.3")
        );
        assert_eq!(
            advertise_host("http://127.0.0.1:11311", no_env).await.ok().as_deref(),
            Some("127.0.0.1")
        );
    }

    /// Collects commands; asks the loop to stop after `limit`.
    struct Sink {
        seq: std::sync::atomic::AtomicU32,
        got: Mutex<Vec<RollPitchYawrateThrust>>,
        shared: Arc<Shared>,
        limit: usize,
    }

    impl CommandSink for Sink {
        fn next_seq(&self) -> u32 {
            self.seq.fetch_add(1, Ordering::Relaxed)
        }
        fn set_next_seq(&self, seq: u32) {
            self.seq.store(seq, Ordering::Relaxed);
        }
        fn send(&self, cmd: &RollPitchYawrateThrust) {
            let mut got = lock(&self.got);
            got.push(cmd.clone());
            if got.len() >= self.limit {
                self.shared.stop();
            }
        }
    }

    fn run_loop(trigger: ControlTrigger, with_state: bool) -> (Vec<RollPitchYawrateThrust>, StatusReport) {
        let shared = Arc::new(Shared::new(
            Telemetry::new(Duration::from_secs(60)),
            Duration::from_secs(60),
        ));
        run_loop_on(shared, trigger, with_state, 20)
    }

    fn run_loop_on(
        shared: Arc<Shared>,
        trigger: ControlTrigger,
        with_state: bool,
        limit: usize,
    ) -> (Vec<RollPitchYawrateThrust>, StatusReport) {
        if with_state {
            let odom = Odometry {
                header: edge_mpc_ros::msgs::Header {
                    stamp: Time::now(),
                    ..Default::default()
                },
                position: [0.0, 0.0, 1.0],
                ..Default::default()
            };
            shared.on_odometry("/odom", Ok(odom), Time::now());
        }
        let params = edge_mpc_config::MpcParams {
            horizon: 10,
            ..Default::default()
        };
        let settings = StepSettings {
            mass_kg: 0.716,
            stale_after: Duration::from_secs(60),
            solve_budget: Duration::from_secs(1),
            delay_compensation: true,
        };
        let controller = Controller::new(Box::new(crate::law::PdLaw::new(&params)), settings);
        let sink = Sink {
            seq: Default::default(),
            got: Mutex::default(),
            shared: shared.clone(),
            limit,
        };
        control_loop(&shared, controller, &sink, Duration::from_millis(1), trigger);
        let got = lock(&sink.got).clone();
        (got, shared.telemetry.report(Instant::now()))
    }

    #[test]
    fn the_loop_fills_seq_and_stamps_and_counts_every_step() {
        for trigger in [ControlTrigger::Timer, ControlTrigger::State] {
            let (cmds, report) = run_loop(trigger, true);
            assert_eq!(cmds.len(), 20, "{trigger:?}");
            assert!(
                cmds.iter().enumerate().all(|(i, c)| c.header.seq == i as u32),
                "{trigger:?}"
            );
            assert!(cmds.windows(2).all(|w| w[0].header.stamp <= w[1].header.stamp) && !cmds[0].header.stamp.is_zero());
            assert!(
                cmds.iter().all(|c| (c.thrust[2] - 0.716 * 9.81).abs() < 1e-6),
                "hover at the held state"
            );
            assert_eq!(
                (
                    report.counters.steps_total,
                    report.counters.commands_total,
                    report.execution.samples
                ),
                (20, 20, 20)
            );
            assert_eq!(report.counters.stale_states_total, 0);
        }
        let (cmds, report) = run_loop(ControlTrigger::Timer, false);
        assert_eq!(cmds.len(), 20);
        assert_eq!(
            (report.counters.stale_states_total, report.counters.hover_commands_total),
            (20, 20),
            "no state: hover, counted"
        );
    }

    #[test]
    fn a_shadow_runs_every_step_publishes_nothing_and_takes_command_after_silence() {
        let period = Duration::from_millis(1);
        let shared = Arc::new(
            Shared::new(Telemetry::new(Duration::from_secs(60)), Duration::from_secs(60)).with_handover(
                Handover::new(Role::Shadow, period, Instant::now()),
                0.716,
                None,
            ),
        );
        // Another controller's command arrives; one of its own would be ignored.
        let foreign = RollPitchYawrateThrust {
            header: edge_mpc_ros::msgs::Header {
                seq: 41,
                stamp: Time::now(),
                ..Default::default()
            },
            thrust: [0.0, 0.0, 0.716 * 10.0],
            ..Default::default()
        };
        shared.on_command("/cmd", Ok(foreign.clone()));
        shared.record_sent(5, Time { sec: 1, nsec: 0 });
        let own = RollPitchYawrateThrust {
            header: edge_mpc_ros::msgs::Header {
                seq: 5,
                stamp: Time { sec: 1, nsec: 0 },
                ..Default::default()
            },
            ..Default::default()
        };
        shared.on_command("/cmd", Ok(own));
        assert_eq!(shared.telemetry.counters.foreign_commands.get(), 1);
        let f = *lock(&shared.handover).foreign();
        assert_eq!(f.highest.map(|h| h.seq), Some(41));
        let applied = f.newest_input.map(|(_, u)| u).unwrap_or_default();
        assert!((applied[0] - 10.0).abs() < 1e-9, "{applied:?}");
        // The operator asks it to take command with nobody commanding: after 3 silent
        // periods it publishes, continuing the sequence at 42.
        let req = TakeoverRequest {
            term: 1,
            ..Default::default()
        };
        let start = lock(&shared.handover).takeover(&req, true, now());
        assert_eq!(start, Ok(TakeoverStart::AwaitSilence { term: 1 }));
        let (tx, mut rx) = oneshot::channel();
        *lock(&shared.pending_takeover) = Some(tx);
        let (cmds, report) = run_loop_on(shared.clone(), ControlTrigger::Timer, true, 5);
        assert_eq!(
            cmds.iter().map(|c| c.header.seq).collect::<Vec<_>>(),
            vec![42, 43, 44, 45, 46]
        );
        // It steps in shadow until the silence is over (none at all when a loaded machine
        // started the loop after it), then commands every step.
        assert!(report.steps >= 5, "{} steps", report.steps);
        assert_eq!(report.execution.samples, report.steps);
        assert_eq!(report.counters.commands_total, 5);
        assert_eq!(report.counters.takeovers_total, 1);
        let first = rx.try_recv().ok().and_then(Result::ok);
        assert_eq!(first.map(|f| (f.seq, f.how)), Some((42, command::How::Silence)));
        let mut r = StatusReport::default();
        shared.fill_role(&mut r);
        assert_eq!((r.role, r.term), (Role::Active, 1));
        assert_eq!(r.last_handover.map(|h| h.side), Some("incoming".to_owned()));
    }

    #[test]
    fn the_tracking_error_is_the_distance_from_the_reference_at_the_state_stamp() {
        let shared = Shared::new(Telemetry::new(Duration::from_secs(10)), Duration::from_millis(100));
        shared.on_reference(
            "/sp",
            Ok(Some(Reference::Setpoint {
                position: [0.0, 0.0, 1.0],
                yaw: 0.0,
            })),
        );
        let odom = Odometry {
            header: edge_mpc_ros::msgs::Header {
                stamp: Time::now(),
                ..Default::default()
            },
            position: [0.3, 0.0, 0.6],
            ..Default::default()
        };
        shared.on_odometry("/odom", Ok(odom), Time::now());
        let q = shared.telemetry.report(Instant::now()).quality;
        assert_eq!(q.tracking_error.samples, 1);
        assert!(
            (q.tracking_error.max_m.unwrap_or_default() - 0.5).abs() < 1e-12,
            "{q:?}"
        );
    }

    #[test]
    fn latency_feedback_counts_only_commands_sent() {
        let shared = Shared::new(Telemetry::new(Duration::from_secs(10)), Duration::from_millis(100));
        let stamp = Time { sec: 100, nsec: 0 };
        shared.record_sent(7, stamp);
        let fb = |seq| CommandLatency {
            command_seq: seq,
            command_stamp: stamp,
            received: Time {
                sec: 100,
                nsec: 400_000,
            },
            ..Default::default()
        };
        shared.on_latency("/fb", Ok(fb(7)));
        shared.on_latency("/fb", Ok(fb(8)));
        shared.on_latency("/fb", Err(edge_mpc_ros::wire::DecodeError::Truncated(0)));
        let r = shared.telemetry.report(Instant::now());
        assert_eq!(r.downlink.samples, 1);
        assert_eq!(r.downlink.max_ms, Some(0.4));
        assert_eq!(
            (
                r.counters.latency_feedback_unmatched_total,
                r.counters.malformed_messages_total
            ),
            (1, 1)
        );
    }

    #[test]
    fn non_finite_or_malformed_odometry_is_counted_and_dropped() {
        let shared = Shared::new(Telemetry::new(Duration::from_secs(10)), Duration::from_millis(100));
        let mut odom = Odometry::default();
        odom.position[0] = f64::INFINITY;
        shared.on_odometry("/odom", Ok(odom), Time::now());
        shared.on_odometry("/odom", Err(edge_mpc_ros::wire::DecodeError::Utf8), Time::now());
        assert!(lock(&shared.latest).1.is_none());
        shared.on_odometry(
            "/odom",
            Ok(Odometry {
                header: edge_mpc_ros::msgs::Header {
                    stamp: Time::now(),
                    ..Default::default()
                },
                ..Default::default()
            }),
            Time::now(),
        );
        assert!(lock(&shared.latest).1.is_some());
        let r = shared.telemetry.report(Instant::now());
        assert_eq!(
            (
                r.counters.non_finite_messages_total,
                r.counters.malformed_messages_total,
                r.counters.states_total
            ),
            (1, 1, 1)
        );
        assert_eq!((r.uplink.samples, r.counters.unsynchronised_stamps_total), (1, 0));
    }

    #[test]
    fn simulation_time_stamps_give_no_uplink_sample() {
        let shared = Shared::new(Telemetry::new(Duration::from_secs(10)), Duration::from_millis(100));
        let sim = Odometry {
            header: edge_mpc_ros::msgs::Header {
                stamp: Time { sec: 42, nsec: 0 },
                ..Default::default()
            },
            ..Default::default()
        };
        let now = Time::now();
        shared.on_odometry("/odom", Ok(sim), now);
        let sample = lock(&shared.latest).1.map(|s| s.stamp);
        assert_eq!(sample, Some(now), "aged from its arrival");
        let r = shared.telemetry.report(Instant::now());
        assert_eq!(
            (
                r.uplink.samples,
                r.counters.states_total,
                r.counters.unsynchronised_stamps_total
            ),
            (0, 1, 1)
        );
    }
}
