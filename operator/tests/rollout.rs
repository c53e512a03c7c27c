//! The rollout state machine, the revision history and the status they give, without a
//! cluster: sequences of evaluations at explicit times.

use std::collections::BTreeMap;
use std::path::Path;

use edge_mpc_api::status::{DelaySummary, StatusReport};
use edge_mpc_operator::crd::{MpcController, MpcControllerSpec, MpcControllerStatus, NoDataPolicy, RollbackRecord};
use edge_mpc_operator::desired::{self, LABEL_CONTROLLER, LABEL_REVISION};
use edge_mpc_operator::revisions;
use edge_mpc_operator::rollout::{self, Decision, Effect, Inputs, PodView, RolloutState};
use edge_mpc_operator::slo::{self, Evaluation, Reading, Verdict};
use edge_mpc_operator::status::{self, Observed};
use jiff::Timestamp;
use k8s_openapi::api::apps::v1::ControllerRevision;
use k8s_openapi::api::core::v1::{Pod, PodCondition, PodStatus};
use k8s_openapi::apimachinery::pkg::apis::meta::v1::{Condition, Time};
use k8s_openapi::apimachinery::pkg::runtime::RawExtension;

const A: &str = "aaaaaaaaaa";
const B: &str = "bbbbbbbbbb";
const C: &str = "cccccccccc";
const MASTER: &str = "http://10.0.0.5:11311";

const FAIL_MESSAGE: &str = "execution p99 12.3ms > 5ms (1000 samples)";
const PASS_MESSAGE: &str = "execution p99 0.61ms <= 5ms (1000 samples), uplink p99 0.48ms <= 30ms (1000 samples), \
                            downlink p99 2.5ms <= 30ms (1000 samples), deadline-miss ratio 0.002 <= 0.01 (1000 samples), \
                            tracking error p99 0.012m <= 0.5m (1000 samples), fallback ratio 0 <= 0.05 (1000 samples), \
                            solver-failure ratio 0 <= 0.05 (1000 samples)";
const UNREACHABLE_MESSAGE: &str = "status endpoint unreachable: connection refused";

fn ts(s: i64) -> Timestamp {
    Timestamp::from_second(s).expect("timestamp")
}

fn time(s: i64) -> Time {
    Time(ts(s))
}

// ---------------------------------------------------------------------------------------
// Evaluations

fn delay(samples: u64, p99_ms: f64) -> DelaySummary {
    DelaySummary {
        samples,
        p50_ms: Some(p99_ms / 2.0),
        p99_ms: Some(p99_ms),
        max_ms: Some(p99_ms * 2.0),
    }
}

fn report(rev: &str, execution_p99_ms: f64, execution_samples: u64) -> StatusReport {
    StatusReport {
        revision: rev.into(),
        uav: "hummingbird".into(),
        window_seconds: 10.0,
        uplink: delay(1000, 0.48),
        execution: delay(execution_samples, execution_p99_ms),
        downlink: delay(1000, 2.5),
        steps: 1000,
        deadline_misses: 2,
        deadline_miss_ratio: 0.002,
        quality: edge_mpc_api::status::Quality {
            steps_with_state: 1000,
            tracking_error: edge_mpc_api::status::DistanceSummary {
                samples: 1000,
                p50_m: Some(0.004),
                p99_m: Some(0.012),
                max_m: Some(0.02),
            },
            ..Default::default()
        },
        ..StatusReport::default()
    }
}

fn evaluate(rev: &str, reading: Reading) -> Evaluation {
    slo::evaluate(&edge_mpc_operator::crd::SloSpec::default(), &reading, rev)
}

/// Every default objective met.
fn pass(rev: &str) -> Evaluation {
    let e = evaluate(rev, Reading::Report(Box::new(report(rev, 0.61, 1000))));
    assert_eq!(e.verdict, Verdict::Pass);
    e
}

/// The execution p99 at 12.3ms against 5ms.
fn fail(rev: &str) -> Evaluation {
    let e = evaluate(rev, Reading::Report(Box::new(report(rev, 12.3, 1000))));
    assert_eq!(e.verdict, Verdict::Fail);
    e
}

/// Too few execution samples (terrible ones, but too few to judge).
fn no_data(rev: &str) -> Evaluation {
    let e = evaluate(rev, Reading::Report(Box::new(report(rev, 50.0, 20))));
    assert_eq!(e.verdict, Verdict::Inconclusive);
    e
}

fn unreachable(rev: &str) -> Evaluation {
    unreachable_because(rev, "connection refused")
}

fn unreachable_because(rev: &str, why: &str) -> Evaluation {
    evaluate(rev, Reading::Unreachable(why.into()))
}

// ---------------------------------------------------------------------------------------
// A rig that drives the machine

fn ready_pod(rev: &str, since: i64) -> PodView {
    PodView {
        revision: Some(rev.into()),
        ready: true,
        ready_since: Some(ts(since)),
    }
}

#[derive(Debug)]
struct Rig {
    state: RolloutState,
    slo: edge_mpc_operator::crd::SloSpec,
    rollout: edge_mpc_operator::crd::RolloutSpec,
    update: String,
    retry: Option<String>,
    pod: PodView,
}

impl Rig {
    /// Default SLOs (3 failures make a breach) and rollout (30s of analysis, autoRollback).
    fn new() -> Self {
        Self {
            state: RolloutState::default(),
            slo: Default::default(),
            rollout: Default::default(),
            update: A.into(),
            retry: None,
            pod: PodView::default(),
        }
    }

    fn spec(&mut self, rev: &str) {
        self.update = rev.into();
    }

    fn pod(&mut self, rev: &str, ready_since: i64) {
        self.pod = ready_pod(rev, ready_since);
    }

    fn step(&mut self, t: i64, evaluation: Option<Evaluation>) -> Decision {
        let inputs = Inputs {
            update: &self.update,
            retry: self.retry.as_deref(),
            pod: &self.pod,
            commanding: None,
            evaluation: evaluation.as_ref(),
            now: ts(t),
        };
        let d = rollout::step(&self.state, &inputs, &self.slo, &self.rollout);
        self.state = d.state.clone();
        d
    }

    fn analysis(&self) -> &edge_mpc_operator::crd::AnalysisStatus {
        self.state.analysis.as_ref().expect("an analysis")
    }

    /// Runs A from t = 0 with a pass every 2s until it is promoted at t = 30.
    fn promote_a(&mut self) {
        self.spec(A);
        self.pod(A, 0);
        for t in (0..30).step_by(2) {
            let d = self.step(t, Some(pass(A)));
            assert_eq!(d.effects, vec![], "t={t}");
        }
        let d = self.step(30, Some(pass(A)));
        assert_eq!(
            d.effects,
            vec![Effect::Promoted {
                revision: A.into(),
                analysed_seconds: 30.0
            }]
        );
        assert_eq!(self.state.stable.as_deref(), Some(A));
    }

    /// With A stable: the spec asks for B at 100, B's pod is ready at 105 and fails at
    /// 106, 108 and 110. Returns the decision of 110.
    fn roll_out_failing_b(&mut self) -> Decision {
        self.spec(B);
        let d = self.step(100, None);
        assert_eq!((d.target.as_str(), d.effects.as_slice()), (B, &[][..]));
        self.pod(B, 105);
        for t in [106, 108] {
            let d = self.step(t, Some(fail(B)));
            assert_eq!((d.target.as_str(), d.effects.as_slice()), (B, &[][..]), "t={t}");
        }
        self.step(110, Some(fail(B)))
    }

    /// A stable, B rolled back at 110.
    fn rolled_back() -> (Self, Decision) {
        let mut rig = Self::new();
        rig.promote_a();
        let d = rig.roll_out_failing_b();
        (rig, d)
    }

    /// A stable, B rolled back at 110, A's pod ready again at 114 (seen at 115).
    fn back_on_stable() -> Self {
        let (mut rig, _) = Self::rolled_back();
        rig.pod(A, 114);
        let d = rig.step(115, None);
        assert!(
            matches!(d.effects.as_slice(), [Effect::StableReady { .. }]),
            "{:?}",
            d.effects
        );
        rig
    }
}

fn breached(rev: &str, message: &str, why: &str) -> Effect {
    Effect::Breached {
        revision: rev.into(),
        message: message.into(),
        why_no_rollback: why.into(),
    }
}

fn rollback_record(d: &Decision) -> &RollbackRecord {
    match d.effects.as_slice() {
        [Effect::RolledBack(r)] => r,
        other => panic!("expected one RolledBack, got {other:?}"),
    }
}

// ---------------------------------------------------------------------------------------
// Analysis and promotion

