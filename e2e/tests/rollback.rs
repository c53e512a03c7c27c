//! Make-before-break rollouts on the real cluster, with the simulated hummingbird flying
//! and every claim about the commands measured where it matters: on the UAV
//! (`commands.csv` of the simulator's report, the gaps in a window around each event, and
//! `flight.csv`'s tracking error).
//!
//! Two flights share the work (the suite must stay short on a 2-core machine):
//!
//! 1. [`rollouts_fail_before_they_command_hand_over_without_a_gap_and_hand_back_on_a_breach`]:
//!    a first revision becomes stable; a CPU-throttled revision fails its pre-flight in
//!    shadow and never commands; a revision that never starts fails its pre-flight on
//!    `rollout.progressDeadline`; a horizon change passes and takes command bumplessly;
//!    a revision whose downlink breaches once it commands is handed back to the previous
//!    revision kept in shadow.
//! 2. [`faults_during_handovers_leave_exactly_one_commander`]: the operator SIGKILLed
//!    mid-pre-flight, the operator aborting after recording a handover and after sending
//!    the takeover, the incoming and the outgoing controller aborting mid-handover.
//!
//! Measured numbers are printed on lines starting with `HANDOVER:` and `ROLLBACK:`.
//!
//! The flights need the node's address to be reachable from this machine (the simulator
//! reaches the pods on it); elsewhere they are skipped, or fail when `CI` is set.

use std::collections::BTreeMap;
use std::net::{IpAddr, SocketAddr};
use std::path::Path;
use std::time::{Duration, Instant};

use edge_mpc_config::{Duration as GoDuration, QpSolverKind};
use edge_mpc_e2e::*;
use edge_mpc_operator::crd::{MpcController, MpcControllerStatus, NoDataPolicy, PullPolicy};
use edge_mpc_operator::desired::FAILPOINT_ANNOTATION;
use k8s_openapi::apimachinery::pkg::apis::meta::v1::{Condition, Time};
use kube::ResourceExt;
use kube::api::ListParams;
use serde_json::Value;

const READY_TIMEOUT: Duration = Duration::from_secs(180);
/// The SLO window of these tests.
const WINDOW_SECONDS: u64 = 10;
/// The command period at 100 Hz, ms.
const PERIOD_MS: f64 = 10.0;
/// The largest gap at the UAV a normal handover may leave: a period plus scheduling.
const HANDOVER_GAP_MS: f64 = 15.0;
/// A reclaim after the incoming aborted: `reclaim_after` (3 periods), the step that sees
/// it, and the scheduling of a loaded 2-core machine (42 ms seen once in a full run).
const RECLAIM_GAP_MS: f64 = 60.0;
/// A takeover by silence after the outgoing aborted: 3 periods plus the yield call's
/// timeout (20 periods), with slack (README, "Handover protocol").
const SILENCE_GAP_MS: f64 = 250.0;
/// The largest gap any window may hold on this loaded 2-core machine, with one
/// publisher: measured 25-41 ms a few times a minute without any rollout, and up to 62 ms
/// while a shadow crash-loops (each start registers a new node on the command topic).
/// A fifth of the autopilot's failsafe timeout below.
const JITTER_GAP_MS: f64 = 100.0;
/// The UAV's command-loss failsafe (the simulator's `--command-timeout`): no gap may come
/// near it, whatever the machine's load.
const AUTOPILOT_TIMEOUT_MS: f64 = 500.0;
/// The paper's tolerance per axis, m.
const TOLERANCE_M: f64 = 0.4;
/// Half the window around each event in which the UAV's command gaps are measured, s.
const AROUND_S: f64 = 1.0;

struct Setup {
    ns: TestNamespace,
    node: IpAddr,
    master_port: u16,
    metrics_port: u16,
}

async fn setup(prefix: &str) -> anyhow::Result<Option<Setup>> {
    let client = client().await?;
    install_crd(&client).await?;
    let Some(node) = reachable_node(&client).await? else {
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
/// window, and short analysis, pre-flight and keepPrevious periods.
fn stable_config(s: &Setup, analysis: u64, preflight: u64, keep_previous: u64) -> anyhow::Result<MpcController> {
    let mut mpc = example("circle", s.master_port, s.metrics_port)?;
    let slo = &mut mpc.spec.slo;
    // Objectives a busy two-core CI machine meets at N = 100 (measured: execution p99
    // 0.6-3.4 ms alone, 10-12 ms at times with a shadow and a previous revision stepping
    // beside the commander; both links' p99 under 22 ms; up to 1.8% deadline misses while
    // other builds run, and 6% once in a pre-flight right after clarabel at N = 400 had
    // stepped beside them) and a throttled pod misses by far (uplink p99 200-660 ms).
    slo.execution_p99 = Some(GoDuration::from_millis(25));
    slo.uplink_p99 = Some(GoDuration::from_millis(50));
    slo.downlink_p99 = Some(GoDuration::from_millis(50));
    slo.deadline_miss_ratio = Some(0.10);
    slo.window = GoDuration::from_secs(WINDOW_SECONDS);
    slo.interval = GoDuration::from_secs(1);
    slo.min_samples = 200;
    slo.consecutive_breaches = 3;
    slo.no_data = NoDataPolicy::Inconclusive;
    // The ROS client's connection log, for the failure output.
    mpc.spec.controller.log_level = "info,edge_mpc_ros=debug".into();
    let rollout = &mut mpc.spec.rollout;
    rollout.auto_rollback = true;
    rollout.analysis = GoDuration::from_secs(analysis);
    rollout.preflight = Some(GoDuration::from_secs(preflight));
    rollout.keep_previous = Some(GoDuration::from_secs(keep_previous));
    rollout.progress_deadline = GoDuration::from_secs(60);
    Ok(mpc)
}

/// A change the node cannot serve: the MPC pod throttled to 1% of a core, so a control
/// step at 100 Hz waits for CPU time and misses its deadline.
fn breaching(stable: &MpcController) -> MpcController {
    let mut mpc = stable.clone();
    let cpu = k8s_openapi::apimachinery::pkg::api::resource::Quantity("10m".into());
    let limits = BTreeMap::from([("cpu".to_owned(), cpu)]);
    mpc.spec.controller.resources = Some(k8s_openapi::api::core::v1::ResourceRequirements {
        requests: Some(limits.clone()),
        limits: Some(limits),
        ..Default::default()
    });
    mpc
}

fn with_horizon(mpc: &MpcController, horizon: u32) -> MpcController {
    let mut mpc = mpc.clone();
    mpc.spec.mpc.horizon = horizon;
    mpc
}

/// The same MpcController with the `edgempc.io/failpoint` annotation set (or removed).
fn with_failpoint(mpc: &MpcController, point: Option<&str>) -> MpcController {
    let mut mpc = mpc.clone();
    let annotations = mpc.metadata.annotations.get_or_insert_with(BTreeMap::new);
    match point {
        Some(p) => annotations.insert(FAILPOINT_ANNOTATION.into(), p.into()),
        None => annotations.remove(FAILPOINT_ANNOTATION),
    };
    mpc
}

fn condition<'a>(status: &'a MpcControllerStatus, type_: &str) -> Option<&'a Condition> {
    status.conditions.iter().find(|c| c.type_ == type_)
}

/// Applies `mpc` and returns the revision it asks for, once the operator has recorded it.
async fn apply_revision(s: &Setup, mpc: &MpcController) -> anyhow::Result<(String, f64)> {
    let name = mpc.name_any();
    apply(&s.ns, mpc).await?;
    let applied = unix_now();
    let want = edge_mpc_operator::desired::revision(mpc).hash;
    wait_status(
        &s.ns,
        &name,
        "the new revision in the status",
        Duration::from_secs(30),
        |st| st.update_revision.as_deref() == Some(want.as_str()),
    )
    .await?;
    Ok((want, applied))
}

fn unix(t: &Time) -> f64 {
    t.0.as_millisecond() as f64 / 1e3
}

/// Checks that exactly one MPC pod reports `active`, that it is the one the status names
/// and that the MpcController is Ready; returns the pod and its report.
async fn exactly_one_commander(s: &Setup, name: &str, revision: &str) -> anyhow::Result<(String, Value)> {
    // A handover just recorded settles within a second (a fenced or reclaiming peer).
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let reports = controller_reports(&s.ns, name, s.node, s.metrics_port).await?;
        let active: Vec<&(String, String, Value)> = reports.iter().filter(|(_, _, r)| r["role"] == "active").collect();
        let st = s.ns.status(name).await?;
        let ok = active.len() == 1
            && active[0].1 == revision
            && st.current_revision.as_deref() == Some(revision)
            && st.commanding.as_ref().is_some_and(|c| c.pod == active[0].0)
            && has_condition(&st, "Ready", "True");
        if ok {
            return Ok((active[0].0.clone(), active[0].2.clone()));
        }
        if Instant::now() > deadline {
            let roles: Vec<String> = reports
                .iter()
                .map(|(p, r, v)| format!("{p} ({r}): {} term {}", v["role"], v["term"]))
                .collect();
            anyhow::bail!(
                "want exactly one active pod, of revision {revision}, named by the status: {roles:?}\n{}",
                s.ns.describe().await
            );
        }
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
}

