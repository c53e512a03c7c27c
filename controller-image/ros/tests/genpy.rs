//! The generated codecs against ROS' own generator: Debian's genpy builds Python bindings
//! of `tests/msg/edge_mpc_test_msgs` (every built-in type, fixed and variable arrays,
//! nested messages, constants), rospy's serialiser writes one message, and the Rust
//! codec must write the same bytes, read them back, and carry the same MD5 sum and
//! `message_definition`. Without genpy the test says SKIPPED (and fails under `CI`).

use std::path::Path;
use std::process::Command;

use edge_mpc_ros::msgs::RosMessage;
use edge_mpc_ros::msgs::test_msgs::edge_mpc_test_msgs::{Everything, Nested};
use edge_mpc_ros::msgs::test_msgs::geometry_msgs::Vector3;
use edge_mpc_ros::msgs::test_msgs::std_msgs::Header;
use edge_mpc_ros::wire::{RosDuration, Time};

const PY: &str = "/usr/bin/python3";
const GENMSG: &str = "/usr/lib/genpy/genmsg_py.py";

fn missing(why: &str) {
    assert!(std::env::var_os("CI").is_none(), "{why} (CI is set: the test must run)");
    let _ = std::io::Write::write_fmt(&mut std::io::stderr(), format_args!("SKIPPED: {why}; test not run\n"));
}

const SCRIPT: &str = r#"
import io, json, sys
import genpy
from edge_mpc_test_msgs.msg import Everything, Nested
from geometry_msgs.msg import Vector3
m = Everything()
m.header.seq = 3
m.header.stamp = genpy.Time(5, 6)
m.header.frame_id = 'world'
m.b = True; m.i8 = -8; m.u8 = 8; m.i16 = -16; m.u16 = 16; m.i32 = -32; m.u32 = 32
m.i64 = -64; m.u64 = 64; m.f32 = 3.5; m.f64 = -0.25; m.s = 'ü'
m.t = genpy.Time(1, 2); m.d = genpy.Duration(-1, 5); m.c = 200; m.y = -3
m.blob = bytes([1, 2, 3]); m.fixed_blob = bytes([9, 9, 9, 9])
m.covariance = [float(i) for i in range(36)]
m.names = ['a', '']; m.pair = ['x', 'y']
m.vectors = [Vector3(1.0, 2.0, 3.0)]
m.nested = [Nested(values=[1.0, float('inf')], spans=[genpy.Duration(1, 0), genpy.Duration(0, 7)])]
m.type = 7
buf = io.BytesIO()
m.serialize(buf)
json.dump({"hex": buf.getvalue().hex(), "md5": m._md5sum, "text": m._full_text,
           "mode_fly": Everything.MODE_FLY, "name": Everything.NAME}, sys.stdout)
"#;

fn rust_message() -> Everything {
    let mut covariance = [0.0; 36];
    for (i, c) in covariance.iter_mut().enumerate() {
        *c = i as f64;
    }
    Everything {
        header: Header {
            seq: 3,
            stamp: Time { sec: 5, nsec: 6 },
            frame_id: "world".into(),
        },
        b: true,
        i8: -8,
        u8: 8,
        i16: -16,
        u16: 16,
        i32: -32,
        u32: 32,
        i64: -64,
        u64: 64,
        f32: 3.5,
        f64: -0.25,
        s: "ü".into(),
        t: Time { sec: 1, nsec: 2 },
        d: RosDuration { sec: -1, nsec: 5 },
        c: 200,
        y: -3,
        blob: vec![1, 2, 3],
        fixed_blob: [9; 4],
        covariance,
        names: vec!["a".into(), String::new()],
        pair: ["x".into(), "y".into()],
        vectors: vec![Vector3 { x: 1.0, y: 2.0, z: 3.0 }],
        nested: vec![Nested {
            values: vec![1.0, f32::INFINITY],
            spans: [RosDuration { sec: 1, nsec: 0 }, RosDuration { sec: 0, nsec: 7 }],
        }],
        r#type: 7,
        ..Everything::default()
    }
}

#[test]
fn generated_codecs_write_what_genpy_writes_with_the_same_sum_and_definition() {
    if !Path::new(GENMSG).exists() || !Path::new(PY).exists() {
        return missing("genpy is not installed (python3-genpy, python3-geometry-msgs)");
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = std::env::temp_dir().join(format!("edge-mpc-genpy-test-{}", std::process::id()));
    let pkg = "edge_mpc_test_msgs";
    let dir = out.join(pkg).join("msg");
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
    std::fs::write(out.join(pkg).join("__init__.py"), "").unwrap_or_else(|e| panic!("{e}"));
    let src = root.join("tests/msg").join(pkg);
    let gen_status = Command::new(PY)
        .arg(GENMSG)
        .args(["-p", pkg])
        .arg(format!("-I{pkg}:{}", src.display()))
        .args([
            "-Istd_msgs:/usr/share/std_msgs/msg",
            "-Igeometry_msgs:/usr/share/geometry_msgs/msg",
            "-o",
        ])
        .arg(&dir)
        .arg(src.join("Everything.msg"))
        .arg(src.join("Nested.msg"))
        .status();
    assert!(gen_status.is_ok_and(|s| s.success()), "genpy failed");
    let init = Command::new(PY)
        .arg(GENMSG)
        .args(["--initpy", "-p", pkg, "-o"])
        .arg(&dir)
        .status();
    assert!(init.is_ok_and(|s| s.success()), "genpy --initpy failed");
    let run = Command::new(PY)
        .args(["-c", SCRIPT])
        .env("PYTHONPATH", &out)
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    let _ = std::fs::remove_dir_all(&out);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let py: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap_or_else(|e| panic!("{e}"));
    let py_bytes: Vec<u8> = (0..py["hex"].as_str().unwrap_or_default().len() / 2)
        .map(|i| u8::from_str_radix(&py["hex"].as_str().unwrap_or_default()[2 * i..2 * i + 2], 16).unwrap_or(0))
        .collect();

    let m = rust_message();
    let bytes = m.to_bytes();
    println!(
        "GENPY: {} bytes, md5 {} (genpy {}), definition {} characters",
        bytes.len(),
        Everything::MD5,
        py["md5"],
        Everything::DEFINITION.len()
    );
    assert_eq!(bytes, py_bytes, "the Rust codec writes what genpy writes");
    assert_eq!(Everything::from_bytes(&py_bytes).as_ref(), Ok(&m));
    assert_eq!(py["md5"].as_str(), Some(Everything::MD5));
    assert_eq!(py["text"].as_str(), Some(Everything::DEFINITION));
    assert_eq!(py["mode_fly"].as_u64(), Some(u64::from(Everything::MODE_FLY)));
    assert_eq!(py["name"].as_str(), Some(Everything::NAME));
}