#[test]
fn first_revision_is_promoted_after_passing_for_the_analysis_period() {
    let mut rig = Rig::new();
    rig.pod(A, 100);
    for t in (100..130).step_by(2) {
        let d = rig.step(t, Some(pass(A)));
        assert_eq!(d.target, A);
        assert_eq!(d.effects, vec![], "promoted too early at t={t}");
        assert_eq!(d.state.stable, None);
        assert_eq!(rig.analysis().phase, rollout::ANALYZING);
    }
    let d = rig.step(130, Some(pass(A)));
    assert_eq!(
        d.effects,
        vec![Effect::Promoted {
            revision: A.into(),
            analysed_seconds: 30.0
        }]
    );
    assert_eq!(d.target, A);
    assert_eq!(d.state.stable.as_deref(), Some(A));
    let a = rig.analysis();
    assert_eq!(a.revision, A);
    assert_eq!(a.phase, rollout::WATCHING);
    assert_eq!(a.started_at, Some(time(100)));
    assert_eq!((a.passed, a.failed, a.inconclusive), (16, 0, 0));
    assert_eq!(a.consecutive_passes, 16);
    let last = a.last_evaluation.as_ref().expect("last evaluation");
    assert_eq!(last.time, time(130));
    assert_eq!((last.verdict.as_str(), last.counted_as.as_str()), ("Pass", "Pass"));
    assert_eq!(last.message, PASS_MESSAGE);
    assert_eq!(last.measurements.len(), 7);

    // Promoted once: the next passes are watched.
    let d = rig.step(132, Some(pass(A)));
    assert_eq!(d.effects, vec![]);
    assert_eq!(rig.analysis().phase, rollout::WATCHING);
}

#[test]
fn the_period_ending_between_evaluations_promotes_on_the_last_pass() {
    // Evaluations every 4s, the last one (passed) at 128, before the period ends at 130:
    // the next step, even without an evaluation, promotes on it.
    let mut rig = Rig::new();
    rig.pod(A, 100);
    for t in (100..=128).step_by(4) {
        assert_eq!(rig.step(t, Some(pass(A))).effects, vec![]);
    }
    // The last evaluation (at 128) passed; at 131 the period is over.
    let d = rig.step(131, None);
    assert_eq!(
        d.effects,
        vec![Effect::Promoted {
            revision: A.into(),
            analysed_seconds: 31.0
        }]
    );
}

#[test]
fn no_promotion_while_the_last_evaluation_is_inconclusive() {
    let mut rig = Rig::new();
    rig.pod(A, 100);
    for t in (100..130).step_by(2) {
        assert_eq!(rig.step(t, Some(pass(A))).effects, vec![]);
    }
    let d = rig.step(130, Some(no_data(A)));
    assert_eq!(d.effects, vec![]);
    assert_eq!(d.state.stable, None);
    let last = rig.analysis().last_evaluation.clone().expect("last");
    assert_eq!(
        (last.verdict.as_str(), last.counted_as.as_str()),
        ("Inconclusive", "Inconclusive")
    );
    assert_eq!(
        last.message,
        "execution p99 has 20 samples (< minSamples), objective 5ms"
    );
    // Nor without a new evaluation, nor with an unreachable endpoint.
    assert_eq!(rig.step(131, None).effects, vec![]);
    assert_eq!(rig.step(132, Some(unreachable(A))).effects, vec![]);
    assert_eq!(rig.analysis().inconclusive, 2);
    assert_eq!(rig.analysis().consecutive_passes, 15);
    assert_eq!(rig.state.stable, None);
    // The next pass promotes.
    let d = rig.step(134, Some(pass(A)));
    assert_eq!(
        d.effects,
        vec![Effect::Promoted {
            revision: A.into(),
            analysed_seconds: 34.0
        }]
    );
}

#[test]
fn no_promotion_right_after_a_failed_evaluation() {
    let mut rig = Rig::new();
    rig.pod(A, 100);
    for t in (100..130).step_by(2) {
        assert_eq!(rig.step(t, Some(pass(A))).effects, vec![]);
    }
    let d = rig.step(130, Some(fail(A)));
    assert_eq!(d.effects, vec![]);
    assert_eq!(rig.analysis().consecutive_failures, 1);
    assert_eq!(rig.analysis().failing_since, Some(time(130)));
    assert_eq!(rig.step(131, None).effects, vec![]);
    // One pass ends the run of failures; the period is over, so it promotes.
    let d = rig.step(132, Some(pass(A)));
    assert!(
        matches!(d.effects.as_slice(), [Effect::Promoted { .. }]),
        "{:?}",
        d.effects
    );
    assert_eq!(rig.analysis().failing_since, None);
    assert_eq!(rig.analysis().failed, 1);
}

#[test]
fn no_data_pass_counts_an_inconclusive_evaluation_as_passed() {
    let mut rig = Rig::new();
    rig.slo.no_data = NoDataPolicy::Pass;
    rig.pod(A, 100);
    for t in (100..130).step_by(2) {
        assert_eq!(rig.step(t, Some(unreachable(A))).effects, vec![]);
    }
    let d = rig.step(130, Some(unreachable(A)));
    assert_eq!(
        d.effects,
        vec![Effect::Promoted {
            revision: A.into(),
            analysed_seconds: 30.0
        }]
    );
    let a = rig.analysis();
    assert_eq!((a.passed, a.inconclusive), (16, 0));
    let last = a.last_evaluation.as_ref().expect("last");
    assert_eq!(
        (last.verdict.as_str(), last.counted_as.as_str()),
        ("Inconclusive", "Pass")
    );
    assert_eq!(last.message, UNREACHABLE_MESSAGE);
}

#[test]
fn evaluations_do_not_count_before_the_pod_of_the_target_was_ready() {
    let mut rig = Rig::new();
    // No pod yet.
    let d = rig.step(100, Some(fail(A)));
    assert_eq!((d.target.as_str(), d.effects.len()), (A, 0));
    // A pod of A that is not ready.
    rig.pod = PodView {
        revision: Some(A.into()),
        ready: false,
        ready_since: None,
    };
    rig.step(102, Some(fail(A)));
    // A ready pod of another revision.
    rig.pod(C, 90);
    rig.step(104, Some(fail(A)));
    let a = rig.analysis();
    assert_eq!(a.revision, A);
    assert_eq!((a.passed, a.failed, a.inconclusive), (0, 0, 0));
    assert_eq!(a.last_evaluation, None);
    assert_eq!(a.started_at, None);
    // Once the pod of A is ready its analysis starts when it became ready.
    rig.pod(A, 105);
    rig.step(106, Some(fail(A)));
    let a = rig.analysis();
    assert_eq!(a.started_at, Some(time(105)));
    assert_eq!(a.failed, 1);
}

fn not_ready(rev: &str) -> PodView {
    PodView {
        revision: Some(rev.into()),
        ready: false,
        ready_since: None,
    }
}

#[test]
fn evaluable_once_the_analysis_of_the_target_has_started() {
    let mut rig = Rig::new();
    rig.promote_a();
    rig.spec(B);
    rig.step(100, None);
    // B's analysis has not started: only a ready pod of B is evaluable.
    assert!(!rollout::evaluable(&rig.state, B, &not_ready(B)));
    assert!(rollout::evaluable(&rig.state, B, &ready_pod(B, 105)));
    assert!(!rollout::evaluable(&rig.state, B, &ready_pod(A, 0)));
    assert!(!rollout::evaluable(&rig.state, B, &PodView::default()));
    assert!(rollout::evaluable(&RolloutState::default(), B, &ready_pod(B, 105)));
    assert!(!rollout::evaluable(&RolloutState::default(), B, &not_ready(B)));
    rig.pod(B, 105);
    rig.step(106, Some(pass(B)));
    // Started: a pod of B that stops being ready is still evaluated (as no data).
    assert!(rollout::evaluable(&rig.state, B, &not_ready(B)));
    assert!(!rollout::evaluable(&rig.state, B, &not_ready(A)));
    // Another target's analysis does not make B's pod evaluable.
    assert!(!rollout::evaluable(&rig.state, C, &not_ready(C)));
}