/// Operator Events by reason: (note, how many times it was recorded).
async fn events_of(ns: &TestNamespace, reason: &str) -> Vec<(String, i32)> {
    let api: kube::Api<k8s_openapi::api::events::v1::Event> = ns.api();
    api.list(&ListParams::default())
        .await
        .map(|l| {
            l.items
                .into_iter()
                .filter(|e| e.reason.as_deref() == Some(reason))
                .map(|e| {
                    let n = e.series.as_ref().map_or(1, |s| s.count.max(1));
                    (e.note.unwrap_or_default(), n)
                })
                .collect()
        })
        .unwrap_or_default()
}

/// How many times an Event of `reason` whose note contains `text` was recorded.
async fn event_count(ns: &TestNamespace, reason: &str, text: &str) -> i32 {
    events_of(ns, reason)
        .await
        .iter()
        .filter(|(n, _)| n.contains(text))
        .map(|(_, c)| c)
        .sum()
}

/// A moment of the flight to look at after it: a window of wall-clock time and the
/// largest gap allowed in it.
#[derive(Debug, Clone)]
struct Window {
    what: String,
    from_unix: f64,
    to_unix: f64,
    max_gap_ms: f64,
    /// The instant command changed hands (the first command's stamp, or a reclaim), s
    /// since the Unix epoch, and the largest gap allowed there.
    switch: Option<(f64, f64)>,
    /// Print it as `HANDOVER:` or `ROLLBACK:`; with the extra text.
    tag: &'static str,
    note: String,
}

