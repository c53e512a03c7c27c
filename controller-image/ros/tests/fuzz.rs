//! Property tests fed garbage: the TCPROS framing, the connection header, every message
//! decoder and the XML-RPC parser get random bytes and mutations of the corpus under
//! `tests/corpus/<target>/` (real encodings and known-bad inputs). None may panic, none
//! may allocate beyond what it was sent (a global allocator with a cap aborts the run
//! otherwise), and whatever decodes encodes back to the same bytes.
//!
//! Bounded: `FUZZ_CASES` cases per target (default 3000, a few seconds in all). The cases
//! come from a fixed seed, so that `make test` is the same run every time
//! (`FUZZ_SEED=N` another, `FUZZ_SEED=random` new ones each run: `make fuzz`). Failing
//! inputs are kept by proptest in `tests/fuzz.proptest-regressions` and rerun first.
//! `UPDATE_CORPUS=1` rewrites the generated seeds of the corpus.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use edge_mpc_ros::msgs::test_msgs::edge_mpc_test_msgs::Everything;
use edge_mpc_ros::msgs::{
    CommandLatency, Header, MultiDofTrajectory, Odometry, PoseStamped, RollPitchYawrateThrust, RosMessage,
    TrajectoryPoint,
};
use edge_mpc_ros::tcpros::{self, MAX_MESSAGE, READ_CHUNK};
use edge_mpc_ros::wire::Time;
use edge_mpc_ros::xmlrpc::{self, Value};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};

/// Every allocation of this test binary counts against a cap: a decoder that believed a
/// length prefix would ask for gigabytes and abort the run.
#[global_allocator]
static ALLOC: cap::Cap<std::alloc::System> = cap::Cap::new(std::alloc::System, 1 << 30);

fn cases() -> u32 {
    std::env::var("FUZZ_CASES")
        .ok()
        .and_then(|c| c.parse().ok())
        .unwrap_or(3000)
}

/// `FUZZ_SEED`: a number, or `random`; 1 when unset.
fn rng_seed() -> proptest::test_runner::RngSeed {
    use proptest::test_runner::RngSeed;
    match std::env::var("FUZZ_SEED").ok().as_deref() {
        Some("random") => RngSeed::Random,
        Some(n) => RngSeed::Fixed(
            n.parse()
                .unwrap_or_else(|_| panic!("FUZZ_SEED={n}: a number or random")),
        ),
        None => RngSeed::Fixed(1),
    }
}

fn runner() -> TestRunner {
    TestRunner::new(Config {
        cases: cases(),
        rng_seed: rng_seed(),
        failure_persistence: Some(Box::new(proptest::test_runner::FileFailurePersistence::Direct(
            concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fuzz.proptest-regressions"),
        ))),
        ..Config::default()
    })
}

fn corpus_dir(target: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/corpus").join(target)
}

/// The corpus of a target: every file under `tests/corpus/<target>/`.
fn corpus(target: &str) -> Vec<Vec<u8>> {
    let dir = corpus_dir(target);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    files.sort();
    let seeds: Vec<Vec<u8>> = files.iter().filter_map(|f| std::fs::read(f).ok()).collect();
    assert!(!seeds.is_empty(), "no corpus in {}", dir.display());
    seeds
}

/// Writes a generated seed when `UPDATE_CORPUS` is set; else checks it is in the corpus.
fn seed(target: &str, name: &str, bytes: &[u8]) {
    let path = corpus_dir(target).join(name);
    if std::env::var_os("UPDATE_CORPUS").is_some() {
        std::fs::create_dir_all(corpus_dir(target)).unwrap_or_else(|e| panic!("{e}"));
        std::fs::write(&path, bytes).unwrap_or_else(|e| panic!("{e}"));
    } else {
        let have =
            std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e} (UPDATE_CORPUS=1 writes it)", path.display()));
        assert_eq!(have, bytes, "{} is stale: UPDATE_CORPUS=1 rewrites it", path.display());
    }
}

