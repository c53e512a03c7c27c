//! SLO analysis and automatic rollback on the real cluster, with the simulated hummingbird
//! flying: a revision that meets its SLOs becomes stable; a change the node really cannot
//! serve at the rate is rolled back to it by the operator, which says why with the
//! numbers; the UAV keeps tracking. An operator killed in the middle of an analysis or a
//! rollback finishes it after restart without losing the stable revision or flapping.
//!
//! The flights need the node to be this machine (the simulator reaches the pods on the
//! node's address); on a cluster whose node is elsewhere they are skipped.

use std::net::{IpAddr, SocketAddr};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use edge_mpc_config::Duration as GoDuration;
use edge_mpc_e2e::*;
use edge_mpc_operator::crd::{MpcController, MpcControllerStatus, NoDataPolicy};
use k8s_openapi::api::apps::v1::ControllerRevision;
use k8s_openapi::api::core::v1::Pod;
use k8s_openapi::apimachinery::pkg::apis::meta::v1::Condition;
use kube::ResourceExt;
use kube::api::ListParams;
use serde_json::Value;

const READY_TIMEOUT: Duration = Duration::from_secs(180);
/// The SLO window of these tests: the rollback target is this plus 5 s.
const WINDOW_SECONDS: u64 = 10;

struct Setup {
    ns: TestNamespace,
    node: IpAddr,
    master_port: u16,
    metrics_port: u16,
}

async fn setup(prefix: &str) -> anyhow::Result<Option<Setup>> {
    let client = client().await?;
    install_crd(&client).await?;
    let Some(node) = local_node(&client).await? else {
        return Ok(None);
    };
    let ns = TestNamespace::new(&client, prefix).await?;
    let (master_port, metrics_port) = free_ports();
    Ok(Some(Setup {
        ns,
        node,
        master_port,
        metrics_port,
    }))
}

/// The circle example (N = 100 at 100 Hz) with SLOs evaluated every second over a 10 s
/// window and a short analysis period.
fn stable_config(s: &Setup, analysis_seconds: u64) -> anyhow::Result<MpcController> {
    let mut mpc = example("circle", s.master_port, s.metrics_port)?;
    let slo = &mut mpc.spec.slo;
    // Objectives a busy two-core CI machine meets at N = 100 (measured: execution p99
    // 0.6-3.4 ms, both links' p99 under 22 ms, up to 1.8% deadline misses while other
    // builds run) and a throttled pod misses by far (uplink p99 over 300 ms).
    slo.execution_p99 = Some(GoDuration::from_millis(10));
    slo.uplink_p99 = Some(GoDuration::from_millis(50));
    slo.downlink_p99 = Some(GoDuration::from_millis(50));
    slo.deadline_miss_ratio = Some(0.05);
    slo.window = GoDuration::from_secs(WINDOW_SECONDS);
    slo.interval = GoDuration::from_secs(1);
    slo.min_samples = 200;
    slo.consecutive_breaches = 3;
    slo.no_data = NoDataPolicy::Inconclusive;
    // The ROS client's connection log, for the failure output.
    mpc.spec.controller.log_level = "info,edge_mpc_controller::ros=debug".into();
    mpc.spec.rollout.auto_rollback = true;
    mpc.spec.rollout.analysis = GoDuration::from_secs(analysis_seconds);
    Ok(mpc)
}

/// A change the node cannot serve: the MPC pod throttled to 1% of a core, so a control
/// step at 100 Hz waits for CPU time and misses its deadline.
fn breaching(stable: &MpcController) -> MpcController {
    let mut mpc = stable.clone();
    let cpu = k8s_openapi::apimachinery::pkg::api::resource::Quantity("10m".into());
    let limits = std::collections::BTreeMap::from([("cpu".to_owned(), cpu)]);
    mpc.spec.controller.resources = Some(k8s_openapi::api::core::v1::ResourceRequirements {
        requests: Some(limits.clone()),
        limits: Some(limits),
        ..Default::default()
    });
    mpc
}

fn condition<'a>(status: &'a MpcControllerStatus, type_: &str) -> Option<&'a Condition> {
    status.conditions.iter().find(|c| c.type_ == type_)
}

fn has_condition(status: &MpcControllerStatus, type_: &str, value: &str, reason: &str) -> bool {
    condition(status, type_).is_some_and(|c| c.status == value && c.reason == reason)
}

async fn status_of(ns: &TestNamespace, name: &str) -> anyhow::Result<MpcControllerStatus> {
    Ok(ns
        .api::<MpcController>()
        .get_status(name)
        .await?
        .status
        .unwrap_or_default())
}