#[test]
fn a_pod_that_stops_being_ready_gives_no_data() {
    let not_ready_reading = || unreachable_because(B, "the MPC pod is not ready");
    // noData = Inconclusive: counted as inconclusive, neither failing nor passing.
    let mut rig = Rig::new();
    rig.promote_a();
    rig.spec(B);
    rig.pod(B, 105);
    rig.step(106, Some(fail(B)));
    rig.pod = not_ready(B);
    for t in [108, 110, 112, 114] {
        let d = rig.step(t, Some(not_ready_reading()));
        assert_eq!((d.target.as_str(), d.effects.as_slice()), (B, &[][..]), "t={t}");
    }
    let a = rig.analysis();
    assert_eq!((a.failed, a.inconclusive, a.consecutive_failures), (1, 4, 1));
    assert_eq!(
        a.last_evaluation.as_ref().map(|e| e.message.as_str()),
        Some("status endpoint unreachable: the MPC pod is not ready")
    );
    // Passing evaluations of a pod that is not ready never promote it.
    for t in (140..150).step_by(2) {
        assert_eq!(rig.step(t, Some(pass(B))).effects, vec![], "t={t}");
    }
    assert_eq!(rig.state.stable.as_deref(), Some(A));
    // Ready again (and the analysis period long over): the next step promotes.
    rig.pod(B, 150);
    let d = rig.step(151, None);
    assert!(
        matches!(d.effects.as_slice(), [Effect::Promoted { .. }]),
        "{:?}",
        d.effects
    );
    // The analysis still started when the pod first became ready.
    assert_eq!(rig.analysis().started_at, Some(time(105)));

    // noData = Breach: a crashed pod rolls back.
    let mut rig = Rig::new();
    rig.slo.no_data = NoDataPolicy::Breach;
    rig.promote_a();
    rig.spec(B);
    rig.pod(B, 105);
    rig.step(106, Some(fail(B)));
    rig.pod = not_ready(B);
    assert_eq!(rig.step(108, Some(not_ready_reading())).effects, vec![]);
    let d = rig.step(110, Some(not_ready_reading()));
    let record = rollback_record(&d);
    assert_eq!((record.from.as_str(), record.to.as_str()), (B, A));
    assert_eq!(record.message, "status endpoint unreachable: the MPC pod is not ready");
    assert_eq!(record.breach_started_at, Some(time(106)));
    assert_eq!(d.target, A);
}

#[test]
fn analysis_never_starts_in_the_future() {
    let mut rig = Rig::new();
    // A clock skew: the pod claims to have become ready after now.
    rig.pod(A, 200);
    rig.step(100, Some(pass(A)));
    assert_eq!(rig.analysis().started_at, Some(time(100)));
    // Without a readiness time it is now.
    let mut rig = Rig::new();
    rig.pod = PodView {
        revision: Some(A.into()),
        ready: true,
        ready_since: None,
    };
    rig.step(77, Some(pass(A)));
    assert_eq!(rig.analysis().started_at, Some(time(77)));
}

// ---------------------------------------------------------------------------------------
// Breaches

#[test]
fn a_breach_needs_consecutive_breaches_failures_in_a_row() {
    let mut rig = Rig::new();
    rig.spec(B);
    rig.pod(B, 100);
    for t in [100, 102] {
        let d = rig.step(t, Some(fail(B)));
        assert_eq!(d.effects, vec![], "t={t}");
        assert_eq!(rig.analysis().breached_since, None);
    }
    let d = rig.step(104, Some(fail(B)));
    assert_eq!(
        d.effects,
        vec![breached(B, FAIL_MESSAGE, "no revision has met its SLOs yet")]
    );
    assert_eq!(d.target, B);
    assert_eq!((d.state.failed.as_ref(), d.state.last_rollback.as_ref()), (None, None));
    let a = rig.analysis();
    assert_eq!(a.breached_since, Some(time(104)));
    assert_eq!(a.failing_since, Some(time(100)));
    assert_eq!((a.consecutive_failures, a.failed), (3, 3));
    assert_eq!(a.phase, rollout::ANALYZING);
    // Reported once.
    assert_eq!(rig.step(106, Some(fail(B))).effects, vec![]);
    assert_eq!(rig.analysis().breached_since, Some(time(104)));
}

#[test]
fn flapping_never_breaches() {
    let mut rig = Rig::new();
    rig.promote_a();
    rig.spec(B);
    rig.pod(B, 100);
    // fail, fail, pass, fail, fail with consecutiveBreaches = 3.
    for (t, e) in [
        (100, fail(B)),
        (102, fail(B)),
        (104, pass(B)),
        (106, fail(B)),
        (108, fail(B)),
    ] {
        let d = rig.step(t, Some(e));
        assert_eq!((d.target.as_str(), d.effects.as_slice()), (B, &[][..]), "t={t}");
    }
    let a = rig.analysis();
    assert_eq!((a.consecutive_failures, a.failed, a.passed), (2, 4, 1));
    assert_eq!(a.failing_since, Some(time(106)));
    assert_eq!(a.breached_since, None);
    assert_eq!(rig.state.failed, None);
    // A third failure in a row does breach; the run began at 106.
    let d = rig.step(110, Some(fail(B)));
    assert_eq!(rollback_record(&d).breach_started_at, Some(time(106)));
}

#[test]
fn inconclusive_evaluations_neither_count_nor_reset_the_run() {
    let mut rig = Rig::new();
    rig.promote_a();
    rig.spec(B);
    rig.pod(B, 100);
    for (t, e) in [(100, fail(B)), (102, no_data(B)), (104, fail(B)), (106, unreachable(B))] {
        assert_eq!(rig.step(t, Some(e)).effects, vec![], "t={t}");
    }
    let a = rig.analysis();
    assert_eq!((a.consecutive_failures, a.failed, a.inconclusive), (2, 2, 2));
    assert_eq!(a.failing_since, Some(time(100)));
    let d = rig.step(108, Some(fail(B)));
    let record = rollback_record(&d);
    assert_eq!(record.breach_started_at, Some(time(100)));
    assert_eq!(record.time, time(108));
}

#[test]
fn one_consecutive_breach_breaches_at_the_first_failure_and_zero_means_one() {
    for consecutive in [1, 0] {
        let mut rig = Rig::new();
        rig.slo.consecutive_breaches = consecutive;
        rig.promote_a();
        rig.spec(B);
        rig.pod(B, 100);
        let d = rig.step(101, Some(fail(B)));
        assert_eq!(d.target, A, "consecutiveBreaches {consecutive}");
        assert_eq!(rollback_record(&d).breach_started_at, Some(time(101)));
    }
}

#[test]
fn no_data_breach_rolls_back_an_unreachable_revision() {
    let mut rig = Rig::new();
    rig.slo.no_data = NoDataPolicy::Breach;
    rig.promote_a();
    rig.spec(B);
    rig.pod(B, 100);
    assert_eq!(rig.step(102, Some(unreachable(B))).effects, vec![]);
    let last = rig.analysis().last_evaluation.clone().expect("last");
    assert_eq!(
        (last.verdict.as_str(), last.counted_as.as_str()),
        ("Inconclusive", "Fail")
    );
    assert_eq!(rig.step(104, Some(no_data(B))).effects, vec![]);
    let d = rig.step(106, Some(unreachable(B)));
    let record = rollback_record(&d);
    assert_eq!((record.from.as_str(), record.to.as_str()), (B, A));
    assert_eq!(record.message, UNREACHABLE_MESSAGE);
    assert_eq!(record.measurements, vec![]);
    assert_eq!(record.breach_started_at, Some(time(102)));
    assert_eq!(d.target, A);
    assert_eq!(d.state.failed.as_deref(), Some(B));
}

#[test]
fn no_data_inconclusive_waits_on_an_unreachable_revision() {
    let mut rig = Rig::new();
    rig.promote_a();
    rig.spec(B);
    rig.pod(B, 100);
    for t in (100..=160).step_by(2) {
        let d = rig.step(t, Some(unreachable(B)));
        assert_eq!((d.target.as_str(), d.effects.as_slice()), (B, &[][..]), "t={t}");
    }
    let a = rig.analysis();
    assert_eq!((a.inconclusive, a.failed, a.passed), (31, 0, 0));
    assert_eq!(a.phase, rollout::ANALYZING);
    assert_eq!(rig.state.stable.as_deref(), Some(A));
}

// ---------------------------------------------------------------------------------------
// Rollback

#[test]
fn a_breach_of_a_new_revision_rolls_back_to_the_stable_one() {
    let (rig, d) = Rig::rolled_back();
    let expected = RollbackRecord {
        time: time(110),
        from: B.into(),
        to: A.into(),
        reason: rollout::LATENCY_SLO_BREACHED.into(),
        message: FAIL_MESSAGE.into(),
        breach_started_at: Some(time(106)),
        stable_ready_at: None,
        measurements: fail(B).records(),
    };
    assert_eq!(d.effects, vec![Effect::RolledBack(Box::new(expected.clone()))]);
    assert_eq!(d.target, A);
    assert_eq!(d.state.stable.as_deref(), Some(A));
    assert_eq!(d.state.failed.as_deref(), Some(B));
    assert_eq!(d.state.last_rollback, Some(expected));
    // The measurements carry the numbers.
    let m = &d.state.last_rollback.as_ref().expect("record").measurements[0];
    assert_eq!(
        (
            m.slo.as_str(),
            m.measured.as_deref(),
            m.threshold.as_str(),
            m.verdict.as_str()
        ),
        ("executionP99", Some("12.3ms"), "5ms", "Fail")
    );
    // The stable revision is watched afresh, not analysed again.
    let a = rig.analysis();
    assert_eq!(a.revision, A);
    assert_eq!(a.phase, rollout::WATCHING);
    assert_eq!((a.passed, a.failed, a.consecutive_failures), (0, 0, 0));
    assert_eq!((a.started_at.as_ref(), a.last_evaluation.as_ref()), (None, None));
}

