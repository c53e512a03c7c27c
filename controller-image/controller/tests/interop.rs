//! Interop tests against a real `rosmaster` and real ROS peers (rostopic, rospy).
//!
//! Each test starts its own master on a free port. Without `rosmaster` installed the
//! tests print why and pass without running, unless `CI` is set (install the Debian
//! packages listed in the crate README).

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::Duration;

use common::{Controller, Master, PY, Proc, free_port, rosmaster, runtime, wait_for, wait_for_status};

use edge_mpc_controller::peer::{self, PeerOptions};
use edge_mpc_controller::status::nearest_rank;
use edge_mpc_ros::msgs::{Header, Odometry, RollPitchYawrateThrust, RosMessage};
use edge_mpc_ros::wire::Time;
use edge_mpc_ros::xmlrpc::{self, Value};
use edge_mpc_ros::{NodeOptions, RosNode};

const ODOM: &str = "/hummingbird/odometry_sensor1/odometry";
const CMD: &str = "/hummingbird/command/roll_pitch_yawrate_thrust";
const FEEDBACK: &str = "/hummingbird/command/latency_feedback";

/// rospy bindings of mav_msgs and edge_mpc_msgs, generated with Debian's genpy.
fn python_bindings() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let out = std::env::temp_dir().join(format!("edge-mpc-genpy-{}", std::process::id()));
        let msg = Path::new(env!("CARGO_MANIFEST_DIR")).join("../ros/msg");
        for pkg in ["mav_msgs", "edge_mpc_msgs"] {
            let dir = out.join(pkg).join("msg");
            std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
            std::fs::write(out.join(pkg).join("__init__.py"), "").unwrap_or_else(|e| panic!("{e}"));
            let files: Vec<PathBuf> = std::fs::read_dir(msg.join(pkg))
                .map(|d| d.filter_map(|e| e.ok()).map(|e| e.path()).collect())
                .unwrap_or_default();
            let status = Command::new(PY)
                .arg("/usr/lib/genpy/genmsg_py.py")
                .args(["-p", pkg])
                .arg(format!("-I{pkg}:{}", msg.join(pkg).display()))
                .args([
                    "-Istd_msgs:/usr/share/std_msgs/msg",
                    "-Igeometry_msgs:/usr/share/geometry_msgs/msg",
                    "-o",
                ])
                .arg(&dir)
                .args(&files)
                .status();
            assert!(
                status.is_ok_and(|s| s.success()),
                "genpy failed for {pkg} (is python3-genpy installed?)"
            );
            let status = Command::new(PY)
                .arg("/usr/lib/genpy/genmsg_py.py")
                .args(["--initpy", "-p", pkg, "-o"])
                .arg(&dir)
                .status();
            assert!(status.is_ok_and(|s| s.success()), "genpy --initpy failed for {pkg}");
        }
        out
    })
}

/// A ROS Python tool or script, with the master and the generated bindings.
fn ros_python(master: &Master, args: &[&str]) -> Command {
    let mut c = Command::new(PY);
    c.args(args)
        .env("ROS_MASTER_URI", master.uri())
        .env("ROS_IP", "127.0.0.1")
        .env("PYTHONPATH", python_bindings())
        .env("ROS_HOME", std::env::temp_dir().join("edge-mpc-ros-home"))
        .stdin(Stdio::null());
    c
}

/// Parses `thrust: ... z: <v>` values out of `rostopic echo` output.
fn echoed_thrusts(text: &str) -> Vec<f64> {
    text.split("---")
        .filter_map(|m| {
            m.split("thrust:")
                .nth(1)?
                .split("z:")
                .nth(1)?
                .split_whitespace()
                .next()?
                .parse()
                .ok()
        })
        .collect()
}

