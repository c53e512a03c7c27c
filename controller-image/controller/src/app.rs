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
use tracing::{debug, info, warn};

use crate::control::{Controller, Reference, StateSample, StepKind, StepSettings, odometry_to_state};
use crate::law::{self, LawKind};
use crate::msgs::{CommandLatency, MultiDofTrajectory, Odometry, PoseStamped, RollPitchYawrateThrust, RosMessage};
use crate::ros::wire::Time;
use crate::ros::{NodeOptions, Publisher, RosNode, net, xmlrpc};
use crate::status::{RosConnection, RosLink, StatusReport, UavLink};
use crate::telemetry::Telemetry;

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
/// address of the route to the master (found without sending anything, and without DNS).
pub fn advertise_host(master_uri: &str, env: impl Fn(&str) -> Option<String>) -> anyhow::Result<String> {
    if let Some(h) = env("ROS_IP").or_else(|| env("ROS_HOSTNAME")).filter(|h| !h.is_empty()) {
        return Ok(h);
    }
    let (host, port) = xmlrpc::host_port(master_uri)?;
    let master = net::resolve(&host, port)?;
    if master.ip().is_loopback() {
        return Ok(master.ip().to_string());
    }
    let probe = UdpSocket::bind((Ipv4Addr::UNSPECIFIED, 0))?;
    probe.connect(master)?;
    Ok(probe.local_addr()?.ip().to_string())
}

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
        }
    }

    /// Takes an odometry message.
    pub fn on_odometry(&self, topic: &str, msg: Result<Odometry, crate::ros::wire::DecodeError>, received: Time) {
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
            if reference.is_none() {
                let p = [state.x[0], state.x[1], state.x[2]];
                *reference = Some(Arc::new(Reference::Hold {
                    position: p,
                    yaw: state.yaw,
                }));
            }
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
    pub fn on_latency(&self, topic: &str, msg: Result<CommandLatency, crate::ros::wire::DecodeError>) {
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

    /// Asks the control thread to stop.
    pub fn stop(&self) {
        self.stop.store(true, Ordering::Release);
        self.new_state.notify_all();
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
        r
    }
}

/// Where the control loop's commands go: the ROS1 publisher here; a ROS 2 transport
/// would implement it too, leaving the loop untouched.
pub trait CommandSink {
    /// The next `header.seq`.
    fn next_seq(&self) -> u32;
    /// Sends a command without blocking.
    fn send(&self, cmd: &RollPitchYawrateThrust);
}

impl CommandSink for Publisher<RollPitchYawrateThrust> {
    fn next_seq(&self) -> u32 {
        Publisher::next_seq(self)
    }
    fn send(&self, cmd: &RollPitchYawrateThrust) {
        self.publish(cmd);
    }
}

/// Runs the control loop on the calling thread until [`Shared::stop`].
pub fn control_loop(
    shared: &Shared,
    mut controller: Controller,
    publisher: &dyn CommandSink,
    period: Duration,
    trigger: ControlTrigger,
) {
    let t = &shared.telemetry;
    let mut next = Instant::now() + period;
    let mut seen = 0u64;
    let mut last_step = Instant::now();
    while !shared.stopped() {
        let scheduled = match trigger {
            ControlTrigger::Timer => {
                let now = Instant::now();
                if next > now {
                    std::thread::sleep(next - now);
                }
                let s = next;
                next += period;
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
        let result = controller.step(state.as_ref(), &reference, start, wall, d3);
        let mut cmd = result.command;
        cmd.header.seq = publisher.next_seq();
        cmd.header.stamp = Time::now();
        shared.record_sent(cmd.header.seq, cmd.header.stamp);
        publisher.send(&cmd);
        let published = Instant::now();
        t.counters.commands.inc();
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
        let missed = published > scheduled + period;
        let solve = result
            .solve_time
            .map(|d| (d.as_secs_f64(), result.iterations, result.status));
        t.step(published, published.duration_since(start).as_secs_f64(), missed, solve);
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
    use axum::routing::get;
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
        .route("/readyz", get(ready));
    axum::serve(listener, app).await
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
    let shared = Arc::new(Shared::new(
        Telemetry::new(rt.status_window.std()),
        rt.stale_state_after.std(),
    ));

    let host = advertise_host(&rt.ros_master_uri, env).context("cannot tell which address to advertise: set ROS_IP")?;
    let name = uav.resolve(&args.node_name);
    let opts = NodeOptions {
        name,
        master_uri: rt.ros_master_uri.clone(),
        advertise_host: host,
        bind_ip: IpAddr::V4(Ipv4Addr::UNSPECIFIED),
        call_timeout: Duration::from_secs(2),
        master_check_interval: Duration::from_millis(500),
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

    let command = node
        .advertise::<RollPitchYawrateThrust>(&uav.resolve(&uav.command_topic), true)
        .await;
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
    info!(node = node.name(), "controller running");

    let why = wait_for_stop(&node).await;
    info!(reason = why, "shutting down: stop publishing, unregister");
    shared.stop();
    let joined = tokio::task::spawn_blocking(move || control.join().is_ok());
    let _ = tokio::time::timeout(Duration::from_millis(500), joined).await;
    if tokio::time::timeout(Duration::from_millis(1500), node.shutdown())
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

    #[test]
    fn advertised_host_follows_ros_ip_then_hostname_then_route() {
        let env = |k: &str| match k {
            "ROS_HOSTNAME" => Some("uav-edge".to_owned()),
            _ => None,
        };
        assert_eq!(
            advertise_host("http://127.0.0.1:11311", env).ok().as_deref(),
            Some("uav-edge")
        );
        let env = |k: &str| (k == "ROS_IP").then(|| "10.0.0.3".to_owned());
        assert_eq!(
            advertise_host("http://127.0.0.1:11311", env).ok().as_deref(),
            Some("10.0.0.3")
        );
        assert_eq!(
            advertise_host("http://127.0.0.1:11311", no_env).ok().as_deref(),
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
        if with_state {
            let odom = Odometry {
                header: crate::msgs::Header {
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
            limit: 20,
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
        shared.on_latency("/fb", Err(crate::ros::wire::DecodeError::Truncated(0)));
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
        shared.on_odometry("/odom", Err(crate::ros::wire::DecodeError::Utf8), Time::now());
        assert!(lock(&shared.latest).1.is_none());
        shared.on_odometry(
            "/odom",
            Ok(Odometry {
                header: crate::msgs::Header {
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
            header: crate::msgs::Header {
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
