//! The fleet benchmark (`make scale`, not part of `make test`): for each fleet size K of
//! `EDGE_MPC_SCALE_KS` (1,10,20,40,60) on the suite's cluster, K MpcControllers (each its
//! own ROS master and MPC pod, distinct ports) are applied in a fresh namespace with its
//! own operator; the time until every one is Ready is taken; one simulator process flies
//! the K UAVs (`edge-mpc-uav-sim fleet`) for `EDGE_MPC_SCALE_SECONDS` (30); then the
//! namespace goes.
//!
//! Measured over the flight after take-off: every UAV's execution p99, deadline-miss
//! ratio, d1 and d3 p99, tracking RMS and largest axis error (the fleet's summary); CPU
//! and resident memory of every MPC and ROS master pod (their cgroups), of the operator
//! and of the simulator (their /proc entries); the operator's requests to the API server
//! per second (its `edge_mpc_operator_api_requests_total`); the node's CPU and load.
//! `SCALE:` lines, the table in Markdown and `scale.png` (misses, p99 and CPU against K)
//! in `EDGE_MPC_SCALE_OUT` (default `target/scale`), and the first K that misses the goal
//! (every UAV within 0.4 m per axis, deadline misses under 1%) with what bounds it.
//! `EDGE_MPC_SCALE_MASTERS=per-controller,shared` flies each K a second time with one ROS
//! master for the whole fleet (`rosMaster.shared: true`: one pod the operator runs, owned
//! by all K). `make scale` runs the operator and the simulator as release builds
//! (`EDGE_MPC_E2E_RELEASE=1`), then `scale_operator_at_rest`: `EDGE_MPC_SCALE_IDLE` (300)
//! MpcControllers that cannot fly, and what the operator costs with them.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use edge_mpc_e2e::*;
use edge_mpc_operator::crd::MpcController;
use k8s_openapi::api::core::v1::{Node, Pod};
use kube::ResourceExt;
use kube::api::{Api, ListParams};
use uav_sim::fleet::FleetSummary;
use uav_sim::scale::{ScalePoint, draw_scale, knee, scale_markdown};

/// The largest fleet whose MPC pods keep the example's 100m CPU request: ten of them fit the
/// 2-core node beside a control plane, forty do not.
const REQUESTS_FIT: usize = 10;

fn fleet_sizes() -> Vec<usize> {
    std::env::var("EDGE_MPC_SCALE_KS")
        .unwrap_or_else(|_| "1,10,20,40,60".into())
        .split(',')
        .filter_map(|k| k.trim().parse().ok())
        .filter(|&k| k > 0)
        .collect()
}

fn out_dir() -> PathBuf {
    std::env::var_os("EDGE_MPC_SCALE_OUT")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join("target/scale"))
}

/// The directory of a pod's cgroup in one hierarchy: `pod<UID>` (cgroupfs driver) or
/// `...-pod<UID with _>.slice` (systemd driver), up to five levels below `root`.
fn find_pod_dir(root: &Path, uid: &str, depth: usize) -> Option<PathBuf> {
    let systemd = uid.replace('-', "_");
    for entry in std::fs::read_dir(root).ok()?.flatten() {
        let path = entry.path();
        if !path.is_dir() {
            continue;
        }
        let name = entry.file_name().to_string_lossy().into_owned();
        if name == format!("pod{uid}") || name.ends_with(&format!("pod{systemd}.slice")) {
            return Some(path);
        }
        if depth > 0
            && let Some(found) = find_pod_dir(&path, uid, depth - 1)
        {
            return Some(found);
        }
    }
    None
}

fn stat_value(text: &str, key: &str) -> Option<f64> {
    text.lines()
        .find_map(|l| l.strip_prefix(key)?.strip_prefix(' ')?.trim().parse().ok())
}

