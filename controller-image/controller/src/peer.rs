//! A stand-in for the UAV side of the loop: publishes odometry at a fixed rate, takes
//! the controller's commands, and answers each with the latency feedback
//! (`edge_mpc_msgs/CommandLatency`) a real UAV integration should publish.
//!
//! It measures on its own what the controller reports: the downlink delay d3 of every
//! command, and the round trip from an odometry stamp to the arrival of the next command.
//! The loopback benchmark and the interop tests use it.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use edge_mpc_ros::msgs::{CommandLatency, Header, Odometry, RollPitchYawrateThrust};
use edge_mpc_ros::wire::Time;
use edge_mpc_ros::{NodeOptions, RosNode};

/// What the peer does.
#[derive(Debug, Clone)]
pub struct PeerOptions {
    pub master_uri: String,
    pub odometry_topic: String,
    pub command_topic: String,
    pub latency_feedback_topic: String,
    pub rate_hz: f64,
    /// How many odometry messages to publish.
    pub messages: u64,
    /// Position the UAV reports.
    pub position: [f64; 3],
}

/// What the peer measured.
#[derive(Debug, Clone, Default)]
pub struct PeerReport {
    pub odometry_sent: u64,
    pub commands_received: u64,
    /// d3 of each command, seconds: arrival minus `header.stamp` (the value sent back as feedback).
    pub downlink: Vec<f64>,
    /// Arrival of each command minus the stamp of the newest odometry sent before the command's stamp.
    pub round_trip: Vec<f64>,
    /// Commands whose `header.seq` did not follow the previous one.
    pub seq_gaps: u64,
}

#[derive(Default)]
struct Book {
    report: PeerReport,
    last_odom_stamp: Option<Time>,
    /// The round trip of the newest odometry was measured already.
    answered: bool,
    last_seq: Option<u32>,
    /// Commands are answered and counted only while measuring: after every connection is up, until the end.
    measuring: bool,
}

/// Runs the peer until it has published `messages` odometry messages, then waits a little for the last commands.
pub async fn run(opts: PeerOptions) -> std::io::Result<PeerReport> {
    let node = RosNode::start(NodeOptions::loopback(
        &format!("/edge_mpc_peer_{}", std::process::id()),
        &opts.master_uri,
    ))
    .await?;
    let odom_pub = node.advertise::<Odometry>(&opts.odometry_topic, true).await;
    let feedback = Arc::new(
        node.advertise::<CommandLatency>(&opts.latency_feedback_topic, true)
            .await,
    );
    let book = Arc::new(Mutex::new(Book::default()));
    let (b, fb) = (book.clone(), feedback.clone());
    node.subscribe::<RollPitchYawrateThrust>(&opts.command_topic, move |m, received| {
        let Ok(cmd) = m else { return };
        let mut book = b.lock().unwrap_or_else(|p| p.into_inner());
        if !book.measuring {
            return;
        }
        let d3 = received.seconds_since(cmd.header.stamp);
        let reply = CommandLatency {
            header: Header {
                seq: fb.next_seq(),
                stamp: Time::now(),
                frame_id: String::new(),
            },
            command_seq: cmd.header.seq,
            command_stamp: cmd.header.stamp,
            received,
        };
        fb.publish(&reply);
        let last_odom = book
            .last_odom_stamp
            .filter(|t| *t <= cmd.header.stamp && !book.answered);
        let r = &mut book.report;
        r.commands_received += 1;
        r.downlink.push(d3);
        if let Some(t) = last_odom {
            // The first command stamped after the newest odometry: the answer to it.
            r.round_trip.push(received.seconds_since(t));
            book.answered = true;
        }
        if book.last_seq.is_some_and(|s| s.wrapping_add(1) != cmd.header.seq) {
            book.report.seq_gaps += 1;
        }
        book.last_seq = Some(cmd.header.seq);
    })
    .await;
    // Wait until the controller is connected both ways before measuring.
    for _ in 0..200 {
        if !odom_pub.links().is_empty()
            && !feedback.links().is_empty()
            && !node.subscriber_links(&opts.command_topic).is_empty()
        {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    book.lock().unwrap_or_else(|p| p.into_inner()).measuring = true;
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / opts.rate_hz));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut odom = Odometry {
        position: opts.position,
        ..Odometry::default()
    };
    odom.header.frame_id = "world".into();
    odom.child_frame_id = "base_link".into();
    for _ in 0..opts.messages {
        tick.tick().await;
        odom.header.seq = odom_pub.next_seq();
        odom.header.stamp = Time::now();
        {
            let mut book = book.lock().unwrap_or_else(|p| p.into_inner());
            book.last_odom_stamp = Some(odom.header.stamp);
            book.answered = false;
        }
        odom_pub.publish(&odom);
        book.lock().unwrap_or_else(|p| p.into_inner()).report.odometry_sent += 1;
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    book.lock().unwrap_or_else(|p| p.into_inner()).measuring = false;
    // Let the last feedback messages go out before the connections close.
    tokio::time::sleep(Duration::from_millis(300)).await;
    node.shutdown().await;
    let report = book.lock().unwrap_or_else(|p| p.into_inner()).report.clone();
    Ok(report)
}