#[test]
fn rostopic_odometry_and_references_make_commands_that_rostopic_echo_decodes() {
    let Some(bin) = rosmaster() else { return };
    let master = Master::start(&bin, free_port());
    let ctl = Controller::start(&master, "uav: {name: hummingbird}\n");
    let _odom = Proc(
        ros_python(
            &master,
            &[
                "/usr/bin/rostopic",
                "pub",
                "-s",
                "-r",
                "50",
                ODOM,
                "nav_msgs/Odometry",
                "{header: {stamp: now, frame_id: world}, pose: {pose: {position: {z: 1.0}, orientation: {w: 1.0}}}}",
            ],
        )
        .stdout(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("{e}")),
    );
    wait_for("states from rostopic pub", Duration::from_secs(60), || {
        (ctl.status().counters.states_total > 0).then_some(())
    });
    // The state connection from rospy's publisher: TCP_NODELAY asked for and set on the controller's socket.
    let s = ctl.status();
    let odom_in: Vec<_> = s
        .ros
        .connections
        .iter()
        .filter(|c| c.topic == ODOM && c.direction == "in")
        .collect();
    assert!(
        !odom_in.is_empty() && odom_in.iter().all(|c| c.nodelay_requested && c.nodelay),
        "{odom_in:?}"
    );
    // Hovering at the first state: the commands hold the hover thrust, m g.
    let out = ros_python(&master, &["/usr/bin/rostopic", "echo", "-n", "3", CMD])
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    let text = String::from_utf8_lossy(&out.stdout);
    let thrusts = echoed_thrusts(&text);
    assert_eq!(thrusts.len(), 3, "rostopic echo decoded: {text}");
    assert!(
        thrusts.iter().all(|t| (t - 0.716 * 9.81).abs() < 0.05),
        "hover thrust in newtons: {thrusts:?}"
    );
    assert!(
        text.contains("roll:") && text.contains("yaw_rate:") && text.contains("seq:"),
        "{text}"
    );

    // A setpoint above: the commands climb (more thrust than hover).
    let _setpoint = Proc(
        ros_python(
            &master,
            &[
                "/usr/bin/rostopic",
                "pub",
                "-r",
                "5",
                "/hummingbird/command/pose",
                "geometry_msgs/PoseStamped",
                "{pose: {position: {z: 3.0}, orientation: {w: 1.0}}}",
            ],
        )
        .stdout(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("{e}")),
    );
    wait_for("the setpoint", Duration::from_secs(60), || {
        (ctl.status().counters.references_total > 0).then_some(())
    });
    let out = ros_python(&master, &["/usr/bin/rostopic", "echo", "-n", "3", CMD])
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    let thrusts = echoed_thrusts(&String::from_utf8_lossy(&out.stdout));
    assert_eq!(thrusts.len(), 3);
    assert!(
        thrusts.iter().all(|t| *t > 0.716 * 9.81 + 0.1),
        "climbing towards z = 3: {thrusts:?}"
    );

    // A trajectory is taken as well.
    let before = ctl.status().counters.references_total;
    let traj = ros_python(&master, &["/usr/bin/rostopic", "pub", "-1", "/hummingbird/command/trajectory", "trajectory_msgs/MultiDOFJointTrajectory",
        "{points: [{transforms: [{translation: {x: 0.0, y: 0.0, z: 1.0}, rotation: {w: 1.0}}], time_from_start: {secs: 1}}]}"])
        .stdout(Stdio::null())
        .status();
    assert!(traj.is_ok_and(|s| s.success()));
    // The setpoint publisher keeps counting too, so look for the trajectory's own effect: more references.
    wait_for("the trajectory", Duration::from_secs(30), || {
        (ctl.status().counters.references_total > before).then_some(())
    });
    let s = ctl.status();
    assert_eq!(s.revision, "rev-under-test");
    assert!(s.ros.registered && s.uav_link.state_arriving, "{s:?}");
    assert_eq!(s.counters.malformed_messages_total, 0);
}

const ROSPY_LISTENER: &str = r#"
import sys, rospy
from mav_msgs.msg import RollPitchYawrateThrust
got = []
def cb(m):
    got.append(m.header.seq)
rospy.init_node("nodelay_listener")
sub = rospy.Subscriber(sys.argv[1], RollPitchYawrateThrust, cb, tcp_nodelay=True)
deadline = rospy.Time.now() + rospy.Duration(60)
while len(got) < 20 and rospy.Time.now() < deadline and not rospy.is_shutdown():
    rospy.sleep(0.01)
seen = list(got)
print("ENOUGH", len(seen) >= 20, "CONSECUTIVE", all(b == a + 1 for a, b in zip(seen, seen[1:])))
"#;