/// Random bytes, or a corpus entry with bytes flipped, inserted, cut, or a length-like
/// word (0, 1, 2^31, 2^32-1, a little more than what is left) written over it.
fn input(seeds: Vec<Vec<u8>>) -> impl Strategy<Value = Vec<u8>> {
    let mutated = (
        proptest::sample::select(seeds),
        proptest::collection::vec((any::<usize>(), any::<u8>(), 0u8..5), 0..6),
        proptest::option::of(any::<usize>()),
    )
        .prop_map(|(mut bytes, edits, cut)| {
            for (at, byte, op) in edits {
                let at = if bytes.is_empty() { 0 } else { at % bytes.len() };
                match op {
                    0 if !bytes.is_empty() => bytes[at] ^= byte | 1,
                    1 => bytes.insert(at, byte),
                    2 if !bytes.is_empty() => {
                        bytes.remove(at);
                    }
                    3 if bytes.len() >= at + 4 => {
                        let word = [0u32, 1, 1 << 31, u32::MAX, (bytes.len() - at) as u32 + u32::from(byte)]
                            [usize::from(byte) % 5];
                        bytes[at..at + 4].copy_from_slice(&word.to_le_bytes());
                    }
                    _ => bytes.push(byte),
                }
            }
            if let Some(c) = cut
                && !bytes.is_empty()
            {
                bytes.truncate(c % (bytes.len() + 1));
            }
            bytes
        });
    prop_oneof![1 => proptest::collection::vec(any::<u8>(), 0..2048), 3 => mutated]
}

fn header(seq: u32) -> Header {
    Header {
        seq,
        stamp: Time {
            sec: 1_797_000_000,
            nsec: 5,
        },
        frame_id: "world".into(),
    }
}

fn odometry() -> Odometry {
    Odometry {
        header: header(7),
        child_frame_id: "hummingbird/base_link".into(),
        position: [1.0, -2.0, 1.5],
        orientation: [0.0, 0.0, 0.3826834, 0.9238795],
        linear: [0.5, 0.0, -0.1],
        angular: [0.0, 0.01, 0.2],
        ..Odometry::default()
    }
}

fn trajectory() -> MultiDofTrajectory {
    MultiDofTrajectory {
        header: header(2),
        joint_names: vec!["base_link".into()],
        points: (0..3)
            .map(|i| TrajectoryPoint {
                transforms: vec![([f64::from(i), 0.0, 1.0], [0.0, 0.0, 0.0, 1.0])],
                velocities: vec![([1.0, 0.0, 0.0], [0.0; 3])],
                accelerations: vec![],
                time_from_start_ns: i64::from(i) * 100_000_000,
            })
            .collect(),
    }
}

/// Decodes `bytes` as the generated type `W` and as its view `V`: never a panic; what
/// decodes as `W` encodes to the same bytes; `V` decodes exactly what `W` decodes, and
/// its encoding is stable (a view may normalise, as a duration's nanoseconds).
fn decodes_canonically<W: RosMessage, V: RosMessage>(bytes: &[u8]) -> Result<(), TestCaseError> {
    let wire = W::from_bytes(bytes);
    let view = V::from_bytes(bytes);
    prop_assert_eq!(wire.is_ok(), view.is_ok(), "{} and its view disagree", W::TYPE);
    if let (Ok(w), Ok(v)) = (wire, view) {
        prop_assert_eq!(w.to_bytes(), bytes, "{} re-encodes differently", W::TYPE);
        let once = v.to_bytes();
        let twice = V::from_bytes(&once).map(|v| v.to_bytes());
        prop_assert_eq!(twice.as_ref(), Ok(&once), "the view of {} is not stable", W::TYPE);
        let _ = (w.is_finite(), v.is_finite());
    }
    Ok(())
}

fn fuzz_message<W: RosMessage, V: RosMessage>(target: &str, sample: &V) {
    seed(target, "sample.bin", &sample.to_bytes());
    let seeds = corpus(target);
    for s in &seeds {
        decodes_canonically::<W, V>(s).unwrap_or_else(|e| panic!("corpus of {target}: {e}"));
    }
    runner()
        .run(&input(seeds), |bytes| decodes_canonically::<W, V>(&bytes))
        .unwrap_or_else(|e| panic!("{target}: {e}"));
    println!("FUZZ: {target}: {} cases", cases());
}

