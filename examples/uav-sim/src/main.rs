//! `edge-mpc-uav-sim`: the simulated hummingbird, the reference publisher and the flight report.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context as _;
use clap::{Args, Parser, Subcommand};
use uav_sim::delay::{DelaySpec, parse_duration};
use uav_sim::flight::{FlightOptions, fly};
use uav_sim::plant::{PlantParams, SensorNoise};
use uav_sim::recorder::{FlightLog, markdown, one_line, summarize};
use uav_sim::reference::{Kind, TrajectoryParams};
use uav_sim::report::{draw_all, write_report};
use uav_sim::rotors::{RotorsNoise, RotorsParams};
use uav_sim::uav::{PlantConfig, PlantKind};

#[derive(Parser, Debug)]
#[command(
    name = "edge-mpc-uav-sim",
    version,
    about = "A simulated RotorS hummingbird for edge-mpc: the UAV's side of the loop, its reference, and a flight report"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Simulate the UAV, publish the reference, record, and write the report.
    Fly(FlyArgs),
    /// Only the simulated UAV (odometry out, commands in, latency feedback), until stopped or --duration.
    Uav(FlyArgs),
    /// Fly many UAVs at once, each its own ROS node in its own namespace with its own
    /// master and controller, on a grid; a report per UAV and one for the fleet.
    Fleet(FleetArgs),
    /// Only the reference publisher, until stopped or --duration.
    Reference(FlyArgs),
    /// Draw the report again from a report directory's log.
    Report {
        /// The report directory (holds flight.csv, downlink.csv, commands.csv, log.json).
        dir: PathBuf,
    },
    /// Print the flight table of reports as Markdown: one row per LABEL=DIR (a report
    /// directory's summary.json).
    Table {
        /// LABEL=DIR, one per row.
        #[arg(required = true)]
        rows: Vec<String>,
    },
    /// Print, as JSON, how the commands arrived on the UAV in a window of a recorded flight:
    /// the gaps between them, doubled arrivals and header.seq anomalies.
    Gaps(GapsArgs),
    /// Fit the MPC's model (roll and pitch time constants and gains, linear drag) to a
    /// recorded flight by least squares, and print it as an MpcController's spec.mpc.model.
    Identify(IdentifyArgs),
    /// Fly without ROS and without real time: the MPC (or the PD law) in the loop with the
    /// plant, stepped in plant time, no network; writes the report like fly.
    Offline(OfflineArgs),
}

#[derive(Args, Debug)]
struct IdentifyArgs {
    /// The report directory (its flight.csv and log.json).
    dir: PathBuf,
    /// The mass the controller normalises the thrust by (its spec.uav.massKg), kg
    /// (default: the one recorded with the flight, else 0.716).
    #[arg(long)]
    mass: Option<f64>,
    /// Fit from this flight time on, s (default: the flight's take-off time).
    #[arg(long, value_parser = parse_duration)]
    from: Option<f64>,
    /// Up to this flight time, s (default: the end).
    #[arg(long, value_parser = parse_duration)]
    to: Option<f64>,
}

impl IdentifyArgs {
    fn run(&self) -> anyhow::Result<String> {
        let log = FlightLog::load(&self.dir)?;
        let meta = &log.extras.meta;
        let recorded = (meta.mass_kg > 0.0).then_some(meta.mass_kg);
        let opts = uav_sim::identify::FitOptions {
            mass_kg: self.mass.or(recorded).unwrap_or(0.716),
            gravity: 9.81,
            from: self.from.unwrap_or(meta.takeoff_s),
            to: self.to.unwrap_or(f64::INFINITY),
        };
        let fit = uav_sim::identify::fit(&log, &opts)?;
        let plant = if meta.plant.is_empty() {
            "a flight"
        } else {
            meta.plant.as_str()
        };
        Ok(fit.yaml(&format!("{} ({plant} plant)", self.dir.display())))
    }
}

/// The MPC's law or the controller's PD law.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Law {
    Mpc,
    Pd,
}

