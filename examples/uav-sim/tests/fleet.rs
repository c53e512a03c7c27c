//! A fleet of three simulated UAVs in one process, each with its own real `rosmaster`
//! and its own controller process (the binary of `edge-mpc-controller`): each UAV is
//! commanded by its own controller only, every one tracks its trajectory on its own
//! place of the grid, and the fleet's summary counts them all.
//!
//! Needs `rosmaster` and the controller binary beside this test's (cargo builds it with
//! `cargo test --workspace`); without them the test fails under `CI` and says SKIPPED
//! otherwise.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use uav_sim::fleet::{FleetUav, UavRow, flight_options, summarize_fleet};
use uav_sim::flight::{FlightOptions, fly_fleet};
use uav_sim::recorder::summarize;

mod common;
use common::{Proc, free_port, rosmaster, skip, start_master};

/// The controller binary in the target directory this test was built into.
fn controller_binary() -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    // target/debug/deps/fleet-HASH -> target/debug/edge-mpc-controller
    let bin = exe.parent()?.parent()?.join("edge-mpc-controller");
    if bin.exists() {
        Some(bin)
    } else {
        skip(&format!(
            "{} is not built (cargo build -p edge-mpc-controller)",
            bin.display()
        ));
        None
    }
}

fn start_controller(bin: &PathBuf, master: &str, namespace: &str) -> (Proc, u16) {
    let dir = std::env::temp_dir().join(format!("edge-mpc-fleet-test-{}-{}", std::process::id(), free_port()));
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
    let file = dir.join("config.yaml");
    let name = namespace.trim_start_matches('/');
    std::fs::write(&file, format!("uav: {{name: {name}, rosNamespace: {namespace}}}\n"))
        .unwrap_or_else(|e| panic!("{e}"));
    let http = free_port();
    let child = Command::new(bin)
        .arg("--config")
        .arg(&file)
        .args(["--listen", &format!("127.0.0.1:{http}")])
        .env("ROS_MASTER_URI", master)
        .env("ROS_IP", "127.0.0.1")
        .env("EDGE_MPC_REVISION", "fleet-test")
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start the controller: {e}"));
    (Proc(child), http)
}

#[test]
fn three_uavs_each_flown_by_its_own_controller_through_its_own_master() {
    let (Some(master_bin), Some(controller_bin)) = (rosmaster(), controller_binary()) else {
        return;
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap_or_else(|e| panic!("{e}"));
    rt.block_on(async {
        let mut procs = Vec::new();
        let mut uavs = Vec::new();
        for i in 0..3 {
            let namespace = format!("/uav_{i}");
            let (master, uri) = start_master(&master_bin).await;
            let (controller, http) = start_controller(&controller_bin, &uri, &namespace);
            procs.push((master, controller));
            uavs.push(FleetUav {
                namespace,
                master_uri: uri,
                controller_http: Some(format!("127.0.0.1:{http}")),
            });
        }
        let base = FlightOptions {
            duration: Some(14.0),
            takeoff: 6.0,
            connect_timeout: 30.0,
            progress: false,
            ..FlightOptions::default()
        };
        let flights = flight_options(&base, &uavs, 6.0).unwrap_or_else(|e| panic!("{e}"));
        let centres: Vec<[f64; 3]> = flights.iter().map(|f| f.trajectory.center).collect();
        let logs = fly_fleet(flights, Arc::new(AtomicBool::new(false)))
            .await
            .unwrap_or_else(|e| panic!("{e:#}"));
        assert_eq!(logs.len(), 3);
        let mut rows = Vec::new();
        for (i, (u, log)) in uavs.iter().zip(&logs).enumerate() {
            let s = summarize(log);
            println!("FLEET: {}: {}", u.namespace, uav_sim::recorder::one_line(&s));
            // it flew its own place on the grid: the reference it recorded is its own
            let last = log
                .samples
                .last()
                .unwrap_or_else(|| panic!("{}: no sample", u.namespace));
            let r = last.reference;
            let from_centre = ((r[0] - centres[i][0]).powi(2) + (r[1] - centres[i][1]).powi(2)).sqrt();
            assert!(
                (from_centre - 2.0).abs() < 0.05,
                "{}: reference {r:?} is not on its circle",
                u.namespace
            );
            // its controller's status is its own UAV's
            let poll = log
                .extras
                .polls
                .last()
                .unwrap_or_else(|| panic!("{}: no status", u.namespace));
            assert_eq!(poll.status.uav, u.namespace.trim_start_matches('/'));
            // commanded by one controller all along: one seq sequence (a late command and
            // the next arriving together is no second commander), no long gap, no failsafe
            let gaps = &s.command_gaps;
            assert!(
                gaps.seq_duplicates == 0 && gaps.seq_regressions == 0,
                "{}: {gaps:?}",
                u.namespace
            );
            assert!(gaps.max_gap_ms.is_some_and(|g| g < 100.0), "{}: {gaps:?}", u.namespace);
            assert_eq!(s.failsafe_engagements, 0, "{}", u.namespace);
            assert!(s.steps > 700, "{}: {} steps in 8 s at 100 Hz", u.namespace, s.steps);
            rows.push(UavRow::of(&u.namespace, &s));
        }
        let fleet = summarize_fleet(rows, 0.4, 0.01);
        println!("FLEET: {}", uav_sim::fleet::fleet_line(&fleet));
        assert_eq!(fleet.meeting_goal, 3, "{}", uav_sim::fleet::fleet_markdown(&fleet));
        drop(procs);
    });
}
