//! A flight: the simulated UAV behind a ROS1 node, the reference publisher and the recorder.
//!
//! The UAV side runs in its own thread in real time: every plant step (1 ms) it takes the
//! commands that have arrived and whose injected downlink delay has passed, answers each
//! with `edge_mpc_msgs/CommandLatency` (so the controller measures d3), integrates the
//! plant, and every odometry period (10 ms) measures it, stamps the odometry with the wall
//! clock and sends it over the uplink, which holds it for the injected uplink delay.
//! When no command has arrived for `command_timeout`, the UAV's command-loss failsafe
//! holds it level with hover thrust until the next one ([`crate::failsafe`]).
//!
//! The command subscription takes commands from every publisher of the topic (as ROS
//! subscribers do; one that registers mid-flight is connected too), so during a handover
//! between two controllers the UAV records what both sent ([`crate::commands`]).

use std::io::{IsTerminal as _, Read as _, Write as _};
use std::net::{Ipv4Addr, TcpStream, ToSocketAddrs as _};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::Context as _;
use edge_mpc_controller::status::StatusReport;
use edge_mpc_ros::msgs::{CommandLatency, Header, MultiDofTrajectory, Odometry, RollPitchYawrateThrust};
use edge_mpc_ros::wire::Time;
use edge_mpc_ros::{NodeOptions, Publisher, RosNode};
use mpc::sim::Rng;

use crate::commands::CommandArrival;
use crate::delay::{DelaySpec, Direction, Link};
use crate::failsafe::{CommandInput, Failsafe};
use crate::plant::{Command, Wind};
use crate::recorder::{
    DownlinkSample, Extras, FlightLog, FlightMeta, HostCpu, Sample, StatusPoll, histogram_delta, parse_histograms,
};
use crate::reference::{TrajectoryParams, window_message};
use crate::uav::{PlantConfig, Uav};

/// Everything a flight needs.
#[derive(Debug, Clone)]
pub struct FlightOptions {
    pub master_uri: String,
    /// ROS namespace of the UAV; topics resolve in it.
    pub namespace: String,
    pub odometry_topic: String,
    pub command_topic: String,
    pub reference_topic: String,
    pub latency_feedback_topic: String,
    pub trajectory: TrajectoryParams,
    /// Run the simulated UAV.
    pub simulate: bool,
    /// Publish the reference.
    pub publish_reference: bool,
    /// Flight time, s; `None` until SIGINT/SIGTERM.
    pub duration: Option<f64>,
    pub takeoff: f64,
    pub tolerance: f64,
    pub uplink: DelaySpec,
    pub downlink: DelaySpec,
    /// The injected delays apply from these flight times on, s (before, none).
    pub uplink_delay_after: f64,
    pub downlink_delay_after: f64,
    /// The controller's command period (1 / its `mpc.rateHz`), s: command gaps are
    /// counted against it.
    pub command_period: f64,
    pub seed: u64,
    /// Which plant flies, its parameters and its odometry noise.
    pub plant: PlantConfig,
    pub wind_mean: [f64; 3],
    pub gust_sigma: f64,
    pub gust_tau: f64,
    pub odometry_rate: f64,
    pub plant_step: f64,
    /// Command-loss failsafe: after this long without a command (s) the UAV's autopilot
    /// holds it level with hover thrust until the next one; 0 disables it.
    pub command_timeout: f64,
    /// Where the UAV starts on the ground; default below the trajectory's first point.
    pub start_xy: Option<[f64; 2]>,
    /// `host:port` of the controller's HTTP server (`/status`, `/metrics`), to record d2 and CPU.
    pub controller_http: Option<String>,
    /// How long to wait for the controller to connect, s.
    pub connect_timeout: f64,
    /// Print a progress line.
    pub progress: bool,
    /// Register with the master once, never again after it restarts (as roscpp, rospy).
    pub register_once: bool,
}