/// Waits until the status satisfies `check`.
async fn wait_status(
    ns: &TestNamespace,
    name: &str,
    what: &str,
    timeout: Duration,
    check: impl Fn(&MpcControllerStatus) -> bool,
) -> anyhow::Result<MpcControllerStatus> {
    let check = &check;
    wait_for(
        timeout,
        || async move {
            let s = status_of(ns, name).await?;
            Ok(check(&s).then_some(s))
        },
        || async move {
            let sims: Vec<String> = std::fs::read_dir(std::env::temp_dir())
                .into_iter()
                .flatten()
                .flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with("edge-mpc-flight-"))
                .filter_map(|e| std::fs::read_to_string(e.path().join("uav-sim.log")).ok())
                .filter(|t| t.contains("did not connect"))
                .collect();
            format!("{what}\n{}\n{}", sims.join("\n"), ns.describe().await)
        },
    )
    .await
}

/// The simulator flying the circle in the background for `seconds`.
struct Flight {
    task: tokio::task::JoinHandle<anyhow::Result<Value>>,
    report: PathBuf,
}

fn start_flight(s: &Setup, name: &str, master_uri: &str, seconds: u32) -> Flight {
    let report = flight_report_dir(name);
    let _ = std::fs::remove_dir_all(&report);
    let controller = SocketAddr::new(s.node, s.metrics_port);
    let (uri, dir) = (master_uri.to_owned(), report.clone());
    let duration = seconds.to_string();
    let task = tokio::spawn(async move {
        fly_uav_sim(
            &uri,
            controller,
            &dir,
            &["--trajectory", "circle", "--duration", &duration, "--seed", "6"],
        )
        .await
    });
    Flight { task, report }
}

/// Each row of the flight's `flight.csv`: flight time and the largest per-axis distance
/// from the reference, m.
fn axis_errors(report: &Path) -> anyhow::Result<Vec<(f64, f64)>> {
    let text = std::fs::read_to_string(report.join("flight.csv"))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let idx = |n: &str| {
        header
            .iter()
            .position(|h| *h == n)
            .ok_or_else(|| anyhow::anyhow!("flight.csv has no {n} column"))
    };
    let t = idx("t")?;
    let axes = [
        (idx("ref_x")?, idx("x")?),
        (idx("ref_y")?, idx("y")?),
        (idx("ref_z")?, idx("z")?),
    ];
    Ok(lines
        .map(|line| {
            let v: Vec<f64> = line.split(',').map(|f| f.parse().unwrap_or(f64::NAN)).collect();
            let worst = axes.iter().map(|&(r, p)| (v[r] - v[p]).abs()).fold(0.0, f64::max);
            (v[t], worst)
        })
        .collect())
}

/// Largest per-axis tracking error from flight time `from` on, and the number of rows.
fn max_axis_error_from(report: &Path, from: f64) -> anyhow::Result<(f64, usize)> {
    let errors: Vec<f64> = axis_errors(report)?
        .into_iter()
        .filter(|&(t, _)| t >= from)
        .map(|(_, e)| e)
        .collect();
    Ok((errors.iter().copied().fold(0.0, f64::max), errors.len()))
}

/// Flight time of the last row more than `tolerance` from the reference on some axis.
fn last_time_off_track(report: &Path, tolerance: f64) -> anyhow::Result<f64> {
    Ok(axis_errors(report)?
        .into_iter()
        .filter(|&(_, e)| e >= tolerance)
        .map(|(t, _)| t)
        .fold(0.0, f64::max))
}

fn metric(text: &str, name: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.trim().parse().ok())
        .unwrap_or(f64::NAN)
}

/// Applies the stable config, flies, and waits until its revision is stable.
async fn until_stable(
    s: &Setup,
    mpc: &MpcController,
    flight_seconds: u32,
    label: &str,
) -> anyhow::Result<(MpcControllerStatus, Flight)> {
    let name = mpc.name_any();
    apply(&s.ns, mpc).await?;
    let live = wait_condition(&s.ns, &name, "Ready", "True", READY_TIMEOUT).await?;
    let uri = live
        .status
        .and_then(|st| st.ros_master_uri)
        .unwrap_or_else(|| format!("http://{}:{}/", s.node, s.master_port));
    let flight = start_flight(s, label, &uri, flight_seconds);
    let stable = wait_status(
        &s.ns,
        &name,
        "the first revision to become stable",
        Duration::from_secs(90),
        |st| st.stable_revision.is_some() && st.stable_revision == st.current_revision,
    )
    .await?;
    Ok((stable, flight))
}