#[derive(Args, Debug)]
struct OfflineArgs {
    /// The plant.
    #[arg(long, value_enum, default_value_t = PlantKind::Rotors)]
    plant: PlantKind,
    /// RotorS' odometry noise (see fly --rotors-noise).
    #[arg(long)]
    rotors_noise: bool,
    /// Trajectory to fly.
    #[arg(long, value_enum, default_value_t = Kind::Circle)]
    trajectory: Kind,
    /// Radius, m.
    #[arg(long, default_value_t = 2.0)]
    radius: f64,
    /// Ground speed, m/s.
    #[arg(long, default_value_t = std::f64::consts::TAU * 2.0 / 20.0)]
    speed: f64,
    /// Flight time, s.
    #[arg(long, default_value_t = 30.0)]
    duration: f64,
    /// Errors count from this flight time on, s.
    #[arg(long, default_value_t = 5.0)]
    takeoff: f64,
    /// Tracking tolerance per axis, m.
    #[arg(long, default_value_t = 0.4)]
    tolerance: f64,
    /// The control law.
    #[arg(long, value_enum, default_value_t = Law::Mpc)]
    law: Law,
    /// The MPC model's roll and pitch time constants, s (default: the paper's 0.2,0.2).
    #[arg(long, value_parser = vec2)]
    model_tau: Option<[f64; 2]>,
    /// The MPC model's roll and pitch gains (default: the paper's 1,1).
    #[arg(long, value_parser = vec2)]
    model_gain: Option<[f64; 2]>,
    /// The MPC model's linear drag Ax,Ay,Az, 1/s (default: the paper's 0.1,0.1,0.2).
    #[arg(long, value_parser = vec3)]
    model_drag: Option<[f64; 3]>,
    /// Seed of the odometry noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Report directory.
    #[arg(long)]
    report: Option<PathBuf>,
}

impl OfflineArgs {
    fn run(&self) -> anyhow::Result<()> {
        let mut params = mpc::MpcParams::default();
        let m = &mut params.model;
        m.tau = self.model_tau.unwrap_or(m.tau);
        m.gain = self.model_gain.unwrap_or(m.gain);
        m.drag = self.model_drag.unwrap_or(m.drag);
        let mut law = edge_mpc_controller::law::build(
            match self.law {
                Law::Mpc => edge_mpc_controller::law::LawKind::Mpc,
                Law::Pd => edge_mpc_controller::law::LawKind::Pd,
            },
            &params,
        )
        .map_err(|e| anyhow::anyhow!("{e}"))?;
        let trajectory = TrajectoryParams {
            kind: self.trajectory,
            radius: self.radius,
            speed: self.speed,
            ..TrajectoryParams::default()
        };
        let cfg = uav_sim::offline::OfflineFlight {
            plant: PlantConfig {
                kind: self.plant,
                rotors_noise: self.rotors_noise.then(RotorsNoise::default),
                ..PlantConfig::default()
            },
            duration: self.duration,
            takeoff: self.takeoff,
            tolerance: self.tolerance,
            seed: self.seed,
            ..uav_sim::offline::OfflineFlight::default()
        };
        let mut log =
            uav_sim::offline::fly_offline(&cfg, trajectory.build().as_ref(), self.trajectory.name(), law.as_mut())?;
        log.extras.meta.trajectory_params = serde_json::to_value(&trajectory)?;
        match &self.report {
            Some(dir) => {
                uav_sim::report::init_font()?;
                let summary = write_report(&log, dir)?;
                println!("{}", one_line(&summary));
                println!("report: {}", dir.display());
            }
            None => println!("{}", one_line(&summarize(&log))),
        }
        Ok(())
    }
}

#[derive(Args, Debug)]
struct FleetArgs {
    /// A UAV: NAMESPACE=MASTER_URI[@CONTROLLER_HOST:PORT], e.g.
    /// /uav_0=http://10.0.0.2:20000@10.0.0.2:21000; repeat for each.
    #[arg(long = "uav", value_name = "SPEC")]
    uavs: Vec<uav_sim::fleet::FleetUav>,
    /// A file of UAVs, one SPEC per line (`#` comments), besides any --uav.
    #[arg(long)]
    uav_list: Option<PathBuf>,
    /// Distance between the trajectories' centres on the grid, m.
    #[arg(long, default_value_t = 6.0)]
    spacing: f64,
    /// The goal's deadline-miss ratio bound, for the fleet's summary.
    #[arg(long, default_value_t = 0.01)]
    max_miss_ratio: f64,
    /// Draw each UAV's pictures too (the logs and summaries are written either way).
    #[arg(long)]
    plots: bool,
    /// Every UAV's flight settings; --master-uri, --namespace and --controller-http
    /// come from each SPEC, and --report is the fleet's directory (a directory per UAV in it).
    #[command(flatten)]
    fly: FlyArgs,
}