impl Window {
    /// The window of `AROUND_S` either side of a change of commander at `at_unix`.
    fn around(what: &str, at_unix: f64, switch_gap_ms: f64, tag: &'static str, note: String) -> Self {
        Self {
            what: what.into(),
            from_unix: at_unix - AROUND_S,
            to_unix: at_unix + AROUND_S,
            max_gap_ms: JITTER_GAP_MS.max(switch_gap_ms),
            switch: Some((at_unix, switch_gap_ms)),
            tag,
            note,
        }
    }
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

/// Largest per-axis tracking error in `[from, to]` (flight time), and the rows counted.
fn max_axis_error(errors: &[(f64, f64)], from: f64, to: f64) -> (f64, usize) {
    let inside: Vec<f64> = errors
        .iter()
        .filter(|&&(t, _)| t >= from && t <= to)
        .map(|&(_, e)| e)
        .collect();
    (inside.iter().copied().fold(0.0, f64::max), inside.len())
}

/// A measurement at most `bound` (a missing one, NaN, is not).
fn within(value: f64, bound: f64) -> bool {
    value.is_finite() && value <= bound
}

/// Measures each window's command gaps at the UAV and the tracking error in it, prints
/// them, and checks the bounds; returns the failures.
fn check_windows(report: &Path, windows: &[Window]) -> anyhow::Result<Vec<String>> {
    let started = flight_start(report)?;
    let errors = axis_errors(report)?;
    let arrived = arrivals(report)?;
    let mut failures = Vec::new();
    for w in windows {
        if let Some((at, bound)) = w.switch {
            match switch_at(&arrived, at) {
                Some(Switch {
                    gap_ms: gap,
                    seq_before: before,
                    seq_after: after,
                    t,
                }) => {
                    println!(
                        "{}: {}: at the switch (flight time {t:.3} s): gap {gap:.1} ms (bound {bound:.0} ms), seq {before} -> {after}",
                        w.tag, w.what
                    );
                    if !within(gap, bound) || after != before + 1 {
                        failures.push(format!(
                            "{}: at the switch a gap of {gap} ms, seq {before} -> {after}",
                            w.what
                        ));
                    }
                }
                None => failures.push(format!("{}: no command stamped at the switch {at}", w.what)),
            }
        }
        let (from, to) = (w.from_unix - started, w.to_unix - started);
        let g = command_gaps(report, from, to)?;
        let max = num(&g, "max_gap_ms");
        let (track, rows) = max_axis_error(&errors, from, to);
        let anomalies =
            ["seq_duplicates", "seq_regressions", "seq_skips"].map(|k| (k, g[k].as_u64().unwrap_or(u64::MAX)));
        println!(
            "{}: {}: flight time {from:.2}-{to:.2} s: {} commands, gap p50 {:.1} ms, p99 {:.1} ms, max {max:.1} ms (at {:.2} s; bound {:.0} ms), gaps over 1.5 periods {}, doubled {}, {anomalies:?}; max axis error {track:.3} m; {}",
            w.tag,
            w.what,
            g["arrivals"],
            num(&g, "p50_gap_ms"),
            num(&g, "p99_gap_ms"),
            num(&g, "max_gap_end_s"),
            w.max_gap_ms,
            g["long_gaps"],
            g["doubled"],
            w.note,
        );
        if !within(max, w.max_gap_ms) {
            failures.push(format!("{}: largest gap {max} ms > {} ms: {g}", w.what, w.max_gap_ms));
        }
        if g["arrivals"].as_u64().unwrap_or(0) < ((to - from) * 1e3 / PERIOD_MS * 0.5) as u64 {
            failures.push(format!("{}: too few commands in the window: {g}", w.what));
        }
        if anomalies.iter().any(|(_, n)| *n != 0) {
            failures.push(format!("{}: seq anomalies (two commanders): {g}", w.what));
        }
        if rows == 0 || track >= TOLERANCE_M {
            failures.push(format!("{}: max axis error {track} m over {rows} rows", w.what));
        }
    }
    Ok(failures)
}

/// Waits until command is handed to `revision` and returns the status.
async fn wait_handed_over(
    s: &Setup,
    name: &str,
    revision: &str,
    timeout: Duration,
) -> anyhow::Result<MpcControllerStatus> {
    wait_status(
        &s.ns,
        name,
        &format!("command handed over to revision {revision}"),
        timeout,
        |st| {
            st.last_handover
                .as_ref()
                .is_some_and(|h| h.to == revision && h.completed_at.is_some())
                && st.current_revision.as_deref() == Some(revision)
        },
    )
    .await
}

/// The handover just recorded: its instant as the incoming pod measured it (falls back
/// to `lastHandover.completedAt`), the gap the controllers measured, and how.
async fn recorded_handover(s: &Setup, name: &str, st: &MpcControllerStatus) -> anyhow::Result<(f64, String)> {
    let h = st.last_handover.clone().expect("lastHandover");
    let (pod, report) = exactly_one_commander(s, name, &h.to).await?;
    assert_eq!(pod, h.to_pod, "the pod the status names commands");
    let completed = h.completed_at.as_ref().map_or(f64::NAN, unix);
    let at = handover_at(&report, "incoming", h.term).unwrap_or(completed);
    assert!(
        (completed - at).abs() < 3.0,
        "the operator recorded the handover at {completed}, the incoming took command at {at}"
    );
    let note = format!(
        "{} -> {} term {} ({}, {}), controllers' gap {} ms, completedAt (s resolution) {:+.2} s from the switch",
        h.from.as_deref().unwrap_or("none"),
        h.to,
        h.term,
        h.reason,
        h.how.as_deref().unwrap_or("?"),
        h.gap_ms.map_or_else(|| "?".into(), |g| format!("{g:.1}")),
        completed - at
    );
    Ok((at, note))
}

/// Applies `mpc` and waits until its pre-flight has failed: (revision, applied at, failed
/// at, the status, the pre-flight's message); the pre-flight's phase is Failed.
async fn preflight_fails(
    s: &Setup,
    name: &str,
    mpc: &MpcController,
    what: &str,
    timeout: Duration,
) -> anyhow::Result<(String, f64, f64, MpcControllerStatus, String)> {
    let (rev, started) = apply_revision(s, mpc).await?;
    let st = wait_status(
        &s.ns,
        name,
        &format!("the pre-flight of {what} to fail"),
        timeout,
        |st| st.failed_revision.as_deref() == Some(rev.as_str()),
    )
    .await?;
    let ended = unix_now();
    let pf = st.preflight.clone().expect("the failed pre-flight");
    assert_eq!(pf.phase, "Failed");
    let message = pf.message.clone().unwrap_or_default();
    Ok((rev, started, ended, st, message))
}

/// Applies `broken`, a revision whose pod never runs, and checks that its pre-flight fails
/// on rollout.progressDeadline with a reason that names every one of `expected`, while the
/// pod of `stable` keeps command.
async fn never_runs(
    s: &Setup,
    name: &str,
    broken: &MpcController,
    stable: &str,
    what: &str,
    expected: &[&str],
) -> anyhow::Result<Window> {
    let (rev, started, ended, st, message) = preflight_fails(
        s,
        name,
        broken,
        &format!("the revision {what}"),
        Duration::from_secs(90),
    )
    .await?;
    assert!(
        message.contains("progressDeadline") && expected.iter().all(|e| message.contains(e)),
        "the reason of the revision {what} names {expected:?}: {message}"
    );
    assert_eq!(st.current_revision.as_deref(), Some(stable));
    assert!(event_count(&s.ns, "PreflightFailed", &rev).await >= 1);
    exactly_one_commander(s, name, stable).await?;
    println!(
        "ROLLBACK: revision {rev} {what}: pre-flight failed {:.1} s after the spec change: {message}",
        ended - started
    );
    Ok(Window {
        what: format!("revision {rev} {what}, in pre-flight"),
        from_unix: started,
        to_unix: ended,
        max_gap_ms: JITTER_GAP_MS,
        switch: None,
        tag: "ROLLBACK",
        note: "no handover".into(),
    })
}

#[tokio::test]
async fn rollouts_fail_before_they_command_hand_over_without_a_gap_and_hand_back_on_a_breach() -> anyhow::Result<()> {
    let Some(s) = setup("rollout").await? else {
        return Ok(());
    };
    rollouts(&s).await
}

async fn rollouts(s: &Setup) -> anyhow::Result<()> {
    let _operator = OperatorProcess::start(&s.ns.name, "rollout")?;
    let good = stable_config(s, 10, 6, 10)?;
    let name = good.name_any();
    let mut windows: Vec<Window> = Vec::new();
    // The downlink delay that makes phase e's revision breach once it commands, and when
    // it starts (flight time): after that revision took command, before its analysis ends.
    const DELAY_AFTER_S: f64 = 200.0;
    const DOWNLINK_DELAY: &str = "fixed:40ms";

    // a. The first revision takes command, the UAV flies, the revision becomes stable.
    let (good_rev, _) = apply_revision(s, &good).await?;
    let live = wait_condition(&s.ns, &name, "Ready", "True", READY_TIMEOUT).await?;
    let uri = live
        .status
        .as_ref()
        .and_then(|st| st.ros_master_uri.clone())
        .unwrap_or_else(|| format!("http://{}:{}/", s.node, s.master_port));
    let mut flight = UavFlight::start(
        &uri,
        SocketAddr::new(s.node, s.metrics_port),
        &flight_report_dir("rollout"),
        &[
            "--trajectory",
            "circle",
            "--seed",
            "6",
            "--downlink-delay",
            DOWNLINK_DELAY,
            "--downlink-delay-after",
            &DELAY_AFTER_S.to_string(),
        ],
    )?;
    let st = wait_status(
        &s.ns,
        &name,
        "the first revision to become stable",
        Duration::from_secs(90),
        |st| st.stable_revision.as_deref() == Some(good_rev.as_str()) && st.current_revision == st.stable_revision,
    )
    .await?;
    assert!(has_condition(&st, "SLOsMet", "True"), "{st:#?}");
    let table = kubectl(&["get", "mpc", &name, "-n", &s.ns.name, "-o", "wide"])?;
    println!("{table}");
    assert!(table.lines().nth(1).unwrap_or_default().contains(&good_rev), "{table}");
    let (good_pod, _) = exactly_one_commander(s, &name, &good_rev).await?;
    flight.check_flying()?;

    // b. The throttled revision fails its pre-flight in shadow and never commands.
    let (slow_rev, b_started) = apply_revision(s, &breaching(&good)).await?;
    let st = wait_status(
        &s.ns,
        &name,
        "the throttled revision's pre-flight to fail",
        Duration::from_secs(120),
        |st| st.failed_revision.as_deref() == Some(slow_rev.as_str()),
    )
    .await?;
    let b_ended = unix_now();
    let pf = st.preflight.clone().expect("the failed pre-flight stays on record");
    println!("{}", serde_json::to_string_pretty(&st)?);
    assert_eq!(
        (pf.revision.as_str(), pf.phase.as_str()),
        (slow_rev.as_str(), "Failed"),
        "{pf:#?}"
    );
    let message = pf.message.clone().unwrap_or_default();
    assert!(
        message.contains(" > "),
        "the numbers against their thresholds: {message}"
    );
    assert_eq!(st.current_revision.as_deref(), Some(good_rev.as_str()));
    assert_eq!(st.commanding.as_ref().map(|c| c.pod.as_str()), Some(good_pod.as_str()));
    assert!(
        event_count(&s.ns, "PreflightFailed", &slow_rev).await >= 1,
        "{:?}",
        events_of(&s.ns, "PreflightFailed").await
    );
    assert_eq!(event_count(&s.ns, "HandedOver", &format!("to {slow_rev}")).await, 0);
    exactly_one_commander(s, &name, &good_rev).await?;
    wait_for(
        Duration::from_secs(30),
        || async {
            Ok(mpc_pods(&s.ns, &name)
                .await?
                .iter()
                .all(|p| !p.name_any().ends_with(&slow_rev))
                .then_some(()))
        },
        || async { format!("the failed revision's pod to go\n{}", s.ns.describe().await) },
    )
    .await?;
    println!(
        "ROLLBACK: throttled revision {slow_rev}: pre-flight failed {:.1} s after the spec change: {message}",
        b_ended - b_started
    );
    windows.push(Window {
        what: format!("throttled revision {slow_rev} in pre-flight"),
        from_unix: b_started,
        to_unix: b_ended,
        max_gap_ms: JITTER_GAP_MS,
        switch: None,
        tag: "ROLLBACK",
        note: "no handover: the stable revision commands throughout".into(),
    });

    // b2. Fast but useless: clarabel at N = 400. Its solves run out of their time budget
    // and the controller falls back; with timing objectives loose enough to pass it (as
    // a user might set them for a slow solver), the control quality objectives must
    // catch it in pre-flight, and it never commands.
    let mut useless = good.clone();
    useless.spec.mpc.horizon = 400;
    useless.spec.mpc.solver.kind = QpSolverKind::Clarabel;
    useless.spec.slo.execution_p99 = Some(GoDuration::from_millis(1000));
    useless.spec.slo.uplink_p99 = Some(GoDuration::from_millis(1000));
    useless.spec.slo.deadline_miss_ratio = Some(1.0);
    let (useless_rev, u_started, u_ended, st, message) =
        preflight_fails(s, &name, &useless, "clarabel at N = 400", Duration::from_secs(120)).await?;
    assert!(
        message.contains("in shadow")
            && (message.contains("fallback ratio") || message.contains("solver-failure ratio"))
            && !message.contains("execution p99")
            && !message.contains("deadline-miss ratio"),
        "the quality objectives fail it, the timing ones pass: {message}"
    );
    assert_eq!(st.current_revision.as_deref(), Some(good_rev.as_str()));
    exactly_one_commander(s, &name, &good_rev).await?;
    println!(
        "ROLLBACK: clarabel N = 400 revision {useless_rev}: pre-flight failed {:.1} s after the spec change: {message}",
        u_ended - u_started
    );
    windows.push(Window {
        what: format!("clarabel N = 400 revision {useless_rev} in pre-flight"),
        from_unix: u_started,
        to_unix: u_ended,
        max_gap_ms: JITTER_GAP_MS,
        switch: None,
        tag: "ROLLBACK",
        note: "no handover: the stable revision commands throughout".into(),
    });

    // c. Revisions whose pod never runs fail on rollout.progressDeadline with the reason,
    // and the stable revision's pod commands throughout: a controller that cannot start
    // (its HTTP port is held by another process of the node: crash loop; a config it
    // would refuse is refused at admission now), an image the node does not have, a pod
    // no node can take.
    let crashing = with_horizon(&good, 90);
    let mut no_image = good.clone();
    no_image.spec.controller.image = "localhost/edge-mpc/controller:not-built".into();
    no_image.spec.controller.image_pull_policy = PullPolicy::Never;
    // (More CPU than the node has: a nodeSelector no node matches would leave the ROS
    // master pod, which takes the controller's placement when it is made, as it is.)
    let mut unschedulable = good.clone();
    let cpu = k8s_openapi::apimachinery::pkg::api::resource::Quantity("64".into());
    unschedulable.spec.controller.resources = Some(k8s_openapi::api::core::v1::ResourceRequirements {
        requests: Some(BTreeMap::from([("cpu".to_owned(), cpu)])),
        ..Default::default()
    });
    for (what, mut broken, expected) in [
        ("that crash-loops", crashing, &["exit code 2", "cannot listen"][..]),
        (
            "whose image is missing",
            no_image,
            &["ErrImageNeverPull", "not-built"][..],
        ),
        (
            "that no node can take",
            unschedulable,
            &["Unschedulable", "Insufficient cpu"][..],
        ),
    ] {
        broken.spec.rollout.progress_deadline = GoDuration::from_secs(15);
        // The crash loop: every slot but the commander's held by this process.
        let _held = if what == "that crash-loops" {
            let ports: Vec<u16> = (1..edge_mpc_operator::desired::SLOTS)
                .map(|slot| s.metrics_port + slot)
                .collect();
            Some(hold_node_ports(&ports)?)
        } else {
            None
        };
        let window = never_runs(s, &name, &broken, &good_rev, what, expected).await?;
        windows.push(window);
    }

    // d. A horizon change passes its pre-flight and takes command without a gap.
    let shorter = with_horizon(&good, 80);
    let (short_rev, d_started) = apply_revision(s, &shorter).await?;
    let st = wait_handed_over(s, &name, &short_rev, Duration::from_secs(90)).await?;
    let (at, note) = recorded_handover(s, &name, &st).await?;
    let h = st.last_handover.clone().expect("lastHandover");
    assert_eq!(
        (h.from.as_deref(), h.reason.as_str()),
        (Some(good_rev.as_str()), "Rollout")
    );
    let gap_event = events_of(&s.ns, "HandedOver").await;
    assert!(
        gap_event
            .iter()
            .any(|(n, _)| n.contains(&short_rev) && n.contains("gap between their commands") && n.contains("ms")),
        "{gap_event:?}"
    );
    assert!(event_count(&s.ns, "PreflightPassed", &short_rev).await >= 1);
    let previous = st.previous.clone().expect("status.previous");
    assert_eq!(
        (previous.revision.as_str(), previous.pod.as_str()),
        (good_rev.as_str(), good_pod.as_str())
    );
    let until = previous.until.as_ref().map(unix).expect("previous.until");
    println!(
        "HANDOVER: horizon 100 -> 80: spec change -> handover {:.1} s; {note}",
        at - d_started
    );
    windows.push(Window::around(
        "handover on a horizon change",
        at,
        HANDOVER_GAP_MS,
        "HANDOVER",
        note,
    ));
    // The previous pod stays in shadow for keepPrevious, then goes; it never commands.
    let deadline = Instant::now() + Duration::from_secs(60);
    let gone_at = loop {
        let reports = controller_reports(&s.ns, &name, s.node, s.metrics_port).await?;
        match reports.iter().find(|(p, _, _)| *p == good_pod) {
            Some((_, _, r)) => assert_ne!(r["role"], "active", "the previous pod took command: {r}"),
            None => break unix_now(),
        }
        anyhow::ensure!(
            Instant::now() < deadline,
            "the previous pod was not deleted after keepPrevious\n{}",
            s.ns.describe().await
        );
        tokio::time::sleep(Duration::from_millis(250)).await;
    };
    assert!(
        gone_at >= until - 1.0,
        "the previous pod went at {gone_at}, before keepPrevious ended at {until}"
    );
    println!(
        "HANDOVER: previous pod {good_pod} deleted {:.1} s after keepPrevious ended",
        gone_at - until
    );
    let st = wait_status(
        &s.ns,
        &name,
        "the new horizon to become stable",
        Duration::from_secs(60),
        |st| st.stable_revision.as_deref() == Some(short_rev.as_str()),
    )
    .await?;
    assert!(st.previous.is_none(), "{:?}", st.previous);
    exactly_one_commander(s, &name, &short_rev).await?;
    flight.check_flying()?;
    let quiet_from = unix_now();

    // e. A revision that passes its pre-flight (a shadow has no downlink) and breaches a
    // tight downlink objective once it commands and the downlink is delayed: command goes
    // back to the previous revision, kept in shadow, at once. Its analysis and
    // keepPrevious outlast the wait for the delay.
    println!(
        "ROLLBACK: phases a-d ended by flight time {:.0} s (phase e waits until {:.0} s)",
        flight.flight_time_at_most(),
        DELAY_AFTER_S - 35.0
    );
    anyhow::ensure!(
        flight.flight_time_at_most() < DELAY_AFTER_S - 25.0,
        "phases a-d took until flight time {:.0} s: no time for phase e's pre-flight before the downlink delay at {DELAY_AFTER_S} s",
        flight.flight_time_at_most()
    );
    while flight.flight_time_at_most() < DELAY_AFTER_S - 35.0 {
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    let mut tight = with_horizon(&shorter, 90);
    tight.spec.slo.downlink_p99 = Some(GoDuration::from_millis(25));
    tight.spec.rollout.analysis = GoDuration::from_secs(90);
    tight.spec.rollout.keep_previous = Some(GoDuration::from_secs(90));
    windows.push(Window {
        what: "no rollout (for comparison)".into(),
        from_unix: quiet_from,
        to_unix: unix_now(),
        max_gap_ms: JITTER_GAP_MS,
        switch: None,
        tag: "HANDOVER",
        note: "one commander, nothing changes".into(),
    });
    let (tight_rev, e_started) = apply_revision(s, &tight).await?;
    let st = wait_handed_over(s, &name, &tight_rev, Duration::from_secs(60)).await?;
    let (e_at, note) = recorded_handover(s, &name, &st).await?;
    anyhow::ensure!(
        e_at - flight.spawned_unix_s < DELAY_AFTER_S - 1.0,
        "revision {tight_rev} took command at flight time {:.1} s or later, after the downlink delay began",
        e_at - flight.spawned_unix_s
    );
    assert!(event_count(&s.ns, "PreflightPassed", &tight_rev).await >= 1);
    println!(
        "HANDOVER: horizon 80 -> 90, downlinkP99 25ms: spec change -> handover {:.1} s; {note}",
        e_at - e_started
    );
    windows.push(Window::around(
        "handover to the revision that will breach",
        e_at,
        HANDOVER_GAP_MS,
        "HANDOVER",
        note,
    ));
    let st = wait_status(
        &s.ns,
        &name,
        "the hand-back after the downlink breach",
        Duration::from_secs(120),
        |st| {
            st.last_rollback.as_ref().is_some_and(|r| r.from == tight_rev)
                && st
                    .last_handover
                    .as_ref()
                    .is_some_and(|h| h.to == short_rev && h.completed_at.is_some())
        },
    )
    .await?;
    println!("{}", serde_json::to_string_pretty(&st)?);
    let rb = st.last_rollback.clone().expect("lastRollback");
    let h = st.last_handover.clone().expect("lastHandover");
    assert_eq!(
        (rb.from.as_str(), rb.to.as_str()),
        (tight_rev.as_str(), short_rev.as_str())
    );
    assert_eq!(h.reason, "Rollback");
    assert_eq!(h.from.as_deref(), Some(tight_rev.as_str()));
    assert!(
        rb.message.contains("downlink") && rb.message.contains(" > "),
        "{}",
        rb.message
    );
    assert_eq!(st.failed_revision.as_deref(), Some(tight_rev.as_str()));
    assert_eq!(st.stable_revision.as_deref(), Some(short_rev.as_str()));
    assert!(has_condition(&st, "RolledBack", "True"), "{st:#?}");
    assert!(
        event_count(&s.ns, "RolledBack", &tight_rev).await >= 1,
        "{:?}",
        events_of(&s.ns, "RolledBack").await
    );
    let (back_at, note) = recorded_handover(s, &name, &st).await?;
    let breach = rb.breach_started_at.as_ref().map_or(f64::NAN, unix);
    println!(
        "ROLLBACK: downlink breach of {tight_rev}: first failed evaluation -> handed back {:.1} s; {note}",
        back_at - breach
    );
    windows.push(Window::around(
        "hand-back after the downlink breach",
        back_at,
        HANDOVER_GAP_MS,
        "ROLLBACK",
        note,
    ));
    // The delay applies to the stable revision too: it breaches the same objective, and
    // with nothing to roll back to the operator says so and keeps it commanding.
    wait_for(
        Duration::from_secs(30),
        || async { Ok((event_count(&s.ns, "LatencySLOBreached", &short_rev).await >= 1).then_some(())) },
        || async {
            format!(
                "the stable revision's own breach to be reported\n{}",
                s.ns.describe().await
            )
        },
    )
    .await?;
    let st = s.ns.status(&name).await?;
    assert!(has_condition(&st, "Degraded", "True"), "{st:#?}");
    assert!(
        condition(&st, "Degraded").is_some_and(|c| c.reason == "LatencySLOBreached"),
        "{st:#?}"
    );
    assert_eq!(
        st.current_revision.as_deref(),
        Some(short_rev.as_str()),
        "the stable revision flies on"
    );
    println!("{:?}", events_of(&s.ns, "LatencySLOBreached").await);
    exactly_one_commander(s, &name, &short_rev).await?;
    tokio::time::sleep(Duration::from_secs(5)).await;
    let report = flight.report.clone();
    let summary = flight.stop().await?;
    println!("flight: {summary}");

    let mut failures = check_windows(&report, &windows)?;
    let errors = axis_errors(&report)?;
    let takeoff = num(&summary, "takeoff_s");
    let (worst, rows) = max_axis_error(&errors, takeoff, f64::INFINITY);
    println!("ROLLBACK: max axis error after take-off over the whole flight {worst:.3} m ({rows} rows)");
    if worst >= TOLERANCE_M {
        failures.push(format!("the UAV strayed {worst} m from the circle"));
    }
    let g = &summary["command_gaps"];
    let max = num(g, "max_gap_ms");
    println!(
        "ROLLBACK: the whole flight: largest command gap {max:.1} ms, {} gaps over 1.5 periods; the downlink delay began at flight time {DELAY_AFTER_S} s, revision {tight_rev} was handed back {:.2} s later",
        g["long_gaps"],
        back_at - flight_start(&report)? - DELAY_AFTER_S
    );
    if !within(max, AUTOPILOT_TIMEOUT_MS) {
        failures.push(format!("a command gap of {max} ms reached the autopilot's timeout"));
    }
    assert!(failures.is_empty(), "{failures:#?}");
    Ok(())
}

/// The fault flights' start: a stable revision of the circle with objectives a machine
/// loaded by other builds meets (these flights are about who commands, not the SLOs: no
/// pre-flight may fail and no revision roll back in the middle of a case), the simulator
/// flying (its report under `label`), and the revision stable.
async fn fly_stable_for_faults(s: &Setup, label: &str) -> anyhow::Result<(MpcController, String, UavFlight)> {
    fly_stable_for_faults_with(s, label, &[]).await
}

/// [`fly_stable_for_faults`] with more arguments for the simulator.
async fn fly_stable_for_faults_with(
    s: &Setup,
    label: &str,
    sim_args: &[&str],
) -> anyhow::Result<(MpcController, String, UavFlight)> {
    let mut good = stable_config(s, 5, 8, 5)?;
    good.spec.rollout.auto_rollback = false;
    good.spec.slo.execution_p99 = Some(GoDuration::from_millis(50));
    good.spec.slo.uplink_p99 = Some(GoDuration::from_millis(100));
    good.spec.slo.deadline_miss_ratio = Some(0.25);
    let name = good.name_any();
    let (rev, _) = apply_revision(s, &good).await?;
    let live = wait_condition(&s.ns, &name, "Ready", "True", READY_TIMEOUT).await?;
    let uri = live
        .status
        .as_ref()
        .and_then(|st| st.ros_master_uri.clone())
        .unwrap_or_else(|| format!("http://{}:{}/", s.node, s.master_port));
    let flight = UavFlight::start(
        &uri,
        SocketAddr::new(s.node, s.metrics_port),
        &flight_report_dir(label),
        &[&["--trajectory", "circle", "--seed", "7"], sim_args].concat(),
    )?;
    wait_status(
        &s.ns,
        &name,
        "the first revision to become stable",
        Duration::from_secs(90),
        |st| st.stable_revision.as_deref() == Some(rev.as_str()),
    )
    .await?;
    Ok((good, rev, flight))
}

#[tokio::test]
async fn faults_during_handovers_leave_exactly_one_commander() -> anyhow::Result<()> {
    let Some(s) = setup("faults").await? else {
        return Ok(());
    };
    faults(&s).await
}

async fn faults(s: &Setup) -> anyhow::Result<()> {
    let mut operator = OperatorProcess::start(&s.ns.name, "faults")?;
    let (good, rev0, flight) = fly_stable_for_faults(s, "faults").await?;
    let name = good.name_any();
    let mut windows: Vec<Window> = Vec::new();
    exactly_one_commander(s, &name, &rev0).await?;

    // f. The operator SIGKILLed in the middle of a pre-flight: the next one carries on
    // with it (same start), and hands over once.
    let spec1 = with_horizon(&good, 90);
    let (rev1, started1) = apply_revision(s, &spec1).await?;
    let mid = wait_status(
        &s.ns,
        &name,
        "a pre-flight with passing evaluations",
        Duration::from_secs(60),
        |st| {
            st.preflight
                .as_ref()
                .is_some_and(|p| p.revision == rev1 && p.phase == "Analyzing" && p.passed >= 2)
        },
    )
    .await?;
    let pf = mid.preflight.clone().expect("preflight");
    let handovers = mid.handovers;
    operator.kill()?;
    tokio::time::sleep(Duration::from_secs(2)).await;
    let mut operator = OperatorProcess::start(&s.ns.name, "faults")?;
    let after = wait_status(
        &s.ns,
        &name,
        "the pre-flight to go on after the restart",
        Duration::from_secs(60),
        |st| {
            st.preflight
                .as_ref()
                .is_some_and(|p| p.revision == rev1 && p.passed > pf.passed)
                || st.last_handover.as_ref().is_some_and(|h| h.to == rev1)
        },
    )
    .await?;
    if let Some(p) = after.preflight.as_ref().filter(|p| p.revision == rev1) {
        assert_eq!(
            p.started_at, pf.started_at,
            "the pre-flight went on, it did not start again"
        );
    }
    let st = wait_handed_over(s, &name, &rev1, Duration::from_secs(60)).await?;
    assert_eq!(st.handovers, handovers + 1, "one handover");
    assert_eq!(event_count(&s.ns, "PreflightStarted", &rev1).await, 1, "one pre-flight");
    assert_eq!(event_count(&s.ns, "HandedOver", &format!("to {rev1}")).await, 1);
    let (at, note) = recorded_handover(s, &name, &st).await?;
    println!(
        "HANDOVER: operator SIGKILLed mid-pre-flight: spec change -> handover {:.1} s; {note}",
        at - started1
    );
    windows.push(Window::around(
        "handover after an operator SIGKILL mid-pre-flight",
        at,
        HANDOVER_GAP_MS,
        "HANDOVER",
        note,
    ));

    // g. The operator aborting after it recorded the handover, and after it sent the
    // takeover: the next one finds exactly one commander and records the handover once.
    let mut last = spec1;
    for (point, horizon) in [("handover-recorded", 80), ("takeover-sent", 70)] {
        anyhow::ensure!(operator.terminate()?, "the operator did not stop cleanly");
        let mut failing =
            OperatorProcess::start_with_env(&s.ns.name, "faults", &[("EDGE_MPC_OPERATOR_FAILPOINT", point)])?;
        let before = s.ns.status(&name).await?;
        let spec = with_horizon(&last, horizon);
        let (rev, started) = apply_revision(s, &spec).await?;
        let exit = failing.wait_exit(Duration::from_secs(90)).await?;
        anyhow::ensure!(
            exit.is_some_and(|e| !e.success()),
            "the operator did not abort at {point}: {exit:?}\n{}",
            failing.log_text()
        );
        let crashed = s.ns.status(&name).await?;
        let recorded = crashed.handover.clone();
        assert!(
            recorded.as_ref().is_some_and(|h| h.to == rev && h.term > before.term),
            "the handover is in the status before the call: {recorded:?}"
        );
        operator = OperatorProcess::start(&s.ns.name, "faults")?;
        let st = wait_handed_over(s, &name, &rev, Duration::from_secs(60)).await?;
        assert_eq!(st.handovers, before.handovers + 1, "the handover is recorded once");
        assert_eq!(event_count(&s.ns, "HandedOver", &format!("to {rev}")).await, 1);
        let (at, note) = recorded_handover(s, &name, &st).await?;
        println!(
            "HANDOVER: operator aborted at {point}: spec change -> handover {:.1} s; {note}",
            at - started
        );
        windows.push(Window::around(
            &format!("handover with the operator aborted at {point}"),
            at,
            HANDOVER_GAP_MS,
            "HANDOVER",
            note,
        ));
        last = spec;
    }
    let rev3 = edge_mpc_operator::desired::revision(&last).hash;

    // h. The incoming controller aborts after the outgoing yielded: the outgoing reclaims.
    let (outgoing_pod, report) = exactly_one_commander(s, &name, &rev3).await?;
    let term_before = report["term"].as_u64().unwrap_or(0);
    apply(&s.ns, &with_failpoint(&last, Some("takeover-after-yield"))).await?;
    let spec4 = with_failpoint(&with_horizon(&last, 60), Some("takeover-after-yield"));
    let (rev4, _) = apply_revision(s, &spec4).await?;
    let reclaimed_at = wait_for(
        Duration::from_secs(90),
        || async {
            let reports = controller_reports(&s.ns, &name, s.node, s.metrics_port).await?;
            Ok(reports
                .iter()
                .find(|(p, _, _)| *p == outgoing_pod)
                .and_then(|(_, _, r)| handover_at(r, "reclaimed", term_before + 1)))
        },
        || async { format!("the outgoing controller to reclaim command\n{}", s.ns.describe().await) },
    )
    .await?;
    let st = s.ns.status(&name).await?;
    exactly_one_commander(s, &name, &rev3).await?;
    assert_ne!(st.current_revision.as_deref(), Some(rev4.as_str()));
    let refused = events_of(&s.ns, "HandoverRefused").await;
    assert!(refused.iter().any(|(n, _)| n.contains(&rev4)), "{refused:?}");
    println!("HANDOVER: incoming {rev4} aborted after the yield: {outgoing_pod} reclaimed; {refused:?}");
    windows.push(Window::around(
        "reclaim after the incoming aborted",
        reclaimed_at,
        RECLAIM_GAP_MS,
        "HANDOVER",
        format!("outgoing {outgoing_pod} reclaimed"),
    ));

    // i. The outgoing controller aborts before it answers the yield: the incoming takes
    // command by silence. The commander must have been made with the failpoint, so a
    // normal handover to it comes first.
    let spec5 = with_failpoint(&with_horizon(&last, 85), Some("yield-before-answer"));
    apply(&s.ns, &with_failpoint(&last, Some("yield-before-answer"))).await?;
    let (rev5, started5) = apply_revision(s, &spec5).await?;
    let st = wait_handed_over(s, &name, &rev5, Duration::from_secs(90)).await?;
    let (at, note) = recorded_handover(s, &name, &st).await?;
    println!(
        "HANDOVER: a normal handover (to a pod with yield-before-answer): spec change -> handover {:.1} s; {note}",
        at - started5
    );
    windows.push(Window::around(
        "handover to the pod that will abort",
        at,
        HANDOVER_GAP_MS,
        "HANDOVER",
        note,
    ));
    let spec6 = with_failpoint(&with_horizon(&last, 95), None);
    apply(&s.ns, &with_failpoint(&spec5, None)).await?;
    let (rev6, started6) = apply_revision(s, &spec6).await?;
    let st = wait_handed_over(s, &name, &rev6, Duration::from_secs(90)).await?;
    let h = st.last_handover.clone().expect("lastHandover");
    assert_eq!(h.how.as_deref(), Some("silence"), "{h:?}");
    let (at, note) = recorded_handover(s, &name, &st).await?;
    println!(
        "HANDOVER: outgoing {rev5} aborted before its yield answer: spec change -> handover {:.1} s; {note}",
        at - started6
    );
    windows.push(Window::around(
        "takeover by silence after the outgoing aborted",
        at,
        SILENCE_GAP_MS,
        "HANDOVER",
        note,
    ));
    exactly_one_commander(s, &name, &rev6).await?;
    tokio::time::sleep(Duration::from_secs(2)).await;
    exactly_one_commander(s, &name, &rev6).await?;

    let report = flight.report.clone();
    let summary = flight.stop().await?;
    println!("flight: {summary}");
    let mut failures = check_windows(&report, &windows)?;
    let g = &summary["command_gaps"];
    println!(
        "HANDOVER: fault flight: largest command gap {:.1} ms, {} gaps over 1.5 periods; max axis error per axis {} m",
        num(g, "max_gap_ms"),
        g["long_gaps"],
        summary["max_error_axis_m"]
    );
    if !within(num(g, "max_gap_ms"), AUTOPILOT_TIMEOUT_MS) {
        failures.push(format!("a command gap reached the autopilot's timeout: {g}"));
    }
    assert!(failures.is_empty(), "{failures:#?}");
    drop(operator);
    Ok(())
}

/// The restart path without a standby: the commanding controller's process killed with
/// SIGKILL (an OOM kill, a crash). The kubelet restarts its container, which comes back in
/// shadow like every pod the operator made, finds the record of its last command on the
/// pod's memory-backed volume, and takes command back by itself once it has the UAV's
/// state and the topic is silent, without waiting for its readiness probe and the
/// operator. Meanwhile the UAV gets no command: this is the gap the hot standby is for,
/// measured here on the UAV's side (`RESTART:`).
#[tokio::test]
async fn a_killed_controller_without_a_standby_commands_again_after_its_restart() -> anyhow::Result<()> {
    let Some(s) = setup("restart").await? else {
        return Ok(());
    };
    let _operator = OperatorProcess::start(&s.ns.name, "restart")?;
    let (good, rev, flight) = fly_stable_for_faults(&s, "restart").await?;
    let name = good.name_any();
    let (pod, _) = exactly_one_commander(&s, &name, &rev).await?;
    let slot: u16 = mpc_pods(&s.ns, &name)
        .await?
        .iter()
        .find(|p| p.name_any() == pod)
        .and_then(|p| p.labels().get("edgempc.io/slot").and_then(|v| v.parse().ok()))
        .ok_or_else(|| anyhow::anyhow!("the commanding pod {pod} has no slot label"))?;
    let pid = listening_pid(s.metrics_port + slot)?;
    let killed_at = unix_now();
    let killed = std::process::Command::new("kill")
        .args(["-KILL", &pid.to_string()])
        .status()?;
    anyhow::ensure!(killed.success(), "kill -KILL {pid}");

    // The same pod, its container restarted, commands again.
    wait_status(
        &s.ns,
        &name,
        "the restarted controller to command",
        Duration::from_secs(60),
        |st| {
            st.controller.as_ref().is_some_and(|c| c.restarts >= 1)
                && st.commanding.as_ref().is_some_and(|c| c.pod == pod)
        },
    )
    .await?;
    let (again, report) = exactly_one_commander(&s, &name, &rev).await?;
    assert_eq!(again, pod, "the restarted pod commands, no other was made");
    assert_eq!(
        report["last_handover"]["how"], "resumed",
        "it took command back by itself, from its command record: {report}"
    );
    assert!(
        event_count(&s.ns, "Resumed", "took command back by itself").await >= 1,
        "no Resumed Event"
    );
    // Long enough to fly back onto the circle from where the failsafe let it coast.
    tokio::time::sleep(Duration::from_secs(20)).await;
    exactly_one_commander(&s, &name, &rev).await?;

    let report = flight.report.clone();
    let summary = flight.stop().await?;
    let started = flight_start(&report)?;
    let at = killed_at - started;
    let gaps = command_gaps(&report, at - AROUND_S, at + 30.0)?;
    let gap_ms = num(&gaps, "max_gap_ms");
    let errors = axis_errors(&report)?;
    let (during, _) = max_axis_error(&errors, at, at + 10.0);
    let end = num(&summary, "duration_s");
    let (last10, rows) = max_axis_error(&errors, end - 10.0, end);
    println!(
        "RESTART: controller SIGKILLed, no standby: the UAV got no command for {gap_ms:.0} ms (the kubelet restarts \
         the container, which takes command back by itself from its command record); failsafe engaged {} times; \
         largest axis error in the 10 s after the kill {during:.2} m, in the last 10 s {last10:.3} m; seq: {} \
         regressions, {} duplicates",
        summary["failsafe_engagements"], gaps["seq_regressions"], gaps["seq_duplicates"]
    );
    // A real gap (the process was dead), command came back, and its seq went on above
    // everything it had sent.
    assert!(gap_ms > 100.0, "no gap at the UAV after the kill: {gaps}");
    assert_eq!(
        (num(&gaps, "seq_regressions"), num(&gaps, "seq_duplicates")),
        (0.0, 0.0),
        "the resumed seq: {gaps}"
    );
    assert!(
        num(&gaps, "arrivals") > 1000.0,
        "too few commands after the restart: {gaps}"
    );
    assert!(
        rows > 500 && within(last10, TOLERANCE_M),
        "back on the circle: {last10} m over {rows} rows"
    );
    Ok(())
}

/// The most a failover's gap at the UAV may be: `failoverAfter` (30 ms), the step that
/// sees the silence (up to a period), and a loaded machine's scheduling (the same 20 ms of
/// slack as [`RECLAIM_GAP_MS`], a silence of 3 periods too).
const FAILOVER_GAP_MS: f64 = 30.0 + PERIOD_MS + 20.0;

/// One fault of the active controller in [`a_hot_standby_takes_command_when_the_active_dies_or_hangs`].
#[derive(Clone, Copy, Debug)]
enum Fault {
    /// kill -9 of its process.
    Kill,
    /// `kubectl delete pod --grace-period=0 --force`.
    ForceDelete,
    /// SIGSTOP for 2 s, then SIGCONT.
    Pause,
    /// kill -9 while the operator is dead; the operator starts again after the failover.
    KillWithoutOperator,
}

/// The standby pod, once the status says it is armed.
async fn armed_standby(s: &Setup, name: &str, not: &str) -> anyhow::Result<MpcControllerStatus> {
    wait_status(
        &s.ns,
        name,
        "an armed standby (StandbyReady True)",
        Duration::from_secs(90),
        |st| {
            has_condition(st, "StandbyReady", "True")
                && st
                    .standby
                    .as_ref()
                    .is_some_and(|b| b.armed && b.pod.as_deref() != Some(not))
        },
    )
    .await
}

/// With `standby.enabled`, each fault of the commanding controller in one flight: the
/// armed standby takes command by itself within [`FAILOVER_GAP_MS`] at the UAV, the seq
/// never goes back (the old commander never commands again), the operator records the
/// failover and makes a new standby, and the UAV stays on the circle. `FAILOVER:` lines.
#[tokio::test]
async fn a_hot_standby_takes_command_when_the_active_dies_or_hangs() -> anyhow::Result<()> {
    let Some(s) = setup("failover").await? else {
        return Ok(());
    };
    let mut operator = OperatorProcess::start(&s.ns.name, "failover")?;
    let (mut good, rev, flight) = fly_stable_for_faults(&s, "failover").await?;
    let name = good.name_any();
    good.spec.standby.enabled = true;
    apply(&s.ns, &good).await?;
    let mut faults_at = Vec::new();
    let mut st = armed_standby(&s, &name, "").await?;
    let all = [
        Fault::Kill,
        Fault::ForceDelete,
        Fault::Pause,
        Fault::KillWithoutOperator,
    ];
    for (i, fault) in all.into_iter().enumerate() {
        let (active, _) = exactly_one_commander(&s, &name, &rev).await?;
        let standby = st.standby.as_ref().and_then(|b| b.pod.clone()).unwrap_or_default();
        assert_ne!(active, standby);
        let pods = mpc_pods(&s.ns, &name).await?;
        let slot: u16 = pods
            .iter()
            .find(|p| p.name_any() == active)
            .and_then(|p| p.labels().get("edgempc.io/slot").and_then(|v| v.parse().ok()))
            .ok_or_else(|| anyhow::anyhow!("the commanding pod {active} has no slot label"))?;
        let port = s.metrics_port + slot;
        let pid = listening_pid(port)?;
        if let Fault::KillWithoutOperator = fault {
            operator.kill()?;
        }
        let at = unix_now();
        match fault {
            Fault::Kill | Fault::KillWithoutOperator => {
                let ok = std::process::Command::new("kill")
                    .args(["-KILL", &pid.to_string()])
                    .status()?;
                anyhow::ensure!(ok.success(), "kill -KILL {pid}");
            }
            Fault::ForceDelete => {
                kubectl(&[
                    "-n",
                    &s.ns.name,
                    "delete",
                    "pod",
                    &active,
                    "--grace-period=0",
                    "--force",
                ])?;
            }
            Fault::Pause => {
                let ok = std::process::Command::new("kill")
                    .args(["-STOP", &pid.to_string()])
                    .status()?;
                anyhow::ensure!(ok.success(), "kill -STOP {pid}");
            }
        }
        if let Fault::KillWithoutOperator = fault {
            // No operator: the standby takes command by itself, as its own status says.
            wait_for(
                Duration::from_secs(10),
                || async {
                    let reports = controller_reports(&s.ns, &name, s.node, s.metrics_port).await?;
                    Ok(reports
                        .iter()
                        .any(|(p, _, r)| *p == standby && r["role"] == "active" && r["last_failover"].is_object())
                        .then_some(()))
                },
                || async {
                    format!(
                        "{standby} to take command without the operator\n{}",
                        s.ns.describe().await
                    )
                },
            )
            .await?;
            tokio::time::sleep(Duration::from_secs(1)).await;
            operator = OperatorProcess::start(&s.ns.name, "failover")?;
        }
        let failed_over = wait_status(
            &s.ns,
            &name,
            "the failover in the status",
            Duration::from_secs(30),
            |st| st.failovers == i as u64 + 1 && st.commanding.as_ref().is_some_and(|c| c.pod == standby),
        )
        .await?;
        let mut paused_commands = None;
        if let Fault::Pause = fault {
            tokio::time::sleep(Duration::from_secs(2).saturating_sub(Duration::from_secs_f64(unix_now() - at))).await;
            let ok = std::process::Command::new("kill")
                .args(["-CONT", &pid.to_string()])
                .status()?;
            anyhow::ensure!(ok.success(), "kill -CONT {pid}");
            tokio::time::sleep(Duration::from_secs(1)).await;
            let (_, body) = http(SocketAddr::new(s.node, port), "GET", "/status", "application/json", "").await?;
            let r: Value = serde_json::from_str(&body)?;
            paused_commands = Some(r["counters"]["commands_total"].clone());
            assert_eq!(r["role"], "shadow", "the resumed commander is fenced: {r}");
            // Which check stops it is a race after SIGCONT, and both are safe: its own step
            // sees the gap and it listens before publishing (a stall, then fenced; also the
            // step it was stopped in, checked again before its command goes out), or the
            // new commander's later seq is read first (fenced, no stall).
            // That it published nothing is shown at the UAV (no seq regression below).
            let (stalls, fenced) = (&r["counters"]["stalls_total"], &r["counters"]["fenced_total"]);
            assert!(
                fenced.as_u64() >= Some(1) && stalls.as_u64() <= Some(1),
                "the resumed commander saw the new one (fenced {fenced}, stalls {stalls}): {r}"
            );
            tokio::time::sleep(Duration::from_secs(1)).await;
            let (_, body) = http(SocketAddr::new(s.node, port), "GET", "/status", "application/json", "").await?;
            let again: Value = serde_json::from_str(&body)?;
            assert_eq!(
                Some(again["counters"]["commands_total"].clone()),
                paused_commands,
                "the resumed commander published again"
            );
        }
        let f = failed_over
            .last_failover
            .clone()
            .unwrap_or_else(|| panic!("no lastFailover"));
        assert_eq!(
            (f.to_pod.as_str(), f.from_pod.as_deref()),
            (standby.as_str(), Some(active.as_str()))
        );
        st = armed_standby(&s, &name, &standby).await?;
        exactly_one_commander(&s, &name, &rev).await?;
        println!(
            "FAILOVER: {fault:?} of {active}: {standby} took command at term {} after {:.1} ms of silence \
             (its gap {:.1} ms); new standby {} armed {:.1} s after the fault{}",
            f.term,
            f.silence_ms,
            f.gap_ms.unwrap_or(f64::NAN),
            st.standby.as_ref().and_then(|b| b.pod.clone()).unwrap_or_default(),
            unix_now() - at,
            paused_commands.map_or(String::new(), |c| format!(
                "; the resumed one published nothing after {c} commands"
            ))
        );
        // The first command's stamp, to the nanosecond (the status' times are in seconds).
        let reports = controller_reports(&s.ns, &name, s.node, s.metrics_port).await?;
        let (_, _, report) = reports
            .iter()
            .find(|(p, _, _)| *p == standby)
            .ok_or_else(|| anyhow::anyhow!("{standby} sent no status"))?;
        let record = serde_json::from_value::<edge_mpc_controller::status::StatusReport>(report.clone())?
            .last_failover
            .ok_or_else(|| anyhow::anyhow!("{standby} reports no last_failover"))?;
        faults_at.push((fault, at, record));
    }
    let events = event_count(&s.ns, "FailedOver", "took command by itself").await;
    // The UAV flies on the circle to the end.
    tokio::time::sleep(Duration::from_secs(5)).await;
    exactly_one_commander(&s, &name, &rev).await?;
    let report = flight.report.clone();
    let summary = flight.stop().await?;
    let started = flight_start(&report)?;
    let errors = axis_errors(&report)?;
    let arrived = arrivals(&report)?;
    let mut worst = 0.0f64;
    for (fault, at, record) in &faults_at {
        let t = at - started;
        let (first_seq, last_seen) = (u64::from(record.first_seq), u64::from(record.last_seen_seq));
        let switch = switch_at(&arrived, record.at_ns as f64 / 1e9)
            .ok_or_else(|| anyhow::anyhow!("{fault:?}: no switch at the UAV"))?;
        let gaps = command_gaps(&report, t - AROUND_S, t + 3.0)?;
        let gap_ms = num(&gaps, "max_gap_ms");
        let (during, _) = max_axis_error(&errors, t, t + 5.0);
        println!(
            "FAILOVER: {fault:?}: at the UAV the switch's gap {:.1} ms (seq {} -> {}), {:.0} ms after the fault; \
             largest gap within 3 s {gap_ms:.1} ms, seq regressions {}, duplicates {}; largest axis error in the \
             5 s after it {during:.3} m",
            switch.gap_ms,
            switch.seq_before,
            switch.seq_after,
            (switch.t - t) * 1e3,
            gaps["seq_regressions"],
            gaps["seq_duplicates"]
        );
        // The silent periods are skipped after the highest seq the standby had seen. The
        // UAV may have had one command more, or one less: a commander killed between the
        // writes to its subscribers (one link after the other) reached only the first.
        assert!(
            switch.gap_ms <= FAILOVER_GAP_MS
                && switch.seq_after == first_seq
                && first_seq > last_seen + 3
                && (last_seen.saturating_sub(1)..=last_seen + 1).contains(&switch.seq_before),
            "{fault:?}: {switch:?}, the standby's first seq {first_seq} after {last_seen}"
        );
        assert!(
            gap_ms <= JITTER_GAP_MS,
            "{fault:?}: a gap of {gap_ms} ms at the UAV: {gaps}"
        );
        assert_eq!(
            (num(&gaps, "seq_regressions"), num(&gaps, "seq_duplicates")),
            (0.0, 0.0),
            "{fault:?}: two commanders at the UAV: {gaps}"
        );
        worst = worst.max(during);
    }
    assert!(within(worst, TOLERANCE_M), "the UAV left the circle by {worst} m");
    assert_eq!(
        num(&summary, "failsafe_engagements"),
        0.0,
        "the autopilot never lost its commands: {summary}"
    );
    assert!(events >= 4, "FailedOver Events: {events}");
    Ok(())
}

/// What every MPC pod of `name` reports, by a counter: (pod, value).
async fn counter_of(s: &Setup, name: &str, counter: &str) -> anyhow::Result<Vec<(String, u64)>> {
    Ok(controller_reports(&s.ns, name, s.node, s.metrics_port)
        .await?
        .into_iter()
        .map(|(p, _, r)| (p, r["counters"][counter].as_u64().unwrap_or(0)))
        .collect())
}

/// The ROS master pod deleted mid-flight, with the simulator registering once like a
/// roscpp or rospy node (it never registers again with the new master): the flight goes
/// on over the links; the controllers register the UAV's publisher and subscriber again
/// with the new master, so that a pod made afterwards meets the UAV: a failover, whose
/// new standby is made after the restart, a handover to a new revision, pre-flown on the
/// UAV's state and taking command of it, and a rollback of a revision that breaches once
/// it commands. `MASTER:` lines.
#[tokio::test]
async fn a_deleted_ros_master_leaves_the_uav_flying_and_reachable_by_new_pods() -> anyhow::Result<()> {
    let Some(s) = setup("master").await? else {
        return Ok(());
    };
    let _operator = OperatorProcess::start(&s.ns.name, "master")?;
    let (mut good, rev, flight) = fly_stable_for_faults_with(&s, "master", &["--register-once"]).await?;
    let name = good.name_any();
    good.spec.standby.enabled = true;
    apply(&s.ns, &good).await?;
    let st = armed_standby(&s, &name, "").await?;
    let standby = st.standby.as_ref().and_then(|b| b.pod.clone()).unwrap_or_default();
    // Long enough for every controller to have read who uses its topics.
    tokio::time::sleep(Duration::from_secs(2)).await;

    let master_pod = format!("{name}-rosmaster");
    let deleted = unix_now();
    kubectl(&["-n", &s.ns.name, "delete", "pod", &master_pod, "--wait=true"])?;
    let restored = wait_for(
        Duration::from_secs(90),
        || async {
            let c = counter_of(&s, &name, "peer_registrations_restored_total").await?;
            let total: u64 = c.iter().map(|(_, v)| v).sum();
            Ok((total >= 2).then_some(c))
        },
        || async { format!("the controllers to register the UAV again\n{}", s.ns.describe().await) },
    )
    .await?;
    let back = unix_now();
    let state = ros_master_system_state(SocketAddr::new(s.node, s.master_port)).await?;
    assert!(
        state.contains("uav_sim_"),
        "the new master knows the UAV again: {state}"
    );
    println!(
        "MASTER: the ROS master pod deleted; the controllers registered the UAV again {:.1} s later: {restored:?}",
        back - deleted
    );
    exactly_one_commander(&s, &name, &rev).await?;

    // A failover: the new standby is made after the restart and must meet the UAV.
    let (active, _) = exactly_one_commander(&s, &name, &rev).await?;
    let slot: u16 = mpc_pods(&s.ns, &name)
        .await?
        .iter()
        .find(|p| p.name_any() == active)
        .and_then(|p| p.labels().get("edgempc.io/slot").and_then(|v| v.parse().ok()))
        .ok_or_else(|| anyhow::anyhow!("no slot label on {active}"))?;
    let pid = listening_pid(s.metrics_port + slot)?;
    let killed = unix_now();
    let ok = std::process::Command::new("kill")
        .args(["-KILL", &pid.to_string()])
        .status()?;
    anyhow::ensure!(ok.success(), "kill -KILL {pid}");
    wait_status(&s.ns, &name, "the failover", Duration::from_secs(30), |st| {
        st.failovers == 1 && st.commanding.as_ref().is_some_and(|c| c.pod == standby)
    })
    .await?;
    // Armed means its UAV state arrives: the restarted controller met the UAV's publisher.
    let st = armed_standby(&s, &name, &standby).await?;
    println!(
        "MASTER: after the restart, a failover to {standby}; its new standby {} is armed on the UAV's state",
        st.standby.as_ref().and_then(|b| b.pod.clone()).unwrap_or_default()
    );

    // A handover to a new revision, pre-flown after the restart.
    let (rev2, changed) = apply_revision(&s, &with_horizon(&good, 80)).await?;
    let st = wait_handed_over(&s, &name, &rev2, Duration::from_secs(120)).await?;
    let (switched, note) = recorded_handover(&s, &name, &st).await?;
    println!(
        "MASTER: handover after the restart, {:.1} s after the spec change: {note}",
        switched - changed
    );
    exactly_one_commander(&s, &name, &rev2).await?;
    wait_status(&s.ns, &name, "revision 2 stable", Duration::from_secs(60), |st| {
        st.stable_revision.as_deref() == Some(rev2.as_str())
    })
    .await?;

    // A rollback: a revision that passes its pre-flight (a shadow has no downlink) and
    // breaches a downlink objective no link meets once it commands, handed back.
    let mut bad = with_horizon(&good, 70);
    bad.spec.rollout.auto_rollback = true;
    bad.spec.slo.downlink_p99 = Some(GoDuration(Duration::from_micros(1)));
    let (rev3, _) = apply_revision(&s, &bad).await?;
    wait_handed_over(&s, &name, &rev3, Duration::from_secs(120)).await?;
    let st = wait_status(
        &s.ns,
        &name,
        "the rollback to revision 2",
        Duration::from_secs(120),
        |st| {
            st.last_rollback
                .as_ref()
                .is_some_and(|r| r.from == rev3 && r.to == rev2)
                && st.current_revision.as_deref() == Some(rev2.as_str())
        },
    )
    .await?;
    let (back_at, note) = recorded_handover(&s, &name, &st).await?;
    println!("MASTER: rollback after the restart: {note}");
    tokio::time::sleep(Duration::from_secs(3)).await;
    exactly_one_commander(&s, &name, &rev2).await?;

    let report = flight.report.clone();
    let summary = flight.stop().await?;
    let started = flight_start(&report)?;
    let arrived = arrivals(&report)?;
    let after_switch = arrived.iter().filter(|a| a.stamp >= switched - 0.000_5).count();
    let windows = [
        ("master deleted", deleted - started, back - started + 2.0),
        ("failover", killed - started - AROUND_S, killed - started + 3.0),
        ("handover", switched - started - AROUND_S, switched - started + 3.0),
        ("rollback", back_at - started - AROUND_S, back_at - started + 3.0),
    ];
    for (what, from, to) in windows {
        let gaps = command_gaps(&report, from, to)?;
        println!(
            "MASTER: {what}: at the UAV the largest gap {:.1} ms over {:.1} s, seq regressions {}, duplicates {}",
            num(&gaps, "max_gap_ms"),
            to - from,
            gaps["seq_regressions"],
            gaps["seq_duplicates"]
        );
        assert!(num(&gaps, "max_gap_ms") <= JITTER_GAP_MS, "{what}: {gaps}");
        assert_eq!(
            (num(&gaps, "seq_regressions"), num(&gaps, "seq_duplicates")),
            (0.0, 0.0),
            "{what}: {gaps}"
        );
    }
    assert!(
        after_switch > 300,
        "the UAV takes the new revision's commands: {after_switch}"
    );
    let errors = axis_errors(&report)?;
    let (worst, rows) = max_axis_error(&errors, deleted - started, f64::MAX);
    assert!(
        rows > 500 && within(worst, TOLERANCE_M),
        "the UAV left the circle by {worst} m"
    );
    assert_eq!(num(&summary, "failsafe_engagements"), 0.0, "{summary}");
    Ok(())
}

/// containerd and then the kubelet of the node restarted mid-flight (`cluster.sh restart`
/// on the local cluster: SIGTERM and start; `kind.sh restart` on kind: systemctl restart in
/// the node container), a standby armed: the containers outlive both, so the
/// UAV's commands never stop, nobody fails over, no pod restarts, the standby stays armed.
/// `NODE:` lines.
#[tokio::test]
async fn the_flight_goes_on_while_containerd_and_the_kubelet_restart() -> anyhow::Result<()> {
    let Some(script) = cluster_script("restarts the node's containerd and kubelet")? else {
        return Ok(());
    };
    let Some(s) = setup("restarts").await? else {
        return Ok(());
    };
    let _operator = OperatorProcess::start(&s.ns.name, "restarts")?;
    let (mut good, rev, flight) = fly_stable_for_faults(&s, "node-restarts").await?;
    let name = good.name_any();
    // What this flight claims is that the restarts stop no container; the VM's own
    // scheduling stalls (25-69 ms seen with nothing going on) would fail the standby over
    // at the default 3 periods, a failover it is right to make and not this test's point.
    good.spec.standby.failover_after = Some(GoDuration::from_millis(150));
    let mut windows = Vec::new();
    // Without a standby, then with one.
    for standby in [false, true] {
        if standby {
            good.spec.standby.enabled = true;
            apply(&s.ns, &good).await?;
            armed_standby(&s, &name, "").await?;
        }
        let pods = || async {
            Ok::<_, anyhow::Error>(
                mpc_pods(&s.ns, &name)
                    .await?
                    .iter()
                    .map(|p| (p.name_any(), p.uid().unwrap_or_default()))
                    .collect::<Vec<(String, String)>>(),
            )
        };
        let pods_before = pods().await?;
        for component in ["containerd", "kubelet"] {
            let at = unix_now();
            let out = std::process::Command::new(&script)
                .args(["restart", component])
                .output()?;
            anyhow::ensure!(
                out.status.success(),
                "{} restart {component}: {}",
                script.display(),
                String::from_utf8_lossy(&out.stderr)
            );
            let done = unix_now();
            // The kubelet resyncs its pods and probes them again.
            tokio::time::sleep(Duration::from_secs(5)).await;
            let st = if standby {
                armed_standby(&s, &name, "").await?
            } else {
                s.ns.status(&name).await?
            };
            exactly_one_commander(&s, &name, &rev).await?;
            assert_eq!(
                st.failovers, 0,
                "{component}: nobody failed over: {:?}",
                st.last_failover
            );
            println!(
                "NODE: {component} restarted in {:.1} s mid-flight (standby {standby})",
                done - at
            );
            windows.push((component, standby, at, done + 5.0));
        }
        assert_eq!(pods_before, pods().await?, "the same pods run on (standby {standby})");
    }
    let st = s.ns.status(&name).await?;
    let restarts = st.controller.as_ref().map_or(-1, |c| c.restarts);
    assert_eq!(restarts, 0, "the commanding container never restarted");
    let report = flight.report.clone();
    let summary = flight.stop().await?;
    let started = flight_start(&report)?;
    let errors = axis_errors(&report)?;
    for (component, standby, from, to) in windows {
        let gaps = command_gaps(&report, from - started - AROUND_S, to - started)?;
        let (during, _) = max_axis_error(&errors, from - started, to - started);
        println!(
            "NODE: {component} (standby {standby}): at the UAV the largest gap {:.1} ms, seq regressions {}, \
             duplicates {}; largest axis error {during:.3} m",
            num(&gaps, "max_gap_ms"),
            gaps["seq_regressions"],
            gaps["seq_duplicates"]
        );
        assert!(num(&gaps, "max_gap_ms") <= JITTER_GAP_MS, "{component}: {gaps}");
        assert_eq!(
            (num(&gaps, "seq_regressions"), num(&gaps, "seq_duplicates")),
            (0.0, 0.0),
            "{component}: {gaps}"
        );
        assert!(within(during, TOLERANCE_M), "{component}: {during} m off the circle");
    }
    assert_eq!(num(&summary, "failsafe_engagements"), 0.0, "{summary}");
    Ok(())
}
