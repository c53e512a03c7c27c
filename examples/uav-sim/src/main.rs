//! `edge-mpc-uav-sim`: the simulated hummingbird, the reference publisher and the flight report.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context as _;
use clap::{Args, Parser, Subcommand};
use uav_sim::delay::DelaySpec;
use uav_sim::flight::{FlightOptions, fly};
use uav_sim::plant::{PlantParams, SensorNoise};
use uav_sim::recorder::{FlightLog, markdown, one_line, summarize};
use uav_sim::reference::{Kind, TrajectoryParams};
use uav_sim::report::{draw_all, write_report};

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
    /// Only the reference publisher, until stopped or --duration.
    Reference(FlyArgs),
    /// Draw the report again from a report directory's log.
    Report {
        /// The report directory (holds flight.csv, downlink.csv, log.json).
        dir: PathBuf,
    },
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
    /// Seed of the delays, wind and noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Total mass, kg (RotorS hummingbird: 0.68 body + 4 x 0.009 rotors).
    #[arg(long, default_value_t = 0.716)]
    mass: f64,
    /// Largest total thrust, N.
    #[arg(long, default_value_t = 24.0)]
    max_thrust: f64,
    /// Time constant of the rotors' thrust, s.
    #[arg(long, default_value_t = 0.0125)]
    motor_tau: f64,
    /// Mean wind X,Y,Z, m/s.
    #[arg(long, value_parser = vec3, default_value = "0,0,0", allow_hyphen_values = true)]
    wind: [f64; 3],
    /// Gusts: standard deviation per axis, m/s.
    #[arg(long, default_value_t = 0.0)]
    gust: f64,
    /// Odometry noise: position standard deviation, m.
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
        anyhow::ensure!(
            self.command_timeout.is_finite() && self.command_timeout >= 0.0,
            "--command-timeout must be 0 (disabled) or positive"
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
            seed: self.seed,
            plant: PlantParams {
                mass_kg: self.mass,
                max_thrust_n: self.max_thrust,
                motor_tau: self.motor_tau,
                ..PlantParams::default()
            },
            wind_mean: self.wind,
            gust_sigma: self.gust,
            noise: SensorNoise {
                position: self.noise_position,
                velocity: self.noise_velocity,
                attitude: self.noise_attitude,
            },
            odometry_rate: self.rate,
            plant_step: self.plant_step,
            command_timeout: self.command_timeout,
            start_xy: self.start,
            controller_http: self.controller_http.clone(),
            connect_timeout: self.connect_timeout,
            progress: !self.quiet,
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
}