impl Default for FlightOptions {
    fn default() -> Self {
        Self {
            master_uri: "http://127.0.0.1:11311/".into(),
            namespace: "/hummingbird".into(),
            odometry_topic: "odometry_sensor1/odometry".into(),
            command_topic: "command/roll_pitch_yawrate_thrust".into(),
            reference_topic: "command/trajectory".into(),
            latency_feedback_topic: "command/latency_feedback".into(),
            trajectory: TrajectoryParams::default(),
            simulate: true,
            publish_reference: true,
            duration: Some(30.0),
            takeoff: 5.0,
            tolerance: 0.4,
            uplink: DelaySpec::None,
            downlink: DelaySpec::None,
            uplink_delay_after: 0.0,
            downlink_delay_after: 0.0,
            command_period: crate::recorder::DEFAULT_COMMAND_PERIOD_S,
            seed: 1,
            plant: PlantConfig::default(),
            wind_mean: [0.0; 3],
            gust_sigma: 0.0,
            gust_tau: 2.0,
            odometry_rate: 100.0,
            plant_step: 0.001,
            command_timeout: 0.5,
            start_xy: None,
            controller_http: None,
            connect_timeout: 60.0,
            register_once: false,
            progress: true,
        }
    }
}

impl FlightOptions {
    fn resolve(&self, topic: &str) -> String {
        if topic.starts_with('/') {
            topic.to_owned()
        } else {
            format!("{}/{topic}", self.namespace.trim_end_matches('/'))
        }
    }
}

fn wall(t0: SystemTime, t: f64) -> Time {
    Time::from_system(t0 + Duration::from_secs_f64(t.max(0.0)))
}

/// One HTTP GET (HTTP/1.0), the body of a 200 answer.
pub fn http_get(addr: &str, path: &str) -> anyhow::Result<String> {
    let sock = addr
        .to_socket_addrs()?
        .next()
        .with_context(|| format!("no address for {addr}"))?;
    let mut s = TcpStream::connect_timeout(&sock, Duration::from_secs(1))?;
    s.set_read_timeout(Some(Duration::from_secs(2)))?;
    write!(s, "GET {path} HTTP/1.0\r\nHost: {addr}\r\n\r\n")?;
    let mut text = String::new();
    s.read_to_string(&mut text)?;
    let (head, body) = text.split_once("\r\n\r\n").context("no HTTP header")?;
    anyhow::ensure!(
        head.split_whitespace().nth(1) == Some("200"),
        "GET {path}: {}",
        head.lines().next().unwrap_or("")
    );
    Ok(body.to_owned())
}

/// (user, system, total) jiffies of the whole machine, from /proc/stat.
fn host_jiffies() -> Option<(f64, f64, f64)> {
    let text = std::fs::read_to_string("/proc/stat").ok()?;
    let v: Vec<f64> = text
        .lines()
        .next()?
        .split_whitespace()
        .skip(1)
        .filter_map(|x| x.parse().ok())
        .collect();
    // user nice system idle iowait irq softirq steal
    let user = v.first()? + v.get(1)?;
    let system = v.get(2)? + v.get(5).unwrap_or(&0.0) + v.get(6).unwrap_or(&0.0);
    Some((user, system, v.iter().take(8).sum()))
}