#[test]
fn after_a_rollback_the_stable_revision_keeps_running_without_a_retry() {
    let (mut rig, _) = Rig::rolled_back();
    // The pod is still the breaching one: the spec still asks for B, A is the target.
    for t in [111, 112, 113] {
        let d = rig.step(t, Some(fail(B)));
        assert_eq!(d.target, A, "t={t}");
        assert_eq!(d.effects, vec![], "t={t}");
        assert_eq!(d.state.failed.as_deref(), Some(B));
    }
    // B's evaluations do not count against (or for) A.
    let a = rig.analysis();
    assert_eq!((a.revision.as_str(), a.failed, a.passed), (A, 0, 0));
    assert_eq!(a.last_evaluation, None);
    // The breaching pod going away changes nothing either.
    rig.pod = PodView::default();
    assert_eq!(rig.step(114, None).target, A);
    assert_eq!(rollout::target(&rig.state, B, None), A);
}

#[test]
fn the_stable_pod_becoming_ready_after_a_rollback_is_reported_once() {
    let (mut rig, _) = Rig::rolled_back();
    rig.step(111, None);
    rig.pod(A, 114);
    let d = rig.step(115, None);
    assert_eq!(
        d.effects,
        vec![Effect::StableReady {
            revision: A.into(),
            seconds_since_breach: Some(8.0)
        }]
    );
    assert_eq!(d.target, A);
    let record = d.state.last_rollback.as_ref().expect("record");
    assert_eq!(record.stable_ready_at, Some(time(114)));
    assert_eq!(record.breach_started_at, Some(time(106)));
    assert_eq!(rig.analysis().started_at, Some(time(114)));
    // Once; and A is watched from now on.
    let d = rig.step(117, Some(pass(A)));
    assert_eq!(d.effects, vec![]);
    let a = rig.analysis();
    assert_eq!(
        (a.revision.as_str(), a.phase.as_str(), a.passed),
        (A, rollout::WATCHING, 1)
    );
    assert_eq!(d.state.failed.as_deref(), Some(B));
}

#[test]
fn stable_ready_is_never_before_the_rollback() {
    let (mut rig, _) = Rig::rolled_back();
    // A pod of A that claims to have been ready since before the rollback at 110.
    rig.pod(A, 90);
    let d = rig.step(112, None);
    assert_eq!(
        d.effects,
        vec![Effect::StableReady {
            revision: A.into(),
            seconds_since_breach: Some(4.0)
        }]
    );
    assert_eq!(d.state.last_rollback.and_then(|r| r.stable_ready_at), Some(time(110)));
}

#[test]
fn a_spec_change_releases_the_failed_revision() {
    let mut rig = Rig::back_on_stable();
    rig.spec(C);
    let d = rig.step(120, None);
    assert_eq!(d.target, C);
    assert_eq!(d.effects, vec![]);
    assert_eq!(d.state.failed, None);
    assert_eq!(d.state.stable.as_deref(), Some(A));
    // The record of the last rollback stays.
    assert_eq!(d.state.last_rollback.as_ref().map(|r| r.from.as_str()), Some(B));
    let a = rig.analysis();
    assert_eq!((a.revision.as_str(), a.phase.as_str()), (C, rollout::ANALYZING));
    // C is analysed like any new revision.
    rig.pod(C, 125);
    let d = rig.step(126, Some(pass(C)));
    assert_eq!((d.target.as_str(), d.effects.as_slice()), (C, &[][..]));
    assert_eq!(rig.analysis().passed, 1);
}

#[test]
fn a_spec_change_back_to_the_failed_revision_runs_it_again() {
    let mut rig = Rig::back_on_stable();
    rig.spec(C);
    rig.step(120, None);
    rig.spec(B);
    let d = rig.step(130, None);
    assert_eq!(d.target, B);
    assert_eq!(d.effects, vec![]);
    assert_eq!(d.state.failed, None);
    let a = rig.analysis();
    assert_eq!(
        (a.revision.as_str(), a.phase.as_str(), a.failed),
        (B, rollout::ANALYZING, 0)
    );
    // And it can be rolled back again.
    rig.pod(B, 135);
    for t in [136, 138] {
        assert_eq!(rig.step(t, Some(fail(B))).effects, vec![]);
    }
    let d = rig.step(140, Some(fail(B)));
    let record = rollback_record(&d);
    assert_eq!((record.from.as_str(), record.to.as_str()), (B, A));
    assert_eq!(record.breach_started_at, Some(time(136)));
}

#[test]
fn the_retry_annotation_releases_the_failed_revision_once_per_value() {
    let mut rig = Rig::back_on_stable();
    rig.retry = Some("1".into());
    let d = rig.step(120, None);
    assert_eq!(d.effects, vec![Effect::Retrying { revision: B.into() }]);
    assert_eq!(d.target, B);
    assert_eq!(d.state.failed, None);
    assert_eq!(d.state.observed_retry.as_deref(), Some("1"));
    assert_eq!(rig.analysis().revision, B);
    assert_eq!(rig.analysis().phase, rollout::ANALYZING);
    // Nothing more with the same value.
    let d = rig.step(121, None);
    assert_eq!((d.target.as_str(), d.effects.as_slice()), (B, &[][..]));

    // B breaches again and is rolled back again.
    rig.pod(B, 125);
    for t in [126, 128] {
        assert_eq!(rig.step(t, Some(fail(B))).effects, vec![]);
    }
    let d = rig.step(130, Some(fail(B)));
    assert_eq!(rollback_record(&d).breach_started_at, Some(time(126)));
    assert_eq!(
        d.state.last_rollback.as_ref().and_then(|r| r.stable_ready_at.clone()),
        None
    );

    // The annotation still says 1: B stays failed.
    for t in [131, 132] {
        let d = rig.step(t, None);
        assert_eq!((d.target.as_str(), d.effects.as_slice()), (A, &[][..]), "t={t}");
        assert_eq!(d.state.failed.as_deref(), Some(B));
    }
    assert_eq!(rollout::target(&rig.state, B, Some("1")), A);
    // Removing it does nothing either.
    rig.retry = None;
    assert_eq!(rig.step(133, None).target, A);
    // A new value retries.
    assert_eq!(rollout::target(&rig.state, B, Some("2")), B);
    rig.retry = Some("2".into());
    let d = rig.step(134, None);
    assert_eq!(d.effects, vec![Effect::Retrying { revision: B.into() }]);
    assert_eq!(d.target, B);
    assert_eq!(d.state.observed_retry.as_deref(), Some("2"));
}

#[test]
fn a_retry_value_seen_before_the_failure_does_not_release_it() {
    let mut rig = Rig::new();
    rig.retry = Some("x".into());
    rig.promote_a();
    assert_eq!(rig.state.observed_retry.as_deref(), Some("x"));
    let d = rig.roll_out_failing_b();
    assert_eq!(d.target, A);
    let d = rig.step(111, None);
    assert_eq!((d.target.as_str(), d.effects.as_slice()), (A, &[][..]));
}

#[test]
fn target_agrees_with_the_step() {
    let (rig, _) = Rig::rolled_back();
    assert_eq!(rollout::target(&rig.state, B, None), A);
    assert_eq!(rollout::target(&rig.state, C, None), C);
    assert_eq!(rollout::target(&rig.state, A, None), A);
    assert_eq!(rollout::target(&rig.state, B, Some("new")), B);
    assert_eq!(rollout::target(&RolloutState::default(), B, None), B);
    // target() does not change the state it is given.
    let before = rig.state.clone();
    let _ = rollout::target(&rig.state, B, Some("new"));
    assert_eq!(rig.state, before);
}

#[test]
fn without_auto_rollback_a_breach_is_only_reported() {
    let mut rig = Rig::new();
    rig.rollout.auto_rollback = false;
    rig.promote_a();
    let d = rig.roll_out_failing_b();
    assert_eq!(
        d.effects,
        vec![breached(B, FAIL_MESSAGE, "rollout.autoRollback is false")]
    );
    assert_eq!(d.target, B);
    assert_eq!(d.state.failed, None);
    assert_eq!(d.state.last_rollback, None);
    assert_eq!(d.state.stable.as_deref(), Some(A));
    let a = rig.analysis();
    assert_eq!((a.revision.as_str(), a.phase.as_str()), (B, rollout::ANALYZING));
    assert_eq!(a.breached_since, Some(time(110)));
    let d = rig.step(112, Some(fail(B)));
    assert_eq!((d.target.as_str(), d.effects.as_slice()), (B, &[][..]));
}

