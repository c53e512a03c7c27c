//! Helpers of the tests that run real processes: a rosmaster on a free port, the
//! controller binary, and polling.
//!
//! A test whose prerequisite (rosmaster) is missing prints `SKIPPED` and passes, except
//! when the environment variable `CI` is set: then it fails.

#![allow(dead_code)]

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use edge_mpc_controller::status::StatusReport;
use edge_mpc_ros::xmlrpc::{self, Value};

pub const PY: &str = "/usr/bin/python3";

pub fn rosmaster() -> Option<PathBuf> {
    let found = ["/usr/bin/rosmaster", "/usr/local/bin/rosmaster"]
        .iter()
        .map(PathBuf::from)
        .find(|p| p.exists());
    if found.is_none() {
        let why = "rosmaster is not installed (apt-get install python3-rosmaster python3-rostopic ...)";
        assert!(
            std::env::var_os("CI").is_none(),
            "{why}: CI is set, so this is a failure"
        );
        let _ = std::io::Write::write_fmt(&mut std::io::stderr(), format_args!("SKIPPED: {why}; test not run\n"));
    }
    found
}

pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or_else(|e| panic!("no free port: {e}"))
}

/// Polls `f` until it returns `Some`, failing the test after `limit`.
pub fn wait_for<T>(what: &str, limit: Duration, mut f: impl FnMut() -> Option<T>) -> T {
    let start = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(start.elapsed() < limit, "gave up waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A child process killed when dropped.
pub struct Proc(pub Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

pub struct Master {
    pub port: u16,
    _proc: Proc,
}

impl Master {
    pub fn start(bin: &Path, port: u16) -> Master {
        let child = Command::new(PY)
            .arg(bin)
            .args(["--core", "-p", &port.to_string()])
            .env("ROS_IP", "127.0.0.1")
            .env("ROS_HOME", std::env::temp_dir().join("edge-mpc-ros-home"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start rosmaster: {e}"));
        let m = Master {
            port,
            _proc: Proc(child),
        };
        wait_for("rosmaster to answer", Duration::from_secs(30), || {
            m.call("getPid", vec!["/test".into()]).ok()
        });
        m
    }

    pub fn uri(&self) -> String {
        format!("http://127.0.0.1:{}/", self.port)
    }

    pub fn call(&self, method: &str, params: Vec<Value>) -> Result<Value, String> {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| e.to_string())?;
        rt.block_on(xmlrpc::ros_call(&self.uri(), method, &params, Duration::from_secs(2)))
            .map_err(|e| e.to_string())
    }

    /// Every node name in the master's publisher and subscriber lists.
    pub fn registered_nodes(&self) -> Vec<String> {
        let state = self
            .call("getSystemState", vec!["/test".into()])
            .unwrap_or(Value::Array(vec![]));
        let mut nodes = vec![];
        for kind in state.as_array().unwrap_or_default().iter().take(2) {
            for topic in kind.as_array().unwrap_or_default() {
                let names = topic
                    .as_array()
                    .and_then(|t| t.get(1))
                    .and_then(Value::as_array)
                    .unwrap_or_default();
                nodes.extend(names.iter().filter_map(|n| n.as_str().map(str::to_owned)));
            }
        }
        nodes
    }
}

/// Polls the status until `ok`, failing with the last status and what was expected.
pub fn wait_for_status(what: &str, ctl: &Controller, ok: impl Fn(&StatusReport) -> bool) -> StatusReport {
    let start = Instant::now();
    loop {
        let s = ctl.status();
        if ok(&s) {
            return s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "gave up waiting for {what}; last status: {s:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

pub struct Controller {
    pub proc: Proc,
    pub http: u16,
}

impl Controller {
    pub fn start(master: &Master, config: &str) -> Controller {
        let c = Controller::spawn(master, config, &[], &[]);
        c.wait_ready();
        c
    }

    /// Starts the controller binary with extra arguments and environment, without waiting.
    pub fn spawn(master: &Master, config: &str, args: &[&str], env: &[(&str, &str)]) -> Controller {
        let dir = std::env::temp_dir().join(format!("edge-mpc-ctl-test-{}-{}", std::process::id(), free_port()));
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
        let file = dir.join("config.yaml");
        std::fs::write(&file, config).unwrap_or_else(|e| panic!("{e}"));
        let http = free_port();
        // Through a shell that turns core dumps off: the fault tests abort the process.
        let child = Command::new("/bin/sh")
            .args(["-c", "ulimit -c 0; exec \"$0\" \"$@\""])
            .arg(env!("CARGO_BIN_EXE_edge-mpc-controller"))
            .arg("--config")
            .arg(&file)
            .args(["--listen", &format!("127.0.0.1:{http}")])
            .env("ROS_MASTER_URI", master.uri())
            .env("ROS_IP", "127.0.0.1")
            .env("EDGE_MPC_REVISION", "rev-under-test")
            .env("RUST_LOG", "warn")
            .args(args)
            .envs(env.iter().copied())
            .stdin(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start the controller: {e}"));
        Controller {
            proc: Proc(child),
            http,
        }
    }

    /// Waits for `/readyz`.
    pub fn wait_ready(&self) {
        wait_for("the controller to be ready", Duration::from_secs(30), || {
            (self.get("/readyz").0 == 200).then_some(())
        });
    }

    /// `http://127.0.0.1:PORT`, what the operator passes as `from`.
    pub fn url(&self) -> String {
        format!("http://127.0.0.1:{}", self.http)
    }

    /// POSTs a JSON body: the status code (0: no answer, the connection dropped) and the body.
    pub fn post(&self, path: &str, body: &serde_json::Value) -> (u16, String) {
        let Ok(mut s) = TcpStream::connect(("127.0.0.1", self.http)) else {
            return (0, String::new());
        };
        let _ = s.set_read_timeout(Some(Duration::from_secs(10)));
        let body = body.to_string();
        let _ = write!(
            s,
            "POST {path} HTTP/1.0\r\nHost: localhost\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
            body.len()
        );
        read_answer(&mut s)
    }

    /// DELETEs `path`: the status code and the body.
    pub fn delete(&self, path: &str) -> (u16, String) {
        let Ok(mut s) = TcpStream::connect(("127.0.0.1", self.http)) else {
            return (0, String::new());
        };
        let _ = write!(s, "DELETE {path} HTTP/1.0\r\nHost: localhost\r\n\r\n");
        read_answer(&mut s)
    }

    pub fn get(&self, path: &str) -> (u16, String) {
        let Ok(mut s) = TcpStream::connect(("127.0.0.1", self.http)) else {
            return (0, String::new());
        };
        let _ = write!(s, "GET {path} HTTP/1.0\r\nHost: localhost\r\n\r\n");
        read_answer(&mut s)
    }

    pub fn status(&self) -> StatusReport {
        let (code, body) = self.get("/status");
        assert_eq!(code, 200, "/status: {body}");
        serde_json::from_str(&body).unwrap_or_else(|e| panic!("/status is not the documented schema: {e}: {body}"))
    }

    pub fn metric(&self, name: &str) -> Option<f64> {
        let (_, body) = self.get("/metrics");
        body.lines().find_map(|l| {
            l.strip_prefix(name)
                .and_then(|rest| rest.strip_prefix(' '))
                .and_then(|v| v.trim().parse().ok())
        })
    }
}

pub fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap_or_else(|e| panic!("{e}"))
}

/// An HTTP/1.0 answer read to its end: its status code (0 when there is none) and body.
fn read_answer(s: &mut TcpStream) -> (u16, String) {
    let mut text = String::new();
    let _ = s.read_to_string(&mut text);
    let code = text.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    let body = text
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_owned())
        .unwrap_or_default();
    (code, body)
}