#[derive(Default)]
struct Shared {
    samples: Vec<Sample>,
    downlink: Vec<DownlinkSample>,
    commands: Vec<CommandArrival>,
    polls: Vec<StatusPoll>,
    odometry_sent: u64,
    commands_received: u64,
    failsafe_engagements: u64,
    failsafe_s: f64,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

type CommandIn = (RollPitchYawrateThrust, Instant, Time);

/// One UAV's ROS side, connected to its controller: its node, its publishers and the
/// commands arriving for it.
struct Connected {
    opts: FlightOptions,
    node: RosNode,
    odom_pub: Option<Publisher<Odometry>>,
    feedback_pub: Option<Publisher<CommandLatency>>,
    reference_pub: Option<Publisher<MultiDofTrajectory>>,
    cmd_rx: mpsc::Receiver<CommandIn>,
}

/// Starts the UAV's node, advertises and subscribes its topics and waits until the
/// controller is linked on every one of them.
async fn connect(opts: FlightOptions, stop: &AtomicBool) -> anyhow::Result<Connected> {
    let env = |k: &str| std::env::var(k).ok();
    let host = edge_mpc_controller::app::advertise_host(&opts.master_uri, env)
        .await
        .context("cannot tell which address to advertise: set ROS_IP")?;
    let name = opts.resolve(&format!("uav_sim_{}", std::process::id()));
    let node = RosNode::start(NodeOptions {
        name,
        master_uri: opts.master_uri.clone(),
        advertise_host: host,
        bind_ip: Ipv4Addr::UNSPECIFIED.into(),
        call_timeout: Duration::from_secs(2),
        master_check_interval: Duration::from_millis(500),
        refresh_interval: edge_mpc_ros::DEFAULT_REFRESH_INTERVAL,
        register_again: !opts.register_once,
        restore_peers: false,
    })
    .await
    .with_context(|| format!("cannot register with the ROS master at {}", opts.master_uri))?;
    let (cmd_tx, cmd_rx) = mpsc::channel::<CommandIn>();
    let command_topic = opts.resolve(&opts.command_topic);
    let mut odom_pub = None;
    let mut feedback_pub = None;
    if opts.simulate {
        odom_pub = Some(
            node.advertise::<Odometry>(&opts.resolve(&opts.odometry_topic), true)
                .await,
        );
        feedback_pub = Some(
            node.advertise::<CommandLatency>(&opts.resolve(&opts.latency_feedback_topic), true)
                .await,
        );
        node.subscribe::<RollPitchYawrateThrust>(&command_topic, move |m, received| {
            if let Ok(cmd) = m {
                let _ = cmd_tx.send((cmd, Instant::now(), received));
            }
        })
        .await;
    }
    let reference_pub = if opts.publish_reference {
        Some(
            node.advertise::<MultiDofTrajectory>(&opts.resolve(&opts.reference_topic), false)
                .await,
        )
    } else {
        None
    };

    // wait for the controller on every link
    let waited = Instant::now();
    let mut said = false;
    loop {
        let ok = odom_pub.as_ref().is_none_or(|p| !p.links().is_empty())
            && feedback_pub.as_ref().is_none_or(|p| !p.links().is_empty())
            && (!opts.simulate || !node.subscriber_links(&command_topic).is_empty())
            && reference_pub.as_ref().is_none_or(|p| !p.links().is_empty());
        if ok {
            break;
        }
        if stop.load(Ordering::Relaxed) {
            node.shutdown().await;
            anyhow::bail!("stopped before the controller connected");
        }
        if waited.elapsed().as_secs_f64() > opts.connect_timeout {
            let mut missing = Vec::new();
            let unlinked = [
                odom_pub.as_ref().map(|p| (p.topic().to_owned(), p.links().is_empty())),
                feedback_pub
                    .as_ref()
                    .map(|p| (p.topic().to_owned(), p.links().is_empty())),
                reference_pub
                    .as_ref()
                    .map(|p| (p.topic().to_owned(), p.links().is_empty())),
            ];
            for (topic, empty) in unlinked.into_iter().flatten() {
                if empty {
                    missing.push(format!("no subscriber on {topic}"));
                }
            }
            if opts.simulate && node.subscriber_links(&command_topic).is_empty() {
                missing.push(format!("no connection to the publisher of {command_topic}"));
            }
            node.shutdown().await;
            anyhow::bail!(
                "the controller did not connect within {} s (is it registered with {}?): {}",
                opts.connect_timeout,
                opts.master_uri,
                missing.join(", ")
            );
        }
        if !said && waited.elapsed() > Duration::from_secs(2) {
            eprintln!(
                "[uav-sim] {}: waiting for the controller to connect through {}",
                opts.namespace, opts.master_uri
            );
            said = true;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    Ok(Connected {
        opts,
        node,
        odom_pub,
        feedback_pub,
        reference_pub,
        cmd_rx,
    })
}

/// One simulated UAV in real time: the plant, its command-loss failsafe, wind and the
/// injected delays of both links. [`UavLoop::advance`] catches the plant up with the
/// clock; a thread advances every UAV of a flight in turn.
struct UavLoop {
    opts: FlightOptions,
    traj: Arc<dyn mpc::trajectory::Trajectory + Send + Sync>,
    shared: Arc<Mutex<Shared>>,
    cmd_rx: mpsc::Receiver<CommandIn>,
    odom_pub: Publisher<Odometry>,
    feedback_pub: Publisher<CommandLatency>,
    t0: Instant,
    t0_wall: SystemTime,
    plant: Uav,
    input: CommandInput,
    wind: Wind,
    rng: Rng,
    up: Link<(usize, Odometry)>,
    down: Link<RollPitchYawrateThrust>,
    sim_t: f64,
    steps: u64,
    next_odom: f64,
}

impl UavLoop {
    #[allow(clippy::too_many_arguments)]
    fn new(
        opts: FlightOptions,
        traj: Arc<dyn mpc::trajectory::Trajectory + Send + Sync>,
        shared: Arc<Mutex<Shared>>,
        cmd_rx: mpsc::Receiver<CommandIn>,
        odom_pub: Publisher<Odometry>,
        feedback_pub: Publisher<CommandLatency>,
        t0: Instant,
        t0_wall: SystemTime,
    ) -> anyhow::Result<Self> {
        let first = traj.state_at(0.0);
        let [x0, y0] = opts.start_xy.unwrap_or([first[0], first[1]]);
        let plant = Uav::on_ground(&opts.plant, x0, y0)?;
        let input = CommandInput::new(Failsafe::with_hover_thrust(
            opts.command_timeout,
            opts.plant.hover_thrust(),
        ));
        let wind = Wind::new(opts.wind_mean, opts.gust_sigma, opts.gust_tau);
        let rng = Rng::new(opts.seed.wrapping_mul(3).wrapping_add(1));
        let up = Link::new(opts.uplink.model(Direction::Uplink), opts.seed).delayed_from(opts.uplink_delay_after);
        let down = Link::new(opts.downlink.model(Direction::Downlink), opts.seed.wrapping_add(17))
            .delayed_from(opts.downlink_delay_after);
        Ok(Self {
            opts,
            traj,
            shared,
            cmd_rx,
            odom_pub,
            feedback_pub,
            t0,
            t0_wall,
            plant,
            input,
            wind,
            rng,
            up,
            down,
            sim_t: 0.0,
            steps: 0,
            next_odom: 0.0,
        })
    }

    /// Takes the commands that arrived, steps the plant up to the clock, and sends the
    /// odometry whose uplink delay has passed.
    fn advance(&mut self) {
        let (t0, dt) = (self.t0, self.opts.plant_step);
        let odom_period = 1.0 / self.opts.odometry_rate;
        let now = t0.elapsed().as_secs_f64();
        while let Ok((cmd, arrived, _)) = self.cmd_rx.try_recv() {
            let at = arrived.saturating_duration_since(t0).as_secs_f64();
            self.down.send(at, cmd);
        }
        while self.sim_t + dt <= now {
            let t_next = (self.steps + 1) as f64 * dt;
            while let Some((_, _, cmd)) = self.down.due(t_next) {
                let received = Time::now();
                self.input.receive(
                    t_next,
                    Command {
                        roll: cmd.roll,
                        pitch: cmd.pitch,
                        yaw_rate: cmd.yaw_rate,
                        thrust_n: cmd.thrust[2],
                    },
                );
                self.feedback_pub.publish(&CommandLatency {
                    header: Header {
                        seq: self.feedback_pub.next_seq(),
                        stamp: received,
                        frame_id: String::new(),
                    },
                    command_seq: cmd.header.seq,
                    command_stamp: cmd.header.stamp,
                    received,
                });
                let mut s = lock(&self.shared);
                s.commands_received += 1;
                s.downlink.push(DownlinkSample {
                    t: t_next,
                    delay: received.seconds_since(cmd.header.stamp),
                });
                s.commands.push(CommandArrival {
                    t: t_next,
                    seq: cmd.header.seq,
                    stamp_s: cmd.header.stamp.as_secs_f64(),
                });
            }
            let was_engaged = self.input.engaged();
            let (command, engaged) = self.input.step(t_next, dt);
            self.plant.set_command(self.input.received_any().then_some(command));
            if engaged != was_engaged {
                let ns = &self.opts.namespace;
                if engaged {
                    eprintln!(
                        "[uav-sim] {ns} {t_next:.3} s: no command for {} s, failsafe engaged: level, hover thrust",
                        self.opts.command_timeout
                    );
                } else {
                    eprintln!(
                        "[uav-sim] {ns} {t_next:.3} s: a command, failsafe released after {:.3} s in all",
                        self.input.engaged_s()
                    );
                }
            }
            let w = self.wind.step(dt, &mut self.rng);
            self.plant.step(dt, w);
            self.steps += 1;
            self.sim_t = t_next;
            if self.sim_t + 1e-9 >= self.next_odom {
                self.next_odom += odom_period;
                self.measure();
            }
        }
        let now = t0.elapsed().as_secs_f64();
        while let Some((sent, _, (index, odom))) = self.up.due(now) {
            self.odom_pub.publish(&odom);
            let mut s = lock(&self.shared);
            s.odometry_sent += 1;
            if let Some(sample) = s.samples.get_mut(index) {
                sample.uplink_hold = t0.elapsed().as_secs_f64() - sent;
            }
        }
    }

    /// Records the plant's truth and puts its odometry on the uplink.
    fn measure(&mut self) {
        let m = self.plant.odometry(&self.opts.plant, &mut self.rng);
        let stamp = wall(self.t0_wall, self.sim_t);
        let odom = Odometry {
            header: Header {
                seq: self.odom_pub.next_seq(),
                stamp,
                frame_id: "world".into(),
            },
            // as RotorS' odometry sensor names its frame
            child_frame_id: "hummingbird/odometry_sensor1".into(),
            position: m.position,
            orientation: m.orientation,
            linear: m.linear_body,
            angular: m.angular_body,
            ..Odometry::default()
        };
        let r = self.traj.state_at(self.sim_t);
        let c = self.plant.command();
        let truth = self.plant.truth();
        let mut s = lock(&self.shared);
        let index = s.samples.len();
        s.samples.push(Sample {
            t: self.sim_t,
            reference: [r[0], r[1], r[2], r[3], r[4], r[5]],
            position: truth.position,
            velocity: truth.velocity,
            rpy: truth.rpy,
            command: [c.thrust_n, c.roll, c.pitch, c.yaw_rate],
            uplink_hold: f64::NAN,
            failsafe: self.input.engaged(),
        });
        drop(s);
        self.up.send(self.sim_t, (index, odom));
    }

    /// Flight time at which this UAV next has something to do.
    fn next_wake(&self) -> f64 {
        (self.sim_t + self.opts.plant_step).min(self.up.next_release().unwrap_or(f64::INFINITY))
    }

    fn finish(self) {
        let mut s = lock(&self.shared);
        s.failsafe_engagements = self.input.engagements();
        s.failsafe_s = self.input.engaged_s();
    }
}

/// Advances every UAV in turn until `done`, sleeping until the earliest one has
/// something to do: one thread for the whole fleet, one wake-up per plant step.
fn run_uavs(mut uavs: Vec<UavLoop>, t0: Instant, done: &AtomicBool) {
    while !done.load(Ordering::Relaxed) {
        for u in &mut uavs {
            u.advance();
        }
        let next = uavs.iter().map(UavLoop::next_wake).fold(f64::INFINITY, f64::min);
        let wait = next - t0.elapsed().as_secs_f64();
        if wait > 0.0 {
            std::thread::sleep(Duration::from_secs_f64(wait.min(0.1)));
        }
    }
    for u in uavs {
        u.finish();
    }
}

/// Flies, and returns the log (empty of samples when the UAV is not simulated).
pub async fn fly(opts: FlightOptions, stop: Arc<AtomicBool>) -> anyhow::Result<FlightLog> {
    let mut logs = fly_all(vec![opts], stop, false).await?;
    logs.pop().context("a flight of one UAV returned no log")
}

/// Flies every UAV of `fleet` together (each its own ROS node, registered with its own
/// master, linked to its own controller), all in one thread stepping their plants, from
/// one start once every controller is connected; returns their logs in `fleet`'s order.
/// The progress line is the fleet's (`[uav-sim] fleet of K ...`), for a fleet of one too.
pub async fn fly_fleet(fleet: Vec<FlightOptions>, stop: Arc<AtomicBool>) -> anyhow::Result<Vec<FlightLog>> {
    fly_all(fleet, stop, true).await
}

async fn fly_all(fleet: Vec<FlightOptions>, stop: Arc<AtomicBool>, as_fleet: bool) -> anyhow::Result<Vec<FlightLog>> {
    anyhow::ensure!(!fleet.is_empty(), "a flight needs a UAV");
    let connecting = fleet.into_iter().map(|opts| {
        let stop = stop.clone();
        async move {
            let ns = opts.namespace.clone();
            connect(opts, &stop).await.with_context(|| format!("UAV {ns}"))
        }
    });
    let results = futures::future::join_all(connecting).await;
    let mut connected = Vec::with_capacity(results.len());
    let mut failed = None;
    for r in results {
        match r {
            Ok(c) => connected.push(c),
            Err(e) => {
                failed.get_or_insert(e);
            }
        }
    }
    if let Some(e) = failed {
        let nodes: Vec<RosNode> = connected.into_iter().map(|c| c.node).collect();
        futures::future::join_all(nodes.iter().map(RosNode::shutdown)).await;
        return Err(e);
    }
    let single = connected.len() == 1 && !as_fleet;
    // let the controllers' hover commands flow a moment, so the first ones are not counted as the flight's
    tokio::time::sleep(Duration::from_millis(200)).await;
    for c in &connected {
        while c.cmd_rx.try_recv().is_ok() {}
    }

    let metrics_before: Vec<_> = connected.iter().map(|c| controller_histograms(&c.opts)).collect();
    let t0 = Instant::now();
    let t0_wall = SystemTime::now();
    let done = Arc::new(AtomicBool::new(false));
    let started_unix_s = t0_wall
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0);

    struct Flying {
        opts: FlightOptions,
        node: RosNode,
        shared: Arc<Mutex<Shared>>,
    }
    let mut flying = Vec::with_capacity(connected.len());
    let mut uavs = Vec::new();
    let mut reference_tasks = Vec::new();
    for c in connected {
        let traj: Arc<dyn mpc::trajectory::Trajectory + Send + Sync> = Arc::from(c.opts.trajectory.build());
        let shared = Arc::new(Mutex::new(Shared::default()));
        if let (Some(odom_pub), Some(feedback_pub)) = (c.odom_pub, c.feedback_pub) {
            uavs.push(UavLoop::new(
                c.opts.clone(),
                traj.clone(),
                shared.clone(),
                c.cmd_rx,
                odom_pub,
                feedback_pub,
                t0,
                t0_wall,
            )?);
        }
        // the reference: a window of points ten times a second
        if let Some(p) = c.reference_pub {
            let (traj, done) = (traj.clone(), done.clone());
            let stamp = Time::from_system(t0_wall);
            reference_tasks.push(tokio::spawn(async move {
                let mut tick = tokio::time::interval(Duration::from_millis(100));
                let mut seq = 0;
                while !done.load(Ordering::Relaxed) {
                    tick.tick().await;
                    let mut msg = window_message(traj.as_ref(), stamp, t0.elapsed().as_secs_f64(), 2.5, 0.02);
                    msg.header.seq = seq;
                    seq += 1;
                    p.publish(&msg);
                }
            }));
        }
        flying.push(Flying {
            opts: c.opts,
            node: c.node,
            shared,
        });
    }
    let sim = if uavs.is_empty() {
        None
    } else {
        let (done, rt) = (done.clone(), tokio::runtime::Handle::current());
        Some(std::thread::Builder::new().name("uav-sim".into()).spawn(move || {
            let _rt = rt.enter();
            run_uavs(uavs, t0, &done);
        })?)
    };

    // each controller's status twice a second
    let mut pollers = Vec::new();
    for f in &flying {
        let Some(addr) = f.opts.controller_http.clone() else {
            continue;
        };
        let (shared, done) = (f.shared.clone(), done.clone());
        pollers.push(std::thread::Builder::new().name("uav-sim-poll".into()).spawn(move || {
            while !done.load(Ordering::Relaxed) {
                let t = t0.elapsed().as_secs_f64();
                if let Ok(status) =
                    http_get(&addr, "/status").and_then(|b| Ok(serde_json::from_str::<StatusReport>(&b)?))
                {
                    lock(&shared).polls.push(StatusPoll { t, status });
                }
                let next = t0 + Duration::from_secs_f64((t / 0.5).floor() * 0.5 + 0.5);
                std::thread::sleep(next.saturating_duration_since(Instant::now()));
            }
        })?);
    }
    // the machine's CPU, twice a second
    let host = Arc::new(Mutex::new(Vec::<HostCpu>::new()));
    let host_poller = {
        let (host, done) = (host.clone(), done.clone());
        std::thread::Builder::new().name("uav-sim-cpu".into()).spawn(move || {
            let mut last = host_jiffies();
            while !done.load(Ordering::Relaxed) {
                let next = t0 + Duration::from_secs_f64((t0.elapsed().as_secs_f64() / 0.5).floor() * 0.5 + 0.5);
                std::thread::sleep(next.saturating_duration_since(Instant::now()));
                let t = t0.elapsed().as_secs_f64();
                let now = host_jiffies();
                if let (Some(a), Some(b)) = (last, now) {
                    let total = (b.2 - a.2).max(1.0);
                    lock(&host).push(HostCpu {
                        t,
                        user_pct: (b.0 - a.0) / total * 100.0,
                        system_pct: (b.1 - a.1) / total * 100.0,
                    });
                }
                last = now;
            }
        })?
    };

    // fly
    let progress = flying.iter().any(|f| f.opts.progress);
    let duration_limit = flying
        .iter()
        .map(|f| f.opts.duration)
        .try_fold(0.0f64, |m, d| d.map(|d| m.max(d)));
    let tty = std::io::stderr().is_terminal();
    let mut last_progress = -10.0f64;
    loop {
        tokio::time::sleep(Duration::from_millis(100)).await;
        let t = t0.elapsed().as_secs_f64();
        let over = duration_limit.is_some_and(|d| t >= d);
        if progress && (t - last_progress >= if tty { 1.0 } else { 5.0 } || over) {
            last_progress = t;
            let total = duration_limit.map(|d| format!("/{d:.0}")).unwrap_or_default();
            let line = if single {
                progress_line(&flying[0].opts, &lock(&flying[0].shared), t, &total)
            } else {
                let worst = flying
                    .iter()
                    .filter_map(|f| {
                        let s = lock(&f.shared);
                        let e = s.samples.last()?.error();
                        Some((
                            (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt(),
                            f.opts.namespace.clone(),
                        ))
                    })
                    .fold((0.0, String::new()), |a, b| if b.0 > a.0 { b } else { a });
                let failsafe = flying
                    .iter()
                    .filter(|f| lock(&f.shared).samples.last().is_some_and(|x| x.failsafe))
                    .count();
                format!(
                    "[uav-sim] fleet of {}  {t:5.1}{total} s  largest error {:.3} m ({})  in failsafe {failsafe}",
                    flying.len(),
                    worst.0,
                    worst.1
                )
            };
            if tty {
                eprint!("\r{line}   ");
            } else {
                eprintln!("{line}");
            }
        }
        if over || stop.load(Ordering::Relaxed) {
            break;
        }
    }
    if tty && progress {
        eprintln!();
    }
    let duration = t0.elapsed().as_secs_f64();
    let metrics_after: Vec<_> = flying.iter().map(|f| controller_histograms(&f.opts)).collect();
    done.store(true, Ordering::Relaxed);
    if let Some(s) = sim {
        let _ = s.join();
    }
    for p in pollers {
        let _ = p.join();
    }
    let _ = host_poller.join();
    for t in reference_tasks {
        let _ = t.await;
    }
    futures::future::join_all(flying.iter().map(|f| f.node.shutdown())).await;

    let host = std::mem::take(&mut *lock(&host));
    let mut logs = Vec::with_capacity(flying.len());
    for ((f, before), after) in flying.into_iter().zip(metrics_before).zip(metrics_after) {
        let opts = f.opts;
        let mut histograms = std::collections::BTreeMap::new();
        if let Some(after) = after {
            for (key, metric) in [
                ("uplink", "edge_mpc_uplink_delay_seconds"),
                ("execution", "edge_mpc_execution_time_seconds"),
                ("downlink", "edge_mpc_downlink_delay_seconds"),
            ] {
                if let Some(end) = after.get(metric) {
                    histograms.insert(
                        key.to_owned(),
                        histogram_delta(before.as_ref().and_then(|b| b.get(metric)), end),
                    );
                }
            }
        }
        let s = std::mem::take(&mut *lock(&f.shared));
        logs.push(FlightLog {
            samples: s.samples,
            downlink: s.downlink,
            commands: s.commands,
            extras: Extras {
                meta: FlightMeta {
                    trajectory: opts.trajectory.kind.name().into(),
                    trajectory_params: serde_json::to_value(&opts.trajectory).unwrap_or_default(),
                    duration_s: duration,
                    takeoff_s: opts.takeoff,
                    tolerance_m: opts.tolerance,
                    uplink_delay: opts.uplink.to_string(),
                    downlink_delay: opts.downlink.to_string(),
                    controller: opts.controller_http.clone().unwrap_or_default(),
                    master_uri: opts.master_uri.clone(),
                    wind: format!(
                        "mean {:?} m/s, gusts {} m/s over {} s",
                        opts.wind_mean, opts.gust_sigma, opts.gust_tau
                    ),
                    noise: opts.plant.noise_description(),
                    plant: opts.plant.kind.name().into(),
                    mass_kg: opts.plant.mass_kg(),
                    started_unix_s,
                    odometry_sent: s.odometry_sent,
                    commands_received: s.commands_received,
                    command_timeout_s: opts.command_timeout.max(0.0),
                    failsafe_engagements: s.failsafe_engagements,
                    failsafe_s: s.failsafe_s,
                    command_period_s: opts.command_period,
                    uplink_delay_after_s: opts.uplink_delay_after.max(0.0),
                    downlink_delay_after_s: opts.downlink_delay_after.max(0.0),
                },
                polls: s.polls,
                host_cpu: host.clone(),
                histograms,
            },
        });
    }
    Ok(logs)
}

/// The delay histograms of the UAV's controller (`/metrics`), if it has one that answers.
fn controller_histograms(
    opts: &FlightOptions,
) -> Option<std::collections::BTreeMap<String, crate::recorder::Histogram>> {
    let text = http_get(opts.controller_http.as_deref()?, "/metrics").ok()?;
    Some(parse_histograms(&text))
}

/// The progress line of a flight of one UAV.
fn progress_line(opts: &FlightOptions, s: &Shared, t: f64, total: &str) -> String {
    let mut line = format!("[uav-sim] {} {t:5.1}{total} s", opts.trajectory.kind.name());
    if s.samples.last().is_some_and(|x| x.failsafe) {
        line += "  FAILSAFE";
    }
    if let Some(x) = s.samples.last() {
        let e = x.error();
        let p = x.position;
        line += &format!(
            "  at ({:5.2}, {:5.2}, {:5.2}) m  error {:.3} m",
            p[0],
            p[1],
            p[2],
            (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt()
        );
    }
    if let Some(p) = s.polls.last() {
        let f = |v: Option<f64>| v.map(|v| format!("{v:.2}")).unwrap_or_else(|| "-".into());
        line += &format!(
            "  p99 d1 {} d2 {} d3 {} ms",
            f(p.status.uplink.p99_ms),
            f(p.status.execution.p99_ms),
            f(p.status.downlink.p99_ms)
        );
    }
    line
}