#[test]
fn a_breach_of_the_stable_revision_recovers_after_consecutive_passes() {
    let mut rig = Rig::new();
    rig.promote_a();
    for t in [32, 34] {
        assert_eq!(rig.step(t, Some(fail(A))).effects, vec![]);
    }
    let d = rig.step(36, Some(fail(A)));
    assert_eq!(d.effects, vec![breached(A, FAIL_MESSAGE, "it is the stable revision")]);
    assert_eq!(d.target, A);
    assert_eq!((d.state.failed.as_ref(), d.state.last_rollback.as_ref()), (None, None));
    assert_eq!(rig.analysis().breached_since, Some(time(36)));
    assert_eq!(rig.analysis().failing_since, Some(time(32)));

    // Flapping does not recover: pass, pass, fail, pass, pass (inconclusive in between).
    for (t, e) in [
        (38, pass(A)),
        (40, pass(A)),
        (42, fail(A)),
        (44, pass(A)),
        (46, pass(A)),
        (47, no_data(A)),
    ] {
        let d = rig.step(t, Some(e));
        assert_eq!((d.target.as_str(), d.effects.as_slice()), (A, &[][..]), "t={t}");
        assert_eq!(rig.analysis().breached_since, Some(time(36)), "t={t}");
    }
    // The third pass in a row recovers.
    let d = rig.step(48, Some(pass(A)));
    assert_eq!(d.effects, vec![Effect::Recovered { revision: A.into() }]);
    let a = rig.analysis();
    assert_eq!(a.breached_since, None);
    assert_eq!(a.consecutive_passes, 3);
    assert_eq!(a.phase, rollout::WATCHING);
    // The stable revision's analysis period is not restarted.
    assert_eq!(a.started_at, Some(time(0)));
    assert_eq!(d.state.stable.as_deref(), Some(A));
    // A new breach is reported again.
    for t in [50, 52] {
        rig.step(t, Some(fail(A)));
    }
    let d = rig.step(54, Some(fail(A)));
    assert_eq!(d.effects, vec![breached(A, FAIL_MESSAGE, "it is the stable revision")]);
}

#[test]
fn a_breach_without_a_stable_revision_recovers_and_restarts_its_analysis() {
    let mut rig = Rig::new();
    rig.spec(B);
    rig.pod(B, 100);
    for t in [100, 102] {
        rig.step(t, Some(fail(B)));
    }
    let d = rig.step(104, Some(fail(B)));
    assert_eq!(
        d.effects,
        vec![breached(B, FAIL_MESSAGE, "no revision has met its SLOs yet")]
    );
    for t in [106, 108] {
        assert_eq!(rig.step(t, Some(pass(B))).effects, vec![], "t={t}");
    }
    let d = rig.step(110, Some(pass(B)));
    assert_eq!(d.effects, vec![Effect::Recovered { revision: B.into() }]);
    assert_eq!(rig.analysis().started_at, Some(time(110)));
    assert_eq!(rig.analysis().phase, rollout::ANALYZING);
    // The whole analysis period again, from the recovery.
    for t in (112..140).step_by(2) {
        assert_eq!(rig.step(t, Some(pass(B))).effects, vec![], "t={t}");
    }
    let d = rig.step(140, Some(pass(B)));
    assert_eq!(
        d.effects,
        vec![Effect::Promoted {
            revision: B.into(),
            analysed_seconds: 30.0
        }]
    );
    assert_eq!(d.state.stable.as_deref(), Some(B));
}

#[test]
fn a_breached_revision_is_not_promoted_even_after_the_period() {
    let mut rig = Rig::new();
    rig.spec(B);
    rig.pod(B, 100);
    for t in [100, 102, 104] {
        rig.step(t, Some(fail(B)));
    }
    // Two passes (not enough to recover) long after the period.
    for t in [200, 202] {
        let d = rig.step(t, Some(pass(B)));
        assert_eq!(d.effects, vec![], "t={t}");
        assert_eq!(d.state.stable, None);
    }
}

// ---------------------------------------------------------------------------------------
// Crash safety

struct Event {
    t: i64,
    update: &'static str,
    retry: Option<&'static str>,
    pod: PodView,
    evaluation: Option<Evaluation>,
}

/// Promotion of A, rollback of B, A ready again, a retry of B, B promoted, B breached
/// as the stable revision, B recovered.
fn script() -> Vec<Event> {
    let ev = |t, update, retry, pod: &PodView, evaluation| Event {
        t,
        update,
        retry,
        pod: pod.clone(),
        evaluation,
    };
    let mut s = Vec::new();
    let pod_a = ready_pod(A, 0);
    for t in (0..=30).step_by(2) {
        s.push(ev(t, A, None, &pod_a, Some(pass(A))));
    }
    s.push(ev(100, B, None, &pod_a, None));
    let pod_b = ready_pod(B, 105);
    for (t, e) in [(106, fail(B)), (107, no_data(B)), (108, fail(B)), (110, fail(B))] {
        s.push(ev(t, B, None, &pod_b, Some(e)));
    }
    s.push(ev(111, B, None, &pod_b, Some(fail(B))));
    let pod_a = ready_pod(A, 114);
    s.push(ev(115, B, None, &pod_a, None));
    s.push(ev(117, B, None, &pod_a, Some(pass(A))));
    s.push(ev(120, B, Some("1"), &pod_a, None));
    let pod_b = ready_pod(B, 125);
    for t in (126..=156).step_by(2) {
        s.push(ev(t, B, Some("1"), &pod_b, Some(pass(B))));
    }
    for t in [158, 160, 162] {
        s.push(ev(t, B, Some("1"), &pod_b, Some(fail(B))));
    }
    for t in [164, 166, 168] {
        s.push(ev(t, B, Some("1"), &pod_b, Some(pass(B))));
    }
    s
}

fn run_script(mut carry: impl FnMut(&RolloutState) -> RolloutState) -> Vec<Decision> {
    let mut state = RolloutState::default();
    let slo = Default::default();
    let rollout_spec = Default::default();
    script()
        .iter()
        .map(|e| {
            let inputs = Inputs {
                update: e.update,
                retry: e.retry,
                pod: &e.pod,
                commanding: None,
                evaluation: e.evaluation.as_ref(),
                now: ts(e.t),
            };
            let d = rollout::step(&state, &inputs, &slo, &rollout_spec);
            state = carry(&d.state);
            d
        })
        .collect()
}

#[test]
fn the_state_stored_in_the_status_continues_like_the_state_in_memory() {
    let in_memory = run_script(Clone::clone);

    // The script does what it says.
    let effects: Vec<&Effect> = in_memory.iter().flat_map(|d| &d.effects).collect();
    let kinds: Vec<&str> = effects
        .iter()
        .map(|e| match e {
            Effect::Retrying { .. } => "Retrying",
            Effect::Promoted { .. } => "Promoted",
            Effect::RolledBack(_) => "RolledBack",
            Effect::Breached { .. } => "Breached",
            Effect::Recovered { .. } => "Recovered",
            Effect::StableReady { .. } => "StableReady",
        })
        .collect();
    assert_eq!(
        kinds,
        [
            "Promoted",
            "RolledBack",
            "StableReady",
            "Retrying",
            "Promoted",
            "Breached",
            "Recovered"
        ]
    );
    let last = in_memory.last().expect("decisions");
    assert_eq!(last.state.stable.as_deref(), Some(B));
    assert_eq!(last.target, B);

    // Stored into a status (which also holds fields the machine does not own) and read back.
    let mut status = MpcControllerStatus {
        phase: Some("Running".into()),
        observed_generation: Some(7),
        current_revision: Some(A.into()),
        ..MpcControllerStatus::default()
    };
    let via_status = run_script(|s| {
        s.clone().store(&mut status);
        assert_eq!(status.phase.as_deref(), Some("Running"));
        RolloutState::from_status(Some(&status))
    });
    assert_eq!(via_status, in_memory);

    // And through the JSON the API server stores, as an operator restarted after every step.
    let via_json = run_script(|s| {
        let mut status = MpcControllerStatus::default();
        s.clone().store(&mut status);
        let json = serde_json::to_string(&status).expect("serialise");
        let back: MpcControllerStatus = serde_json::from_str(&json).expect("deserialise");
        RolloutState::from_status(Some(&back))
    });
    assert_eq!(via_json, in_memory);
}