impl FleetArgs {
    fn flights(&self) -> anyhow::Result<Vec<uav_sim::flight::FlightOptions>> {
        let mut uavs = self.uavs.clone();
        if let Some(path) = &self.uav_list {
            let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
            uavs.extend(uav_sim::fleet::parse_list(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?);
        }
        anyhow::ensure!(!uavs.is_empty(), "name the UAVs with --uav or --uav-list");
        anyhow::ensure!(
            self.spacing.is_finite() && self.spacing > 0.0,
            "--spacing must be positive"
        );
        let base = self.fly.options()?;
        uav_sim::fleet::flight_options(&base, &uavs, self.spacing).map_err(|e| anyhow::anyhow!(e))
    }

    async fn run(&self, stop: Arc<AtomicBool>) -> anyhow::Result<()> {
        let flights = self.flights()?;
        if let Some(dir) = &self.fly.report {
            if self.plots {
                uav_sim::report::init_font()?;
            }
            std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        }
        let names: Vec<String> = flights.iter().map(|f| f.namespace.clone()).collect();
        let logs = uav_sim::flight::fly_fleet(flights, stop).await?;
        let mut rows = Vec::with_capacity(logs.len());
        for (name, log) in names.iter().zip(&logs) {
            let summary = match &self.fly.report {
                Some(dir) => {
                    let d = dir.join(name.trim_start_matches('/').replace('/', "_"));
                    if self.plots {
                        write_report(log, &d)?
                    } else {
                        log.save(&d)?;
                        let s = summarize(log);
                        std::fs::write(d.join("summary.json"), serde_json::to_string_pretty(&s)?)?;
                        std::fs::write(d.join("summary.md"), markdown(&s))?;
                        s
                    }
                }
                None => summarize(log),
            };
            rows.push(uav_sim::fleet::UavRow::of(name, &summary));
        }
        let fleet = uav_sim::fleet::summarize_fleet(rows, self.fly.tolerance, self.max_miss_ratio);
        if let Some(dir) = &self.fly.report {
            std::fs::write(dir.join("fleet.json"), serde_json::to_string_pretty(&fleet)?)?;
            std::fs::write(dir.join("fleet.md"), uav_sim::fleet::fleet_markdown(&fleet))?;
        }
        println!("{}", uav_sim::fleet::fleet_line(&fleet));
        if let Some(dir) = &self.fly.report {
            println!("report: {}", dir.display());
        }
        Ok(())
    }
}

#[derive(Args, Debug)]
struct GapsArgs {
    /// The report directory (its commands.csv and log.json).
    dir: PathBuf,
    /// Start of the window, flight time, s (default: the flight's take-off time, as in the summary).
    #[arg(long, value_parser = parse_duration)]
    from: Option<f64>,
    /// End of the window, flight time, s (default: the end of the flight).
    #[arg(long, value_parser = parse_duration)]
    to: Option<f64>,
    /// The command period, s or 10ms (default: the one recorded with the flight).
    #[arg(long, value_parser = parse_duration)]
    period: Option<f64>,
}

impl GapsArgs {
    fn gaps(&self, log: &FlightLog) -> anyhow::Result<uav_sim::commands::CommandGaps> {
        let meta = &log.extras.meta;
        let (from, to) = (self.from.unwrap_or(meta.takeoff_s), self.to.unwrap_or(meta.duration_s));
        anyhow::ensure!(from <= to, "--from {from} s is after --to {to} s");
        let period = self.period.unwrap_or_else(|| meta.command_period());
        anyhow::ensure!(period > 0.0, "--period must be positive");
        Ok(uav_sim::commands::command_gaps(&log.commands, from, to, period))
    }
}

fn vec3(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>().map_err(|_| format!("not a number: {x:?}")))
        .collect::<Result<_, _>>()?;
    <[f64; 3]>::try_from(v).map_err(|_| format!("want X,Y,Z, got {s:?}"))
}

fn vec2(s: &str) -> Result<[f64; 2], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>().map_err(|_| format!("not a number: {x:?}")))
        .collect::<Result<_, _>>()?;
    <[f64; 2]>::try_from(v).map_err(|_| format!("want X,Y, got {s:?}"))
}

