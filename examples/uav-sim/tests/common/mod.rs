//! What the simulator's real-process tests share: rosmaster, child processes, ports.

#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use edge_mpc_ros::xmlrpc;

/// Fails under `CI`, else says SKIPPED on the terminal (the harness captures the output
/// of passing tests).
pub fn skip(why: &str) {
    assert!(
        std::env::var_os("CI").is_none(),
        "{why}: CI is set, so this is a failure"
    );
    let _ = std::io::Write::write_fmt(&mut std::io::stderr(), format_args!("SKIPPED: {why}; test not run\n"));
}

pub fn rosmaster() -> Option<PathBuf> {
    let found = ["/usr/bin/rosmaster", "/usr/local/bin/rosmaster"]
        .iter()
        .map(PathBuf::from)
        .find(|p| p.exists());
    if found.is_none() {
        skip("rosmaster is not installed (apt-get install python3-rosmaster)");
    }
    found
}

/// A child process killed when dropped.
pub struct Proc(pub Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or_else(|e| panic!("no free port: {e}"))
}

pub async fn start_master(bin: &PathBuf) -> (Proc, String) {
    let port = free_port();
    let child = Command::new("/usr/bin/python3")
        .arg(bin)
        .args(["--core", "-p", &port.to_string()])
        .env("ROS_IP", "127.0.0.1")
        .env("ROS_HOME", std::env::temp_dir().join("edge-mpc-ros-home"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start rosmaster: {e}"));
    let uri = format!("http://127.0.0.1:{port}/");
    let start = Instant::now();
    while xmlrpc::ros_call(&uri, "getPid", &["/test".into()], Duration::from_secs(1))
        .await
        .is_err()
    {
        assert!(start.elapsed() < Duration::from_secs(30), "rosmaster did not answer");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    (Proc(child), uri)
}
