//! The simulated UAV against a real `rosmaster` and two command publishers: it takes
//! commands from both, the second one registering mid-flight, and its log shows a clean
//! handover between them and the time both published.
//!
//! Without `rosmaster` installed the test fails under `CI` and says SKIPPED otherwise.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use edge_mpc_ros::msgs::{CommandLatency, Header, Odometry, RollPitchYawrateThrust};
use edge_mpc_ros::wire::Time;
use edge_mpc_ros::{NodeOptions, Publisher, RosNode};
use uav_sim::flight::{FlightOptions, fly};

const CMD: &str = "/hummingbird/command/roll_pitch_yawrate_thrust";
const ODOM: &str = "/hummingbird/odometry_sensor1/odometry";
const FEEDBACK: &str = "/hummingbird/command/latency_feedback";

mod common;
use common::{rosmaster, start_master};

async fn node(name: &str, master: &str) -> RosNode {
    let n = RosNode::start(NodeOptions::loopback(name, master))
        .await
        .unwrap_or_else(|e| panic!("{name}: {e}"));
    let start = Instant::now();
    while !n.is_registered() {
        assert!(start.elapsed() < Duration::from_secs(10), "{name} did not register");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    n
}

fn command(seq: u32) -> RollPitchYawrateThrust {
    RollPitchYawrateThrust {
        header: Header {
            seq,
            stamp: Time::now(),
            frame_id: String::new(),
        },
        // resting on the ground: no thrust, so the plant stays put whatever arrives
        ..RollPitchYawrateThrust::default()
    }
}

#[test]
fn the_uav_takes_commands_from_every_publisher_and_records_the_handover() {
    let Some(bin) = rosmaster() else { return };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(4)
        .enable_all()
        .build()
        .unwrap_or_else(|e| panic!("{e}"));
    rt.block_on(async {
        let (_master, uri) = start_master(&bin).await;
        // the outgoing controller: subscribes to odometry and latency feedback (the UAV
        // waits for both links) and publishes commands
        let a = node("/hummingbird/controller_a", &uri).await;
        let odometry = Arc::new(AtomicU64::new(0));
        {
            let odometry = odometry.clone();
            a.subscribe::<Odometry>(ODOM, move |m, _| {
                if m.is_ok() {
                    odometry.fetch_add(1, Ordering::Relaxed);
                }
            })
            .await;
        }
        a.subscribe::<CommandLatency>(FEEDBACK, |_, _| {}).await;
        let a_pub: Publisher<RollPitchYawrateThrust> = a.advertise(CMD, true).await;

        let stop = Arc::new(AtomicBool::new(false));
        let opts = FlightOptions {
            master_uri: uri.clone(),
            publish_reference: false,
            duration: Some(5.0),
            takeoff: 0.0,
            command_timeout: 0.0,
            connect_timeout: 20.0,
            progress: false,
            ..FlightOptions::default()
        };
        let flight = tokio::spawn(fly(opts, stop.clone()));

        // one sequence across both commanders; the phase says who publishes
        const A: u32 = 0;
        const B: u32 = 1;
        const BOTH: u32 = 2;
        let seq = Arc::new(AtomicU32::new(0));
        let phase = Arc::new(AtomicU32::new(A));
        let b_pub: Arc<std::sync::Mutex<Option<Publisher<RollPitchYawrateThrust>>>> = Arc::default();
        let ticker = {
            let (seq, phase, b_pub) = (seq.clone(), phase.clone(), b_pub.clone());
            tokio::spawn(async move {
                let mut tick = tokio::time::interval(Duration::from_millis(10));
                tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
                loop {
                    tick.tick().await;
                    let s = seq.fetch_add(1, Ordering::Relaxed);
                    let b = b_pub.lock().unwrap_or_else(|p| p.into_inner());
                    let p = phase.load(Ordering::Relaxed);
                    if p != B {
                        a_pub.publish(&command(s));
                    }
                    if p != A
                        && let Some(b) = b.as_ref()
                    {
                        b.publish(&command(s));
                    }
                }
            })
        };

        // the flight has started when odometry comes; a second publisher registers a second later
        let start = Instant::now();
        while odometry.load(Ordering::Relaxed) == 0 {
            assert!(
                start.elapsed() < Duration::from_secs(25),
                "no odometry: the flight did not start"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        tokio::time::sleep(Duration::from_secs(1)).await;
        let b = node("/hummingbird/controller_b", &uri).await;
        let publisher: Publisher<RollPitchYawrateThrust> = b.advertise(CMD, true).await;
        let registered = Instant::now();
        while publisher.links().is_empty() {
            assert!(
                registered.elapsed() < Duration::from_secs(2),
                "the UAV did not connect to a publisher that registered mid-flight"
            );
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        let connected_after = registered.elapsed();
        *b_pub.lock().unwrap_or_else(|p| p.into_inner()) = Some(publisher);
        tokio::time::sleep(Duration::from_millis(300)).await;
        // make before break: from one tick to the next, B instead of A, the seq continued
        let switch_seq = seq.load(Ordering::Relaxed);
        phase.store(B, Ordering::Relaxed);
        tokio::time::sleep(Duration::from_millis(1000)).await;
        // then both at once for 30 ticks (what the handover must never do)
        let both_seq = seq.load(Ordering::Relaxed);
        phase.store(BOTH, Ordering::Relaxed);
        tokio::time::sleep(Duration::from_millis(300)).await;
        let both_end_seq = seq.load(Ordering::Relaxed);
        phase.store(B, Ordering::Relaxed);

        let log = flight
            .await
            .unwrap_or_else(|e| panic!("{e}"))
            .unwrap_or_else(|e| panic!("{e:#}"));
        ticker.abort();
        a.shutdown().await;
        b.shutdown().await;

        let at = |s: u32| {
            log.commands
                .iter()
                .find(|c| c.seq >= s)
                .map(|c| c.t)
                .unwrap_or_else(|| panic!("no command with seq {s} or later recorded"))
        };
        let last = log.commands.last().map_or(0, |c| c.seq);
        assert!(
            last > both_end_seq + 50,
            "B's commands after the overlap were not recorded: last seq {last}, overlap ended at {both_end_seq}"
        );
        let (t_switch, t_both) = (at(switch_seq), at(both_seq));
        println!(
            "B connected {connected_after:?} after it registered; switch at {t_switch:.3} s, both from {t_both:.3} s"
        );
        // the handover: no seq anomaly, no doubled command, nothing missing
        let handover = log.command_gaps(t_switch - 0.5, t_switch + 0.5);
        println!("handover: {handover:?}");
        assert!(handover.arrivals > 80, "{handover:?}");
        assert_eq!(
            (handover.seq_duplicates, handover.seq_regressions, handover.seq_skips),
            (0, 0, 0),
            "{handover:?}"
        );
        assert_eq!(handover.doubled, 0, "{handover:?}");
        // both at once: each seq twice, close together
        let overlap = log.command_gaps(t_both, t_both + 0.25);
        println!("overlap: {overlap:?}");
        assert!(
            overlap.doubled >= 20 && overlap.seq_duplicates >= 20,
            "both publishers' commands should arrive: {overlap:?}"
        );
    });
}