#[derive(Args, Debug)]
struct FlyArgs {
    /// The ROS master.
    #[arg(long, env = "ROS_MASTER_URI", default_value = "http://127.0.0.1:11311/")]
    master_uri: String,
    /// The UAV's ROS namespace (the MpcController's spec.uav.rosNamespace).
    #[arg(long, default_value = "/hummingbird")]
    namespace: String,
    /// Trajectory to fly.
    #[arg(long, value_enum, env = "EDGE_MPC_TRAJECTORY", default_value_t = Kind::Circle)]
    trajectory: Kind,
    /// Radius, m (circle, helix; the spiral's last radius; the figure-eight's half width).
    #[arg(long, default_value_t = 2.0)]
    radius: f64,
    /// The spiral's first radius, m.
    #[arg(long, default_value_t = 0.5)]
    start_radius: f64,
    /// Ground speed, m/s (default: 20 s per lap of a 2 m circle).
    #[arg(long, default_value_t = std::f64::consts::TAU * 2.0 / 20.0)]
    speed: f64,
    /// The helix's climb rate, m/s.
    #[arg(long, default_value_t = 0.1)]
    climb: f64,
    /// Centre X,Y,Z (Z is the altitude), m.
    #[arg(long, value_parser = vec3, default_value = "0,0,1.5", allow_hyphen_values = true)]
    center: [f64; 3],
    /// Hover at the first point this long before moving, s.
    #[arg(long, default_value_t = 3.0)]
    start_time: f64,
    /// Flight time, s; 0 flies until SIGINT/SIGTERM.
    #[arg(long, env = "EDGE_MPC_FLIGHT_SECONDS", default_value_t = 30.0)]
    duration: f64,
    /// Errors count from this flight time on (take-off and climb before it), s.
    #[arg(long, default_value_t = 5.0)]
    takeoff: f64,
    /// Tracking tolerance per axis, m (the paper's 0.4).
    #[arg(long, default_value_t = 0.4)]
    tolerance: f64,
    /// Both links' injected delay: none, fixed:20ms, uniform:5ms..30ms, paper, heavy:... (per-link options win).
    #[arg(long, env = "EDGE_MPC_DELAYS")]
    delays: Option<DelaySpec>,
    /// Injected uplink (odometry) delay.
    #[arg(long)]
    uplink_delay: Option<DelaySpec>,
    /// Injected downlink (command) delay.
    #[arg(long)]
    downlink_delay: Option<DelaySpec>,
    /// The uplink delay (--uplink-delay or --delays) applies only to odometry sent from
    /// this flight time on, s; before it, none.
    #[arg(long, value_parser = parse_duration, default_value = "0")]
    uplink_delay_after: f64,
    /// The downlink delay (--downlink-delay or --delays) applies only to commands arriving
    /// from this flight time on, s; before it, none.
    #[arg(long, value_parser = parse_duration, default_value = "0")]
    downlink_delay_after: f64,
    /// The controller's command rate, Hz (its mpc.rateHz): gaps between the commands
    /// arriving are counted against its period.
    #[arg(long, default_value_t = 100.0)]
    command_rate: f64,
    /// Seed of the delays, wind and noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The plant: paper-model (the MPC's own model with yaw, thrust limit, motor lag and
    /// ground) or rotors (the RotorS hummingbird: rigid body, four rotors with motor lag,
    /// rotor drag, RotorS' attitude controller).
    #[arg(long, value_enum, env = "EDGE_MPC_PLANT", default_value_t = PlantKind::Rotors)]
    plant: PlantKind,
    /// Total mass, kg (RotorS hummingbird: 0.68 body + 4 x 0.009 rotors). Paper model only.
    #[arg(long, default_value_t = 0.716)]
    mass: f64,
    /// Largest total thrust, N. Paper model only.
    #[arg(long, default_value_t = 24.0)]
    max_thrust: f64,
    /// Time constant of the rotors' thrust, s. Paper model only.
    #[arg(long, default_value_t = 0.0125)]
    motor_tau: f64,
    /// Odometry noise as RotorS' odometry sensor adds it when switched on: 0.01 m on
    /// position, 0.017 on the orientation quaternion's vector part, 0.01 m/s on the
    /// body-frame linear velocity (either plant).
    #[arg(long)]
    rotors_noise: bool,
    /// Mean wind X,Y,Z, m/s.
    #[arg(long, value_parser = vec3, default_value = "0,0,0", allow_hyphen_values = true)]
    wind: [f64; 3],
    /// Gusts: standard deviation per axis, m/s.
    #[arg(long, default_value_t = 0.0)]
    gust: f64,
    /// Odometry noise: position standard deviation, m (paper model only; see --rotors-noise).
    #[arg(long, default_value_t = 0.0)]
    noise_position: f64,
    /// Odometry noise: velocity standard deviation, m/s.
    #[arg(long, default_value_t = 0.0)]
    noise_velocity: f64,
    /// Odometry noise: attitude standard deviation, rad.
    #[arg(long, default_value_t = 0.0)]
    noise_attitude: f64,
    /// Odometry rate, Hz.
    #[arg(long, default_value_t = 100.0)]
    rate: f64,
    /// Plant integration step, s.
    #[arg(long, default_value_t = 0.001)]
    plant_step: f64,
    /// Command-loss failsafe, as PX4's COM_OF_LOSS_T: when no command has been applied for
    /// this long (s), the UAV's own autopilot holds it level (roll 0, pitch 0, yaw rate 0)
    /// with hover thrust (mass x g) until the next command, which takes over at once. Only
    /// after the first command; 0 disables it.
    #[arg(long, default_value_t = 0.5)]
    command_timeout: f64,
    /// Start on the ground at X,Y (default: below the trajectory's first point).
    #[arg(long, value_parser = vec2, allow_hyphen_values = true)]
    start: Option<[f64; 2]>,
    /// The controller's HTTP server HOST:PORT (its /status and /metrics give d2 and CPU).
    #[arg(long, env = "EDGE_MPC_CONTROLLER_HTTP")]
    controller_http: Option<String>,
    /// Report directory.
    #[arg(long, env = "EDGE_MPC_REPORT_DIR")]
    report: Option<PathBuf>,
    /// How long to wait for the controller to connect, s.
    #[arg(long, default_value_t = 60.0)]
    connect_timeout: f64,
    /// No progress line.
    #[arg(long)]
    quiet: bool,
    /// Register with the ROS master once and never again after it restarts, as roscpp
    /// and rospy nodes do (a real UAV's): the master-restart tests fly this way.
    #[arg(long)]
    register_once: bool,
}