#[test]
fn a_rospy_subscriber_with_tcp_nodelay_gets_commands() {
    let Some(bin) = rosmaster() else { return };
    let master = Master::start(&bin, free_port());
    let ctl = Controller::start(&master, "{}\n");
    let script = std::env::temp_dir().join(format!("edge-mpc-listener-{}.py", std::process::id()));
    std::fs::write(&script, ROSPY_LISTENER).unwrap_or_else(|e| panic!("{e}"));
    let script = script.to_string_lossy().into_owned();
    let listener = ros_python(&master, &[&script, CMD])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{e}"));
    // While it listens, the controller's own command socket has TCP_NODELAY, as rospy asked.
    let s = wait_for_status("the rospy connection", &ctl, |s| {
        s.ros
            .connections
            .iter()
            .any(|c| c.direction == "out" && c.peer == "/nodelay_listener")
    });
    let c = s
        .ros
        .connections
        .iter()
        .find(|c| c.peer == "/nodelay_listener")
        .cloned()
        .unwrap_or_default();
    assert!(c.nodelay_requested && c.nodelay && c.topic == CMD, "{c:?}");
    let out = listener.wait_with_output().unwrap_or_else(|e| panic!("{e}"));
    let text = String::from_utf8_lossy(&out.stdout);
    // Without a state the controller commands hover, every period: those arrive.
    assert!(
        text.contains("ENOUGH True CONSECUTIVE True"),
        "rospy listener: {text} {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn tcp_nodelay_is_requested_and_set_on_the_sockets() {
    let Some(bin) = rosmaster() else { return };
    let master = Master::start(&bin, free_port());
    let rt = runtime();
    rt.block_on(async {
        let publisher = RosNode::start(NodeOptions::loopback("/nodelay_pub", &master.uri()))
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        let subscriber = RosNode::start(NodeOptions::loopback("/nodelay_sub", &master.uri()))
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        // A publisher that sets TCP_NODELAY only when asked: our subscriber must ask.
        let p = publisher
            .advertise::<RollPitchYawrateThrust>("/nodelay_topic", false)
            .await;
        subscriber
            .subscribe::<RollPitchYawrateThrust>("/nodelay_topic", |_, _| {})
            .await;
        let links = loop {
            let l = p.links();
            if !l.is_empty() {
                break l;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        assert!(links[0].nodelay_requested, "subscriber asked for TCP_NODELAY");
        assert!(links[0].nodelay_on_socket, "publisher socket has TCP_NODELAY");
        let sub_links = subscriber.subscriber_links("/nodelay_topic");
        assert!(
            sub_links.iter().all(|l| l.nodelay_on_socket) && !sub_links.is_empty(),
            "{sub_links:?}"
        );

        // A raw subscriber that does not ask gets a socket without it on such a topic...
        let port = match xmlrpc::ros_call(
            publisher.uri(),
            "requestTopic",
            &[
                "/raw".into(),
                "/nodelay_topic".into(),
                Value::Array(vec![Value::Array(vec!["TCPROS".into()])]),
            ],
            Duration::from_secs(2),
        )
        .await
        {
            Ok(Value::Array(a)) => a.get(2).and_then(Value::as_int).unwrap_or(0),
            other => panic!("requestTopic: {other:?}"),
        };
        let mut raw = tokio::net::TcpStream::connect(("127.0.0.1", port as u16))
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        let md5 = RollPitchYawrateThrust::MD5;
        let header = edge_mpc_ros::tcpros::encode_header(&[
            ("callerid", "/raw"),
            ("topic", "/nodelay_topic"),
            ("md5sum", md5),
            ("type", RollPitchYawrateThrust::TYPE),
        ]);
        tokio::io::AsyncWriteExt::write_all(&mut raw, &header)
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        let reply = edge_mpc_ros::tcpros::read_header(&mut raw)
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(reply.get("md5sum").map(String::as_str), Some(md5));
        let raw_link = loop {
            if let Some(l) = p.links().into_iter().find(|l| l.peer == "/raw") {
                break l;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        };
        assert!(
            !raw_link.nodelay_requested && !raw_link.nodelay_on_socket,
            "{raw_link:?}"
        );
        // ...while the controller's command topic (advertised with force) always has it.
        let forced = publisher.advertise::<RollPitchYawrateThrust>("/forced", true).await;
        let s2 = RosNode::start(NodeOptions::loopback("/nodelay_sub2", &master.uri()))
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        s2.subscribe::<RollPitchYawrateThrust>("/forced", |_, _| {}).await;
        let l = loop {
            if let Some(l) = forced.links().into_iter().next() {
                break l;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        };
        assert!(l.nodelay_on_socket);
        for n in [&publisher, &subscriber, &s2] {
            n.shutdown().await;
        }
    });
}

#[test]
fn a_node_subscribed_to_a_topic_it_publishes_gets_its_own_and_others_messages() {
    let Some(bin) = rosmaster() else { return };
    let master = Master::start(&bin, free_port());
    let rt = runtime();
    rt.block_on(async {
        let me = RosNode::start(NodeOptions::loopback("/loop_me", &master.uri()))
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        let other = RosNode::start(NodeOptions::loopback("/loop_other", &master.uri()))
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        while !me.is_registered() || !other.is_registered() {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        // Like the controller: advertise, then subscribe to the same topic.
        let mine = me.advertise::<RollPitchYawrateThrust>("/loop", true).await;
        let got = std::sync::Arc::new(std::sync::Mutex::new(Vec::<u32>::new()));
        let g = got.clone();
        me.subscribe::<RollPitchYawrateThrust>("/loop", move |m, _| {
            if let Ok(m) = m {
                g.lock().unwrap_or_else(|p| p.into_inner()).push(m.header.seq);
            }
        })
        .await;
        let theirs = other.advertise::<RollPitchYawrateThrust>("/loop", true).await;
        // Connected to its own publisher and to the other one's.
        let start = std::time::Instant::now();
        while mine.links().is_empty() || theirs.links().is_empty() {
            assert!(
                start.elapsed() < Duration::from_secs(20),
                "no connections: {:?}",
                me.connections()
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        assert!(mine.links().iter().any(|l| l.peer == "/loop_me"), "{:?}", mine.links());
        let msg = |seq| RollPitchYawrateThrust {
            header: Header {
                seq,
                ..Header::default()
            },
            ..RollPitchYawrateThrust::default()
        };
        mine.publish(&msg(1));
        theirs.publish(&msg(2));
        let start = std::time::Instant::now();
        loop {
            let mut seen = got.lock().unwrap_or_else(|p| p.into_inner()).clone();
            seen.sort_unstable();
            if seen == [1, 2] {
                break;
            }
            assert!(start.elapsed() < Duration::from_secs(10), "got {seen:?}");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        for n in [&me, &other] {
            n.shutdown().await;
        }
    });
}

/// The topics a node lists with the master: (publications, subscriptions).
fn master_topics_of(master: &Master, node: &str) -> (Vec<String>, Vec<String>) {
    let state = master
        .call("getSystemState", vec!["/test".into()])
        .unwrap_or(Value::Array(vec![]));
    let kinds = state.as_array().unwrap_or_default();
    let of = |kind: Option<&Value>| -> Vec<String> {
        let mut topics: Vec<String> = kind
            .and_then(Value::as_array)
            .unwrap_or_default()
            .iter()
            .filter_map(|t| {
                let t = t.as_array()?;
                let nodes = t.get(1)?.as_array()?;
                nodes
                    .iter()
                    .any(|n| n.as_str() == Some(node))
                    .then(|| t.first()?.as_str().map(str::to_owned))?
            })
            .collect();
        topics.sort();
        topics
    };
    (of(kinds.first()), of(kinds.get(1)))
}

#[test]
fn topics_advertised_while_the_node_first_registers_are_all_registered() {
    let Some(bin) = rosmaster() else { return };
    let master = Master::start(&bin, free_port());
    let rt = runtime();
    let (node, _publishers, want_pubs, want_subs) = rt.block_on(async {
        // Advertise and subscribe from the moment the node starts, a topic every
        // millisecond, so that some come while its first registration is under way:
        // after it took its list of topics and before it counts as registered. (Those
        // were lost: a publisher no subscriber would ever find.)
        let node = RosNode::start(NodeOptions::loopback("/racing", &master.uri()))
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        let mut publishers = Vec::new();
        let (mut want_pubs, mut want_subs) = (Vec::new(), Vec::new());
        // Until the node counts as registered, and a few more after.
        let mut after = 0;
        for i in 0..1000 {
            let topic = format!("/race/p{i:03}");
            publishers.push(node.advertise::<RollPitchYawrateThrust>(&topic, true).await);
            want_pubs.push(topic);
            let topic = format!("/race/s{i:03}");
            node.subscribe::<RollPitchYawrateThrust>(&topic, |_, _| {}).await;
            want_subs.push(topic);
            if node.is_registered() {
                after += 1;
                if after == 3 {
                    break;
                }
            }
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        assert_eq!(after, 3, "the node did not register with the master");
        // Long enough for several of the node's master checks (500 ms apart).
        tokio::time::sleep(Duration::from_millis(1500)).await;
        (node, publishers, want_pubs, want_subs)
    });
    let (pubs, subs) = master_topics_of(&master, "/racing");
    let missing = |want: &[String], have: &[String]| -> Vec<String> {
        want.iter().filter(|t| !have.contains(t)).cloned().collect()
    };
    let (lost_pubs, lost_subs) = (missing(&want_pubs, &pubs), missing(&want_subs, &subs));
    rt.block_on(node.shutdown());
    assert!(
        pubs.len() + subs.len() > 0,
        "the master lists no topic of /racing at all"
    );
    assert_eq!(lost_pubs, Vec::<String>::new(), "publications the master does not know");
    assert_eq!(
        lost_subs,
        Vec::<String>::new(),
        "subscriptions the master does not know"
    );
}

#[test]
fn the_controller_survives_malformed_messages_and_a_master_restart() {
    let Some(bin) = rosmaster() else { return };
    let port = free_port();
    let mut master = Master::start(&bin, port);
    let ctl = Controller::start(&master, "runtime: {staleStateAfter: 500ms}\n");
    let rt = runtime();
    let s = rt.block_on(async {
        let node = RosNode::start(NodeOptions::loopback("/bad_uav", &master.uri()))
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        let odom = node.advertise::<Odometry>(ODOM, true).await;
        while odom.links().is_empty() {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let good = Odometry {
            header: Header {
                stamp: Time::now(),
                ..Header::default()
            },
            position: [0.0, 0.0, 1.0],
            ..Odometry::default()
        };
        let bytes = good.to_bytes();
        odom.publish_bytes(&bytes[..bytes.len() / 2]); // truncated
        odom.publish_bytes(&[0xff; 7]); // garbage
        let mut nan = good.clone();
        nan.linear[0] = f64::NAN;
        odom.publish(&nan);
        odom.publish(&Odometry {
            header: Header {
                stamp: Time::now(),
                ..Header::default()
            },
            ..good.clone()
        });
        let s = wait_for_status("the bad messages to be counted", &ctl, |s| {
            s.counters.malformed_messages_total >= 2
                && s.counters.non_finite_messages_total >= 1
                && s.counters.states_total >= 1
        });
        node.shutdown().await;
        s
    });
    assert_eq!(s.counters.states_total, 1, "only the good state was taken: {s:?}");

    // A UAV publishing through the restart: its connection must survive.
    let uav = Proc(
        ros_python(
            &master,
            &[
                "/usr/bin/rostopic",
                "pub",
                "-s",
                "-r",
                "50",
                ODOM,
                "nav_msgs/Odometry",
                "{header: {stamp: now}, pose: {pose: {orientation: {w: 1.0}}}}",
            ],
        )
        .stdout(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("{e}")),
    );
    wait_for_status("states from the UAV", &ctl, |s| s.counters.states_total > 1);

    // The master goes away and comes back empty on the same port.
    drop(master);
    wait_for(
        "the controller to notice the master is gone",
        Duration::from_secs(30),
        || (!ctl.status().ros.registered).then_some(()),
    );
    assert_eq!(ctl.get("/readyz").0, 503);
    master = Master::start(&bin, port);
    let s = wait_for("re-registration", Duration::from_secs(30), || {
        let s = ctl.status();
        (s.ros.registered && s.counters.master_reregistrations_total >= 1).then_some(s)
    });
    assert!(s.ros.registered);
    assert!(
        master
            .registered_nodes()
            .iter()
            .any(|n| n == "/hummingbird/edge_mpc_controller")
    );
    // The UAV's old connection still delivers (it is the only odometry publisher now).
    let before = s.counters.states_total;
    wait_for_status("states over the old connection", &ctl, |s| {
        s.counters.states_total > before + 10 && s.uav_link.state_arriving
    });
    drop(uav);
    // New peers find it through the new master: states arrive and commands go out.
    let before = ctl.status().counters.states_total;
    let _odom = Proc(
        ros_python(
            &master,
            &[
                "/usr/bin/rostopic",
                "pub",
                "-s",
                "-r",
                "50",
                ODOM,
                "nav_msgs/Odometry",
                "{header: {stamp: now}, pose: {pose: {orientation: {w: 1.0}}}}",
            ],
        )
        .stdout(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("{e}")),
    );
    wait_for("states after the restart", Duration::from_secs(60), || {
        (ctl.status().counters.states_total > before).then_some(())
    });
    let out = ros_python(&master, &["/usr/bin/rostopic", "echo", "-n", "2", CMD])
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(echoed_thrusts(&String::from_utf8_lossy(&out.stdout)).len(), 2);
    assert_eq!(ctl.get("/healthz").0, 200);
}

#[test]
fn sigterm_stops_publishing_unregisters_and_exits_zero() {
    let Some(bin) = rosmaster() else { return };
    let master = Master::start(&bin, free_port());
    let mut ctl = Controller::start(&master, "{}\n");
    wait_for("registration", Duration::from_secs(30), || {
        master
            .registered_nodes()
            .iter()
            .any(|n| n.ends_with("edge_mpc_controller"))
            .then_some(())
    });
    let pid = ctl.proc.0.id().to_string();
    let killed = Command::new("kill").args(["-TERM", &pid]).status();
    assert!(killed.is_ok_and(|s| s.success()));
    let status = wait_for("the controller to exit", Duration::from_secs(20), || {
        ctl.proc.0.try_wait().ok().flatten()
    });
    assert!(status.success(), "exit status {status:?}");
    let left: Vec<String> = master
        .registered_nodes()
        .into_iter()
        .filter(|n| n.ends_with("edge_mpc_controller"))
        .collect();
    assert!(left.is_empty(), "still registered: {left:?}");
}

#[test]
fn rosnode_kill_shuts_the_controller_down_cleanly() {
    let Some(bin) = rosmaster() else { return };
    let master = Master::start(&bin, free_port());
    let mut ctl = Controller::start(&master, "{}\n");
    let out = ros_python(
        &master,
        &["/usr/bin/rosnode", "kill", "/hummingbird/edge_mpc_controller"],
    )
    .output()
    .unwrap_or_else(|e| panic!("{e}"));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let status = wait_for("the controller to exit", Duration::from_secs(20), || {
        ctl.proc.0.try_wait().ok().flatten()
    });
    assert!(status.success(), "exit status {status:?}");
    // Its unregistrations went out before it exited; the master may answer
    // getSystemState from before the last of them on a loaded machine.
    let left = |m: &Master| -> Vec<String> {
        m.registered_nodes()
            .into_iter()
            .filter(|n| n.ends_with("edge_mpc_controller"))
            .collect()
    };
    wait_for("the master to forget the controller", Duration::from_secs(5), || {
        left(&master).is_empty().then_some(())
    });
}

#[test]
fn a_bad_config_exits_non_zero_naming_the_field() {
    let dir = std::env::temp_dir().join(format!("edge-mpc-badcfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
    let file = dir.join("c.yaml");
    std::fs::write(&file, "mpc: {constraints: {thrust: {min: 10, max: 5}}}\n").unwrap_or_else(|e| panic!("{e}"));
    let out = Command::new(env!("CARGO_BIN_EXE_edge-mpc-controller"))
        .arg("--config")
        .arg(&file)
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("mpc.constraints.thrust"), "{err}");
}

#[test]
fn status_and_metrics_report_what_the_peer_measured() {
    let Some(bin) = rosmaster() else { return };
    let master = Master::start(&bin, free_port());
    let ctl = Controller::start(&master, "runtime: {trigger: state, statusWindow: 600s}\n");
    let rt = runtime();
    let report = rt
        .block_on(peer::run(PeerOptions {
            master_uri: master.uri(),
            odometry_topic: ODOM.into(),
            command_topic: CMD.into(),
            latency_feedback_topic: FEEDBACK.into(),
            rate_hz: 100.0,
            messages: 200,
            position: [0.0, 0.0, 1.0],
        }))
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(report.odometry_sent, 200);
    assert!(
        report.commands_received > 0 && report.round_trip.len() as u64 <= report.odometry_sent,
        "{report:?}"
    );
    assert_eq!(report.seq_gaps, 0);
    println!(
        "peer: {} odometry, {} commands, {} downlink samples",
        report.odometry_sent,
        report.commands_received,
        report.downlink.len()
    );
    let s = wait_for_status("every feedback to be counted", &ctl, |s| {
        s.downlink.samples as usize == report.downlink.len()
    });
    // d3: the controller's window holds exactly the peer's samples.
    let mut d3 = report.downlink.clone();
    d3.sort_by(f64::total_cmp);
    let ms = |q| nearest_rank(&d3, q).map(|v| v * 1e3);
    let close = |a: Option<f64>, b: Option<f64>| matches!((a, b), (Some(a), Some(b)) if (a - b).abs() < 1e-6);
    assert!(close(s.downlink.p50_ms, ms(0.5)), "{:?} vs {:?}", s.downlink, ms(0.5));
    assert!(close(s.downlink.p99_ms, ms(0.99)));
    assert!(close(s.downlink.max_ms, ms(1.0)));
    // d1: every odometry message arrived and was measured once.
    assert_eq!(s.uplink.samples, report.odometry_sent);
    assert_eq!(s.counters.states_total, report.odometry_sent);
    assert_eq!(s.counters.latency_feedback_unmatched_total, 0);
    // Prometheus counts the same samples.
    assert_eq!(
        ctl.metric("edge_mpc_downlink_delay_seconds_count"),
        Some(report.downlink.len() as f64)
    );
    assert_eq!(
        ctl.metric("edge_mpc_uplink_delay_seconds_count"),
        Some(report.odometry_sent as f64)
    );
    let sum: f64 = report.downlink.iter().map(|v| v.max(0.0)).sum();
    let prom_sum = ctl.metric("edge_mpc_downlink_delay_seconds_sum").unwrap_or(f64::NAN);
    assert!((prom_sum - sum).abs() < 1e-6, "{prom_sum} vs {sum}");
    let steps = ctl.metric("edge_mpc_steps_total").unwrap_or(0.0);
    assert!(steps >= s.steps as f64 && s.steps > 0);
}

/// Pseudo-random bytes from a fixed seed (xorshift), so a failure reproduces.
fn garbage(state: &mut u64, len: usize) -> Vec<u8> {
    (0..len)
        .map(|_| {
            *state ^= *state << 13;
            *state ^= *state >> 7;
            *state ^= *state << 17;
            *state as u8
        })
        .collect()
}

#[test]
fn hostile_peers_do_not_stop_the_commands() {
    use std::io::Write as _;
    use std::sync::{Arc, Mutex};
    use std::time::Instant;

    let Some(bin) = rosmaster() else { return };
    let master = Master::start(&bin, free_port());
    let ctl = Controller::start(&master, "runtime: {staleStateAfter: 500ms}\n");
    let node_name = "/hummingbird/edge_mpc_controller";
    let slave = match master.call("lookupNode", vec!["/test".into(), node_name.into()]) {
        Ok(Value::Str(uri)) => uri,
        other => panic!("lookupNode: {other:?}"),
    };
    let rt = runtime();
    let (arrivals, attack) = rt.block_on(async {
        let tcpros = xmlrpc::ros_call(
            &slave,
            "requestTopic",
            &["/test".into(), CMD.into(), Value::Array(vec![Value::Array(vec!["TCPROS".into()])])],
            Duration::from_secs(2),
        )
        .await
        .unwrap_or_else(|e| panic!("{e}"));
        let tcpros_port = tcpros.as_array().and_then(|a| a.get(2)).and_then(Value::as_int).unwrap_or(0);
        let slave_addr = slave.trim_start_matches("http://").trim_end_matches('/').to_owned();

        // The UAV: odometry at 100 Hz, and every command's arrival.
        let uav = RosNode::start(NodeOptions::loopback("/uav", &master.uri()))
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        let arrivals = Arc::new(Mutex::new(Vec::<Instant>::new()));
        let seen = arrivals.clone();
        uav.subscribe::<RollPitchYawrateThrust>(CMD, move |m, _| {
            if m.is_ok() {
                seen.lock().unwrap_or_else(|p| p.into_inner()).push(Instant::now());
            }
        })
        .await;
        let odom = uav.advertise::<Odometry>(ODOM, true).await;
        let flying = tokio::spawn(async move {
            for seq in 0..600u32 {
                odom.publish(&Odometry {
                    header: Header {
                        seq,
                        stamp: Time::now(),
                        frame_id: "world".into(),
                    },
                    position: [0.0, 0.0, 1.0],
                    ..Odometry::default()
                });
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        });
        let before = wait_for_status("commands from good states", &ctl, |s| s.counters.commands_total > 20);

        // The attacker: another publisher of the odometry topic sending garbage, raw TCP
        // peers with absurd lengths or that stall mid-header, and hostile XML-RPC.
        let start = Instant::now();
        let bad = RosNode::start(NodeOptions::loopback("/attacker", &master.uri()))
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        let bad_odom = bad.advertise::<Odometry>(ODOM, true).await;
        // Blocking peers on a thread of their own: the UAV's runtime must not wait on them.
        let hostile = std::thread::spawn(move || {
            let mut raw = vec![];
            for hello in [
                (1u32 << 31).to_le_bytes().to_vec(),
                [&(1u32 << 20).to_le_bytes()[..], b"topic=/x"].concat(),
                [&200u32.to_le_bytes()[..], b"\x20\x00\x00\x00callerid=/slow"].concat(),
            ] {
                let mut s = std::net::TcpStream::connect(("127.0.0.1", tcpros_port as u16))
                    .unwrap_or_else(|e| panic!("{e}"));
                let _ = s.write_all(&hello);
                raw.push(s);
            }
            let deep = format!(
                "<methodCall><methodName>getPid</methodName><params><param><value>{}</value></param></params></methodCall>",
                "<array><data><value>".repeat(40_000)
            );
            let mut xml_refusals = vec![];
            // One byte over the slave API's limit: read whole by the server, so it answers
            // before closing instead of resetting the connection.
            let over = edge_mpc_ros::http::MAX_REQUEST + 1;
            for body in [deep, "x".repeat(over)] {
                let mut s = std::net::TcpStream::connect(slave_addr.as_str()).unwrap_or_else(|e| panic!("{e}"));
                let _ = write!(s, "POST / HTTP/1.1\r\nHost: x\r\nContent-Length: {}\r\n\r\n", body.len());
                let mut w = s.try_clone().unwrap_or_else(|e| panic!("{e}"));
                let writer = std::thread::spawn(move || {
                    let _ = w.write_all(body.as_bytes());
                });
                let _ = s.set_read_timeout(Some(Duration::from_secs(5)));
                let mut answer = vec![0u8; 512];
                let n = std::io::Read::read(&mut s, &mut answer).unwrap_or(0);
                xml_refusals.push(String::from_utf8_lossy(&answer[..n]).lines().next().unwrap_or("").to_owned());
                let _ = writer.join();
            }
            let mut slow = std::net::TcpStream::connect(slave_addr.as_str()).unwrap_or_else(|e| panic!("{e}"));
            let _ = slow.write_all(b"POST / HTTP/1.1\r\nHost: x\r\n");
            (raw, slow, xml_refusals)
        });
        while bad_odom.links().is_empty() {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut sent = 0;
        while start.elapsed() < Duration::from_secs(3) {
            let len = usize::from(garbage(&mut seed, 2)[0]) * 8;
            bad_odom.publish_bytes(&garbage(&mut seed, len));
            sent += 1;
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
        let end = Instant::now();
        let (raw, slow, xml_refusals) = hostile.join().unwrap_or_else(|_| panic!("the hostile peers panicked"));
        let attack = (start, end, sent, xml_refusals, before);
        tokio::time::sleep(Duration::from_millis(300)).await;
        flying.abort();
        drop((raw, slow));
        bad.shutdown().await;
        uav.shutdown().await;
        let arrivals = arrivals.lock().unwrap_or_else(|p| p.into_inner()).clone();
        (arrivals, attack)
    });
    let (from, to, sent, xml_refusals, before) = attack;
    let during: Vec<Instant> = arrivals.iter().copied().filter(|a| *a >= from && *a <= to).collect();
    let largest_gap = during.windows(2).map(|w| w[1] - w[0]).max().unwrap_or(Duration::MAX);
    let s = ctl.status();
    println!(
        "HOSTILE: {sent} garbage odometry messages, 3 raw TCPROS peers, 3 hostile HTTP peers over {:.1} s: \
         {} commands at the UAV, largest gap {:.1} ms; malformed {}, states {}; slave API answered {:?}",
        (to - from).as_secs_f64(),
        during.len(),
        largest_gap.as_secs_f64() * 1e3,
        s.counters.malformed_messages_total,
        s.counters.states_total,
        xml_refusals
    );
    assert!(s.counters.malformed_messages_total > 100, "{s:?}");
    assert!(
        xml_refusals[0].starts_with("HTTP/1.1 200") && xml_refusals[1].starts_with("HTTP/1.1 413"),
        "the deep call is answered (with a fault), the one over 1 MiB refused: {xml_refusals:?}"
    );
    // Commands kept coming through the attack: at least half of the 100 Hz, and never a
    // silence the autopilot would act on (its failsafe is 1 s; half of it here).
    assert!(during.len() > 150, "{} commands in 3 s", during.len());
    assert!(largest_gap < Duration::from_millis(500), "gap {largest_gap:?}");
    assert_eq!(ctl.get("/healthz").0, 200);
    assert_eq!(
        s.counters.hover_commands_total, before.counters.hover_commands_total,
        "the good states were never held up into staleness: {s:?}"
    );
}