#[tokio::test]
async fn a_revision_that_breaches_its_slos_is_rolled_back_to_the_stable_one() -> anyhow::Result<()> {
    let Some(s) = setup("rollback").await? else {
        return Ok(());
    };
    let operator = OperatorProcess::start(&s.ns.name, "rollback")?;
    let good = stable_config(&s, 10)?;
    let name = good.name_any();
    let (stable, flight) = until_stable(&s, &good, 75, "rollback").await?;
    let stable_rev = stable.stable_revision.clone().expect("stable");

    // Promoted with the numbers in the status, the Event, and kubectl's columns.
    assert!(has_condition(&stable, "SLOsMet", "True", "SLOsMet"), "{stable:#?}");
    assert_eq!(stable.phase.as_deref(), Some("Running"));
    let latency = stable.latency.clone().expect("a latency summary");
    assert!(latency.execution.samples >= 100, "{latency:?}");
    let exec_p99 = latency.execution.p99.clone().expect("execution p99");
    assert!(exec_p99.ends_with("ms") || exec_p99.ends_with("us"), "{exec_p99}");
    let events = s.ns.operator_events().await;
    assert!(
        events.iter().any(|(r, n)| r == "Promoted" && n.contains(&stable_rev)),
        "{events:?}"
    );
    let table = kubectl(&["get", "mpc", &name, "-n", &s.ns.name, "-o", "wide"])?;
    println!("{table}");
    assert!(table.contains("EXEC-P99") && table.contains("STABLE"), "{table}");
    let row = table.lines().nth(1).unwrap_or_default();
    assert!(row.contains(&stable_rev), "{table}");
    assert!(
        row.split_whitespace().any(|w| w.ends_with("ms") || w.ends_with("us")),
        "{table}"
    );

    // The change the node cannot serve.
    let bad = breaching(&good);
    apply(&s.ns, &bad).await?;
    let pods = s.ns.api::<Pod>();
    let mut breaching_rev = None;
    let mut breaching_ready: Option<Instant> = None;
    let mut stable_ready: Option<Instant> = None;
    let mut stable_ready_unix = 0.0;
    let deadline = Instant::now() + Duration::from_secs(120);
    while stable_ready.is_none() {
        anyhow::ensure!(
            Instant::now() < deadline,
            "no rollback to {stable_rev} within 120 s\n{}",
            s.ns.describe().await
        );
        let st = status_of(&s.ns, &name).await?;
        if breaching_rev.is_none() && st.update_revision.as_deref().is_some_and(|u| u != stable_rev) {
            breaching_rev = st.update_revision.clone();
        }
        if let Some(pod) = pods.get_opt(&format!("{name}-mpc")).await? {
            let rev = pod.labels().get("edgempc.io/revision").cloned();
            let ready = edge_mpc_operator::status::is_ready(&pod);
            if ready && breaching_rev.is_some() && rev == breaching_rev && breaching_ready.is_none() {
                breaching_ready = Some(Instant::now());
            }
            if ready && breaching_ready.is_some() && rev.as_deref() == Some(&stable_rev) {
                stable_ready = Some(Instant::now());
                stable_ready_unix = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0.0, |d| d.as_secs_f64());
            }
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let breaching_rev = breaching_rev.expect("the breaching revision");
    let recovery = stable_ready.expect("stable ready") - breaching_ready.expect("breaching pod ready");

    let st = wait_status(
        &s.ns,
        &name,
        "the rollback in the status",
        Duration::from_secs(30),
        |st| {
            st.last_rollback.as_ref().is_some_and(|r| r.stable_ready_at.is_some())
                && st.current_revision.as_deref() == Some(&stable_rev)
        },
    )
    .await?;
    println!("{}", serde_json::to_string_pretty(&st)?);
    let rb = st.last_rollback.clone().expect("lastRollback");
    assert_eq!(
        (rb.from.as_str(), rb.to.as_str()),
        (breaching_rev.as_str(), stable_rev.as_str())
    );
    assert_eq!(rb.reason, "LatencySLOBreached");
    assert!(
        rb.measurements
            .iter()
            .any(|m| m.verdict == "Fail" && m.measured.is_some()),
        "{rb:#?}"
    );
    assert!(
        rb.message.contains(" > "),
        "the message says what was measured against what: {}",
        rb.message
    );
    assert_eq!(st.failed_revision.as_deref(), Some(breaching_rev.as_str()));
    assert_eq!(st.stable_revision.as_deref(), Some(stable_rev.as_str()));
    assert_eq!(st.update_revision.as_deref(), Some(breaching_rev.as_str()));
    assert!(
        has_condition(&st, "RolledBack", "True", "LatencySLOBreached"),
        "{st:#?}"
    );
    assert!(has_condition(&st, "Degraded", "True", "LatencySLOBreached"), "{st:#?}");
    assert!(has_condition(&st, "Ready", "True", "ControllerReady"), "{st:#?}");
    assert!(
        condition(&st, "Degraded").is_some_and(|c| c.message.contains(" > ")),
        "{st:#?}"
    );
    assert_eq!(st.phase.as_deref(), Some("RolledBack"));
    let events = s.ns.operator_events().await;
    assert!(
        events
            .iter()
            .any(|(r, n)| r == "RolledBack" && n.contains(&breaching_rev) && n.contains(" > ")),
        "{events:?}"
    );
    println!("{}", kubectl(&["get", "mpc", &name, "-n", &s.ns.name, "-o", "wide"])?);
    println!("{}", kubectl(&["describe", "mpc", &name, "-n", &s.ns.name])?);
    // The spec is the user's: still the breaching one.
    let live = s.ns.api::<MpcController>().get(&name).await?;
    assert_eq!(live.spec.controller.resources, bad.spec.controller.resources);

    // Both revisions are in the history, numbered in order, and hold their pods.
    let history =
        s.ns.api::<ControllerRevision>()
            .list(&ListParams::default().labels(&format!("edgempc.io/mpccontroller={name}")))
            .await?;
    let numbered: Vec<(i64, String)> = history
        .iter()
        .map(|cr| {
            (
                cr.revision,
                cr.labels().get("edgempc.io/revision").cloned().unwrap_or_default(),
            )
        })
        .collect();
    assert!(numbered.contains(&(1, stable_rev.clone())), "{numbered:?}");
    assert!(numbered.contains(&(2, breaching_rev.clone())), "{numbered:?}");

    // The failed revision is not retried while the spec asks for it.
    tokio::time::sleep(Duration::from_secs(5)).await;
    let pod = pods.get(&format!("{name}-mpc")).await?;
    assert_eq!(pod.labels().get("edgempc.io/revision"), Some(&stable_rev));

    let text = operator.metrics().await?;
    assert_eq!(metric(&text, "edge_mpc_operator_rollbacks_total"), 1.0, "{text}");
    assert_eq!(
        metric(&text, "edge_mpc_operator_rollback_recovery_seconds_count"),
        1.0,
        "{text}"
    );
    assert!(
        metric(&text, "edge_mpc_operator_slo_evaluations_total{verdict=\"Fail\"}") >= 3.0,
        "{text}"
    );
    let recorded = rb
        .stable_ready_at
        .as_ref()
        .zip(rb.breach_started_at.as_ref())
        .map(|(ready, breach)| ready.0.duration_since(breach.0).as_secs_f64());
    println!(
        "ROLLBACK: breaching pod ready (its first sample) -> stable pod ready: {:.1} s; first failed evaluation -> stable ready (operator): {:.1} s; target: window {WINDOW_SECONDS} s + 5 s",
        recovery.as_secs_f64(),
        recorded.unwrap_or(f64::NAN),
    );

    // The UAV keeps tracking under the stable revision.
    let summary = flight.task.await??;
    // Flight time of the stable pod's return: the flight's t = 0 is in its log.
    let log: Value = serde_json::from_str(&std::fs::read_to_string(flight.report.join("log.json"))?)?;
    let started = log["meta"]["started_unix_s"].as_f64().unwrap_or(f64::NAN);
    let back_at = stable_ready_unix - started;
    assert!(
        back_at.is_finite() && back_at > 0.0,
        "the stable pod returned at flight time {back_at}"
    );
    // How long the UAV takes to come back depends on how far the throttled revision flew
    // it (metres): the last 20 s of the flight, all under the stable revision, must be on
    // the circle.
    let end = summary["duration_s"].as_f64().unwrap_or(f64::NAN);
    assert!(
        back_at < end - 20.0,
        "the stable pod returned at {back_at:.1} s of a {end:.1} s flight"
    );
    let (worst, rows) = max_axis_error_from(&flight.report, end - 20.0)?;
    let settled = last_time_off_track(&flight.report, 0.4)?;
    println!(
        "UAV after the rollback: back within 0.4 m {:.1} s after the stable pod was ready; max axis error over the last 20 s {worst:.3} m ({rows} samples); flight {summary}",
        settled - back_at
    );
    assert!(rows > 100, "too few samples at the end of the flight: {rows}");
    assert!(
        worst < 0.4,
        "the UAV strays {worst:.3} m from the circle at the end of the flight"
    );
    drop(operator);
    s.ns.delete().await
}

#[tokio::test]
async fn an_operator_killed_during_analysis_and_rollback_finishes_both_after_restart() -> anyhow::Result<()> {
    let Some(s) = setup("crash").await? else {
        return Ok(());
    };
    let mut operator = OperatorProcess::start(&s.ns.name, "crash")?;
    let good = stable_config(&s, 20)?;
    let name = good.name_any();
    apply(&s.ns, &good).await?;
    let live = wait_condition(&s.ns, &name, "Ready", "True", READY_TIMEOUT).await?;
    let uri = live
        .status
        .and_then(|st| st.ros_master_uri)
        .unwrap_or_else(|| format!("http://{}:{}/", s.node, s.master_port));
    let flight = start_flight(&s, "crash", &uri, 100);

    // Killed in the middle of the analysis of the first revision.
    let mid = wait_status(
        &s.ns,
        &name,
        "an analysis with passing evaluations",
        Duration::from_secs(90),
        |st| {
            st.analysis
                .as_ref()
                .is_some_and(|a| a.passed >= 3 && a.phase == "Analyzing")
        },
    )
    .await?;
    let analysis = mid.analysis.clone().expect("analysis");
    let pod_uid = s.ns.api::<Pod>().get(&format!("{name}-mpc")).await?.uid();
    operator.kill()?;
    tokio::time::sleep(Duration::from_secs(3)).await;
    let mut operator = OperatorProcess::start(&s.ns.name, "crash")?;
    let st = wait_status(
        &s.ns,
        &name,
        "the analysis to finish after the restart",
        Duration::from_secs(60),
        |st| st.stable_revision.is_some(),
    )
    .await?;
    let a = st.analysis.clone().expect("analysis");
    assert_eq!(st.stable_revision.as_deref(), Some(analysis.revision.as_str()));
    assert_eq!(
        a.started_at, analysis.started_at,
        "the analysis went on, it did not start again"
    );
    assert!(a.passed > analysis.passed, "{a:?}");
    assert_eq!(
        s.ns.api::<Pod>().get(&format!("{name}-mpc")).await?.uid(),
        pod_uid,
        "the restart replaced the MPC pod"
    );
    let analysed: Vec<f64> =
        s.ns.operator_events()
            .await
            .into_iter()
            .filter(|(r, _)| r == "Promoted")
            .filter_map(|(_, note)| {
                let seconds = note.split(" for ").nth(1)?.split('s').next()?;
                seconds.parse().ok()
            })
            .collect();
    assert_eq!(analysed.len(), 1, "one promotion");
    assert!(
        analysed[0] >= 20.0,
        "promoted after {analysed:?} s of analysis, before its 20 s"
    );
    let stable_rev = analysis.revision.clone();

    // Killed again once the breaching revision has failed its first evaluation.
    let bad = breaching(&good);
    apply(&s.ns, &bad).await?;
    wait_status(
        &s.ns,
        &name,
        "a failed evaluation of the new revision",
        Duration::from_secs(90),
        |st| {
            st.analysis
                .as_ref()
                .is_some_and(|a| a.revision != stable_rev && a.consecutive_failures >= 1)
        },
    )
    .await?;
    operator.kill()?;
    tokio::time::sleep(Duration::from_secs(3)).await;
    let operator = OperatorProcess::start(&s.ns.name, "crash")?;
    let st = wait_status(
        &s.ns,
        &name,
        "the rollback after the second restart",
        Duration::from_secs(90),
        |st| {
            st.current_revision.as_deref() == Some(stable_rev.as_str())
                && st.last_rollback.as_ref().is_some_and(|r| r.stable_ready_at.is_some())
        },
    )
    .await?;
    assert_eq!(
        st.stable_revision.as_deref(),
        Some(stable_rev.as_str()),
        "the stable revision was lost"
    );
    assert!(
        has_condition(&st, "RolledBack", "True", "LatencySLOBreached"),
        "{st:#?}"
    );

    // No flapping: the stable pod stays, the failed revision is not tried again.
    let pod = s.ns.api::<Pod>().get(&format!("{name}-mpc")).await?;
    tokio::time::sleep(Duration::from_secs(8)).await;
    let later = s.ns.api::<Pod>().get(&format!("{name}-mpc")).await?;
    assert_eq!(later.uid(), pod.uid(), "the MPC pod was replaced again");
    let replacing = s.ns.operator_event_count("Replacing").await;
    assert_eq!(replacing, 2, "one replacement to the new revision, one back");
    let rollbacks = s.ns.operator_event_count("RolledBack").await;
    assert_eq!(rollbacks, 1, "one rollback across the three operator processes");
    drop(operator);

    let summary = flight.task.await??;
    println!("flight: {summary}");
    s.ns.delete().await
}