#[test]
fn the_stored_rollout_state_has_the_crd_field_names() {
    let (rig, _) = Rig::rolled_back();
    let mut status = MpcControllerStatus::default();
    rig.state.clone().store(&mut status);
    assert_eq!(status.stable_revision.as_deref(), Some(A));
    assert_eq!(status.failed_revision.as_deref(), Some(B));
    let json = serde_json::to_value(&status).expect("json");
    assert_eq!(json["stableRevision"], A);
    assert_eq!(json["failedRevision"], B);
    assert_eq!(json["analysis"]["revision"], A);
    assert_eq!(json["analysis"]["phase"], "Watching");
    let rb = &json["lastRollback"];
    assert_eq!(rb["from"], B);
    assert_eq!(rb["to"], A);
    assert_eq!(rb["reason"], "LatencySLOBreached");
    assert_eq!(rb["message"], FAIL_MESSAGE);
    assert_eq!(rb["time"], "1970-01-01T00:01:50Z");
    assert_eq!(rb["breachStartedAt"], "1970-01-01T00:01:46Z");
    assert!(rb.get("stableReadyAt").is_none());
    assert_eq!(rb["measurements"][0]["slo"], "executionP99");
    assert_eq!(rb["measurements"][0]["measured"], "12.3ms");
    assert_eq!(RolloutState::from_status(Some(&status)), rig.state);
}

#[test]
fn no_status_is_the_initial_state() {
    assert_eq!(RolloutState::from_status(None), RolloutState::default());
    assert_eq!(
        RolloutState::from_status(Some(&MpcControllerStatus::default())),
        RolloutState::default()
    );
}

// ---------------------------------------------------------------------------------------
// When to evaluate

#[test]
fn evaluation_due_honours_the_interval() {
    let mut rig = Rig::new();
    rig.spec(B);
    rig.pod(B, 100);
    let slo = rig.slo.clone();
    // Nothing evaluated yet.
    assert_eq!(rollout::evaluation_due(&rig.state, B, &slo, ts(100)), Ok(()));
    rig.step(100, Some(pass(B)));
    assert_eq!(rollout::evaluation_due(&rig.state, B, &slo, ts(101)), Err(1.0));
    assert_eq!(rollout::evaluation_due(&rig.state, B, &slo, ts(100)), Err(2.0));
    let early = rollout::evaluation_due(&rig.state, B, &slo, Timestamp::from_millisecond(101_700).expect("ts"));
    assert!(matches!(early, Err(w) if (w - 0.3).abs() < 1e-9), "{early:?}");
    // A little early (within 10% of the interval) is due.
    let jitter = Timestamp::from_millisecond(101_850).expect("ts");
    assert_eq!(rollout::evaluation_due(&rig.state, B, &slo, jitter), Ok(()));
    assert_eq!(rollout::evaluation_due(&rig.state, B, &slo, ts(102)), Ok(()));
    assert_eq!(rollout::evaluation_due(&rig.state, B, &slo, ts(500)), Ok(()));
    // Another revision has not been evaluated.
    assert_eq!(rollout::evaluation_due(&rig.state, A, &slo, ts(100)), Ok(()));
    // A longer interval.
    let slow = edge_mpc_operator::crd::SloSpec {
        interval: edge_mpc_config::Duration::from_secs(10),
        ..slo
    };
    assert_eq!(rollout::evaluation_due(&rig.state, B, &slow, ts(105)), Err(5.0));
    assert_eq!(rollout::evaluation_due(&rig.state, B, &slow, ts(109)), Ok(()));
}

// ---------------------------------------------------------------------------------------
// Revision history

fn mk_mpc(spec: MpcControllerSpec) -> MpcController {
    let mut mpc = MpcController::new("hb", spec);
    mpc.metadata.namespace = Some("flight".into());
    mpc.metadata.uid = Some("0b4c9c1e-1111-2222-3333-444455556666".into());
    mpc.metadata.generation = Some(3);
    mpc
}

fn example_spec(name: &str) -> MpcControllerSpec {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../examples")
        .join(format!("{name}.yaml"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let obj: MpcController = serde_yaml_ng::from_str(&text).unwrap_or_else(|e| panic!("{name}: {e}"));
    obj.spec
}

fn default_mpc() -> MpcController {
    mk_mpc(example_spec("circle"))
}

#[test]
fn a_controller_revision_holds_its_revision() {
    let mut hashes = Vec::new();
    for example in ["circle", "helix", "spiral"] {
        let mpc = mk_mpc(example_spec(example));
        let rev = desired::revision(&mpc);
        let cr = revisions::controller_revision(&mpc, &rev, 4);
        assert_eq!(cr.revision, 4);
        assert_eq!(cr.metadata.name, Some(format!("hb-{}", rev.hash)));
        assert_eq!(cr.metadata.name, Some(revisions::name(&mpc, &rev.hash)));
        assert_eq!(cr.metadata.namespace.as_deref(), Some("flight"));
        let labels = cr.metadata.labels.as_ref().expect("labels");
        assert_eq!(labels.get(LABEL_REVISION), Some(&rev.hash));
        assert_eq!(labels.get(LABEL_CONTROLLER).map(String::as_str), Some("hb"));
        assert_eq!(revisions::hash_of(&cr), Some(rev.hash.as_str()));
        let owners = cr.metadata.owner_references.as_ref().expect("owner references");
        assert_eq!(owners.len(), 1);
        assert_eq!(
            (owners[0].kind.as_str(), owners[0].name.as_str(), owners[0].uid.as_str()),
            ("MpcController", "hb", "0b4c9c1e-1111-2222-3333-444455556666")
        );
        assert_eq!(owners[0].controller, Some(true));

        assert_eq!(revisions::revision_of(&cr).as_ref(), Ok(&rev), "{example}");
        // As stored by the API server and read back.
        let json = serde_json::to_string(&cr).expect("serialise");
        let back: ControllerRevision = serde_json::from_str(&json).expect("deserialise");
        assert_eq!(revisions::revision_of(&back).as_ref(), Ok(&rev), "{example} via JSON");
        hashes.push(rev.hash);
    }
    hashes.sort();
    hashes.dedup();
    assert_eq!(hashes.len(), 3, "{hashes:?}");
}

#[test]
fn a_controller_revision_without_a_revision_is_an_error() {
    let mut cr = ControllerRevision::default();
    cr.metadata.name = Some("hb-0123456789".into());
    let err = revisions::revision_of(&cr).expect_err("no data");
    assert_eq!(err, "ControllerRevision hb-0123456789 has no data");
    cr.data = Some(RawExtension(serde_json::json!({"hash": "0123456789"})));
    let err = revisions::revision_of(&cr).expect_err("not a revision");
    assert!(
        err.starts_with("ControllerRevision hb-0123456789 holds no MPC revision: "),
        "{err}"
    );
}

fn mk_cr(hash: Option<&str>, number: i64) -> ControllerRevision {
    let mut cr = ControllerRevision {
        revision: number,
        ..ControllerRevision::default()
    };
    cr.metadata.name = Some(format!("hb-{}", hash.unwrap_or("unlabelled")));
    if let Some(h) = hash {
        cr.metadata.labels = Some(BTreeMap::from([(LABEL_REVISION.to_owned(), h.to_owned())]));
    }
    cr
}

fn history(entries: &[(&str, i64)]) -> Vec<ControllerRevision> {
    entries.iter().map(|(h, n)| mk_cr(Some(h), *n)).collect()
}

#[test]
fn number_for_numbers_the_spec_revision_above_every_other() {
    assert_eq!(revisions::number_for(&[], "a"), 1);
    let h = history(&[("a", 1), ("b", 2), ("c", 3)]);
    // A new hash.
    assert_eq!(revisions::number_for(&h, "d"), 4);
    // Already the highest: unchanged.
    assert_eq!(revisions::number_for(&h, "c"), 3);
    // An older configuration coming back.
    assert_eq!(revisions::number_for(&h, "a"), 4);
    assert_eq!(revisions::number_for(&h, "b"), 4);
    // The highest wherever it is listed.
    let h = history(&[("a", 5), ("b", 2)]);
    assert_eq!(revisions::number_for(&h, "a"), 5);
    assert_eq!(revisions::number_for(&h, "b"), 6);
    // A ControllerRevision without the label still counts for the highest number.
    let h = vec![mk_cr(None, 7), mk_cr(Some("a"), 3)];
    assert_eq!(revisions::number_for(&h, "a"), 8);
}

fn names(crs: &[&ControllerRevision]) -> Vec<String> {
    crs.iter()
        .map(|cr| cr.metadata.name.clone().unwrap_or_default())
        .collect()
}

fn sorted(mut v: Vec<String>) -> Vec<String> {
    v.sort();
    v
}

#[test]
fn to_prune_keeps_the_kept_hashes_and_the_newest_others() {
    let h = history(&[("a", 1), ("b", 2), ("c", 3), ("d", 4), ("e", 5), ("f", 6), ("g", 7)]);
    // g is the spec's and the pod's, c the stable one (old, but kept).
    let keep = ["g", "c"];
    assert_eq!(
        sorted(names(&revisions::to_prune(&h, &keep, 2))),
        ["hb-a", "hb-b", "hb-d"]
    );
    assert_eq!(
        sorted(names(&revisions::to_prune(&h, &keep, 0))),
        ["hb-a", "hb-b", "hb-d", "hb-e", "hb-f"]
    );
    assert_eq!(names(&revisions::to_prune(&h, &keep, 5)), Vec::<String>::new());
    assert_eq!(names(&revisions::to_prune(&h, &keep, 100)), Vec::<String>::new());
    // The newest are kept whatever the order of the list.
    let mut shuffled = h.clone();
    shuffled.reverse();
    shuffled.swap(1, 4);
    assert_eq!(
        sorted(names(&revisions::to_prune(&shuffled, &keep, 2))),
        ["hb-a", "hb-b", "hb-d"]
    );
    // A ControllerRevision without the revision label is not the operator's to delete.
    let mut h = h;
    h.push(mk_cr(None, 0));
    assert_eq!(
        sorted(names(&revisions::to_prune(&h, &keep, 0))),
        ["hb-a", "hb-b", "hb-d", "hb-e", "hb-f"]
    );
}

#[test]
fn to_prune_deletes_the_oldest_first() {
    let h = history(&[("a", 1), ("b", 2), ("c", 3), ("d", 4), ("e", 5), ("f", 6), ("g", 7)]);
    assert_eq!(
        names(&revisions::to_prune(&h, &["g", "c"], 2)),
        ["hb-a", "hb-b", "hb-d"]
    );
}

// ---------------------------------------------------------------------------------------
// The status the rollout state gives

fn mk_pod(name: &str, ready: bool, revision: Option<&str>) -> Pod {
    let mut pod = Pod::default();
    pod.metadata.name = Some(name.into());
    if let Some(r) = revision {
        pod.metadata.labels = Some(BTreeMap::from([(LABEL_REVISION.to_owned(), r.to_owned())]));
    }
    pod.status = Some(PodStatus {
        phase: Some("Running".into()),
        host_ip: Some("10.0.0.5".into()),
        conditions: Some(vec![PodCondition {
            type_: "Ready".into(),
            status: if ready { "True" } else { "False" }.into(),
            ..PodCondition::default()
        }]),
        ..PodStatus::default()
    });
    pod
}

fn cond<'a>(s: &'a MpcControllerStatus, t: &str) -> &'a Condition {
    status::find(&s.conditions, t).unwrap_or_else(|| panic!("no {t} condition"))
}