impl FlyArgs {
    fn options(&self) -> anyhow::Result<FlightOptions> {
        anyhow::ensure!(
            self.rate > 0.0 && self.plant_step > 0.0 && self.plant_step <= 1.0 / self.rate,
            "need 0 < --plant-step <= 1/--rate"
        );
        anyhow::ensure!(
            self.mass > 0.0 && self.max_thrust > 0.0,
            "--mass and --max-thrust must be positive"
        );
        if self.plant == PlantKind::Rotors {
            anyhow::ensure!(
                self.mass == 0.716 && self.max_thrust == 24.0 && self.motor_tau == 0.0125,
                "--mass, --max-thrust and --motor-tau are the paper model's (add --plant paper-model): the rotors plant flies the RotorS hummingbird's figures"
            );
        }
        let euler_noise = [self.noise_position, self.noise_velocity, self.noise_attitude];
        anyhow::ensure!(
            !(self.rotors_noise || self.plant == PlantKind::Rotors) || euler_noise.iter().all(|&n| n == 0.0),
            "--noise-position, --noise-velocity and --noise-attitude are the paper model's (add --plant paper-model); the rotors plant has RotorS' noise (--rotors-noise)"
        );
        anyhow::ensure!(
            self.command_timeout.is_finite() && self.command_timeout >= 0.0,
            "--command-timeout must be 0 (disabled) or positive"
        );
        anyhow::ensure!(
            self.command_rate.is_finite() && self.command_rate > 0.0,
            "--command-rate must be positive"
        );
        Ok(FlightOptions {
            master_uri: self.master_uri.clone(),
            namespace: self.namespace.clone(),
            trajectory: TrajectoryParams {
                kind: self.trajectory,
                radius: self.radius,
                start_radius: self.start_radius,
                speed: self.speed,
                climb: self.climb,
                center: self.center,
                start_time: self.start_time,
                ..TrajectoryParams::default()
            },
            duration: (self.duration > 0.0).then_some(self.duration),
            takeoff: self.takeoff,
            tolerance: self.tolerance,
            uplink: self
                .uplink_delay
                .clone()
                .or(self.delays.clone())
                .unwrap_or(DelaySpec::None),
            downlink: self
                .downlink_delay
                .clone()
                .or(self.delays.clone())
                .unwrap_or(DelaySpec::None),
            uplink_delay_after: self.uplink_delay_after,
            downlink_delay_after: self.downlink_delay_after,
            command_period: 1.0 / self.command_rate,
            seed: self.seed,
            plant: PlantConfig {
                kind: self.plant,
                paper: PlantParams {
                    mass_kg: self.mass,
                    max_thrust_n: self.max_thrust,
                    motor_tau: self.motor_tau,
                    ..PlantParams::default()
                },
                rotors: RotorsParams::default(),
                noise: SensorNoise {
                    position: self.noise_position,
                    velocity: self.noise_velocity,
                    attitude: self.noise_attitude,
                },
                rotors_noise: self.rotors_noise.then(RotorsNoise::default),
            },
            wind_mean: self.wind,
            gust_sigma: self.gust,
            odometry_rate: self.rate,
            plant_step: self.plant_step,
            command_timeout: self.command_timeout,
            start_xy: self.start,
            controller_http: self.controller_http.clone(),
            connect_timeout: self.connect_timeout,
            progress: !self.quiet,
            register_once: self.register_once,
            ..FlightOptions::default()
        })
    }
}

