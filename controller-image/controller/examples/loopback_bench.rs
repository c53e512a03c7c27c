//! Loopback benchmark: a real rosmaster, the controller binary, and a peer (the UAV side)
//! that publishes odometry at 100 Hz, answers every command with latency feedback and
//! measures the round trip on its own.
//!
//! ```text
//! loopback_bench [--controller PATH] [--law mpc|pd] [--messages N] [--rate HZ]
//! ```
//!
//! The controller runs with `runtime.trigger: state`, so each odometry message starts a
//! step and the round trip (odometry stamp to command arrival) is d1 + d2 + d3 without
//! waiting for a timer tick. With `--law pd` the solve takes microseconds: the round trip
//! is then the loop's overhead alone.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use edge_mpc_controller::peer::{self, PeerOptions};
use edge_mpc_controller::status::{DelaySummary, StatusReport};
use edge_mpc_ros::xmlrpc;

struct Kill(Child);
impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> std::io::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

fn get(port: u16, path: &str) -> Option<String> {
    let mut s = TcpStream::connect(("127.0.0.1", port)).ok()?;
    write!(s, "GET {path} HTTP/1.0\r\n\r\n").ok()?;
    let mut text = String::new();
    s.read_to_string(&mut text).ok()?;
    let (head, body) = text.split_once("\r\n\r\n")?;
    head.contains(" 200 ").then(|| body.to_owned())
}

fn row(name: &str, s: &DelaySummary) {
    let f = |v: Option<f64>| v.map(|v| format!("{v:8.3}")).unwrap_or_else(|| "       -".into());
    println!(
        "{name:<34} {:>7} {} {} {}",
        s.samples,
        f(s.p50_ms),
        f(s.p99_ms),
        f(s.max_ms)
    );
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let mut controller = std::env::current_exe()?
        .parent()
        .and_then(|p| p.parent())
        .map(|p| p.join("edge-mpc-controller"))
        .unwrap_or_default();
    let (mut law, mut messages, mut rate) = ("mpc".to_owned(), 2000u64, 100.0f64);
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or_else(|| anyhow::anyhow!("{a} needs a value"));
        match a.as_str() {
            "--controller" => controller = PathBuf::from(value()?),
            "--law" => law = value()?,
            "--messages" => messages = value()?.parse()?,
            "--rate" => rate = value()?.parse()?,
            other => anyhow::bail!("unknown argument {other}"),
        }
    }
    anyhow::ensure!(
        controller.exists(),
        "controller binary {} not found: build it or pass --controller",
        controller.display()
    );
    let rosmaster = ["/usr/bin/rosmaster", "/usr/local/bin/rosmaster"]
        .into_iter()
        .find(|p| std::path::Path::new(p).exists());
    let rosmaster = rosmaster.ok_or_else(|| anyhow::anyhow!("rosmaster is not installed"))?;

    let port = free_port()?;
    let master_uri = format!("http://127.0.0.1:{port}/");
    let _master = Kill(
        Command::new("/usr/bin/python3")
            .arg(rosmaster)
            .args(["--core", "-p", &port.to_string()])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()?,
    );
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let start = Instant::now();
    while rt
        .block_on(xmlrpc::ros_call(
            &master_uri,
            "getPid",
            &["/bench".into()],
            Duration::from_secs(1),
        ))
        .is_err()
    {
        anyhow::ensure!(start.elapsed() < Duration::from_secs(30), "rosmaster did not start");
        std::thread::sleep(Duration::from_millis(100));
    }

    let dir = std::env::temp_dir().join(format!("edge-mpc-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let config = dir.join("config.yaml");
    std::fs::write(
        &config,
        format!("mpc: {{rateHz: {rate}}}\nruntime: {{trigger: state, statusWindow: 3600s}}\n"),
    )?;
    let http = free_port()?;
    let _ctl = Kill(
        Command::new(&controller)
            .arg("--config")
            .arg(&config)
            .args(["--law", &law, "--listen", &format!("127.0.0.1:{http}")])
            .env("ROS_MASTER_URI", &master_uri)
            .env("ROS_IP", "127.0.0.1")
            .env("RUST_LOG", "warn")
            .spawn()?,
    );
    let start = Instant::now();
    while get(http, "/readyz").is_none() {
        anyhow::ensure!(
            start.elapsed() < Duration::from_secs(30),
            "controller did not get ready"
        );
        std::thread::sleep(Duration::from_millis(100));
    }

    println!(
        "loopback benchmark: law {law}, {messages} odometry messages at {rate} Hz, controller {}",
        controller.display()
    );
    let report = rt.block_on(peer::run(PeerOptions {
        master_uri: master_uri.clone(),
        odometry_topic: "/hummingbird/odometry_sensor1/odometry".into(),
        command_topic: "/hummingbird/command/roll_pitch_yawrate_thrust".into(),
        latency_feedback_topic: "/hummingbird/command/latency_feedback".into(),
        rate_hz: rate,
        messages,
        position: [0.0, 0.0, 1.0],
    }))?;
    std::thread::sleep(Duration::from_millis(200));
    let status: StatusReport =
        serde_json::from_str(&get(http, "/status").ok_or_else(|| anyhow::anyhow!("no /status"))?)?;

    println!();
    println!(
        "{:<34} {:>7} {:>8} {:>8} {:>8}",
        "measured by", "samples", "p50 ms", "p99 ms", "max ms"
    );
    row("controller  d1 uplink", &status.uplink);
    row("controller  d2 execution", &status.execution);
    row("controller     solve (part of d2)", &status.solve);
    row("controller  d3 downlink", &status.downlink);
    row("peer        d3 downlink", &DelaySummary::from_seconds(&report.downlink));
    row(
        "peer        round trip",
        &DelaySummary::from_seconds(&report.round_trip),
    );
    println!();
    println!(
        "odometry sent {}, commands received {}, seq gaps {}, deadline misses {}/{} steps, controller CPU user {:.2} s system {:.2} s",
        report.odometry_sent,
        report.commands_received,
        report.seq_gaps,
        status.deadline_misses,
        status.steps,
        status.cpu.user_seconds,
        status.cpu.system_seconds
    );
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