fn cond_of(s: &MpcControllerStatus, t: &str) -> (String, String) {
    let c = cond(s, t);
    (c.status.clone(), c.reason.clone())
}

fn pair(status: &str, reason: &str) -> (String, String) {
    (status.into(), reason.into())
}

/// The status with a ready master, the MPC pod at `pod_rev`, the spec at `update` and the
/// rig's state and target.
fn compute(rig: &Rig, d: &Decision, pod_rev: &str, now: i64) -> MpcControllerStatus {
    let mpc = default_mpc();
    let master = mk_pod("hb-rosmaster", true, None);
    let controller = mk_pod("hb-mpc", true, Some(pod_rev));
    let observed = Observed {
        master: Some(&master),
        controller: Some(&controller),
        shadow: None,
        master_uri: Some(MASTER.into()),
        update_revision: Some(rig.update.clone()),
        error: None,
        target_revision: Some(d.target.clone()),
        rollout: Some(d.state.clone()),
        latency: None,
        ..Observed::default()
    };
    status::compute(&mpc, &observed, None, time(now))
}

#[test]
fn status_after_a_rollback_reports_it() {
    let (mut rig, _) = Rig::rolled_back();
    rig.pod(A, 114);
    let d = rig.step(115, None);
    let s = compute(&rig, &d, A, 120);
    assert_eq!(s.phase.as_deref(), Some("RolledBack"));
    assert_eq!(cond_of(&s, status::READY), pair("True", "ControllerReady"));
    assert_eq!(
        cond(&s, status::READY).message,
        format!("MPC pod ready at stable revision {A}; revision {B} was rolled back")
    );
    assert_eq!(cond_of(&s, status::ROLLED_BACK), pair("True", "LatencySLOBreached"));
    assert_eq!(
        cond(&s, status::ROLLED_BACK).message,
        format!("rolled back from revision {B} to {A} at 1970-01-01T00:01:50Z: {FAIL_MESSAGE}")
    );
    assert_eq!(cond_of(&s, status::DEGRADED), pair("True", "LatencySLOBreached"));
    assert_eq!(
        cond(&s, status::DEGRADED).message,
        format!("revision {B} breached its latency SLOs ({FAIL_MESSAGE}) and was rolled back to {A}")
    );
    assert!(cond(&s, status::DEGRADED).message.contains("12.3ms > 5ms"));
    assert_eq!(cond_of(&s, status::PROGRESSING), pair("False", "RolledBack"));
    assert!(cond(&s, status::PROGRESSING).message.contains(status::RETRY_ANNOTATION));
    assert_eq!(cond_of(&s, status::SLOS_MET), pair("Unknown", "NotEvaluated"));
    assert_eq!(s.stable_revision.as_deref(), Some(A));
    assert_eq!(s.failed_revision.as_deref(), Some(B));
    assert_eq!(s.current_revision.as_deref(), Some(A));
    assert_eq!(s.update_revision.as_deref(), Some(B));
    assert_eq!(
        s.last_rollback.as_ref().and_then(|r| r.stable_ready_at.clone()),
        Some(time(114))
    );

    // The stable revision meets its SLOs: SLOsMet, but still rolled back and degraded.
    let d = rig.step(117, Some(pass(A)));
    let s = compute(&rig, &d, A, 118);
    assert_eq!(cond_of(&s, status::SLOS_MET), pair("True", "SLOsMet"));
    assert_eq!(cond_of(&s, status::DEGRADED), pair("True", "LatencySLOBreached"));
    assert_eq!(s.phase.as_deref(), Some("RolledBack"));
}

#[test]
fn status_while_the_breaching_revision_still_commands() {
    // Command goes back to the stable revision by a handover: until then the breaching
    // revision flies the UAV, and the status says so.
    let (rig, d) = Rig::rolled_back();
    let s = compute(&rig, &d, B, 110);
    assert_eq!(s.phase.as_deref(), Some("RolledBack"));
    assert_eq!(cond_of(&s, status::READY), pair("True", "ControllerReady"));
    assert_eq!(
        cond(&s, status::READY).message,
        format!("revision {B} commands the UAV")
    );
    assert_eq!(cond_of(&s, status::ROLLED_BACK), pair("True", "LatencySLOBreached"));
    assert_eq!(cond_of(&s, status::DEGRADED), pair("True", "LatencySLOBreached"));
}

#[test]
fn status_during_the_analysis() {
    let mut rig = Rig::new();
    rig.promote_a();
    rig.spec(B);
    rig.step(100, None);
    rig.pod(B, 105);
    let mut d = rig.step(106, Some(pass(B)));
    for t in [108, 110, 112, 114] {
        d = rig.step(t, Some(pass(B)));
    }
    let s = compute(&rig, &d, B, 115);
    assert_eq!(s.phase.as_deref(), Some("Analyzing"));
    assert_eq!(cond_of(&s, status::PROGRESSING), pair("True", "Analyzing"));
    assert_eq!(
        cond(&s, status::PROGRESSING).message,
        format!(
            "revision {B} is under analysis since 1970-01-01T00:01:45Z: it becomes stable once it has met its SLOs for 30s"
        )
    );
    assert_eq!(cond_of(&s, status::READY), pair("True", "ControllerReady"));
    assert_eq!(cond_of(&s, status::DEGRADED), pair("False", "AsExpected"));
    assert_eq!(cond_of(&s, status::ROLLED_BACK), pair("False", "SpecRevisionRunning"));
    assert_eq!(cond_of(&s, status::SLOS_MET), pair("True", "SLOsMet"));
    assert_eq!(s.stable_revision.as_deref(), Some(A));
    assert_eq!(s.analysis.as_ref().map(|a| a.phase.as_str()), Some(rollout::ANALYZING));

    // A failed evaluation under analysis: SLOFailing, not yet degraded.
    let d = rig.step(116, Some(fail(B)));
    let s = compute(&rig, &d, B, 116);
    assert_eq!(cond_of(&s, status::SLOS_MET), pair("False", "SLOFailing"));
    assert_eq!(cond(&s, status::SLOS_MET).message, FAIL_MESSAGE);
    assert_eq!(cond_of(&s, status::DEGRADED), pair("False", "AsExpected"));
    assert_eq!(s.phase.as_deref(), Some("Analyzing"));
}