async fn run(cmd: Cmd) -> anyhow::Result<()> {
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        tokio::spawn(async move {
            use tokio::signal::unix::{SignalKind, signal};
            let (Ok(mut term), Ok(mut int)) = (signal(SignalKind::terminate()), signal(SignalKind::interrupt())) else {
                return;
            };
            tokio::select! { _ = term.recv() => {}, _ = int.recv() => {} }
            stop.store(true, Ordering::Relaxed);
        });
    }
    let (args, simulate, reference) = match cmd {
        Cmd::Fly(a) => (a, true, true),
        Cmd::Uav(a) => (a, true, false),
        Cmd::Reference(a) => (a, false, true),
        Cmd::Report { dir } => {
            let log = FlightLog::load(&dir)?;
            let summary = summarize(&log);
            std::fs::write(dir.join("summary.json"), serde_json::to_string_pretty(&summary)?)?;
            std::fs::write(dir.join("summary.md"), markdown(&summary))?;
            draw_all(&log, &summary, &dir)?;
            println!("{}", one_line(&summary));
            return Ok(());
        }
        Cmd::Table { rows } => {
            println!("{}", uav_sim::recorder::TABLE_HEADER);
            for row in rows {
                let (label, dir) = row.split_once('=').with_context(|| format!("{row}: want LABEL=DIR"))?;
                let path = Path::new(dir).join("summary.json");
                let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
                let summary: uav_sim::recorder::Summary = serde_json::from_str(&text)
                    .with_context(|| format!("{} is not a flight summary", path.display()))?;
                println!("{}", uav_sim::recorder::table_row(label, &summary));
            }
            return Ok(());
        }
        Cmd::Gaps(g) => {
            let log = FlightLog::load(&g.dir)?;
            println!("{}", serde_json::to_string_pretty(&g.gaps(&log)?)?);
            return Ok(());
        }
        Cmd::Identify(i) => {
            print!("{}", i.run()?);
            return Ok(());
        }
        Cmd::Offline(o) => return o.run(),
        Cmd::Fleet(f) => return f.run(stop).await,
    };
    let opts = FlightOptions {
        simulate,
        publish_reference: reference,
        ..args.options()?
    };
    if let Some(dir) = &args.report {
        // fail now, not after the flight, when the pictures cannot be drawn
        uav_sim::report::init_font()?;
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let log = fly(opts, stop).await?;
    match &args.report {
        Some(dir) if !log.samples.is_empty() => {
            let summary = write_report(&log, dir)?;
            println!("{}", one_line(&summary));
            println!("report: {}", dir.display());
        }
        _ if !log.samples.is_empty() => println!("{}", one_line(&summarize(&log))),
        _ => {}
    }
    Ok(())
}

