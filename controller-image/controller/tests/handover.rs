//! The handover protocol between two real controller processes (PD law, 100 Hz) and a
//! real rosmaster, with a stand-in UAV that publishes odometry at 100 Hz and records the
//! arrival of every command: the normal handover, the failure cases of the README's
//! table that a test can provoke (failpoints, SIGSTOP), and the refusals.
//!
//! The tests run one at a time: they measure gaps of a few milliseconds on a small
//! machine. Without rosmaster they print `SKIPPED` and pass, unless `CI` is set.

mod common;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use common::{Controller, Master, free_port, rosmaster, wait_for, wait_for_status};
use edge_mpc_controller::handover::{Refusal, Role, TakeoverResponse};
use edge_mpc_controller::status::StatusReport;
use edge_mpc_ros::msgs::{Odometry, RollPitchYawrateThrust};
use edge_mpc_ros::wire::Time;
use edge_mpc_ros::{NodeOptions, RosNode};
use serde_json::json;

const ODOM: &str = "/hummingbird/odometry_sensor1/odometry";
const CMD: &str = "/hummingbird/command/roll_pitch_yawrate_thrust";
const CONFIG: &str = "uav: {name: hummingbird}\n";
/// The control period at the default 100 Hz.
const PERIOD_MS: f64 = 10.0;

fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

/// A command as the UAV got it.
#[derive(Debug, Clone, Copy)]
struct Arrival {
    seq: u32,
    at: Instant,
}

