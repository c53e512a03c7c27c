//! Flights through the real cluster: the operator brings up an example's ROS master and
//! MPC pods (host networking), the simulated hummingbird (`edge-mpc-uav-sim`) runs on
//! this machine as the UAV, registers with the master pod on the node's address, and
//! flies the paper's circle, spiral and helix, without and with the paper's Wi-Fi delays
//! injected on both links. Each flight must stay within the paper's 0.4 m per axis after
//! take-off and leave a complete report.
//!
//! The flights need the node's address to be reachable from this machine (the simulator
//! reaches the pods on it): the local cluster's node, a kind node on this machine, a node
//! on the same network. Elsewhere they are skipped, or fail when `CI` is set.

use std::net::SocketAddr;
use std::time::Duration;

use edge_mpc_e2e::*;
use kube::ResourceExt;
use serde_json::Value;

const READY_TIMEOUT: Duration = Duration::from_secs(180);
/// Seconds of each flight: take-off and 5 s of hover, then 20 s along the trajectory.
const FLIGHT_SECONDS: &str = "25";
const REPORT_FILES: [&str; 9] = [
    "path3d.png",
    "axes.png",
    "error.png",
    "delays.png",
    "cpu.png",
    "summary.md",
    "summary.json",
    "flight.csv",
    "log.json",
];

fn num(v: &Value, path: &str) -> f64 {
    path.split('.').fold(v, |v, k| &v[k]).as_f64().unwrap_or(f64::NAN)
}

/// Flies `trajectory` with the example of the same name; returns the summary.
async fn fly(trajectory: &str, delays: &str) -> anyhow::Result<Option<Value>> {
    let client = client().await?;
    install_crd(&client).await?;
    let Some(node) = reachable_node(&client).await? else {
        return Ok(None);
    };
    let label = if delays == "none" {
        trajectory.to_owned()
    } else {
        format!("{trajectory}-delays")
    };
    let ns = TestNamespace::new(&client, &format!("flight-{label}")).await?;
    let _operator = OperatorProcess::start(&ns.name, "flight")?;
    let (master_port, metrics_port) = free_ports();
    let mpc = example(trajectory, master_port, metrics_port)?;
    apply(&ns, &mpc).await?;
    let live = wait_condition(&ns, &mpc.name_any(), "Ready", "True", READY_TIMEOUT).await?;
    let master_uri = live
        .status
        .as_ref()
        .and_then(|s| s.ros_master_uri.clone())
        .unwrap_or_else(|| format!("http://{node}:{master_port}/"));
    let report = flight_report_dir(&label);
    let _ = std::fs::remove_dir_all(&report);
    let flown = fly_uav_sim(
        &master_uri,
        SocketAddr::new(node, metrics_port),
        &report,
        &[
            "--trajectory",
            trajectory,
            "--duration",
            FLIGHT_SECONDS,
            "--delays",
            delays,
        ],
    )
    .await;
    let summary = match flown {
        Ok(s) => s,
        Err(e) => anyhow::bail!("{e:#}\n{}", ns.describe().await),
    };
    for f in REPORT_FILES {
        let len = std::fs::metadata(report.join(f)).map(|m| m.len()).unwrap_or(0);
        assert!(len > 0, "{f} of the report {} is missing or empty", report.display());
    }
    eprintln!("{label}: {}", serde_json::to_string(&summary).unwrap_or_default());
    ns.delete().await?;
    Ok(Some(summary))
}

/// What every flight must show.
fn check_tracking(s: &Value) {
    let tol = num(s, "tolerance_m");
    assert_eq!(tol, 0.4);
    // 100 Hz odometry over the 20 s after take-off, less a little for scheduling
    assert!(num(s, "samples") > 1800.0, "samples after take-off: {}", s["samples"]);
    for (i, axis) in ["x", "y", "z"].iter().enumerate() {
        let max = s["max_error_axis_m"][i].as_f64().unwrap_or(f64::NAN);
        assert!(max <= tol, "max error on {axis} after take-off {max} m > {tol} m: {s}");
    }
    assert_eq!(num(s, "within_tolerance"), 1.0, "{s}");
    assert!(num(s, "rms_error_m") < 0.2, "RMS error {} m", s["rms_error_m"]);
    // the loop really went through the controller pod: it measured every delay, and the
    // UAV got its commands
    assert!(
        num(s, "commands_received") > 2000.0,
        "commands received {}",
        s["commands_received"]
    );
    for d in ["uplink", "execution", "downlink"] {
        assert!(
            num(s, &format!("{d}.samples")) > 1000.0,
            "the controller measured too few {d} samples: {s}"
        );
        assert!(num(s, &format!("{d}.p99_ms")) > 0.0, "{d} p99 missing: {s}");
    }
    assert!(num(s, "controller_cpu.user_avg_pct") > 0.0, "no CPU time recorded: {s}");
}

async fn fly_without_delays(trajectory: &str) -> anyhow::Result<()> {
    let Some(s) = fly(trajectory, "none").await? else {
        return Ok(());
    };
    check_tracking(&s);
    // nothing injected: the links' medians are well under a control period
    assert!(
        num(&s, "uplink.p50_ms") < 5.0,
        "uplink median {} ms",
        s["uplink"]["p50_ms"]
    );
    assert!(
        num(&s, "downlink_uav_side.p50_ms") < 5.0,
        "downlink median {} ms",
        s["downlink_uav_side"]["p50_ms"]
    );
    Ok(())
}

async fn fly_with_papers_delays(trajectory: &str) -> anyhow::Result<()> {
    let Some(s) = fly(trajectory, "paper").await? else {
        return Ok(());
    };
    check_tracking(&s);
    // the injected delays reached the controller: about the paper's averages (8.9 ms up,
    // 16.1 ms down) plus this machine's own, with a heavy tail
    let up = num(&s, "uplink.mean_ms");
    let down = num(&s, "downlink_uav_side.mean_ms");
    assert!((6.0..20.0).contains(&up), "uplink mean {up} ms");
    assert!((12.0..30.0).contains(&down), "downlink mean {down} ms");
    assert!(
        num(&s, "uplink.max_ms") > 30.0 && num(&s, "downlink.max_ms") > 40.0,
        "no tail: {s}"
    );
    Ok(())
}

#[tokio::test]
async fn circle_is_tracked_within_tolerance() -> anyhow::Result<()> {
    fly_without_delays("circle").await
}

#[tokio::test]
async fn spiral_is_tracked_within_tolerance() -> anyhow::Result<()> {
    fly_without_delays("spiral").await
}

#[tokio::test]
async fn helix_is_tracked_within_tolerance() -> anyhow::Result<()> {
    fly_without_delays("helix").await
}

#[tokio::test]
async fn circle_is_tracked_within_tolerance_with_the_papers_delays() -> anyhow::Result<()> {
    fly_with_papers_delays("circle").await
}

#[tokio::test]
async fn spiral_is_tracked_within_tolerance_with_the_papers_delays() -> anyhow::Result<()> {
    fly_with_papers_delays("spiral").await
}

#[tokio::test]
async fn helix_is_tracked_within_tolerance_with_the_papers_delays() -> anyhow::Result<()> {
    fly_with_papers_delays("helix").await
}