fn main() {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()))
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let rt = match tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("edge-mpc-uav-sim: {e}");
            std::process::exit(1);
        }
    };
    if let Err(e) = rt.block_on(run(cli.command)) {
        eprintln!("edge-mpc-uav-sim: {e:#}");
        std::process::exit(1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory as _;

    fn options(args: &[&str]) -> anyhow::Result<FlightOptions> {
        let cli = Cli::try_parse_from(["edge-mpc-uav-sim", "fly"].iter().chain(args))?;
        match cli.command {
            Cmd::Fly(a) => a.options(),
            other => anyhow::bail!("parsed as {other:?}"),
        }
    }

    #[test]
    fn command_timeout_option() {
        let o = |args: &[&str]| options(args).map(|o| o.command_timeout).map_err(|e| e.to_string());
        assert_eq!(o(&[]), Ok(0.5), "PX4's default");
        assert_eq!(o(&["--command-timeout", "0"]), Ok(0.0), "0 disables");
        assert_eq!(o(&["--command-timeout", "1.25"]), Ok(1.25));
        assert!(o(&["--command-timeout", "-1"]).is_err());
        assert!(o(&["--command-timeout", "inf"]).is_err());
        let mut fly = Cli::command();
        let help = fly
            .find_subcommand_mut("fly")
            .map(|c| c.render_long_help().to_string())
            .unwrap_or_default();
        assert!(help.contains("--command-timeout"), "{help}");
        assert!(help.contains("failsafe") && help.contains("0 disables"), "{help}");
    }

    #[test]
    fn delays_that_start_later() {
        let o = |args: &[&str]| {
            options(args)
                .map(|o| (o.uplink_delay_after, o.downlink_delay_after, o.downlink))
                .map_err(|e| e.to_string())
        };
        assert_eq!(o(&[]), Ok((0.0, 0.0, DelaySpec::None)), "from the start");
        assert_eq!(
            o(&["--delays", "20ms", "--downlink-delay-after", "12.5"]),
            Ok((0.0, 12.5, DelaySpec::Fixed(0.02)))
        );
        assert_eq!(
            o(&["--uplink-delay-after", "3s", "--downlink-delay-after", "500ms"]),
            Ok((3.0, 0.5, DelaySpec::None))
        );
        assert!(o(&["--downlink-delay-after", "-1"]).is_err());
        assert!(o(&["--uplink-delay-after", "soon"]).is_err());
    }

    #[test]
    fn plant_option() {
        let o = |args: &[&str]| options(args).map(|o| o.plant).map_err(|e| e.to_string());
        let default = o(&[]).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(default.kind, PlantKind::Rotors, "the default is the RotorS hummingbird");
        assert_eq!(default.rotors_noise, None);
        let rotors = o(&["--plant", "rotors"]).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(rotors.kind, PlantKind::Rotors);
        assert!((rotors.mass_kg() - 0.716).abs() < 1e-12);
        assert_eq!(
            o(&["--plant", "paper-model"]).map(|p| p.kind),
            Ok(PlantKind::PaperModel)
        );
        let noisy = o(&["--plant", "rotors", "--rotors-noise"]).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(noisy.rotors_noise, Some(RotorsNoise::default()));
        assert!(o(&["--plant", "gazebo"]).is_err());
        // the paper model's own knobs do not silently do nothing on the rotors plant
        assert!(o(&["--plant", "rotors", "--mass", "1.0"]).is_err());
        assert!(o(&["--plant", "rotors", "--noise-position", "0.01"]).is_err());
        assert!(o(&["--rotors-noise", "--noise-velocity", "0.01"]).is_err());
        // the default is the rotors plant: the paper model's knobs need it named
        assert!(o(&["--mass", "1.0"]).is_err_and(|e| e.contains("--plant paper-model")));
        assert!(o(&["--plant", "paper-model", "--mass", "1.0"]).is_ok());
    }

    #[test]
    fn fleet_options() {
        let flights = |args: &[&str]| {
            let cli =
                Cli::try_parse_from(["edge-mpc-uav-sim", "fleet"].iter().chain(args)).map_err(|e| e.to_string())?;
            match cli.command {
                Cmd::Fleet(f) => f.flights().map_err(|e| format!("{e:#}")),
                other => Err(format!("parsed as {other:?}")),
            }
        };
        let two = flights(&[
            "--uav",
            "/uav_0=http://10.0.0.2:20000@10.0.0.2:21000",
            "--uav",
            "/uav_1=http://10.0.0.2:20010",
            "--duration",
            "12",
            "--spacing",
            "8",
        ])
        .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(two.len(), 2);
        assert_eq!(two[1].namespace, "/uav_1");
        assert_eq!(two[1].master_uri, "http://10.0.0.2:20010");
        assert_eq!(two[0].controller_http.as_deref(), Some("10.0.0.2:21000"));
        assert_eq!(two[1].duration, Some(12.0));
        assert!((two[1].trajectory.center[0] - two[0].trajectory.center[0] - 8.0).abs() < 1e-12);
        let list = std::env::temp_dir().join(format!("uav-list-{}", std::process::id()));
        std::fs::write(&list, "/a=http://h:1\n/b=http://h:2\n").unwrap_or_else(|e| panic!("{e}"));
        let listed = flights(&[
            "--uav-list",
            list.to_str().unwrap_or_default(),
            "--uav",
            "/c=http://h:3",
        ]);
        let _ = std::fs::remove_file(&list);
        let names: Vec<String> = listed
            .unwrap_or_else(|e| panic!("{e}"))
            .into_iter()
            .map(|f| f.namespace)
            .collect();
        assert_eq!(names, ["/c", "/a", "/b"]);
        assert!(flights(&[]).is_err_and(|e| e.contains("--uav")));
        assert!(flights(&["--uav", "nonsense"]).is_err());
        assert!(flights(&["--uav", "/a=http://h:1", "--uav", "/a=http://h:2"]).is_err_and(|e| e.contains("twice")));
        assert!(flights(&["--uav", "/a=http://h:1", "--spacing", "0"]).is_err());
    }

    #[test]
    fn command_rate_option() {
        let period = |args: &[&str]| options(args).map(|o| o.command_period).map_err(|e| e.to_string());
        assert_eq!(period(&[]), Ok(0.01));
        assert_eq!(period(&["--command-rate", "50"]), Ok(0.02));
        assert!(period(&["--command-rate", "0"]).is_err());
    }

    #[test]
    fn gaps_reads_a_window_of_a_recorded_flight() {
        use uav_sim::commands::CommandArrival;
        use uav_sim::recorder::{Extras, FlightMeta};
        // 100 Hz from 0 to 10 s with nothing from 4 s to 4.3 s
        let commands = (0..1000)
            .filter(|k| !(401..430).contains(k))
            .map(|k| CommandArrival {
                t: f64::from(k) * 0.01,
                seq: k as u32,
                stamp_s: 0.0,
            })
            .collect();
        let log = FlightLog {
            commands,
            extras: Extras {
                meta: FlightMeta {
                    takeoff_s: 5.0,
                    duration_s: 10.0,
                    command_period_s: 0.01,
                    ..FlightMeta::default()
                },
                ..Extras::default()
            },
            ..FlightLog::default()
        };
        let gaps = |args: &[&str]| {
            let cli = Cli::try_parse_from(["edge-mpc-uav-sim", "gaps", "DIR"].iter().chain(args))?;
            match cli.command {
                Cmd::Gaps(g) => g.gaps(&log),
                other => anyhow::bail!("parsed as {other:?}"),
            }
        };
        let after_takeoff = gaps(&[]).unwrap_or_else(|e| panic!("{e:#}"));
        assert_eq!((after_takeoff.from_s, after_takeoff.to_s), (5.0, 10.0));
        assert!(after_takeoff.is_clean(), "{after_takeoff:?}");
        let around = gaps(&["--from", "3.5", "--to", "5"]).unwrap_or_else(|e| panic!("{e:#}"));
        assert_eq!((around.long_gaps, around.seq_skips), (1, 1), "{around:?}");
        assert!((around.max_gap_ms.unwrap_or(0.0) - 300.0).abs() < 1e-6, "{around:?}");
        // against a 400 ms period the gap is not long
        let slow = gaps(&["--from", "3.5", "--to", "5", "--period", "400ms"]).unwrap_or_else(|e| panic!("{e:#}"));
        assert_eq!(slow.long_gaps, 0);
        assert!(gaps(&["--from", "6", "--to", "5"]).is_err());
        // the JSON the scripts read
        let json = serde_json::to_value(&around).unwrap_or_default();
        for key in [
            "max_gap_ms",
            "p50_gap_ms",
            "p99_gap_ms",
            "long_gaps",
            "doubled",
            "seq_duplicates",
            "seq_regressions",
            "seq_skips",
        ] {
            assert!(json.get(key).is_some(), "{key} missing: {json}");
        }
    }
}