/// A pod's CPU time (s) and resident memory (bytes, anonymous) from its cgroup, v1 or v2.
fn pod_usage(uid: &str) -> Option<(f64, f64)> {
    let v2 = Path::new("/sys/fs/cgroup/cgroup.controllers").exists();
    if v2 {
        let dir = find_pod_dir(Path::new("/sys/fs/cgroup"), uid, 5)?;
        let cpu = stat_value(&std::fs::read_to_string(dir.join("cpu.stat")).ok()?, "usage_usec")? / 1e6;
        let mem = stat_value(&std::fs::read_to_string(dir.join("memory.stat")).ok()?, "anon")?;
        return Some((cpu, mem));
    }
    let cpu_root = ["/sys/fs/cgroup/cpuacct", "/sys/fs/cgroup/cpu,cpuacct"]
        .iter()
        .map(Path::new)
        .find(|p| p.exists())?;
    let dir = find_pod_dir(cpu_root, uid, 5)?;
    let cpu = std::fs::read_to_string(dir.join("cpuacct.usage"))
        .ok()?
        .trim()
        .parse::<f64>()
        .ok()?
        / 1e9;
    let mem_dir = find_pod_dir(Path::new("/sys/fs/cgroup/memory"), uid, 5)?;
    let stat = std::fs::read_to_string(mem_dir.join("memory.stat")).ok()?;
    let mem = stat_value(&stat, "total_rss").or_else(|| stat_value(&stat, "rss"))?;
    Some((cpu, mem))
}

/// A process's CPU time (s, user + system) and resident memory (bytes).
fn process_usage(pid: u32) -> Option<(f64, f64)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let cpu = edge_mpc_controller::telemetry::parse_proc_stat(&stat)?;
    let cpu = cpu.user_seconds + cpu.system_seconds;
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let rss_kb: f64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .split_whitespace()
        .next()?
        .parse()
        .ok()?;
    Some((cpu, rss_kb * 1024.0))
}

/// (busy, all) jiffies of the machine, from /proc/stat.
fn host_jiffies() -> (f64, f64) {
    let text = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    let v: Vec<f64> = text
        .lines()
        .next()
        .unwrap_or("")
        .split_whitespace()
        .skip(1)
        .filter_map(|x| x.parse().ok())
        .collect();
    let all: f64 = v.iter().take(8).sum();
    let idle = v.get(3).unwrap_or(&0.0) + v.get(4).unwrap_or(&0.0);
    (all - idle, all)
}

fn load1() -> f64 {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|t| t.split_whitespace().next()?.parse().ok())
        .unwrap_or(f64::NAN)
}

/// The operator's API requests so far, by verb, from its metrics text.
fn api_requests(metrics: &str) -> BTreeMap<String, f64> {
    let mut by_verb = BTreeMap::new();
    for line in metrics.lines() {
        let Some(rest) = line.strip_prefix("edge_mpc_operator_api_requests_total{") else {
            continue;
        };
        let verb = rest
            .split("verb=\"")
            .nth(1)
            .and_then(|v| v.split('"').next())
            .unwrap_or("?")
            .to_owned();
        let value: f64 = rest.rsplit(' ').next().and_then(|v| v.parse().ok()).unwrap_or(0.0);
        *by_verb.entry(verb).or_insert(0.0) += value;
    }
    by_verb
}

/// Everything measured at one instant of the flight.
struct Snapshot {
    at: Instant,
    pods: BTreeMap<String, (String, f64, f64)>,
    operator: (f64, f64),
    simulator: (f64, f64),
    api: BTreeMap<String, f64>,
    host: (f64, f64),
}