/// The stand-in UAV: odometry at 100 Hz, hovering at 1 m; every command's arrival recorded.
struct Uav {
    stop: Arc<AtomicBool>,
    log: Arc<Mutex<Vec<Arrival>>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Uav {
    fn start(master_uri: String) -> Uav {
        Uav::start_with(master_uri, true)
    }

    /// `register_again: false`: like a roscpp or rospy node, it never registers again
    /// after the master restarts.
    fn start_with(master_uri: String, register_again: bool) -> Uav {
        let stop = Arc::new(AtomicBool::new(false));
        let log = Arc::new(Mutex::new(Vec::new()));
        let (s, l) = (stop.clone(), log.clone());
        let thread = std::thread::spawn(move || {
            let rt = common::runtime();
            rt.block_on(async move {
                let node = RosNode::start(NodeOptions {
                    register_again,
                    restore_peers: false,
                    ..NodeOptions::loopback("/uav", &master_uri)
                })
                .await
                .unwrap_or_else(|e| panic!("{e}"));
                let odom = node.advertise::<Odometry>(ODOM, true).await;
                node.subscribe::<RollPitchYawrateThrust>(CMD, move |m, _| {
                    let at = Instant::now();
                    if let Ok(m) = m {
                        l.lock()
                            .unwrap_or_else(|p| p.into_inner())
                            .push(Arrival { seq: m.header.seq, at });
                    }
                })
                .await;
                let mut tick = tokio::time::interval(Duration::from_millis(10));
                tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
                let mut msg = Odometry {
                    position: [0.0, 0.0, 1.0],
                    ..Odometry::default()
                };
                while !s.load(Ordering::Relaxed) {
                    tick.tick().await;
                    msg.header.seq = odom.next_seq();
                    msg.header.stamp = Time::now();
                    odom.publish(&msg);
                }
                node.shutdown().await;
            });
        });
        Uav {
            stop,
            log,
            thread: Some(thread),
        }
    }

    fn arrivals(&self) -> Vec<Arrival> {
        self.log.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }
}

impl Drop for Uav {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A rosmaster, the UAV, controller `a` (active) and `b` (shadow), both flying.
struct Rig {
    a: Controller,
    b: Controller,
    uav: Uav,
    _master: Master,
}

fn rig(a_env: &[(&str, &str)], b_env: &[(&str, &str)]) -> Option<Rig> {
    let bin = rosmaster()?;
    let master = Master::start(&bin, free_port());
    let uav = Uav::start(master.uri());
    let start = |role: &str, name: &str, env: &[(&str, &str)]| {
        let args = ["--law", "pd", "--role", role, "--node-name", name];
        Controller::spawn(&master, CONFIG, &args, env)
    };
    let a = start("active", "edge_mpc_controller_a", a_env);
    let b = start("shadow", "edge_mpc_controller_b", b_env);
    a.wait_ready();
    b.wait_ready();
    wait_for_status("a flying", &a, |s| {
        s.uav_link.state_arriving && s.counters.commands_total > 50
    });
    wait_for_status("b seeing a's commands", &b, |s| {
        s.uav_link.state_arriving && s.counters.foreign_commands_total > 50
    });
    wait_for("a's commands at the UAV", Duration::from_secs(30), || {
        (uav.arrivals().len() > 50).then_some(())
    });
    let (sa, sb) = (a.status(), b.status());
    assert_eq!((sa.role, sb.role), (Role::Active, Role::Shadow));
    assert_eq!(sb.counters.commands_total, 0, "a shadow publishes nothing");
    assert!(sb.steps > 0 && sb.execution.samples > 0, "but it steps: {sb:?}");
    assert_eq!(sa.counters.foreign_commands_total, 0);
    Some(Rig {
        a,
        b,
        uav,
        _master: master,
    })
}

fn takeover_body(term: u64, from: Option<&Controller>) -> serde_json::Value {
    json!({"term": term, "from": from.map(Controller::url), "from_revision": from.map(|_| "rev-a")})
}

fn parse<T: serde::de::DeserializeOwned>(what: &str, (code, body): &(u16, String)) -> T {
    serde_json::from_str(body).unwrap_or_else(|e| panic!("{what} ({code}): {e}: {body}"))
}

/// Checks that every command follows the previous one by one seq: none missing, none
/// twice, none from a second commander.
fn assert_continuous(arrivals: &[Arrival]) {
    let breaks: Vec<(u32, u32)> = arrivals
        .windows(2)
        .filter(|w| w[1].seq != w[0].seq.wrapping_add(1))
        .map(|w| (w[0].seq, w[1].seq))
        .collect();
    assert!(
        breaks.is_empty(),
        "seq not continuous over {} commands: {breaks:?}",
        arrivals.len()
    );
}

/// Arrival of `seq` minus the arrival of the command before it, ms.
fn gap_before(arrivals: &[Arrival], seq: u32) -> f64 {
    let i = arrivals
        .iter()
        .position(|a| a.seq == seq)
        .unwrap_or_else(|| panic!("seq {seq} never arrived"));
    assert!(i > 0, "seq {seq} is the first arrival");
    ms(arrivals[i].at - arrivals[i - 1].at)
}

/// Largest inter-arrival gap among the arrivals within `around` of `at`, ms.
fn largest_gap_near(arrivals: &[Arrival], at: Instant, around: Duration) -> f64 {
    let near: Vec<&Arrival> = arrivals
        .iter()
        .filter(|a| a.at + around >= at && a.at <= at + around)
        .collect();
    near.windows(2).map(|w| ms(w[1].at - w[0].at)).fold(0.0, f64::max)
}

fn largest_gap(arrivals: &[Arrival]) -> f64 {
    arrivals.windows(2).map(|w| ms(w[1].at - w[0].at)).fold(0.0, f64::max)
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn side(s: &StatusReport) -> Option<(&str, u64)> {
    s.last_handover.as_ref().map(|h| (h.side.as_str(), h.term))
}

fn signal(ctl: &Controller, sig: &str) {
    let pid = ctl.proc.0.id().to_string();
    let ok = std::process::Command::new("kill").args([sig, &pid]).status();
    assert!(ok.is_ok_and(|s| s.success()), "kill {sig} {pid}");
}

fn exited(ctl: &mut Controller) -> std::process::ExitStatus {
    wait_for("the controller to exit", Duration::from_secs(10), || {
        ctl.proc.0.try_wait().ok().flatten()
    })
}

/// The most a handover's gap at the UAV may be: one period (10 ms) plus the scheduling of
/// a loaded 2-core machine (15 ms was seen with a compiler running beside the test). A
/// takeover by silence waits 3 periods (30 ms), so the bound still tells the two apart.
const HANDOVER_GAP_MAX_MS: f64 = 25.0;

#[test]
fn a_normal_handover_keeps_one_seq_sequence_with_a_gap_of_about_one_period() {
    let _serial = serial();
    let Some(r) = rig(&[], &[]) else { return };
    let called = Instant::now();
    let answer = r.b.post("/v1/takeover", &takeover_body(1, Some(&r.a)));
    let took = called.elapsed();
    assert_eq!(answer.0, 200, "{answer:?}");
    let t: TakeoverResponse = parse("takeover", &answer);
    assert_eq!((t.role, t.term, t.how.as_str()), (Role::Active, 1, "yielded"));
    std::thread::sleep(Duration::from_millis(500));
    let arrivals = r.uav.arrivals();
    assert_continuous(&arrivals);
    let gap = gap_before(&arrivals, t.first_seq);
    let handover_at = arrivals.iter().find(|a| a.seq == t.first_seq).map_or(called, |a| a.at);
    let near = largest_gap_near(&arrivals, handover_at, Duration::from_millis(100));
    println!(
        "normal handover: {} commands at the UAV, seq continuous; first seq {}; gap at the UAV {gap:.2} ms, \
         stamps {:.2} ms; largest gap within 100 ms of it {near:.2} ms, over the whole flight {:.2} ms; \
         takeover call {:.1} ms",
        arrivals.len(),
        t.first_seq,
        t.gap_ms.unwrap_or(f64::NAN),
        largest_gap(&arrivals),
        ms(took)
    );
    assert!(
        gap <= HANDOVER_GAP_MAX_MS && near <= 2.0 * HANDOVER_GAP_MAX_MS,
        "gap {gap:.2} ms, largest near it {near:.2} ms"
    );
    let stamps = t.gap_ms.unwrap_or(f64::NAN);
    assert!(stamps > 0.0 && stamps <= HANDOVER_GAP_MAX_MS, "stamp gap {stamps}");

    let (sa, sb) = (r.a.status(), r.b.status());
    assert_eq!((sa.role, sb.role), (Role::Shadow, Role::Active));
    assert_eq!((side(&sa), side(&sb)), (Some(("outgoing", 1)), Some(("incoming", 1))));
    assert_eq!((sa.term, sb.term), (1, 1));
    assert_eq!((sa.counters.yields_total, sb.counters.takeovers_total), (1, 1));
    assert!(sa.counters.foreign_commands_total > 0, "a now sees b's commands");
    assert_eq!(
        sb.last_handover.as_ref().and_then(|h| h.peer_revision.as_deref()),
        Some("rev-a")
    );
    // a publishes no more.
    let before = sa.counters.commands_total;
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(r.a.status().counters.commands_total, before);
    assert_eq!(
        (r.a.metric("edge_mpc_role"), r.b.metric("edge_mpc_role")),
        (Some(0.0), Some(1.0))
    );
    assert_eq!(r.b.metric("edge_mpc_handover_gap_seconds_count"), Some(1.0));
    assert_eq!(r.a.metric("edge_mpc_yields_total"), Some(1.0));
    // Both keep measuring in either role.
    assert!(
        sa.quality.tracking_error.samples > 0 && sa.execution.samples > 0,
        "{sa:?}"
    );
}

#[test]
fn an_incoming_killed_after_the_yield_answer_leaves_the_outgoing_to_reclaim() {
    let _serial = serial();
    let Some(mut r) = rig(&[], &[("EDGE_MPC_FAILPOINT", "takeover-after-yield")]) else {
        return;
    };
    let called = Instant::now();
    let answer = r.b.post("/v1/takeover", &takeover_body(1, Some(&r.a)));
    assert_eq!(answer.0, 0, "b aborted before answering: {answer:?}");
    assert!(!exited(&mut r.b).success());
    let sa = wait_for_status("a to reclaim", &r.a, |s| {
        s.role == Role::Active && s.counters.reclaims_total == 1
    });
    assert_eq!(side(&sa), Some(("reclaimed", 1)));
    assert_eq!(sa.counters.yields_total, 1);
    std::thread::sleep(Duration::from_millis(300));
    let arrivals = r.uav.arrivals();
    assert_continuous(&arrivals);
    let after: Vec<Arrival> = arrivals
        .iter()
        .copied()
        .filter(|a| a.at + Duration::from_millis(50) >= called)
        .collect();
    let gap = largest_gap(&after);
    println!(
        "reclaim: seq continuous over {} commands; largest gap after the call {gap:.2} ms (bound: reclaim 30 ms + the scheduling slack)",
        arrivals.len()
    );
    assert!(
        gap <= 3.0 * PERIOD_MS + (HANDOVER_GAP_MAX_MS - PERIOD_MS),
        "gap {gap:.2} ms"
    );
    // It waited for the incoming (3 periods after its last command, by its clock); at the
    // UAV a late arrival of that last command shortens the gap (17.7 ms seen on a loaded
    // machine), so the bound here is 1.5 periods.
    assert!(
        gap >= 1.5 * PERIOD_MS,
        "the reclaim waited for the incoming: {gap:.2} ms"
    );
}

#[test]
fn an_outgoing_killed_before_its_yield_answer_leaves_the_incoming_to_take_command_by_silence() {
    let _serial = serial();
    let Some(mut r) = rig(&[("EDGE_MPC_FAILPOINT", "yield-before-answer")], &[]) else {
        return;
    };
    let called = Instant::now();
    let answer = r.b.post("/v1/takeover", &takeover_body(1, Some(&r.a)));
    let took = called.elapsed();
    assert_eq!(answer.0, 200, "{answer:?}");
    let t: TakeoverResponse = parse("takeover", &answer);
    assert_eq!((t.how.as_str(), t.term), ("silence", 1));
    assert!(!exited(&mut r.a).success());
    std::thread::sleep(Duration::from_millis(300));
    let arrivals = r.uav.arrivals();
    assert_continuous(&arrivals);
    let gap = gap_before(&arrivals, t.first_seq);
    println!(
        "silence takeover after the outgoing died: seq continuous over {} commands, gap at the UAV {gap:.2} ms \
         (stamps {:.2} ms), takeover call {:.1} ms",
        arrivals.len(),
        t.gap_ms.unwrap_or(f64::NAN),
        ms(took)
    );
    assert!(
        (3.0 * PERIOD_MS - 1.0..=6.0 * PERIOD_MS).contains(&gap),
        "about 3 periods of silence: {gap:.2} ms"
    );
    let sb = r.b.status();
    assert_eq!((sb.role, side(&sb)), (Role::Active, Some(("incoming", 1))));
}

#[test]
fn stale_terms_are_refused_and_a_new_term_hands_command_back() {
    let _serial = serial();
    let Some(r) = rig(&[], &[]) else { return };
    let answer = r.b.post("/v1/takeover", &takeover_body(2, Some(&r.a)));
    assert_eq!(answer.0, 200, "{answer:?}");
    let first: TakeoverResponse = parse("takeover", &answer);
    // A retried call and an operator behind the times: refused, nothing moves.
    for (ctl, term, from) in [(&r.b, 2, &r.a), (&r.a, 2, &r.b), (&r.a, 1, &r.b)] {
        let answer = ctl.post("/v1/takeover", &takeover_body(term, Some(from)));
        assert_eq!(answer.0, 409, "{answer:?}");
        let refusal: Refusal = parse("refusal", &answer);
        assert_eq!(refusal.term, 2, "{refusal:?}");
    }
    let answer = r.b.post("/v1/yield", &json!({"term": 1}));
    assert_eq!(answer.0, 409, "{answer:?}");
    let refusal: Refusal = parse("refusal", &answer);
    assert_eq!((refusal.role, refusal.term), (Role::Active, 2));
    assert!(refusal.error.contains("stale term"), "{refusal:?}");
    let (sa, sb) = (r.a.status(), r.b.status());
    assert_eq!((sa.role, sb.role), (Role::Shadow, Role::Active));
    // The next term moves command back, by the same protocol.
    let answer = r.a.post("/v1/takeover", &takeover_body(3, Some(&r.b)));
    assert_eq!(answer.0, 200, "{answer:?}");
    let back: TakeoverResponse = parse("takeover", &answer);
    assert_eq!((back.how.as_str(), back.term), ("yielded", 3));
    std::thread::sleep(Duration::from_millis(300));
    let arrivals = r.uav.arrivals();
    assert_continuous(&arrivals);
    let (g1, g2) = (
        gap_before(&arrivals, first.first_seq),
        gap_before(&arrivals, back.first_seq),
    );
    println!("two handovers (term 2 to b, term 3 back to a): seq continuous, gaps {g1:.2} and {g2:.2} ms");
    assert!(
        g1 <= HANDOVER_GAP_MAX_MS && g2 <= HANDOVER_GAP_MAX_MS,
        "gaps {g1:.2} and {g2:.2} ms"
    );
    let (sa, sb) = (r.a.status(), r.b.status());
    assert_eq!((sa.role, sb.role), (Role::Active, Role::Shadow));
    assert_eq!((side(&sa), side(&sb)), (Some(("incoming", 3)), Some(("outgoing", 3))));
}

#[test]
fn a_takeover_without_from_is_refused_while_another_controller_commands() {
    let _serial = serial();
    let Some(r) = rig(&[], &[]) else { return };
    let called = Instant::now();
    let answer = r.b.post("/v1/takeover", &takeover_body(1, None));
    let took = called.elapsed();
    assert_eq!(answer.0, 502, "{answer:?}");
    let refusal: Refusal = parse("refusal", &answer);
    assert_eq!((refusal.role, refusal.term), (Role::Shadow, 1));
    println!(
        "takeover without from refused after {:.1} ms: {}",
        ms(took),
        refusal.error
    );
    std::thread::sleep(Duration::from_millis(200));
    let (sa, sb) = (r.a.status(), r.b.status());
    assert_eq!((sa.role, sb.role), (Role::Active, Role::Shadow));
    assert_eq!(sb.counters.commands_total, 0);
    assert_continuous(&r.uav.arrivals());
}

#[test]
fn a_paused_commander_that_resumes_after_a_silence_takeover_is_fenced() {
    let _serial = serial();
    let Some(r) = rig(&[], &[]) else { return };
    signal(&r.a, "-STOP");
    let stopped = Instant::now();
    let answer = r.b.post("/v1/takeover", &takeover_body(1, Some(&r.a)));
    let took = stopped.elapsed();
    assert_eq!(answer.0, 200, "{answer:?}");
    let t: TakeoverResponse = parse("takeover", &answer);
    assert_eq!(t.how, "silence", "the paused outgoing could not answer: {t:?}");
    std::thread::sleep(Duration::from_millis(200));
    let resumed = Instant::now();
    signal(&r.a, "-CONT");
    let sa = wait_for_status("a fenced", &r.a, |s| s.role == Role::Shadow);
    // It stops commanding either way: fenced by b's newer seq, or (on a loaded machine,
    // when the queued yield request is still within its caller's timeout as a resumes)
    // by yielding to it; never by taking command back.
    match side(&sa) {
        Some(("fenced", 0)) => assert_eq!(sa.counters.fenced_total, 1, "{sa:?}"),
        Some(("outgoing", 1)) => assert_eq!(sa.counters.reclaims_total, 0, "{sa:?}"),
        other => panic!("a resumed and stopped as {other:?}: {sa:?}"),
    }
    std::thread::sleep(Duration::from_millis(300));
    let sb = r.b.status();
    assert_eq!((sb.role, side(&sb)), (Role::Active, Some(("incoming", 1))));
    let arrivals = r.uav.arrivals();
    // b's sequence is continuous from a's last command on; the commands a sent after it
    // resumed repeat seqs b had used already: those are the overlap.
    let mut newest = 0u32;
    let (mut overlap, mut commander) = (vec![], vec![]);
    for a in &arrivals {
        if !commander.is_empty() && a.seq <= newest {
            overlap.push(*a);
        } else {
            newest = a.seq;
            commander.push(*a);
        }
    }
    assert_continuous(&commander);
    let gap = gap_before(&commander, t.first_seq);
    println!(
        "SIGSTOP: takeover by silence after {:.1} ms, gap at the UAV {gap:.2} ms; after SIGCONT a sent {} \
         overlapping command(s) (seqs {:?}) before it was fenced",
        ms(took),
        overlap.len(),
        overlap.iter().map(|a| a.seq).collect::<Vec<_>>()
    );
    assert!(overlap.len() <= 2, "a overlapped for {} commands", overlap.len());
    assert!(overlap.iter().all(|a| a.at >= resumed));
}

/// The "fast but useless" revision: clarabel at N = 400 hits its time budget every step
/// and sends its old plan instead, so every timing objective passes while the control is
/// worthless. In shadow, beside a commanding controller, its quality says so: the ratios
/// the operator's pre-flight judges (`fallbackRatio`, `solverFailureRatio`, default 0.05).
#[test]
fn a_fast_but_useless_shadow_shows_it_in_its_quality() {
    let _serial = serial();
    let Some(bin) = rosmaster() else { return };
    let master = Master::start(&bin, free_port());
    let uav = Uav::start(master.uri());
    let args = [
        "--law",
        "pd",
        "--role",
        "active",
        "--node-name",
        "edge_mpc_controller_a",
    ];
    let a = Controller::spawn(&master, CONFIG, &args, &[]);
    let useless = "uav: {name: hummingbird}\nmpc: {horizon: 400, solver: {kind: clarabel}}\n";
    let args = ["--role", "shadow", "--node-name", "edge_mpc_controller_b"];
    let b = Controller::spawn(&master, useless, &args, &[]);
    a.wait_ready();
    b.wait_ready();
    let sb = wait_for_status("the shadow at N = 400 with 300 steps on live state", &b, |s| {
        s.uav_link.state_arriving && s.quality.steps_with_state >= 300
    });
    let q = &sb.quality;
    println!(
        "clarabel N = 400 in shadow: {} steps with state, fallback ratio {:.3}, solver-failure ratio {:.3}, execution p99 {:?} ms, deadline misses {:.3}",
        q.steps_with_state, q.fallback_ratio, q.solver_failure_ratio, sb.execution.p99_ms, sb.deadline_miss_ratio
    );
    assert!(
        q.fallback_ratio > 0.5 && q.solver_failure_ratio > 0.5,
        "the quality ratios must show the useless solves: {q:?}"
    );
    assert_eq!(sb.counters.commands_total, 0, "a shadow publishes nothing");
    // The commanding controller's quality is clean: the ratios tell the two apart.
    let sa = a.status();
    assert!(sa.quality.fallback_ratio < 0.05, "{:?}", sa.quality);
    drop(uav);
}

/// The most a failover's gap at the UAV may be: `failoverAfter` (30 ms, 3 periods), the
/// step that sees it (up to one period), and the scheduling of a loaded machine (15 ms,
/// as for the handover bound).
const FAILOVER_GAP_MAX_MS: f64 = 30.0 + PERIOD_MS + 15.0;

/// Arms `ctl` as the standby of term `term` with `failover_after_ms`.
fn arm(ctl: &Controller, term: u64, failover_after_ms: f64) -> (u16, String) {
    ctl.post(
        "/v1/standby",
        &json!({"term": term, "failover_after_ms": failover_after_ms, "active_pod": "pod-a"}),
    )
}

/// Every command's seq is above the one before it: one commander at a time, never a
/// command of a fenced one after the commander's.
fn assert_increasing(arrivals: &[Arrival]) {
    let back: Vec<(u32, u32)> = arrivals
        .windows(2)
        .filter(|w| w[1].seq <= w[0].seq)
        .map(|w| (w[0].seq, w[1].seq))
        .collect();
    assert!(back.is_empty(), "seq went back (two commanders): {back:?}");
}

/// The largest gap at the UAV, and the first seq after it.
fn switch(arrivals: &[Arrival]) -> (f64, u32) {
    arrivals
        .windows(2)
        .map(|w| (ms(w[1].at - w[0].at), w[1].seq))
        .fold((0.0, 0), |m, g| if g.0 > m.0 { g } else { m })
}

#[test]
fn an_armed_standby_takes_command_when_the_commander_is_killed() {
    let _serial = serial();
    let Some(mut r) = rig(&[], &[]) else { return };
    let answer = arm(&r.b, 0, 30.0);
    assert_eq!(answer.0, 200, "{answer:?}");
    let armed: serde_json::Value = parse("arm", &answer);
    assert_eq!(
        (armed["armed"].as_bool(), armed["guarded_term"].as_u64()),
        (Some(true), Some(0))
    );
    let sb = wait_for_status("b armed and able", &r.b, |s| {
        s.standby.armed && s.standby.unable.is_none()
    });
    assert_eq!(sb.standby.active_pod.as_deref(), Some("pod-a"));
    std::thread::sleep(Duration::from_millis(300));
    signal(&r.a, "-KILL");
    let killed = Instant::now();
    exited(&mut r.a);
    let sb = wait_for_status("b commanding", &r.b, |s| s.role == Role::Active);
    std::thread::sleep(Duration::from_millis(300));
    let arrivals = r.uav.arrivals();
    assert_increasing(&arrivals);
    let (gap, first_seq) = switch(&arrivals);
    let f = sb
        .last_failover
        .clone()
        .unwrap_or_else(|| panic!("no failover record: {sb:?}"));
    println!(
        "kill -9 of the commander: the standby took command {:.1} ms after the kill; gap at the UAV \
         {gap:.2} ms (stamps {:.2} ms, silence seen {:.1} ms); seq {} -> {}",
        ms(arrivals
            .iter()
            .find(|a| a.seq == first_seq)
            .map_or(Duration::ZERO, |a| a.at - killed)),
        f.gap_ms.unwrap_or(f64::NAN),
        f.silence_ms,
        f.last_seen_seq,
        f.first_seq
    );
    assert_eq!(first_seq, f.first_seq, "the largest gap is the failover's");
    assert!(
        f.first_seq > f.last_seen_seq + 3,
        "the silent periods are skipped: {f:?}"
    );
    assert!(gap <= FAILOVER_GAP_MAX_MS, "failover gap {gap:.2} ms");
    assert!(f.silence_ms >= 30.0, "{f:?}");
    assert_eq!((sb.term, sb.counters.failovers_total), (1, 1));
    assert_eq!(side(&sb), Some(("incoming", 1)));
    assert_eq!(sb.last_handover.and_then(|h| h.how).as_deref(), Some("failover"));
    assert!(!sb.standby.armed, "one failover per arm");
    assert_eq!(r.b.metric("edge_mpc_failovers_total"), Some(1.0));
}

/// With `a` stopped: waits for `b` to take command, resumes `a` 2 s later, waits until it
/// is fenced. `a`'s status then and 500 ms later, and when it was resumed.
fn fail_over_and_resume(r: &Rig) -> (StatusReport, StatusReport, Instant) {
    wait_for_status("b commanding", &r.b, |s| s.role == Role::Active);
    std::thread::sleep(Duration::from_millis(2000));
    let resumed = Instant::now();
    signal(&r.a, "-CONT");
    let sa = wait_for_status("a fenced", &r.a, |s| s.role == Role::Shadow);
    std::thread::sleep(Duration::from_millis(500));
    (sa, r.a.status(), resumed)
}

#[test]
fn a_commander_paused_for_two_seconds_never_commands_again_after_the_failover() {
    let _serial = serial();
    let Some(r) = rig(&[], &[]) else { return };
    assert_eq!(arm(&r.b, 0, 30.0).0, 200);
    wait_for_status("b armed", &r.b, |s| s.standby.armed && s.standby.unable.is_none());
    std::thread::sleep(Duration::from_millis(300));
    signal(&r.a, "-STOP");
    let (sa, sa2, resumed) = fail_over_and_resume(&r);
    let arrivals = r.uav.arrivals();
    let after: Vec<&Arrival> = arrivals.iter().filter(|a| a.at >= resumed).collect();
    println!(
        "SIGSTOP 2 s: the standby commanded; after SIGCONT the old commander stalled ({} stall), was \
         fenced, and published {} command(s); {} commands at the UAV since, seqs increasing",
        sa.counters.stalls_total,
        sa2.counters.commands_total - sa.counters.commands_total,
        after.len()
    );
    assert_increasing(&arrivals);
    // Two ways to be fenced, both before any publish: its own step notices the stall and
    // reads the topic, or the standby's later commands queued on its subscription are read
    // first. Which one the resumed process runs first is the scheduler's choice.
    assert!(sa.counters.stalls_total <= 1, "{sa:?}");
    assert_eq!(sa.counters.fenced_total, 1, "{sa:?}");
    assert_eq!(side(&sa).map(|s| s.0), Some("fenced"), "{sa:?}");
    assert_eq!(
        sa2.counters.commands_total, sa.counters.commands_total,
        "a published after SIGCONT"
    );
    let (gap, _) = switch(&arrivals);
    assert!(gap <= FAILOVER_GAP_MAX_MS, "failover gap {gap:.2} ms");
    let sb = r.b.status();
    assert_eq!((sb.role, sb.counters.failovers_total), (Role::Active, 1));
}

/// The process' state letter in `/proc/PID/stat` (`T`: stopped).
fn process_state(ctl: &Controller) -> Option<char> {
    let stat = std::fs::read_to_string(format!("/proc/{}/stat", ctl.proc.0.id())).ok()?;
    stat.rsplit_once(") ").and_then(|(_, rest)| rest.chars().next())
}

#[test]
fn a_commander_stopped_between_its_solve_and_its_command_sends_nothing_after_the_failover() {
    let _serial = serial();
    let Some(r) = rig(&[("EDGE_MPC_FAILPOINT", "stop-before-command")], &[]) else {
        return;
    };
    assert_eq!(arm(&r.b, 0, 30.0).0, 200);
    wait_for_status("b armed", &r.b, |s| s.standby.armed && s.standby.unable.is_none());
    std::thread::sleep(Duration::from_millis(300));
    // The failpoint: a's next step planned to publish stops the process after its solve.
    signal(&r.a, "-USR1");
    wait_for("a stopped at the failpoint", Duration::from_secs(5), || {
        (process_state(&r.a) == Some('T')).then_some(())
    });
    let stopped = Instant::now();
    let (sa, sa2, resumed) = fail_over_and_resume(&r);
    let arrivals = r.uav.arrivals();
    let after = arrivals.iter().filter(|a| a.at >= resumed).count();
    // The command planned before the stop would arrive after the standby's: a seq regression.
    assert_increasing(&arrivals);
    assert!(sa.counters.stalls_total <= 1, "{sa:?}");
    assert_eq!(sa.counters.fenced_total, 1, "{sa:?}");
    assert_eq!(
        sa2.counters.commands_total, sa.counters.commands_total,
        "a published after SIGCONT"
    );
    let (gap, _) = switch(&arrivals);
    assert!(gap <= FAILOVER_GAP_MAX_MS, "failover gap {gap:.2} ms");
    assert!(
        arrivals.iter().any(|a| a.at > stopped && a.at < resumed),
        "the standby commanded while a was stopped"
    );
    let sb = r.b.status();
    assert_eq!((sb.role, sb.counters.failovers_total), (Role::Active, 1));
    println!(
        "SIGSTOP between solve and command: the standby commanded; after SIGCONT the old commander \
         ({} stall, fenced {}) sent nothing of the step it had planned; {after} commands at the UAV since, \
         seqs increasing",
        sa.counters.stalls_total, sa.counters.fenced_total
    );
}

#[test]
fn a_held_standby_waits_out_a_short_pause_and_the_commander_goes_on() {
    let _serial = serial();
    let Some(r) = rig(&[], &[]) else { return };
    // The refusals first: an active controller, a failover below two periods, a hold of
    // a standby not armed, a stale hold.
    let refused = |(code, body): (u16, String), says: &str| {
        assert_eq!(code, 409, "{body}");
        let e: Refusal = serde_json::from_str(&body).unwrap_or_else(|e| panic!("{e}: {body}"));
        assert!(e.error.contains(says), "{says:?} not in {e:?}");
    };
    refused(arm(&r.a, 0, 30.0), "only a shadow can stand by");
    refused(arm(&r.b, 0, 15.0), "below two control periods");
    refused(
        r.b.post("/v1/standby/hold", &json!({"term": 0, "for_ms": 3000})),
        "not armed",
    );
    let bad = r.b.post("/v1/standby", &json!({"term": "one"}));
    assert_eq!(bad.0, 400, "{bad:?}");
    assert_eq!(arm(&r.b, 2, 30.0).0, 200);
    refused(
        r.b.post("/v1/standby/hold", &json!({"term": 1, "for_ms": 3000})),
        "stale term 1",
    );
    let held = r.b.post("/v1/standby/hold", &json!({"term": 2, "for_ms": 3000}));
    assert_eq!(held.0, 200, "{held:?}");
    let sb = r.b.status();
    assert_eq!(sb.standby.unable.as_deref(), Some("held over a planned handover"));
    // a pauses for 300 ms: b holds; a stalled, listens, sees nobody, commands on.
    signal(&r.a, "-STOP");
    std::thread::sleep(Duration::from_millis(300));
    signal(&r.a, "-CONT");
    std::thread::sleep(Duration::from_millis(500));
    let (sa, sb) = (r.a.status(), r.b.status());
    assert_eq!((sa.role, sb.role), (Role::Active, Role::Shadow));
    assert_eq!((sa.counters.stalls_total, sb.counters.failovers_total), (1, 0));
    assert_eq!(sb.counters.commands_total, 0);
    let arrivals = r.uav.arrivals();
    assert_continuous(&arrivals);
    // Disarmed, it is an ordinary shadow.
    let (code, body) = r.b.delete("/v1/standby");
    assert_eq!(code, 200, "{body}");
    let sb = r.b.status();
    assert_eq!(
        (sb.standby.armed, sb.standby.unable.as_deref()),
        (false, Some("not armed"))
    );
}

#[test]
fn after_a_master_restart_a_new_controller_meets_a_uav_that_never_registers_again() {
    let _serial = serial();
    let Some(bin) = rosmaster() else { return };
    let port = free_port();
    let master = Master::start(&bin, port);
    let uav = Uav::start_with(master.uri(), false);
    let args = [
        "--law",
        "pd",
        "--role",
        "active",
        "--node-name",
        "edge_mpc_controller_a",
    ];
    let a = Controller::spawn(&master, CONFIG, &args, &[]);
    a.wait_ready();
    wait_for_status("a flying", &a, |s| {
        s.uav_link.state_arriving && s.counters.commands_total > 50
    });
    // Long enough for a to have read who uses its topics (every 500 ms).
    std::thread::sleep(Duration::from_millis(1500));
    let before = uav.arrivals().len();
    drop(master);
    let master = Master::start(&bin, port);
    let sa = wait_for_status("a registered again and restored the UAV's registrations", &a, |s| {
        s.counters.master_reregistrations_total >= 1 && s.counters.peer_registrations_restored_total >= 2
    });
    let nodes = master.registered_nodes();
    assert!(
        nodes.iter().filter(|n| *n == "/uav").count() >= 2,
        "the UAV (publisher of odometry, subscriber of commands) is known again: {nodes:?}"
    );
    // The flight went on over the links.
    std::thread::sleep(Duration::from_millis(300));
    assert!(uav.arrivals().len() > before + 20, "commands kept arriving");
    // A controller started after the restart meets the UAV: its state arrives, and the UAV
    // connects to it and takes its commands after a handover.
    let args = [
        "--law",
        "pd",
        "--role",
        "shadow",
        "--node-name",
        "edge_mpc_controller_b",
    ];
    let b = Controller::spawn(&master, CONFIG, &args, &[]);
    b.wait_ready();
    wait_for_status("b getting the UAV's state and a's commands", &b, |s| {
        s.uav_link.state_arriving && s.counters.foreign_commands_total > 20
    });
    let answer = b.post("/v1/takeover", &takeover_body(1, Some(&a)));
    assert_eq!(answer.0, 200, "{answer:?}");
    let t: TakeoverResponse = parse("takeover", &answer);
    std::thread::sleep(Duration::from_millis(500));
    let arrivals = uav.arrivals();
    assert_continuous(&arrivals);
    let gap = gap_before(&arrivals, t.first_seq);
    let after = arrivals.iter().filter(|x| x.seq >= t.first_seq).count();
    println!(
        "master restarted: a restored {} registrations of the UAV; b, started afterwards, took command with a gap \
         of {gap:.2} ms at the UAV and {after} commands arrived from it",
        sa.counters.peer_registrations_restored_total
    );
    assert!(after > 20, "the UAV takes b's commands: {after}");
    assert!(gap <= HANDOVER_GAP_MAX_MS, "gap {gap:.2} ms");
}

/// A fresh file for a controller's command record.
fn record_path(name: &str) -> String {
    let dir = std::env::temp_dir().join(format!("edge-mpc-record-{}-{}", std::process::id(), free_port()));
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
    dir.join(name).to_string_lossy().into_owned()
}

#[test]
fn a_commander_restarted_after_kill_9_takes_command_back_by_itself_when_nobody_commands() {
    let _serial = serial();
    let Some(bin) = rosmaster() else { return };
    let master = Master::start(&bin, free_port());
    let uav = Uav::start(master.uri());
    let record = record_path("command.json");
    let start = |role: &str| {
        let args = [
            "--law",
            "pd",
            "--role",
            role,
            "--node-name",
            "edge_mpc_controller_a",
            "--command-record",
            &record,
        ];
        Controller::spawn(&master, CONFIG, &args, &[])
    };
    let mut a = start("active");
    a.wait_ready();
    wait_for_status("a flying", &a, |s| s.counters.commands_total > 100);
    signal(&a, "-KILL");
    let killed = Instant::now();
    exited(&mut a);
    // As the kubelet would: the same container again, in shadow, with its record.
    let found = std::fs::read_to_string(&record).unwrap_or_default();
    let a2 = start("shadow");
    a2.wait_ready();
    let s = wait_for_status("a back in command", &a2, |s| s.role == Role::Active);
    let back = killed.elapsed();
    std::thread::sleep(Duration::from_millis(300));
    let arrivals = uav.arrivals();
    assert_increasing(&arrivals);
    let (gap, first_seq) = switch(&arrivals);
    println!(
        "kill -9 and restart: the controller took command back by itself {:.0} ms after the kill; gap at the UAV \
         {gap:.1} ms, first seq {first_seq}; the record it found: {found}",
        ms(back)
    );
    assert_eq!(
        s.last_handover.as_ref().and_then(|h| h.how.as_deref()),
        Some("resumed"),
        "{s:?}"
    );
    assert_eq!((s.term, s.counters.resumes_total), (1, 1));
    assert_eq!(a2.metric("edge_mpc_resumes_total"), Some(1.0));
}

#[test]
fn a_restarted_commander_stays_a_shadow_when_the_standby_has_taken_over() {
    let _serial = serial();
    let record = record_path("command.json");
    let a_args = [("EDGE_MPC_COMMAND_RECORD", record.as_str())];
    let Some(mut r) = rig(&a_args, &[]) else { return };
    assert_eq!(arm(&r.b, 0, 30.0).0, 200);
    wait_for_status("b armed", &r.b, |s| s.standby.armed && s.standby.unable.is_none());
    std::thread::sleep(Duration::from_millis(200));
    signal(&r.a, "-KILL");
    exited(&mut r.a);
    wait_for_status("b commanding", &r.b, |s| s.role == Role::Active);
    let args = [
        "--law",
        "pd",
        "--role",
        "shadow",
        "--node-name",
        "edge_mpc_controller_a",
    ];
    let a2 = Controller::spawn(&r._master, CONFIG, &args, &a_args);
    a2.wait_ready();
    wait_for_status("a2 seeing b's commands", &a2, |s| {
        s.uav_link.state_arriving && s.counters.foreign_commands_total > 50
    });
    let s = a2.status();
    assert_eq!(
        (s.role, s.counters.commands_total, s.counters.resumes_total),
        (Role::Shadow, 0, 0)
    );
    assert!(
        s.standby.armed,
        "it stands by for its old term until the operator says otherwise"
    );
    assert_increasing(&r.uav.arrivals());
}