#[test]
fn message_decoders_survive_garbage() {
    use edge_mpc_ros::msgs::generated::{edge_mpc_msgs, geometry_msgs, mav_msgs, nav_msgs, trajectory_msgs};
    fuzz_message::<nav_msgs::Odometry, _>("odometry", &odometry());
    fuzz_message::<geometry_msgs::PoseStamped, _>(
        "pose_stamped",
        &PoseStamped {
            header: header(1),
            position: [0.0, 1.0, 2.0],
            orientation: [0.0, 0.0, 0.0, 1.0],
        },
    );
    // Found by this test: a duration whose nanoseconds are not in [0, 1e9) (rospy sends
    // what it is given) reads fine, and the view normalises it.
    let mut odd = trajectory_msgs::MultiDOFJointTrajectory::from_bytes(&trajectory().to_bytes())
        .unwrap_or_else(|e| panic!("{e}"));
    odd.points[0].time_from_start = edge_mpc_ros::wire::RosDuration {
        sec: 0,
        nsec: 1_500_000_000,
    };
    odd.points[1].time_from_start = edge_mpc_ros::wire::RosDuration { sec: 1, nsec: -7 };
    seed("trajectory", "duration_not_normalised.bin", &odd.to_bytes());
    fuzz_message::<trajectory_msgs::MultiDOFJointTrajectory, _>("trajectory", &trajectory());
    fuzz_message::<mav_msgs::RollPitchYawrateThrust, _>(
        "command",
        &RollPitchYawrateThrust {
            header: header(9),
            roll: 0.01,
            pitch: -0.02,
            yaw_rate: 0.0,
            thrust: [0.0, 0.0, 6.8],
        },
    );
    fuzz_message::<edge_mpc_msgs::CommandLatency, _>(
        "latency",
        &CommandLatency {
            header: header(3),
            command_seq: 9,
            command_stamp: Time { sec: 1, nsec: 2 },
            received: Time { sec: 1, nsec: 900 },
        },
    );
}