async fn snapshot(pods: &[Pod], operator: &OperatorProcess, simulator: u32) -> anyhow::Result<Snapshot> {
    let mut usage = BTreeMap::new();
    for p in pods {
        let uid = p.metadata.uid.clone().unwrap_or_default();
        let component = p
            .labels()
            .get("app.kubernetes.io/component")
            .cloned()
            .unwrap_or_default();
        let (cpu, mem) =
            pod_usage(&uid).with_context(|| format!("no cgroup found for pod {} ({uid})", p.name_any()))?;
        usage.insert(p.name_any(), (component, cpu, mem));
    }
    Ok(Snapshot {
        at: Instant::now(),
        pods: usage,
        operator: process_usage(operator.pid()).context("the operator's /proc entry")?,
        // (0 once it has exited: its last numbers are not there to read)
        simulator: process_usage(simulator).unwrap_or((0.0, 0.0)),
        api: api_requests(&operator.metrics().await?),
        host: host_jiffies(),
    })
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// Flies a fleet of `k` and measures it; with `shared`, every controller shares one ROS
/// master the operator runs (`rosMaster.shared: true`, one port) instead of its own.
async fn fleet_of(
    client: &kube::Client,
    node: std::net::IpAddr,
    k: usize,
    seconds: f64,
    shared: bool,
) -> anyhow::Result<ScalePoint> {
    let ns = TestNamespace::new(client, "scale").await?;
    let operator = OperatorProcess::start(&ns.name, "scale")?;
    let ports: Vec<(u16, u16)> = (0..k).map(|_| free_ports()).collect();
    // with one master, every UAV registers with the one on the first port
    let master_of = |i: usize| if shared { ports[0].0 } else { ports[i].0 };
    let started = Instant::now();
    for (i, &(master, metrics)) in ports.iter().enumerate() {
        let mut mpc = example("circle", master, metrics)?;
        // Up to ten UAVs, the example's 100m CPU request each fits the 2-core node beside
        // a control plane; a bigger fleet flies as BestEffort pods (forty requests do not
        // fit). The table in docs/scale was measured with BestEffort pods at every K.
        if k > REQUESTS_FIT {
            mpc.spec.controller.resources = None;
        }
        mpc.metadata.name = Some(format!("uav-{i}"));
        mpc.spec.uav.name = format!("uav_{i}");
        mpc.spec.uav.ros_namespace = format!("/uav_{i}");
        if shared {
            mpc.spec.ros_master.shared = true;
            mpc.spec.ros_master.port = master_of(i);
        }
        apply(&ns, &mpc).await?;
    }
    let api = ns.api::<MpcController>();
    wait_for(
        Duration::from_secs(60 + 3 * k as u64),
        || async {
            let list = api.list(&ListParams::default()).await?;
            let ready = list
                .items
                .iter()
                .filter(|m| m.status.as_ref().is_some_and(|s| has_condition(s, "Ready", "True")))
                .count();
            Ok((ready == k).then_some(()))
        },
        || async {
            let list = api
                .list(&ListParams::default())
                .await
                .map(|l| l.items)
                .unwrap_or_default();
            let waiting: Vec<String> = list
                .iter()
                .filter_map(|m| {
                    let st = m.status.as_ref();
                    let ready = st.and_then(|s| s.conditions.iter().find(|c| c.type_ == "Ready"));
                    match ready {
                        Some(c) if c.status == "True" => None,
                        Some(c) => Some(format!("{}: {}", m.name_any(), c.message)),
                        None => Some(format!("{}: no status", m.name_any())),
                    }
                })
                .take(5)
                .collect();
            format!("all {k} MpcControllers Ready; waiting for:\n{}", waiting.join("\n"))
        },
    )
    .await?;
    let ready_s = started.elapsed().as_secs_f64();
    eprintln!("[scale] K = {k}: every MpcController Ready after {ready_s:.1} s");

    // the list of UAVs: each one's master, and its commanding pod's HTTP port
    let mut list = String::new();
    for (i, &(_, metrics)) in ports.iter().enumerate() {
        let master = master_of(i);
        let pod = commanding_pod(&ns, &format!("uav-{i}"))
            .await?
            .with_context(|| format!("uav-{i} has no commanding pod"))?;
        let slot: u16 = pod
            .labels()
            .get("edgempc.io/slot")
            .and_then(|v| v.parse().ok())
            .with_context(|| format!("{} has no slot label", pod.name_any()))?;
        list += &format!("/uav_{i}=http://{node}:{master}@{node}:{}\n", metrics + slot);
    }
    let report = out_dir().join(format!("k{k}{}", if shared { "-shared" } else { "" }));
    let _ = std::fs::remove_dir_all(&report);
    std::fs::create_dir_all(&report)?;
    std::fs::write(report.join("uavs.txt"), &list)?;
    let log = std::fs::File::create(report.join("uav-sim.log"))?;
    let takeoff = 5.0;
    let mut sim = Command::new(uav_sim_binary()?)
        .arg("fleet")
        .arg("--uav-list")
        .arg(report.join("uavs.txt"))
        .args(["--duration", &seconds.to_string(), "--takeoff", &takeoff.to_string()])
        .arg("--report")
        .arg(&report)
        .args(["--connect-timeout", "120"])
        .env("ROS_IP", address_towards(node)?.to_string())
        .stdout(log.try_clone()?)
        .stderr(log)
        .stdin(Stdio::null())
        .spawn()?;
    let sim_pid = sim.id();
    let sim_log = || std::fs::read_to_string(report.join("uav-sim.log")).unwrap_or_default();
    // the flight starts once every UAV is connected: the first progress line
    let connect = Instant::now();
    while !sim_log().contains("] fleet of") {
        if let Some(status) = sim.try_wait()? {
            anyhow::bail!("edge-mpc-uav-sim exited with {status} before flying:\n{}", sim_log());
        }
        anyhow::ensure!(
            connect.elapsed() < Duration::from_secs(150),
            "the fleet did not connect:\n{}",
            sim_log()
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let flight_start = Instant::now();
    let lp = ListParams::default();
    let pods = ns.api::<Pod>().list(&lp).await?.items;
    tokio::time::sleep(Duration::from_secs_f64(takeoff)).await;
    let a = snapshot(&pods, &operator, sim_pid).await?;
    let until_end = flight_start + Duration::from_secs_f64(seconds - 3.0);
    tokio::time::sleep(until_end.saturating_duration_since(Instant::now())).await;
    let b = snapshot(&pods, &operator, sim_pid).await?;
    let load = load1();
    let status = loop {
        if let Some(s) = sim.try_wait()? {
            break s;
        }
        anyhow::ensure!(
            flight_start.elapsed() < Duration::from_secs_f64(seconds + 120.0),
            "the fleet's simulator did not end:\n{}",
            sim_log()
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    };
    anyhow::ensure!(
        status.success(),
        "edge-mpc-uav-sim exited with {status}:\n{}",
        sim_log()
    );
    let fleet: FleetSummary =
        serde_json::from_str(&std::fs::read_to_string(report.join("fleet.json")).context("the fleet's fleet.json")?)?;

    let dt = b.at.duration_since(a.at).as_secs_f64().max(1e-3);
    let pct = |x0: f64, x1: f64| (x1 - x0) / dt * 100.0;
    let per = |component: &str| -> (Vec<f64>, Vec<f64>) {
        b.pods
            .iter()
            .filter(|(_, (c, _, _))| c == component)
            .filter_map(|(name, (_, cpu1, mem))| {
                a.pods
                    .get(name)
                    .map(|(_, cpu0, _)| (pct(*cpu0, *cpu1), *mem / 1048576.0))
            })
            .unzip()
    };
    let (mpc_cpu, mpc_mem) = per("mpc");
    let (master_cpu, master_mem) = per("rosmaster");
    let verbs: BTreeMap<String, f64> = b
        .api
        .iter()
        .map(|(verb, n1)| (verb.clone(), (n1 - a.api.get(verb).copied().unwrap_or(0.0)) / dt))
        .collect();
    let nodes = Api::<Node>::all(client.clone()).list(&ListParams::default()).await?;
    let max_pods = nodes
        .items
        .first()
        .and_then(|n| n.status.as_ref()?.allocatable.as_ref()?.get("pods")?.0.parse().ok());
    let all_pods = Api::<Pod>::all(client.clone())
        .list(&ListParams::default().fields("status.phase=Running"))
        .await?
        .items
        .len();
    let point = ScalePoint {
        k,
        masters: if shared { "shared" } else { "per-controller" }.into(),
        ready_s,
        controller_cpu_pct: mean(&mpc_cpu),
        controller_cpu_max_pct: mpc_cpu.iter().copied().fold(0.0, f64::max),
        master_cpu_pct: mean(&master_cpu),
        operator_cpu_pct: pct(a.operator.0, b.operator.0),
        simulator_cpu_pct: pct(a.simulator.0, b.simulator.0).max(0.0),
        node_cpu_pct: (b.host.0 - a.host.0) / (b.host.1 - a.host.1).max(1.0) * 100.0,
        load1: load,
        controller_mem_mib: mean(&mpc_mem),
        master_mem_mib: mean(&master_mem),
        operator_mem_mib: b.operator.1 / 1048576.0,
        operator_api_rps: verbs.values().sum(),
        operator_api_by_verb: verbs,
        pods: all_pods,
        max_pods,
        fleet,
    };
    println!(
        "SCALE: K={k} ready {ready_s:.1} s; {}; CPU per MPC pod {:.1}% (max {:.1}%), per master {:.1}%, operator {:.1}%, simulator {:.1}%, node {:.0}%; MiB per MPC pod {:.0}, per master {:.0}, operator {:.0}; operator API {:.2} req/s {:?}",
        uav_sim::fleet::fleet_line(&point.fleet),
        point.controller_cpu_pct,
        point.controller_cpu_max_pct,
        point.master_cpu_pct,
        point.operator_cpu_pct,
        point.simulator_cpu_pct,
        point.node_cpu_pct,
        point.controller_mem_mib,
        point.master_mem_mib,
        point.operator_mem_mib,
        point.operator_api_rps,
        point.operator_api_by_verb
    );
    let mut operator = operator;
    ns.delete().await?;
    // the next fleet starts on a node whose pods of this one are gone
    let gone = Instant::now();
    while !Api::<Pod>::all(client.clone())
        .list(&ListParams::default().labels("app.kubernetes.io/component in (mpc,rosmaster)"))
        .await?
        .items
        .is_empty()
    {
        anyhow::ensure!(
            gone.elapsed() < Duration::from_secs(300),
            "the pods of K = {k} did not go"
        );
        tokio::time::sleep(Duration::from_secs(1)).await;
    }
    operator.terminate()?;
    eprintln!(
        "[scale] K = {k}: flown and taken down after {:.1} s in all",
        started.elapsed().as_secs_f64()
    );
    Ok(point)
}

#[tokio::test]
#[ignore = "a benchmark: make scale"]
async fn scale() -> anyhow::Result<()> {
    let client = client().await?;
    install_crd(&client).await?;
    let Some(node) = reachable_node(&client).await? else {
        return Ok(());
    };
    let seconds = setting("EDGE_MPC_SCALE_SECONDS", 30) as f64;
    anyhow::ensure!(seconds >= 10.0, "EDGE_MPC_SCALE_SECONDS must be 10 or more");
    let out = out_dir();
    std::fs::create_dir_all(&out)?;
    let layouts: Vec<bool> = std::env::var("EDGE_MPC_SCALE_MASTERS")
        .unwrap_or_else(|_| "per-controller".into())
        .split(',')
        .map(|m| match m.trim() {
            "shared" => Ok(true),
            "per-controller" => Ok(false),
            other => Err(anyhow::anyhow!(
                "EDGE_MPC_SCALE_MASTERS: {other:?} is neither per-controller nor shared"
            )),
        })
        .collect::<anyhow::Result<_>>()?;
    let mut points = Vec::new();
    for shared in layouts {
        for k in fleet_sizes() {
            match fleet_of(&client, node, k, seconds, shared).await {
                Ok(p) => points.push(p),
                Err(e) => {
                    println!("SCALE: K={k} (shared master: {shared}) could not fly: {e:#}");
                    std::fs::write(out.join(format!("k{k}-error.txt")), format!("{e:#}"))?;
                    break;
                }
            }
            std::fs::write(out.join("scale.json"), serde_json::to_string_pretty(&points)?)?;
        }
    }
    let table = scale_markdown(&points);
    std::fs::write(out.join("scale.md"), &table)?;
    println!("\n{table}");
    if !points.is_empty() {
        draw_scale(&points, &out.join("scale.png"))?;
    }
    match knee(&points) {
        Some(p) => println!(
            "SCALE: the first fleet that misses the goal is K={}: {} of {} UAVs meet it; worst axis error {:.3} m, worst UAV's misses {:.2}%, d2 p99 {} ms, node CPU {:.0}%",
            p.k,
            p.fleet.meeting_goal,
            p.k,
            p.fleet.worst_axis_error_m,
            p.fleet.worst_miss_ratio * 100.0,
            p.fleet.worst_execution_p99_ms.map_or("-".into(), |v| format!("{v:.2}")),
            p.node_cpu_pct
        ),
        None => println!("SCALE: every fleet flown meets the goal"),
    }
    println!("SCALE: results in {}", out.display());
    anyhow::ensure!(!points.is_empty(), "no fleet flew");
    Ok(())
}

/// The benchmark's own machinery on a fleet of three, in `make test`: every number it
/// prints is measured (pods found in their cgroups, the operator's requests counted), and
/// three UAVs with their own masters fly within the goal.
#[tokio::test]
async fn a_fleet_of_three_flies_and_every_cost_is_measured() -> anyhow::Result<()> {
    let client = client().await?;
    install_crd(&client).await?;
    let Some(node) = reachable_node(&client).await? else {
        return Ok(());
    };
    let p = fleet_of(&client, node, 3, 15.0, false).await?;
    assert_eq!(p.fleet.uavs.len(), 3, "{:?}", p.fleet);
    assert_eq!(p.fleet.meeting_goal, 3, "{}", uav_sim::fleet::fleet_markdown(&p.fleet));
    for u in &p.fleet.uavs {
        assert!(u.steps > 500 && u.commands_received > 500, "{u:?}");
    }
    // the controllers step at 100 Hz: some CPU each; their masters much less
    assert!(p.controller_cpu_pct > 0.5 && p.controller_cpu_pct < 100.0, "{p:?}");
    assert!(
        p.master_cpu_pct > 0.0 && p.master_cpu_pct < p.controller_cpu_pct,
        "{p:?}"
    );
    assert!(
        p.controller_mem_mib > 1.0 && p.master_mem_mib > 1.0 && p.operator_mem_mib > 1.0,
        "{p:?}"
    );
    assert!(p.simulator_cpu_pct > 0.0 && p.node_cpu_pct > 0.0, "{p:?}");
    // at rest the operator still reads and writes (status every slo.interval)
    assert!(p.operator_api_rps > 0.0, "{p:?}");
    assert!(p.pods >= 6, "{p:?}");
    assert!(
        p.max_pods.is_some_and(|m| m >= 2 * 60),
        "the node must take a fleet of 60: {p:?}"
    );
    Ok(())
}

/// The operator's requests so far, by `verb resource`, from its metrics text.
fn api_requests_by_resource(metrics: &str) -> BTreeMap<String, f64> {
    let label = |rest: &str, key: &str| {
        rest.split(&format!("{key}=\""))
            .nth(1)
            .and_then(|v| v.split('"').next())
            .unwrap_or("?")
            .to_owned()
    };
    let mut counts = BTreeMap::new();
    for line in metrics.lines() {
        let Some(rest) = line.strip_prefix("edge_mpc_operator_api_requests_total{") else {
            continue;
        };
        let value: f64 = rest.rsplit(' ').next().and_then(|v| v.parse().ok()).unwrap_or(0.0);
        *counts
            .entry(format!("{} {}", label(rest, "verb"), label(rest, "resource")))
            .or_insert(0.0) += value;
    }
    counts
}

/// A metric's value summed over its series, from metrics text.
fn metric_sum(metrics: &str, name: &str) -> f64 {
    metrics
        .lines()
        .filter(|l| {
            l.strip_prefix(name)
                .is_some_and(|r| r.starts_with('{') || r.starts_with(' '))
        })
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum()
}

/// What the operator costs with MpcControllers that fly nothing.
#[derive(Debug)]
struct AtRest {
    controllers: usize,
    /// Seconds from the first apply until every one has a Ready condition in its status.
    all_have_status_s: f64,
    memory_mib: f64,
    cpu_pct: f64,
    api_rps: f64,
    reconciles_per_s: f64,
    /// Requests at rest by `verb resource`, per second.
    by_resource: BTreeMap<String, f64>,
}

/// `n` MpcControllers no pod of which can run: the first half with their own ROS master,
/// the rest naming an external master; every pod asks for a node label no node has. Once
/// every one has a status the operator is measured at rest for `rest_s` seconds.
async fn operator_at_rest(client: &kube::Client, n: usize, rest_s: f64) -> anyhow::Result<AtRest> {
    let ns = TestNamespace::new(client, "idle").await?;
    let operator = OperatorProcess::start(&ns.name, "idle")?;
    let started = Instant::now();
    for i in 0..n {
        let (master, metrics) = free_ports();
        let mut mpc = example("circle", master, metrics)?;
        mpc.metadata.name = Some(format!("idle-{i}"));
        mpc.spec.uav.name = format!("idle_{i}");
        mpc.spec.uav.ros_namespace = format!("/idle_{i}");
        mpc.spec.controller.node_selector = Some([("edgempc.io/no-such-node".to_owned(), "true".to_owned())].into());
        if i >= n / 2 {
            mpc.spec.ros_master.managed = false;
            mpc.spec.ros_master.uri = Some(format!("http://192.0.2.1:{master}"));
        }
        apply(&ns, &mpc).await?;
    }
    let api = ns.api::<MpcController>();
    wait_for(
        Duration::from_secs(120 + n as u64),
        || async {
            let list = api.list(&ListParams::default()).await?;
            let with_status = list
                .items
                .iter()
                .filter(|m| {
                    m.status
                        .as_ref()
                        .is_some_and(|s| s.conditions.iter().any(|c| c.type_ == "Ready"))
                })
                .count();
            Ok((with_status == n).then_some(()))
        },
        || async { format!("all {n} idle MpcControllers to have a status") },
    )
    .await?;
    let all_have_status_s = started.elapsed().as_secs_f64();
    // settle: the first passes' pod creations and status writes are done
    tokio::time::sleep(Duration::from_secs(10)).await;
    let m0 = operator.metrics().await?;
    let (cpu0, _) = process_usage(operator.pid()).context("the operator's /proc entry")?;
    let t0 = Instant::now();
    tokio::time::sleep(Duration::from_secs_f64(rest_s)).await;
    let m1 = operator.metrics().await?;
    let (cpu1, rss) = process_usage(operator.pid()).context("the operator's /proc entry")?;
    let dt = t0.elapsed().as_secs_f64();
    let (a, b) = (api_requests_by_resource(&m0), api_requests_by_resource(&m1));
    let by_resource: BTreeMap<String, f64> = b
        .iter()
        .map(|(k, v)| (k.clone(), (v - a.get(k).copied().unwrap_or(0.0)) / dt))
        .filter(|(_, v)| *v > 0.0)
        .collect();
    let reconciles =
        metric_sum(&m1, "edge_mpc_operator_reconciles_total") - metric_sum(&m0, "edge_mpc_operator_reconciles_total");
    let point = AtRest {
        controllers: n,
        all_have_status_s,
        memory_mib: rss / 1048576.0,
        cpu_pct: (cpu1 - cpu0) / dt * 100.0,
        api_rps: by_resource.values().sum(),
        reconciles_per_s: reconciles / dt,
        by_resource,
    };
    println!(
        "SCALE-AT-REST: {} MpcControllers: every one has a status after {:.1} s; at rest over {dt:.0} s: operator {:.1}% of a core, {:.0} MiB, {:.2} API req/s {:?}, {:.1} reconciles/s",
        point.controllers,
        point.all_have_status_s,
        point.cpu_pct,
        point.memory_mib,
        point.api_rps,
        point.by_resource,
        point.reconciles_per_s
    );
    let mut operator = operator;
    ns.delete().await?;
    operator.terminate()?;
    Ok(point)
}

/// The operator at scale (`make scale`): `EDGE_MPC_SCALE_IDLE` (300) MpcControllers that
/// cannot fly, the operator's memory, the time until each has a status, its requests and
/// reconciles per second at rest.
#[tokio::test]
#[ignore = "a benchmark: make scale"]
async fn scale_operator_at_rest() -> anyhow::Result<()> {
    let client = client().await?;
    install_crd(&client).await?;
    let n = setting("EDGE_MPC_SCALE_IDLE", 300) as usize;
    let p = operator_at_rest(&client, n, 60.0).await?;
    let out = out_dir();
    std::fs::create_dir_all(&out)?;
    std::fs::write(out.join("at-rest.txt"), format!("{p:#?}\n"))?;
    Ok(())
}

/// In `make test`: with twenty MpcControllers that cannot fly, once each has its status the
/// operator at rest reads none of them, nor their pods or ControllerRevisions, from the
/// API server (the watch caches answer) and writes no status that has not changed.
#[tokio::test]
async fn idle_controllers_cost_the_operator_no_reads_and_no_writes_at_rest() -> anyhow::Result<()> {
    let client = client().await?;
    install_crd(&client).await?;
    let p = operator_at_rest(&client, 20, 15.0).await?;
    assert!(
        p.reconciles_per_s > 0.0,
        "the idle controllers are still reconciled: {p:?}"
    );
    let touching = |r: &str| {
        ["mpccontrollers", "pods", "controllerrevisions", "configmaps"]
            .iter()
            .any(|k| r.ends_with(&format!(" {k}")) || r.ends_with(&format!(" {k}/status")))
    };
    let at_rest: Vec<(&String, &f64)> = p
        .by_resource
        .iter()
        .filter(|(r, _)| !r.starts_with("watch ") && touching(r))
        .collect();
    assert!(at_rest.is_empty(), "requests at rest: {at_rest:?} ({p:?})");
    assert!(p.memory_mib > 1.0 && p.all_have_status_s > 0.0, "{p:?}");
    Ok(())
}