#[test]
fn status_after_promotion_is_running() {
    let mut rig = Rig::new();
    rig.promote_a();
    rig.spec(B);
    rig.step(100, None);
    rig.pod(B, 105);
    let mut d = rig.step(106, Some(pass(B)));
    for t in (108..=136).step_by(2) {
        d = rig.step(t, Some(pass(B)));
    }
    assert_eq!(d.state.stable.as_deref(), Some(B));
    let s = compute(&rig, &d, B, 137);
    assert_eq!(s.phase.as_deref(), Some("Running"));
    assert_eq!(cond_of(&s, status::SLOS_MET), pair("True", "SLOsMet"));
    assert_eq!(cond(&s, status::SLOS_MET).message, PASS_MESSAGE);
    assert_eq!(cond_of(&s, status::PROGRESSING), pair("False", "RolloutComplete"));
    assert_eq!(
        cond(&s, status::PROGRESSING).message,
        format!("revision {B} is running")
    );
    assert_eq!(cond_of(&s, status::READY), pair("True", "ControllerReady"));
    assert_eq!(cond_of(&s, status::DEGRADED), pair("False", "AsExpected"));
    assert_eq!(cond_of(&s, status::ROLLED_BACK), pair("False", "SpecRevisionRunning"));
    assert_eq!(s.stable_revision.as_deref(), Some(B));
}

#[test]
fn status_of_a_breached_stable_revision_is_degraded() {
    let mut rig = Rig::new();
    rig.promote_a();
    let d = rig.step(32, Some(fail(A)));
    // One failure: the SLOs are failing but there is no breach yet.
    let s = compute(&rig, &d, A, 32);
    assert_eq!(cond_of(&s, status::SLOS_MET), pair("False", "SLOFailing"));
    assert_eq!(cond_of(&s, status::DEGRADED), pair("False", "AsExpected"));
    assert_eq!(s.phase.as_deref(), Some("Running"));

    rig.step(34, Some(fail(A)));
    let d = rig.step(36, Some(fail(A)));
    let s = compute(&rig, &d, A, 36);
    assert_eq!(s.phase.as_deref(), Some("Degraded"));
    assert_eq!(cond_of(&s, status::DEGRADED), pair("True", "LatencySLOBreached"));
    assert_eq!(
        cond(&s, status::DEGRADED).message,
        format!("revision {A} breaches its latency SLOs: {FAIL_MESSAGE}")
    );
    assert_eq!(cond_of(&s, status::SLOS_MET), pair("False", "LatencySLOBreached"));
    assert_eq!(cond_of(&s, status::READY), pair("True", "ControllerReady"));
    assert_eq!(cond_of(&s, status::ROLLED_BACK), pair("False", "SpecRevisionRunning"));

    // Recovered: running again.
    let mut d = d;
    for t in [38, 40, 42] {
        d = rig.step(t, Some(pass(A)));
    }
    let s = compute(&rig, &d, A, 42);
    assert_eq!(s.phase.as_deref(), Some("Running"));
    assert_eq!(cond_of(&s, status::DEGRADED), pair("False", "AsExpected"));
}

#[test]
fn auto_rollback_switched_on_during_a_breach_rolls_back_while_it_still_fails() {
    let mut rig = Rig::new();
    rig.rollout.auto_rollback = false;
    rig.promote_a();
    rig.roll_out_failing_b();
    assert_eq!(rig.analysis().breached_since, Some(time(110)));
    // The user turns autoRollback on; B keeps failing.
    rig.rollout.auto_rollback = true;
    let d = rig.step(112, Some(fail(B)));
    let record = rollback_record(&d);
    assert_eq!((record.from.as_str(), record.to.as_str()), (B, A));
    assert_eq!(record.breach_started_at, Some(time(106)));
    assert_eq!(d.target, A);
    assert_eq!(d.state.failed.as_deref(), Some(B));
}

#[test]
fn auto_rollback_switched_on_after_a_recovery_started_does_not_roll_back() {
    let mut rig = Rig::new();
    rig.rollout.auto_rollback = false;
    rig.promote_a();
    rig.roll_out_failing_b();
    // B passes again (not yet recovered: one pass of the three); then autoRollback is on.
    rig.step(112, Some(pass(B)));
    rig.rollout.auto_rollback = true;
    let d = rig.step(114, Some(pass(B)));
    assert_eq!((d.target.as_str(), d.effects.as_slice()), (B, &[][..]));
    assert_eq!(d.state.failed, None);
}

#[test]
fn a_rollback_superseded_before_the_stable_pod_was_ready_reports_no_recovery_later() {
    let (mut rig, _) = Rig::rolled_back();
    // The spec moves to C before A's pod is ready; later it comes back to A.
    rig.spec(C);
    rig.pod(B, 105);
    assert_eq!(rig.step(112, None).target, C);
    rig.spec(A);
    rig.pod(A, 500);
    let d = rig.step(501, None);
    assert_eq!(d.target, A);
    assert!(
        !d.effects.iter().any(|e| matches!(e, Effect::StableReady { .. })),
        "{:?}",
        d.effects
    );
    assert_eq!(d.state.last_rollback.and_then(|r| r.stable_ready_at), None);
}

#[test]
fn the_pod_view_reads_revision_readiness_and_ready_time() {
    assert_eq!(rollout::pod_view(None), PodView::default());
    let mut pod = mk_pod("hb-mpc", true, Some(A));
    if let Some(c) = pod.status.as_mut().and_then(|s| s.conditions.as_mut()) {
        c[0].last_transition_time = Some(time(42));
    }
    assert_eq!(rollout::pod_view(Some(&pod)), ready_pod(A, 42));
    // Not ready: no ready time.
    let view = rollout::pod_view(Some(&mk_pod("hb-mpc", false, Some(B))));
    assert_eq!(
        (view.revision.as_deref(), view.ready, view.ready_since),
        (Some(B), false, None)
    );
    // Being deleted: not ready, whatever its condition says.
    pod.metadata.deletion_timestamp = Some(time(50));
    assert!(!rollout::pod_view(Some(&pod)).ready);
}

#[test]
fn the_latency_summary_is_the_reports_numbers_as_durations() {
    let mut r = report(A, 12.3, 1000);
    r.uplink = DelaySummary {
        samples: 0,
        p50_ms: None,
        p99_ms: None,
        max_ms: None,
    };
    r.window_seconds = 2.5;
    let summary = status::latency_summary(&Reading::Report(Box::new(r.clone())), A).expect("a summary");
    assert_eq!(summary.execution.p50.as_deref(), Some("6.15ms"));
    assert_eq!(summary.execution.p99.as_deref(), Some("12.3ms"));
    assert_eq!(summary.execution.max.as_deref(), Some("24.6ms"));
    assert_eq!(summary.execution.samples, 1000);
    assert_eq!((summary.uplink.p99.as_deref(), summary.uplink.samples), (None, 0));
    assert_eq!(summary.downlink.p99.as_deref(), Some("2.5ms"));
    assert_eq!(summary.deadline_miss_ratio, Some(0.002));
    assert_eq!(summary.window.as_deref(), Some("2.5s"));
    // Another revision's numbers, or no report, are not shown.
    assert_eq!(status::latency_summary(&Reading::Report(Box::new(r)), B), None);
    assert_eq!(
        status::latency_summary(&Reading::Unreachable("refused".into()), A),
        None
    );
}

#[test]
fn earlier_evaluations_are_kept_newest_first_up_to_ten() {
    let mut rig = Rig::new();
    rig.pod(A, 0);
    rig.step(0, Some(fail(A)));
    assert_eq!(rig.analysis().recent_evaluations, vec![]);
    rig.step(2, Some(no_data(A)));
    let recent = &rig.analysis().recent_evaluations;
    assert_eq!(recent.len(), 1);
    assert_eq!(
        (
            recent[0].time.clone(),
            recent[0].counted_as.as_str(),
            recent[0].message.as_str()
        ),
        (time(0), "Fail", FAIL_MESSAGE)
    );
    for t in (4..40).step_by(2) {
        rig.step(t, Some(pass(A)));
    }
    let a = rig.analysis();
    assert_eq!(a.recent_evaluations.len(), rollout::RECENT_EVALUATIONS);
    let times: Vec<Time> = a.recent_evaluations.iter().map(|e| e.time.clone()).collect();
    assert_eq!(times, (18..=36).rev().step_by(2).map(time).collect::<Vec<_>>());
    assert_eq!(a.last_evaluation.as_ref().map(|e| e.time.clone()), Some(time(38)));
}