#[test]
fn the_generated_test_message_survives_garbage() {
    // Its bools read any non-zero byte as true, so it re-encodes to itself, not to the input.
    let seeds = vec![Everything::default().to_bytes()];
    runner()
        .run(&input(seeds), |bytes| {
            if let Ok(m) = Everything::from_bytes(&bytes) {
                let again = Everything::from_bytes(&m.to_bytes());
                prop_assert!(again.is_ok_and(|a| a.to_bytes() == m.to_bytes()));
            }
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{e}"));
}

/// Reads frames from `stream` until it fails: each at most `MAX_MESSAGE`, and the buffer
/// never much larger than what arrived.
fn read_frames(rt: &tokio::runtime::Runtime, stream: &[u8]) -> Result<usize, TestCaseError> {
    rt.block_on(async {
        let mut r = stream;
        let mut buf = Vec::new();
        let mut frames = 0;
        while tcpros::read_frame(&mut r, &mut buf, MAX_MESSAGE).await.is_ok() {
            frames += 1;
            prop_assert!(buf.len() <= stream.len());
        }
        prop_assert!(
            buf.capacity() <= stream.len() + 2 * READ_CHUNK,
            "{} bytes held",
            buf.capacity()
        );
        Ok(frames)
    })
}

#[test]
fn tcpros_framing_and_connection_headers_survive_garbage() {
    let rt = tokio::runtime::Builder::new_current_thread()
        .build()
        .unwrap_or_else(|e| panic!("{e}"));
    let odom = tcpros::frame(&odometry().to_bytes());
    seed("tcpros", "two_frames.bin", &[odom.clone(), odom].concat());
    seed(
        "tcpros",
        "length_2gb.bin",
        &[&(1u32 << 31).to_le_bytes()[..], b"abc"].concat(),
    );
    seed(
        "tcpros",
        "length_16mb_short.bin",
        &[&(16u32 << 20).to_le_bytes()[..], &[0; 64]].concat(),
    );
    let rospy_header = tcpros::encode_header(&[
        ("callerid", "/rostopic_1234"),
        ("topic", "/hummingbird/odometry_sensor1/odometry"),
        ("md5sum", Odometry::MD5),
        ("type", Odometry::TYPE),
        ("message_definition", Odometry::DEFINITION),
        ("tcp_nodelay", "1"),
    ]);
    seed("header", "subscriber.bin", &rospy_header[4..]);
    seed(
        "header",
        "claims_1mb.bin",
        &[&(1u32 << 20).to_le_bytes()[..], b"topic=/a"].concat(),
    );
    let frames = corpus("tcpros");
    for s in &frames {
        read_frames(&rt, s).unwrap_or_else(|e| panic!("{e}"));
    }
    runner()
        .run(&input(frames), |bytes| read_frames(&rt, &bytes).map(|_| ()))
        .unwrap_or_else(|e| panic!("tcpros: {e}"));
    runner()
        .run(&input(corpus("header")), |bytes| {
            if let Ok(fields) = tcpros::decode_header(&bytes) {
                let pairs: Vec<(&str, &str)> = fields.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect();
                let again = tcpros::decode_header(&tcpros::encode_header(&pairs)[4..]);
                prop_assert_eq!(again.ok(), Some(fields));
            }
            Ok(())
        })
        .unwrap_or_else(|e| panic!("header: {e}"));
    // Fields as written come back, the last of a repeated key winning, as in roscpp.
    runner()
        .run(
            &proptest::collection::vec(("[a-z_]{1,12}", "\\PC{0,40}"), 0..8),
            |fields| {
                let pairs: Vec<(&str, &str)> = fields.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect();
                let want: HashMap<String, String> = fields.iter().cloned().collect();
                prop_assert_eq!(
                    tcpros::decode_header(&tcpros::encode_header(&pairs)[4..]).ok(),
                    Some(want)
                );
                Ok(())
            },
        )
        .unwrap_or_else(|e| panic!("header round trip: {e}"));
    println!("FUZZ: tcpros framing and headers: {} cases each", cases());
}

fn value() -> impl Strategy<Value = Value> {
    let leaf = prop_oneof![
        any::<i32>().prop_map(Value::Int),
        any::<bool>().prop_map(Value::Bool),
        "\\PC{0,24}".prop_map(Value::Str),
        any::<f64>()
            .prop_filter("finite", |d| d.is_finite())
            .prop_map(Value::Double),
    ];
    leaf.prop_recursive(4, 32, 6, |inner| {
        prop_oneof![
            proptest::collection::vec(inner.clone(), 0..6).prop_map(Value::Array),
            proptest::collection::vec(("[a-zA-Z_]{1,10}", inner), 0..4).prop_map(Value::Struct),
        ]
    })
}

#[test]
fn the_xmlrpc_parser_survives_garbage_and_round_trips_values() {
    let state = Value::Array(vec![
        Value::Int(1),
        "current system state".into(),
        Value::Array(vec![Value::Array(vec![Value::Array(vec![
            "/hummingbird/odometry_sensor1/odometry".into(),
            Value::Array(vec!["/uav".into()]),
        ])])]),
    ]);
    seed("xmlrpc", "system_state.xml", xmlrpc::method_response(&state).as_bytes());
    seed(
        "xmlrpc",
        "publisher_update.xml",
        xmlrpc::method_call(
            "publisherUpdate",
            &[
                "/master".into(),
                "/a".into(),
                Value::Array(vec!["http://10.0.0.2:4000/".into()]),
            ],
        )
        .as_bytes(),
    );
    seed(
        "xmlrpc",
        "fault.xml",
        xmlrpc::fault_response("no such topic").as_bytes(),
    );
    seed(
        "xmlrpc",
        "nested_deep.xml",
        format!(
            "<methodResponse><params><param><value>{}</value></param></params></methodResponse>",
            "<array><data><value>".repeat(5000)
        )
        .as_bytes(),
    );
    let docs = corpus("xmlrpc");
    runner()
        .run(&input(docs), |bytes| {
            let text = String::from_utf8_lossy(&bytes);
            let _ = xmlrpc::parse_call(&text);
            let _ = xmlrpc::parse_response(&text);
            Ok(())
        })
        .unwrap_or_else(|e| panic!("xmlrpc: {e}"));
    runner()
        .run(
            &("[a-zA-Z]{1,16}", proptest::collection::vec(value(), 0..4)),
            |(name, params)| {
                let (n, p) = xmlrpc::parse_call(&xmlrpc::method_call(&name, &params))
                    .map_err(|e| TestCaseError::fail(e.to_string()))?;
                prop_assert_eq!((n, p), (name, params.clone()));
                if let Some(v) = params.first() {
                    let back = xmlrpc::parse_response(&xmlrpc::method_response(v));
                    prop_assert_eq!(back.ok(), Some(v.clone()));
                }
                Ok(())
            },
        )
        .unwrap_or_else(|e| panic!("xmlrpc round trip: {e}"));
    println!("FUZZ: xmlrpc: {} cases each", cases());
}
