//! The make-before-break plan without a cluster: sequences of passes at explicit times
//! over hand-made MPC pods, each saying its role and term as its `/status` would, with
//! evaluations made by `slo::evaluate_as` on hand-made reports.

use std::collections::BTreeMap;

use edge_mpc_api::handover::{HandoverRecord, Role, TakeoverResponse};
use edge_mpc_api::status::{DelaySummary, DistanceSummary, Quality, StatusReport};
use edge_mpc_operator::crd::{HandoverStatus, RolloutSpec, SloSpec, StandbySpec};
use edge_mpc_operator::manual;
use edge_mpc_operator::names::{
    PREFLIGHT_ANALYZING, PREFLIGHT_FAILED_PHASE, PREFLIGHT_PASSED, PREFLIGHT_STARTING, REASON_RESTORE, REASON_ROLLBACK,
    REASON_ROLLOUT,
};
use edge_mpc_operator::plan::{
    self, Effect, HANDOVER_SETTLE_SECONDS, MAX_HANDOVER_ATTEMPTS, MpcPod, NewPod, Plan, RoleReport, Takeover, World,
};
use edge_mpc_operator::rollout::{Effect as RolloutEffect, RolloutState};
use edge_mpc_operator::slo::{self, Evaluation, Mode, Reading};
use jiff::Timestamp;
use k8s_openapi::apimachinery::pkg::apis::meta::v1::Time;

const A: &str = "aaaaaaaaaa";
const B: &str = "bbbbbbbbbb";
const C: &str = "cccccccccc";

const CRASH_LOOP: &str = "CrashLoopBackOff: back-off 40s restarting failed container=controller \
                          (4 restarts; last exit code 1: port 9101 is taken)";
const YIELD_TIMEOUT: &str = "502: the outgoing controller did not answer yield within 200ms";

fn ts(s: i64) -> Timestamp {
    Timestamp::from_second(s).expect("timestamp")
}

fn time(s: i64) -> Time {
    Time(ts(s))
}

fn pod_name(rev: &str) -> String {
    format!("uav1-mpc-{rev}")
}

fn url(slot: u16) -> String {
    format!("http://10.0.0.7:{}", 9100 + slot)
}

// ---------------------------------------------------------------------------------------
// Evaluations

/// What a revision's controller measures.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Health {
    /// Every objective met.
    Good,
    /// Execution p99 12.3ms against 5ms.
    Slow,
    /// Too few execution samples.
    NoData,
}

fn delay(samples: u64, p99_ms: f64) -> DelaySummary {
    DelaySummary {
        samples,
        p50_ms: Some(p99_ms / 2.0),
        p99_ms: Some(p99_ms),
        max_ms: Some(p99_ms * 2.0),
    }
}

fn report(rev: &str, health: Health) -> StatusReport {
    let execution = match health {
        Health::Good => delay(1000, 0.61),
        Health::Slow => delay(1000, 12.3),
        Health::NoData => delay(20, 50.0),
    };
    StatusReport {
        revision: rev.into(),
        uav: "hummingbird".into(),
        window_seconds: 10.0,
        uplink: delay(1000, 0.48),
        execution,
        downlink: delay(1000, 2.5),
        steps: 1000,
        deadline_misses: 2,
        deadline_miss_ratio: 0.002,
        quality: Quality {
            tracking_error: DistanceSummary {
                samples: 1000,
                p50_m: Some(0.004),
                p99_m: Some(0.012),
                max_m: Some(0.02),
            },
            steps_with_state: 1000,
            ..Default::default()
        },
        ..StatusReport::default()
    }
}

// ---------------------------------------------------------------------------------------
// A rig that drives the plan

#[derive(Debug)]
struct Rig {
    state: RolloutState,
    slo: SloSpec,
    rollout: RolloutSpec,
    update: String,
    retry: Option<String>,
    pods: Vec<MpcPod>,
    /// By revision; Good when unset.
    health: BTreeMap<String, Health>,
    /// The evaluations made in the last pass.
    evaluated: Vec<(String, Mode)>,
    /// Every takeover term asked for, in order.
    terms: Vec<u64>,
    /// The pause annotation is set.
    paused: bool,
}

impl Rig {
    /// Default SLOs (interval 2s, window 10s, 3 failures make a breach) and rollout
    /// (analysis 30s, keepPrevious = analysis, pre-flight = slo.window, deadline 2m).
    fn new() -> Self {
        Self {
            state: RolloutState::default(),
            slo: SloSpec::default(),
            rollout: RolloutSpec::default(),
            update: A.into(),
            retry: None,
            pods: Vec::new(),
            health: BTreeMap::new(),
            evaluated: Vec::new(),
            terms: Vec::new(),
            paused: false,
        }
    }

    fn spec(&mut self, rev: &str) {
        self.update = rev.into();
    }

    fn health(&mut self, rev: &str, health: Health) {
        self.health.insert(rev.into(), health);
    }

    fn pod_mut(&mut self, rev: &str) -> &mut MpcPod {
        self.pods
            .iter_mut()
            .find(|p| p.revision == rev)
            .unwrap_or_else(|| panic!("no pod of {rev}"))
    }

    fn has_pod(&self, rev: &str) -> bool {
        self.pods.iter().any(|p| p.revision == rev)
    }

    /// The pod of `rev` is ready since `since`, has its host IP and reports `shadow`, as
    /// every pod the operator makes starts.
    fn up(&mut self, rev: &str, since: i64) {
        let p = self.pod_mut(rev);
        p.ready = true;
        p.ready_since = Some(ts(since));
        p.failure = None;
        p.url = p.slot.map(url);
        let term = p.report.as_ref().map_or(0, |r| r.term);
        p.report = Some(RoleReport {
            role: Role::Shadow,
            term,
            revision: rev.into(),
            state_arriving: true,
            ..RoleReport::default()
        });
    }

    /// What the pod of `rev` reports.
    fn role(&mut self, rev: &str, role: Role, term: u64) {
        let p = self.pod_mut(rev);
        let r = p.report.get_or_insert_with(RoleReport::default);
        r.role = role;
        r.term = term;
        r.revision = rev.into();
    }

    /// One reconcile at `t`: the evaluations due, the plan, and its pods created (not
    /// ready, no report) and deleted (gone).
    fn pass(&mut self, t: i64) -> Plan {
        let now = ts(t);
        let due = plan::evaluations_due(&self.state, &self.pods, &self.slo, now);
        let evaluations: BTreeMap<String, Evaluation> = due
            .iter()
            .map(|(name, mode)| {
                let pod = self.pods.iter().find(|p| &p.name == name).expect("a due pod exists");
                let reading = if pod.ready {
                    let health = self.health.get(&pod.revision).copied().unwrap_or(Health::Good);
                    Reading::Report(Box::new(report(&pod.revision, health)))
                } else {
                    Reading::Unreachable(format!("MPC pod {name} is not ready"))
                };
                (
                    name.clone(),
                    slo::evaluate_as(&self.slo, &reading, &pod.revision, *mode),
                )
            })
            .collect();
        self.evaluated = due;
        let world = World {
            update: &self.update,
            retry: self.retry.as_deref(),
            pods: &self.pods,
            evaluations: &evaluations,
            can_create: true,
            now,
            standby: &StandbySpec::default(),
            rate_hz: 100.0,
            paused: self.paused,
        };
        let p = plan::plan(&self.state, &world, &self.slo, &self.rollout);
        self.check(t, &p);
        self.state = p.state.clone();
        for new in &p.create {
            self.pods.push(MpcPod {
                name: pod_name(&new.revision),
                revision: new.revision.clone(),
                slot: Some(new.slot),
                ..MpcPod::default()
            });
        }
        self.pods.retain(|pod| !p.delete.contains(&pod.name));
        p
    }

    /// What must hold of every plan.
    fn check(&mut self, t: i64, p: &Plan) {
        for name in &p.delete {
            let pod = self
                .pods
                .iter()
                .find(|pod| &pod.name == name)
                .expect("a deleted pod exists");
            assert_ne!(
                pod.report.as_ref().map(|r| r.role),
                Some(Role::Active),
                "t={t}: deletes {name}, which reports active"
            );
            assert_ne!(p.commander.as_ref(), Some(name), "t={t}: deletes the commander");
        }
        assert!(p.state.term >= self.state.term, "t={t}: the term went down");
        if let Some(order) = &p.takeover {
            if let Some(last) = self.terms.last() {
                assert!(order.term > *last, "t={t}: term {} after {last}", order.term);
            }
            assert!(
                self.pods
                    .iter()
                    .all(|pod| pod.report.as_ref().is_none_or(|r| r.term < order.term)),
                "t={t}: term {} not above every term a pod has seen",
                order.term
            );
            let h = p
                .state
                .handover
                .as_ref()
                .expect("the takeover is recorded before the call");
            assert_eq!(
                (h.term, &h.to_pod, &h.from_pod),
                (order.term, &order.pod, &order.from_pod)
            );
            assert_eq!(p.state.term, order.term);
            self.terms.push(order.term);
        }
    }

    /// The takeover call answered at `t`: `Ok(gap_ms)` after the incoming controller's
    /// first command (the two pods then report their new roles), or the error.
    fn answer(&mut self, t: i64, order: &Takeover, result: Result<f64, &str>) -> Vec<Effect> {
        let response = result.map(|gap_ms| TakeoverResponse {
            role: Role::Active,
            term: order.term,
            first_seq: 4242,
            gap_ms: Some(gap_ms),
            how: if order.from_url.is_some() { "yielded" } else { "silence" }.into(),
        });
        let (state, effects) = plan::record_takeover(
            &self.state,
            order,
            response.clone().map_err(str::to_owned),
            &self.rollout,
            ts(t),
        );
        self.state = state;
        if let Ok(r) = response {
            self.took_command(&order.revision, order.from_revision.as_deref(), order.term, r.gap_ms);
        }
        effects
    }

    /// The controllers' side of a completed handover, as their `/status` says it.
    fn took_command(&mut self, to: &str, from: Option<&str>, term: u64, gap_ms: Option<f64>) {
        let record = |side: &str, peer: Option<&str>, gap_ms| HandoverRecord {
            side: side.into(),
            term,
            peer_revision: peer.map(str::to_owned),
            gap_ms,
            at_ns: 0,
            how: (side == "incoming").then(|| "yielded".to_owned()),
        };
        self.role(to, Role::Active, term);
        self.pod_mut(to).report.as_mut().expect("report").last_handover = Some(record("incoming", from, gap_ms));
        if let Some(from) = from {
            self.role(from, Role::Shadow, term);
            self.pod_mut(from).report.as_mut().expect("report").last_handover =
                Some(record("outgoing", Some(to), None));
        }
    }

    fn commanding(&self) -> (&str, &str, u64) {
        let c = self.state.commanding.as_ref().expect("a commander on record");
        (c.revision.as_str(), c.pod.as_str(), c.term)
    }

    fn preflight(&self) -> &edge_mpc_operator::crd::PreflightStatus {
        self.state.preflight.as_ref().expect("a pre-flight")
    }

    /// A's pod made at 0, ready at 1 and handed command at 2 (term 1).
    fn a_commands(mut self) -> Self {
        assert_eq!(self.pass(0).create, vec![new_pod(A, 0)]);
        self.up(A, 1);
        let p = self.pass(2);
        let order = p.takeover.expect("a takeover");
        assert!(matches!(
            self.answer(2, &order, Ok(31.0)).as_slice(),
            [Effect::HandedOver(_)]
        ));
        self
    }

    /// A commands and passes every evaluation until it is promoted at 32.
    fn a_stable(self) -> Self {
        let mut rig = self.a_commands();
        for t in (4..32).step_by(2) {
            assert_eq!(rig.pass(t).effects, vec![], "t={t}");
        }
        assert_eq!(
            rig.pass(32).effects,
            vec![Effect::Rollout(RolloutEffect::Promoted {
                revision: A.into(),
                analysed_seconds: 30.0
            })]
        );
        rig
    }

    /// A stable; the spec asks for B at 100, B's pod (slot 1) is ready at 104 and passes
    /// its pre-flight at 114. Returns the plan of 114, whose takeover is not answered yet.
    fn b_preflown(self) -> (Self, Plan) {
        let mut rig = self.a_stable();
        rig.spec(B);
        assert_eq!(rig.pass(100).create, vec![new_pod(B, 1)]);
        rig.up(B, 104);
        for t in (104..114).step_by(2) {
            let p = rig.pass(t);
            assert_eq!((p.takeover.as_ref(), p.effects.as_slice()), (None, &[][..]), "t={t}");
        }
        let p = rig.pass(114);
        assert!(p.takeover.is_some(), "{p:?}");
        (rig, p)
    }

    /// B took command from A at 114 (term 2), A kept in shadow.
    fn b_commands(self) -> Self {
        let (mut rig, p) = self.b_preflown();
        let order = p.takeover.expect("a takeover");
        assert!(matches!(
            rig.answer(114, &order, Ok(10.2)).as_slice(),
            [Effect::HandedOver(_)]
        ));
        rig
    }
}

fn new_pod(rev: &str, slot: u16) -> NewPod {
    NewPod {
        revision: rev.into(),
        slot,
        standby: false,
    }
}

/// The takeover the operator should send: to `to` (revision, slot), from `from`.
fn order_to(to: (&str, u16), from: Option<(&str, u16)>, term: u64, reason: &'static str) -> Takeover {
    Takeover {
        pod: pod_name(to.0),
        url: url(to.1),
        revision: to.0.into(),
        from_pod: from.map(|(rev, _)| pod_name(rev)),
        from_url: from.map(|(_, slot)| url(slot)),
        from_revision: from.map(|(rev, _)| rev.into()),
        term,
        reason,
    }
}

fn handed_over(effects: &[Effect]) -> &HandoverStatus {
    match effects {
        [Effect::HandedOver(h)] => h,
        other => panic!("expected one HandedOver, got {other:?}"),
    }
}

fn preflight_failed(effects: &[Effect]) -> (&str, &str) {
    match effects {
        [Effect::PreflightFailed { revision, message }] => (revision, message),
        other => panic!("expected one PreflightFailed, got {other:?}"),
    }
}

fn started(rev: &str, reason: &str) -> Effect {
    Effect::PreflightStarted {
        revision: rev.into(),
        reason: reason.into(),
    }
}

// ---------------------------------------------------------------------------------------
// First start

#[test]
fn first_start_makes_the_targets_pod_in_slot_0_and_hands_it_command_without_from() {
    let mut rig = Rig::new();

    // No pod: the target's, in slot 0; nobody to evaluate.
    let p = rig.pass(0);
    assert_eq!(p.create, vec![new_pod(A, 0)]);
    assert_eq!((p.takeover, p.delete, p.commander), (None, vec![], None));
    assert_eq!(p.target, A);
    assert!(p.soon);
    assert_eq!(rig.evaluated, vec![]);

    // Starting: nothing more, and not a second pod.
    let p = rig.pass(1);
    assert_eq!((p.create, p.takeover), (vec![], None));

    // Ready in shadow: it takes command without an outgoing peer, at term 1, recorded first.
    rig.up(A, 2);
    let p = rig.pass(3);
    let order = p.takeover.clone().expect("a takeover");
    assert_eq!(order, order_to((A, 0), None, 1, REASON_ROLLOUT));
    assert_eq!(p.create, vec![]);
    assert_eq!(p.delete, Vec::<String>::new());
    let h = p.state.handover.as_ref().expect("recorded before the call");
    assert_eq!((h.from.as_deref(), h.to.as_str(), h.term), (None, A, 1));
    assert_eq!(
        (h.reason.as_str(), &h.requested_at, h.attempts),
        (REASON_ROLLOUT, &time(3), 1)
    );
    assert_eq!(p.state.term, 1);
    assert_eq!(p.state.commanding, None);

    // It answers after its first command.
    let effects = rig.answer(3, &order, Ok(31.0));
    let h = handed_over(&effects);
    assert_eq!(
        (h.to.as_str(), h.term, h.gap_ms, h.how.as_deref()),
        (A, 1, Some(31.0), Some("silence"))
    );
    assert_eq!(h.completed_at, Some(time(3)));
    assert_eq!(rig.commanding(), (A, pod_name(A).as_str(), 1));
    assert_eq!(rig.state.handovers, 1);
    assert_eq!(rig.state.handover, None);
    assert_eq!(rig.state.previous, None);
    let last = rig.state.last_handover.as_ref().expect("the last handover");
    assert_eq!((last.term, last.gap_ms), (1, Some(31.0)));

    // It reports active: nothing changes hands, it is analysed as commanding.
    let p = rig.pass(5);
    assert_eq!((p.takeover, p.create, p.effects), (None, vec![], vec![]));
    assert_eq!(p.commander, Some(pod_name(A)));
    assert_eq!(rig.evaluated, vec![(pod_name(A), Mode::Commanding)]);
    assert_eq!(rig.state.analysis.as_ref().map(|a| a.revision.as_str()), Some(A));
}

// ---------------------------------------------------------------------------------------
// Rollout: pre-flight in shadow, handover, the previous commander kept

#[test]
fn a_spec_change_preflies_the_new_revision_in_shadow_and_hands_over_from_the_commander() {
    let mut rig = Rig::new().a_stable();
    rig.spec(B);

    // The pre-flight starts: B's pod in the free slot, A commands on.
    let p = rig.pass(100);
    assert_eq!(p.effects, vec![started(B, REASON_ROLLOUT)]);
    assert_eq!(p.create, vec![new_pod(B, 1)]);
    assert_eq!((p.takeover.as_ref(), p.delete.as_slice()), (None, &[][..]));
    assert_eq!(
        (p.target.as_str(), p.commander.as_deref()),
        (B, Some(pod_name(A).as_str()))
    );
    assert_eq!(rig.preflight().phase, PREFLIGHT_STARTING);
    assert_eq!(rig.preflight().started_at, Some(time(100)));

    // B not ready: waiting, and only the commander is evaluated.
    let p = rig.pass(102);
    assert_eq!((p.create, p.takeover, p.effects), (vec![], None, vec![]));
    assert_eq!(rig.evaluated, vec![(pod_name(A), Mode::Commanding)]);
    assert_eq!(rig.preflight().phase, PREFLIGHT_STARTING);

    // Ready: evaluated in shadow every interval, for rollout.preflight (slo.window, 10s).
    rig.up(B, 104);
    for t in (104..114).step_by(2) {
        let p = rig.pass(t);
        assert_eq!((p.takeover, p.effects), (None, vec![]), "t={t}");
        assert_eq!(
            rig.evaluated,
            vec![(pod_name(A), Mode::Commanding), (pod_name(B), Mode::Shadow)],
            "t={t}"
        );
        assert_eq!(rig.preflight().phase, PREFLIGHT_ANALYZING);
        assert_eq!(p.shadow, Some(pod_name(B)));
        // Not again before the interval.
        assert_eq!(
            plan::evaluations_due(&rig.state, &rig.pods, &rig.slo, ts(t + 1)),
            vec![]
        );
    }
    let pf = rig.preflight();
    assert_eq!((pf.ready_at.clone(), pf.passed, pf.failed), (Some(time(104)), 5, 0));
    let last = pf.last_evaluation.as_ref().expect("an evaluation");
    assert!(
        last.message.contains("downlink p99 not measured in shadow"),
        "{}",
        last.message
    );

    // Passed: the handover from A to B, at the next term.
    let p = rig.pass(114);
    match p.effects.as_slice() {
        [Effect::PreflightPassed { revision, seconds, .. }] => assert_eq!((revision.as_str(), *seconds), (B, 10.0)),
        other => panic!("expected PreflightPassed, got {other:?}"),
    }
    let order = p.takeover.clone().expect("a takeover");
    assert_eq!(order, order_to((B, 1), Some((A, 0)), 2, REASON_ROLLOUT));
    assert_eq!(rig.preflight().phase, PREFLIGHT_PASSED);
    assert_eq!(p.delete, Vec::<String>::new());

    let effects = rig.answer(114, &order, Ok(10.2));
    let h = handed_over(&effects);
    assert_eq!((h.from.as_deref(), h.to.as_str(), h.term), (Some(A), B, 2));
    assert_eq!((h.gap_ms, h.how.as_deref()), (Some(10.2), Some("yielded")));
    assert_eq!(rig.commanding(), (B, pod_name(B).as_str(), 2));
    assert_eq!(rig.state.handovers, 2);
    assert_eq!(rig.state.preflight, None);
    let previous = rig.state.previous.clone().expect("A kept");
    assert_eq!((previous.revision.as_str(), previous.until), (A, Some(time(144))));

    // A is kept in shadow for keepPrevious (30s), B is analysed as commanding.
    for t in (116..144).step_by(2) {
        let p = rig.pass(t);
        assert_eq!((p.takeover, p.delete, p.effects), (None, vec![], vec![]), "t={t}");
        assert_eq!(p.commander, Some(pod_name(B)));
        assert_eq!(p.shadow, Some(pod_name(A)));
        assert_eq!(rig.evaluated, vec![(pod_name(B), Mode::Commanding)]);
    }
    // Then it goes (it reports shadow); B, analysed since it took command, is stable.
    let p = rig.pass(144);
    assert_eq!(p.delete, vec![pod_name(A)]);
    assert_eq!(p.shadow, None);
    assert_eq!(rig.state.previous, None);
    assert_eq!(
        p.effects,
        vec![Effect::Rollout(RolloutEffect::Promoted {
            revision: B.into(),
            analysed_seconds: 30.0
        })]
    );
    assert!(!rig.has_pod(A));
    assert_eq!(rig.terms, vec![1, 2]);
}

// ---------------------------------------------------------------------------------------
// Failed pre-flights

#[test]
fn a_preflight_that_fails_its_slos_never_commands_and_waits_for_a_retry() {
    let mut rig = Rig::new().a_stable();
    rig.health(B, Health::Slow);
    rig.spec(B);
    rig.pass(100);
    rig.up(B, 104);
    for t in [104, 106] {
        let p = rig.pass(t);
        assert_eq!((p.takeover, p.delete, p.effects), (None, vec![], vec![]), "t={t}");
    }
    assert_eq!(rig.preflight().consecutive_failures, 2);

    // The third failure in a row (slo.consecutiveBreaches): failed; B's pod goes.
    let p = rig.pass(108);
    let (revision, message) = preflight_failed(&p.effects);
    assert_eq!(revision, B);
    assert_eq!(
        message,
        format!("revision {B} failed its pre-flight in shadow: execution p99 12.3ms > 5ms (1000 samples)")
    );
    assert_eq!(p.takeover, None);
    assert_eq!(p.delete, vec![pod_name(B)]);
    assert_eq!((p.target.as_str(), p.commander.clone()), (A, Some(pod_name(A))));
    assert_eq!(rig.state.failed.as_deref(), Some(B));
    assert_eq!(rig.preflight().phase, PREFLIGHT_FAILED_PHASE);
    assert_eq!(rig.preflight().message.as_deref(), Some(message));
    assert_eq!(rig.commanding(), (A, pod_name(A).as_str(), 1));

    // While the spec asks for B, A flies on and B is not tried again; the record stays.
    for t in (110..130).step_by(2) {
        let p = rig.pass(t);
        assert_eq!((p.create, p.takeover, p.effects), (vec![], None, vec![]), "t={t}");
        assert_eq!(p.target, A);
    }
    assert_eq!(rig.preflight().phase, PREFLIGHT_FAILED_PHASE);
    assert_eq!(rig.terms, vec![1]);

    // The retry annotation releases it: a new pre-flight, a new pod.
    rig.retry = Some("1".into());
    rig.health(B, Health::Good);
    let p = rig.pass(130);
    assert_eq!(
        p.effects,
        vec![
            Effect::Rollout(RolloutEffect::Retrying { revision: B.into() }),
            started(B, REASON_ROLLOUT)
        ]
    );
    assert_eq!(p.create, vec![new_pod(B, 1)]);
    assert_eq!(rig.state.failed, None);
    assert_eq!(
        (rig.preflight().phase.as_str(), rig.preflight().passed),
        (PREFLIGHT_STARTING, 0)
    );
}

#[test]
fn a_spec_change_releases_a_failed_preflight() {
    let mut rig = Rig::new().a_stable();
    rig.health(B, Health::Slow);
    rig.spec(B);
    rig.pass(100);
    rig.up(B, 104);
    rig.pass(104);
    rig.pass(106);
    preflight_failed(&rig.pass(108).effects);

    rig.spec(C);
    let p = rig.pass(110);
    assert_eq!(p.effects, vec![started(C, REASON_ROLLOUT)]);
    assert_eq!(p.create, vec![new_pod(C, 1)]);
    assert_eq!(rig.state.failed, None);
    assert_eq!(rig.preflight().revision, C);
}

#[test]
fn a_shadow_that_never_becomes_ready_fails_at_the_progress_deadline_with_its_reason() {
    let mut rig = Rig::new().a_stable();
    rig.spec(B);
    assert_eq!(rig.pass(100).create, vec![new_pod(B, 1)]);
    rig.pod_mut(B).failure = Some(CRASH_LOOP.into());
    for t in [102, 160, 219] {
        let p = rig.pass(t);
        assert_eq!((p.create, p.delete, p.effects), (vec![], vec![], vec![]), "t={t}");
        assert!(!rig.evaluated.iter().any(|(name, _)| *name == pod_name(B)));
    }

    // rollout.progressDeadline (2m) after the pre-flight began.
    let p = rig.pass(220);
    let (revision, message) = preflight_failed(&p.effects);
    assert_eq!(revision, B);
    assert!(message.contains("rollout.progressDeadline"), "{message}");
    assert!(message.ends_with(CRASH_LOOP), "{message}");
    assert_eq!(p.delete, vec![pod_name(B)]);
    assert_eq!((p.target.as_str(), p.takeover), (A, None));
    assert_eq!(rig.state.failed.as_deref(), Some(B));
    assert_eq!(rig.commanding().0, A);
}

// ---------------------------------------------------------------------------------------
// Rollback: hand-back within keepPrevious, a new shadow of the stable revision after it

#[test]
fn a_breach_within_keep_previous_hands_command_back_to_the_previous_pod_at_once() {
    let mut rig = Rig::new().b_commands();
    rig.health(B, Health::Slow);
    for t in [116, 118] {
        let p = rig.pass(t);
        assert_eq!((p.takeover, p.effects), (None, vec![]), "t={t}");
    }

    // The breach: B is under analysis, A stable and standing by in shadow.
    let p = rig.pass(120);
    match p.effects.as_slice() {
        [Effect::Rollout(RolloutEffect::RolledBack(r))] => assert_eq!((r.from.as_str(), r.to.as_str()), (B, A)),
        other => panic!("expected RolledBack alone (no pre-flight), got {other:?}"),
    }
    let order = p.takeover.clone().expect("a hand-back");
    assert_eq!(order, order_to((A, 0), Some((B, 1)), 3, REASON_ROLLBACK));
    assert_eq!((p.create, p.delete, p.target.as_str()), (vec![], vec![], A));
    assert_eq!(rig.state.preflight, None);

    let effects = rig.answer(120, &order, Ok(9.7));
    let h = handed_over(&effects);
    assert_eq!(
        (h.from.as_deref(), h.to.as_str(), h.reason.as_str()),
        (Some(B), A, REASON_ROLLBACK)
    );
    assert_eq!(rig.commanding(), (A, pod_name(A).as_str(), 3));
    assert_eq!(rig.state.handovers, 3);

    // A commands; B is never handed command again, and goes once it is not kept.
    let mut deleted = None;
    for t in (122..=160).step_by(2) {
        let p = rig.pass(t);
        assert_eq!((p.takeover, p.target.as_str()), (None, A), "t={t}");
        if p.delete.contains(&pod_name(B)) {
            deleted.get_or_insert(t);
        }
    }
    assert_eq!(deleted, Some(150));
    assert_eq!(rig.terms, vec![1, 2, 3]);
}

#[test]
fn a_breach_after_keep_previous_preflies_the_stable_revision_until_its_first_pass() {
    let mut b = Rig::new();
    b.rollout.keep_previous = Some(edge_mpc_config::Duration::from_secs(10));
    let mut b = b.b_commands();
    // A is let go at 124.
    for t in (116..124).step_by(2) {
        assert_eq!(b.pass(t).delete, Vec::<String>::new(), "t={t}");
    }
    assert_eq!(b.pass(124).delete, vec![pod_name(A)]);

    b.health(B, Health::Slow);
    b.pass(126);
    b.pass(128);
    let p = b.pass(130);
    match p.effects.as_slice() {
        [Effect::Rollout(RolloutEffect::RolledBack(r)), e] => {
            assert_eq!((r.from.as_str(), r.to.as_str()), (B, A));
            assert_eq!(e, &started(A, REASON_ROLLBACK));
        }
        other => panic!("expected RolledBack and PreflightStarted, got {other:?}"),
    }
    assert_eq!(p.create, vec![new_pod(A, 0)]);
    assert_eq!((p.takeover, p.target.as_str()), (None, A));
    assert_eq!(b.preflight().reason, REASON_ROLLBACK);

    // Starting, then ready: its first evaluation is inconclusive (waits), the next passes.
    assert_eq!(b.pass(132).takeover, None);
    b.up(A, 133);
    b.health(A, Health::NoData);
    let p = b.pass(134);
    assert_eq!((p.takeover, p.effects), (None, vec![]));
    b.health(A, Health::Good);
    let p = b.pass(136);
    match p.effects.as_slice() {
        [Effect::PreflightPassed { revision, seconds, .. }] => assert_eq!((revision.as_str(), *seconds), (A, 3.0)),
        other => panic!("expected PreflightPassed, got {other:?}"),
    }
    let order = p.takeover.clone().expect("a takeover");
    assert_eq!(
        (order.pod.as_str(), order.from_pod.as_deref(), order.term, order.reason),
        (pod_name(A).as_str(), Some(pod_name(B).as_str()), 3, REASON_ROLLBACK)
    );
    let effects = b.answer(136, &order, Ok(10.1));
    assert_eq!(handed_over(&effects).reason, REASON_ROLLBACK);
    assert_eq!(b.commanding(), (A, pod_name(A).as_str(), 3));
    let p = b.pass(138);
    assert!(
        matches!(
            p.effects.as_slice(),
            [Effect::Rollout(RolloutEffect::StableReady { .. })]
        ),
        "{:?}",
        p.effects
    );
}

// ---------------------------------------------------------------------------------------
// Failed takeovers and restarts

#[test]
fn a_refused_takeover_is_asked_again_with_a_higher_term_until_the_preflight_fails() {
    let (mut rig, p) = Rig::new().b_preflown();
    let mut order = p.takeover.expect("a takeover");
    let mut t = 114;
    for attempt in 1..=MAX_HANDOVER_ATTEMPTS {
        assert_eq!(order.term, u64::from(attempt) + 1, "attempt {attempt}");
        let effects = rig.answer(t, &order, Err(YIELD_TIMEOUT));
        assert_eq!(
            effects,
            vec![Effect::HandoverRefused {
                to: B.into(),
                error: YIELD_TIMEOUT.into()
            }]
        );
        // A still commands, as the state says.
        assert_eq!(rig.commanding(), (A, pod_name(A).as_str(), 1));
        let h = rig
            .state
            .handover
            .as_ref()
            .expect("the refused handover stays on record");
        assert_eq!((h.attempts, h.last_error.as_deref()), (attempt, Some(YIELD_TIMEOUT)));

        // The next pass, after the settle time.
        t += HANDOVER_SETTLE_SECONDS as i64 + 1;
        let p = rig.pass(t);
        assert_eq!(p.commander, Some(pod_name(A)));
        if attempt < MAX_HANDOVER_ATTEMPTS {
            assert_eq!((p.effects, p.delete), (vec![], vec![]), "attempt {attempt}");
            order = p.takeover.expect("asked again");
            assert_eq!(rig.state.handover.as_ref().map(|h| h.attempts), Some(attempt + 1));
        } else {
            // The fifth refusal fails the pre-flight: A flies on, B's pod goes.
            let (revision, message) = preflight_failed(&p.effects);
            assert_eq!(revision, B);
            assert_eq!(
                message,
                format!("the handover was refused {MAX_HANDOVER_ATTEMPTS} times: {YIELD_TIMEOUT}")
            );
            assert_eq!(p.takeover, None);
            assert_eq!(p.target, A);
            assert_eq!(p.delete, vec![pod_name(B)]);
            assert_eq!(rig.state.failed.as_deref(), Some(B));
            assert_eq!(rig.state.handover, None);
        }
    }
    assert_eq!(rig.terms, vec![1, 2, 3, 4, 5, 6]);
    assert_eq!(rig.state.handovers, 1);
}

#[test]
fn a_refused_handover_is_let_go_when_its_revision_is_no_longer_wanted() {
    let (mut rig, p) = Rig::new().b_preflown();
    let order = p.takeover.expect("a takeover");
    rig.answer(114, &order, Err(YIELD_TIMEOUT));
    // The spec goes back to A, which commands: no handover is pending, B's pod goes.
    rig.spec(A);
    let p = rig.pass(116);
    assert_eq!((p.takeover, p.target.as_str()), (None, A));
    assert_eq!(p.delete, vec![pod_name(B)]);
    assert_eq!((&rig.state.handover, &rig.state.preflight), (&None, &None));
    assert!(!p.soon);
}

#[test]
fn a_refused_handover_whose_shadow_stops_being_ready_waits_for_a_new_preflight() {
    let (mut rig, p) = Rig::new().b_preflown();
    let order = p.takeover.expect("a takeover");
    rig.answer(114, &order, Err(YIELD_TIMEOUT));
    rig.pod_mut(B).ready = false;
    let p = rig.pass(116);
    assert_eq!((p.takeover, p.effects), (None, vec![]));
    assert_eq!(rig.preflight().phase, PREFLIGHT_ANALYZING);
    assert_eq!(rig.state.handover, None);

    // Ready again: the whole pre-flight period again, then a new handover at a new term.
    rig.up(B, 118);
    for t in (118..128).step_by(2) {
        assert_eq!(rig.pass(t).takeover, None, "t={t}");
    }
    let again = rig.pass(128).takeover.expect("a takeover");
    assert_eq!(again.term, 3);
    assert_eq!(rig.state.handover.as_ref().map(|h| h.attempts), Some(1));
}

#[test]
fn a_spec_change_during_a_preflight_replaces_it() {
    let mut rig = Rig::new().a_stable();
    rig.spec(B);
    rig.pass(100);
    rig.up(B, 104);
    rig.pass(104);
    rig.spec(C);
    let p = rig.pass(106);
    assert_eq!(p.effects, vec![started(C, REASON_ROLLOUT)]);
    assert_eq!(p.create, vec![new_pod(C, 2)]);
    assert_eq!(p.delete, vec![pod_name(B)]);
    assert_eq!((rig.preflight().revision.as_str(), p.takeover), (C, None));
}

#[test]
fn a_late_answer_to_an_earlier_term_changes_nothing() {
    let (mut rig, p) = Rig::new().b_preflown();
    let order = p.takeover.expect("a takeover");
    rig.answer(114, &order, Err(YIELD_TIMEOUT));
    let again = rig.pass(118).takeover.expect("asked again");
    assert_eq!(again.term, 3);
    let before = rig.state.clone();
    let (state, effects) = plan::record_takeover(
        &rig.state,
        &order,
        Ok(TakeoverResponse {
            role: Role::Active,
            term: order.term,
            first_seq: 1,
            gap_ms: Some(10.0),
            how: "yielded".into(),
        }),
        &rig.rollout,
        ts(119),
    );
    assert_eq!((state, effects), (before, vec![]));
}

#[test]
fn an_operator_restarted_mid_handover_records_it_from_the_pods_without_a_call() {
    let (mut rig, p) = Rig::new().b_preflown();
    let order = p.takeover.expect("a takeover");
    // The operator stopped after the call; the two controllers completed the handover.
    rig.took_command(B, Some(A), order.term, Some(9.8));

    let p = rig.pass(116);
    assert_eq!(p.takeover, None);
    let h = handed_over(&p.effects);
    assert_eq!((h.from.as_deref(), h.to.as_str(), h.term), (Some(A), B, 2));
    assert_eq!((h.gap_ms, h.completed_at.clone()), (Some(9.8), Some(time(116))));
    assert_eq!(rig.commanding(), (B, pod_name(B).as_str(), 2));
    assert_eq!(rig.state.handovers, 2);
    assert_eq!(rig.state.handover, None);
    assert_eq!(rig.state.preflight, None);
    let previous = rig.state.previous.clone().expect("A kept");
    assert_eq!((previous.pod, previous.until), (pod_name(A), Some(time(146))));
    assert_eq!(p.delete, Vec::<String>::new());
    assert_eq!(p.shadow, Some(pod_name(A)));

    // And nothing more the next pass.
    let p = rig.pass(118);
    assert_eq!((p.takeover, p.delete, p.effects), (None, vec![], vec![]));
}

#[test]
fn an_operator_restarted_before_the_call_asks_again_after_the_settle_time() {
    let (mut rig, p) = Rig::new().b_preflown();
    let order = p.takeover.expect("a takeover");
    assert_eq!(order.term, 2);
    // No call was made: both pods report what they did. Within the settle time the
    // handover may still be under way, so it is not asked for twice.
    let p = rig.pass(116);
    assert_eq!((p.takeover, p.effects), (None, vec![]));
    assert_eq!(rig.state.handover.as_ref().map(|h| h.term), Some(2));

    let p = rig.pass(118);
    let again = p.takeover.expect("asked again");
    assert_eq!(
        (again.pod.as_str(), again.from_pod.as_deref(), again.term),
        (pod_name(B).as_str(), Some(pod_name(A).as_str()), 3)
    );
    assert_eq!(rig.state.handover.as_ref().map(|h| h.attempts), Some(2));
    let effects = rig.answer(118, &again, Ok(10.0));
    assert_eq!(handed_over(&effects).term, 3);
    assert_eq!(rig.commanding(), (B, pod_name(B).as_str(), 3));
}

// ---------------------------------------------------------------------------------------
// No commander

#[test]
fn without_a_commander_the_pod_that_commanded_last_takes_command_without_from() {
    let mut rig = Rig::new().a_stable();
    rig.spec(B);
    rig.pass(100);
    rig.up(B, 104);
    rig.pass(104);
    rig.pass(106);

    // A's container restarts: ready again, back in shadow, its term forgotten. B stands
    // by in pre-flight, but the pod that commanded last goes first.
    rig.role(A, Role::Shadow, 0);
    rig.up(A, 108);
    let p = rig.pass(108);
    let order = p.takeover.clone().expect("a takeover");
    assert_eq!(order, order_to((A, 0), None, 2, REASON_RESTORE));
    assert_eq!((p.create, p.delete), (vec![], vec![]));
    let effects = rig.answer(108, &order, Ok(30.0));
    assert_eq!(handed_over(&effects).reason, REASON_RESTORE);
    assert_eq!(rig.commanding(), (A, pod_name(A).as_str(), 2));

    // The pre-flight of B goes on and hands over from A at the next term.
    let mut handed = None;
    for t in (110..=120).step_by(2) {
        if let Some(order) = rig.pass(t).takeover {
            handed = Some((t, order));
            break;
        }
    }
    let (t, order) = handed.expect("B takes command");
    assert_eq!((t, order.from_pod, order.term), (114, Some(pod_name(A)), 3));
}

// ---------------------------------------------------------------------------------------
// Invariants

#[test]
fn a_pod_that_reports_active_is_never_deleted() {
    let mut rig = Rig::new().b_commands();
    for t in (116..144).step_by(2) {
        rig.pass(t);
    }
    // A, paused and resumed, still reports active at its old term when keepPrevious ends:
    // B commands (the higher term), and A is not deleted until it reports shadow (fenced).
    rig.role(A, Role::Active, 1);
    let p = rig.pass(144);
    assert_eq!(p.commander, Some(pod_name(B)));
    assert_eq!((p.delete, p.takeover), (vec![], None));
    let p = rig.pass(146);
    assert_eq!(p.delete, Vec::<String>::new());
    rig.role(A, Role::Shadow, 2);
    assert_eq!(rig.pass(148).delete, vec![pod_name(A)]);
}

#[test]
fn the_commanding_pod_is_never_deleted_even_when_it_runs_no_wanted_revision() {
    // B commands, A is kept; the spec asks for C: B flies on until C has pre-flown, and
    // is never deleted while it commands.
    let mut rig = Rig::new().b_commands();
    rig.spec(C);
    let p = rig.pass(116);
    assert_eq!(p.effects, vec![started(C, REASON_ROLLOUT)]);
    // Slots 0 and 1 are taken by A and B: C gets slot 2.
    assert_eq!(p.create, vec![new_pod(C, 2)]);
    rig.up(C, 118);
    let mut order = None;
    for t in (118..=140).step_by(2) {
        let p = rig.pass(t);
        assert!(!p.delete.contains(&pod_name(B)), "t={t}");
        if let Some(o) = p.takeover {
            order = Some((t, o));
            break;
        }
    }
    let (t, order) = order.expect("C takes command");
    assert_eq!(
        (t, order.from_pod.as_deref(), order.term),
        (128, Some(pod_name(B).as_str()), 3)
    );
    rig.answer(t, &order, Ok(10.0));
    assert_eq!(rig.commanding().0, C);
    // B is the previous commander now; A, neither kept nor commanding, goes.
    assert_eq!(rig.state.previous.as_ref().map(|p| p.revision.as_str()), Some(B));
    assert_eq!(rig.pass(t + 2).delete, vec![pod_name(A)]);
}

// ---------------------------------------------------------------------------------------
// The hot standby in the plan

/// A ready pod of `rev` in `slot` named `name`, reporting `role` at `term`.
fn live(name: &str, rev: &str, slot: u16, role: Role, term: u64) -> MpcPod {
    MpcPod {
        name: name.into(),
        revision: rev.into(),
        slot: Some(slot),
        ready: true,
        ready_since: Some(ts(0)),
        url: Some(url(slot)),
        report: Some(RoleReport {
            role,
            term,
            revision: rev.into(),
            state_arriving: true,
            ..RoleReport::default()
        }),
        ..MpcPod::default()
    }
}

fn standby_world<'a>(
    pods: &'a [MpcPod],
    evaluations: &'a BTreeMap<String, Evaluation>,
    spec: &'a StandbySpec,
    t: i64,
) -> World<'a> {
    World {
        update: "r1",
        retry: None,
        pods,
        evaluations,
        can_create: true,
        now: ts(t),
        standby: spec,
        rate_hz: 100.0,
        paused: false,
    }
}

fn commanding(pod: &str, term: u64) -> RolloutState {
    RolloutState {
        term,
        commanding: Some(edge_mpc_operator::crd::CommanderStatus {
            revision: "r1".into(),
            pod: pod.into(),
            term,
            since: Some(time(0)),
            until: None,
        }),
        ..RolloutState::default()
    }
}

#[test]
fn a_standby_is_made_armed_and_never_deleted_and_a_failover_is_recorded_with_its_gap() {
    let spec = StandbySpec {
        enabled: true,
        ..StandbySpec::default()
    };
    let (slo, rollout) = (SloSpec::default(), RolloutSpec::default());
    let none = BTreeMap::new();
    // The commander alone: a standby pod of its revision in the next free slot.
    let pods = vec![live("uav1-mpc-r1", "r1", 0, Role::Active, 1)];
    let p = plan::plan(
        &commanding("uav1-mpc-r1", 1),
        &standby_world(&pods, &none, &spec, 10),
        &slo,
        &rollout,
    );
    assert_eq!(
        p.create,
        vec![NewPod {
            revision: "r1".into(),
            slot: 1,
            standby: true
        }]
    );
    // It is ready and shadow: armed for term 1, and kept.
    let mut pods = pods;
    pods.push(live("uav1-mpc-r1-s1", "r1", 1, Role::Shadow, 0));
    let p = plan::plan(&p.state, &standby_world(&pods, &none, &spec, 12), &slo, &rollout);
    assert_eq!(
        p.standby.arm.as_ref().map(|a| (a.call.pod.as_str(), a.term)),
        Some(("uav1-mpc-r1-s1", 1))
    );
    assert!(p.delete.is_empty() && p.create.is_empty(), "{p:?}");
    // The commander is killed; the standby reports it took command by failover at term 2.
    let mut pods = vec![pods[1].clone()];
    if let Some(r) = pods[0].report.as_mut() {
        r.role = Role::Active;
        r.term = 2;
        r.last_failover = Some(edge_mpc_api::standby::FailoverRecord {
            term: 2,
            first_seq: 504,
            last_seen_seq: 500,
            silence_ms: 30.4,
            gap_ms: Some(31.2),
            at_ns: 20_000_000_000,
        });
    }
    let p = plan::plan(&p.state, &standby_world(&pods, &none, &spec, 21), &slo, &rollout);
    let failed_over: Vec<_> = p
        .effects
        .iter()
        .filter_map(|e| match e {
            Effect::FailedOver(f) => Some(f.clone()),
            _ => None,
        })
        .collect();
    assert_eq!(failed_over.len(), 1, "{:?}", p.effects);
    let f = &failed_over[0];
    assert_eq!(
        (f.from_pod.as_deref(), f.to_pod.as_str(), f.term, f.gap_ms),
        (Some("uav1-mpc-r1"), "uav1-mpc-r1-s1", 2, Some(31.2))
    );
    assert_eq!(f.at, time(20));
    assert_eq!((p.state.failovers, p.state.term), (1, 2));
    assert_eq!(p.commander.as_deref(), Some("uav1-mpc-r1-s1"));
    assert!(p.takeover.is_none(), "no operator in the loop: nothing asked");
    // A new standby is made for the new commander.
    assert_eq!(
        p.create.iter().map(|n| (n.slot, n.standby)).collect::<Vec<_>>(),
        [(0, true)]
    );
    // The next pass records nothing twice.
    let p = plan::plan(&p.state, &standby_world(&pods, &none, &spec, 22), &slo, &rollout);
    assert!(!p.effects.iter().any(|e| matches!(e, Effect::FailedOver(_))));
    assert_eq!(p.state.failovers, 1);
}

#[test]
fn a_planned_rollout_holds_the_standby_and_the_old_revisions_spares_go_after_it() {
    let spec = StandbySpec {
        enabled: true,
        ..StandbySpec::default()
    };
    let slo = SloSpec::default();
    let rollout = RolloutSpec {
        preflight: Some(edge_mpc_config::Duration::from_secs(1)),
        ..RolloutSpec::default()
    };
    let mut standby = live("uav1-mpc-r0-s1", "r0", 1, Role::Shadow, 0);
    if let Some(r) = standby.report.as_mut() {
        r.standby.armed = true;
        r.standby.guarded_term = Some(1);
    }
    let mut state = commanding("uav1-mpc-r0", 1);
    if let Some(c) = state.commanding.as_mut() {
        c.revision = "r0".into();
    }
    state.stable = Some("r0".into());
    let pods = vec![
        live("uav1-mpc-r0", "r0", 0, Role::Active, 1),
        standby,
        live("uav1-mpc-r1", "r1", 2, Role::Shadow, 0),
    ];
    // The spec asks for r1; its pre-flight passes over a few passes, then the takeover.
    let mut t = 10;
    let mut p;
    loop {
        let due = plan::evaluations_due(&state, &pods, &slo, ts(t));
        let evaluations: BTreeMap<String, Evaluation> = due
            .iter()
            .map(|(name, mode)| {
                let pod = pods.iter().find(|p| &p.name == name).expect("a due pod");
                let reading = Reading::Report(Box::new(report(&pod.revision, Health::Good)));
                (name.clone(), slo::evaluate_as(&slo, &reading, &pod.revision, *mode))
            })
            .collect();
        p = plan::plan(&state, &standby_world(&pods, &evaluations, &spec, t), &slo, &rollout);
        state = p.state.clone();
        if p.takeover.is_some() || t > 60 {
            break;
        }
        t += 2;
    }
    let takeover = p
        .takeover
        .clone()
        .unwrap_or_else(|| panic!("no takeover by t={t}: {p:?}"));
    assert_eq!(takeover.pod, "uav1-mpc-r1");
    assert_eq!(
        p.standby
            .hold
            .iter()
            .map(|h| (h.call.pod.as_str(), h.term))
            .collect::<Vec<_>>(),
        [("uav1-mpc-r0-s1", 1)],
        "the armed standby is held over the handover"
    );
    assert!(p.standby.arm.is_none(), "nothing is armed while command moves");
    // r1 commands: r0's standby is disarmed and deleted, the previous commander kept,
    // and a standby of r1 is made.
    let mut pods = pods;
    if let Some(r) = pods[0].report.as_mut() {
        r.role = Role::Shadow;
    }
    if let Some(r) = pods[2].report.as_mut() {
        r.role = Role::Active;
        r.term = takeover.term;
    }
    let p = plan::plan(
        &state,
        &standby_world(&pods, &BTreeMap::new(), &spec, t + 1),
        &slo,
        &rollout,
    );
    assert_eq!(
        p.standby.disarm.iter().map(|c| c.pod.as_str()).collect::<Vec<_>>(),
        ["uav1-mpc-r0-s1"]
    );
    assert_eq!(p.delete, ["uav1-mpc-r0-s1"]);
    assert_eq!(
        p.create
            .iter()
            .map(|n| (n.revision.as_str(), n.standby))
            .collect::<Vec<_>>(),
        [("r1", true)]
    );
}

#[test]
fn without_a_commander_an_armed_standby_is_left_to_take_command_by_itself() {
    let spec = StandbySpec {
        enabled: true,
        ..StandbySpec::default()
    };
    let (slo, rollout) = (SloSpec::default(), RolloutSpec::default());
    let none = BTreeMap::new();
    // The commander's pod was deleted; its process may still publish. The standby is
    // armed and saw a command 40 ms ago.
    let mut standby = live("uav1-mpc-r1-s1", "r1", 1, Role::Shadow, 0);
    if let Some(r) = standby.report.as_mut() {
        r.standby.armed = true;
        r.standby.guarded_term = Some(1);
        r.standby.last_command_age_ms = Some(40.0);
    }
    let pods = vec![standby.clone()];
    let p = plan::plan(
        &commanding("uav1-mpc-r1", 1),
        &standby_world(&pods, &none, &spec, 30),
        &slo,
        &rollout,
    );
    assert_eq!(p.takeover, None, "no takeover races the standby's failover");
    assert!(p.soon && p.create.is_empty());
    // Still nobody commands 2 s after the last command: the operator hands command.
    if let Some(r) = standby.report.as_mut() {
        r.standby.last_command_age_ms = Some(2500.0);
    }
    let pods = vec![standby];
    let p = plan::plan(
        &commanding("uav1-mpc-r1", 1),
        &standby_world(&pods, &none, &spec, 33),
        &slo,
        &rollout,
    );
    assert_eq!(p.takeover.map(|t| t.pod), Some("uav1-mpc-r1-s1".to_owned()));
}

// ---------------------------------------------------------------------------------------
// By hand: pause, promote, abort

impl Rig {
    /// A promote or abort annotation with a new token, acted on before the pass at `t`.
    fn by_hand(&mut self, t: i64, promote: Option<&str>, abort: Option<&str>) -> Vec<manual::Effect> {
        let asked = manual::Asked { promote, abort };
        let (state, effects) = manual::apply(&self.state, &asked, &self.update, ts(t));
        self.state = state;
        effects
    }
}

#[test]
fn paused_a_spec_change_waits_and_nothing_is_created_or_deleted() {
    let mut rig = Rig::new().a_stable();
    rig.paused = true;
    rig.spec(B);
    for t in (100..200).step_by(2) {
        let p = rig.pass(t);
        assert_eq!((p.create.as_slice(), p.delete.as_slice()), (&[][..], &[][..]), "t={t}");
        assert!(p.takeover.is_none(), "t={t}");
        assert_eq!(p.target, B, "t={t}");
        assert_eq!(
            p.withheld,
            vec![format!("start the pre-flight of revision {B} (Rollout)")],
            "t={t}"
        );
        assert!(
            rig.state.preflight.is_none(),
            "t={t}: no pre-flight starts while paused"
        );
    }
    assert_eq!(rig.commanding().0, A);
    // Resumed: the pre-flight starts, with its whole progress deadline ahead.
    rig.paused = false;
    let p = rig.pass(200);
    assert_eq!(p.create, vec![new_pod(B, 1)]);
    assert_eq!(p.effects, vec![started(B, REASON_ROLLOUT)]);
    assert!(p.withheld.is_empty());
}

#[test]
fn paused_a_passed_preflight_does_not_take_command_until_resumed() {
    let mut rig = Rig::new().a_stable();
    rig.spec(B);
    assert_eq!(rig.pass(100).create, vec![new_pod(B, 1)]);
    rig.paused = true;
    rig.up(B, 104);
    for t in (104..140).step_by(2) {
        let p = rig.pass(t);
        assert!(p.takeover.is_none(), "t={t}");
        assert!(p.delete.is_empty(), "t={t}");
    }
    assert_eq!(rig.preflight().phase, PREFLIGHT_PASSED);
    assert_eq!(rig.pass(140).withheld, vec![format!("hand command to revision {B}")]);
    rig.paused = false;
    let order = rig.pass(142).takeover.expect("the takeover once resumed");
    assert_eq!(order, order_to((B, 1), Some((A, 0)), 2, REASON_ROLLOUT));
}

#[test]
fn paused_a_pod_that_waits_for_one_keeps_its_progress_deadline() {
    let mut rig = Rig::new().a_stable();
    rig.spec(B);
    assert_eq!(rig.pass(100).create, vec![new_pod(B, 1)]);
    // The pod is gone (deleted by hand) while paused: it is not made again, and the
    // pre-flight does not fail for want of it, however long the pause.
    rig.pods.retain(|p| p.revision != B);
    rig.paused = true;
    for t in (102..400).step_by(10) {
        let p = rig.pass(t);
        assert_eq!(p.withheld, vec![format!("create a pod of revision {B}")], "t={t}");
        assert_ne!(rig.preflight().phase, PREFLIGHT_FAILED_PHASE, "t={t}");
    }
    rig.paused = false;
    assert_eq!(rig.pass(400).create, vec![new_pod(B, 1)]);
    rig.up(B, 402);
    let p = rig.pass(404);
    assert_ne!(rig.preflight().phase, PREFLIGHT_FAILED_PHASE, "{p:?}");
}

#[test]
fn paused_command_still_moves_to_a_standing_by_pod_when_nothing_commands() {
    let mut rig = Rig::new().b_commands();
    rig.paused = true;
    // B's process dies (its pod not ready, no report); A is kept in shadow.
    {
        let b = rig.pod_mut(B);
        b.ready = false;
        b.report = None;
    }
    let p = rig.pass(120);
    let order = p
        .takeover
        .clone()
        .expect("command goes to the pod standing by, paused or not");
    assert_eq!(order.pod, pod_name(A));
    assert!(p.create.is_empty() && p.delete.is_empty(), "{p:?}");
}

#[test]
fn promote_ends_a_preflight_at_once_and_hands_over() {
    let mut rig = Rig::new().a_stable();
    rig.spec(B);
    assert_eq!(rig.pass(100).create, vec![new_pod(B, 1)]);
    rig.up(B, 101);
    assert!(rig.pass(102).takeover.is_none(), "the pre-flight is 10 s");
    assert_eq!(
        rig.by_hand(103, Some("t1"), None),
        vec![manual::Effect::Promoted(manual::Promotion::Preflight {
            revision: B.into()
        })]
    );
    let p = rig.pass(104);
    assert!(
        matches!(&p.effects[..], [Effect::PreflightPassed { message, .. }] if message.contains("promoted by hand")),
        "{:?}",
        p.effects
    );
    assert_eq!(p.takeover, Some(order_to((B, 1), Some((A, 0)), 2, REASON_ROLLOUT)));
}

#[test]
fn abort_of_a_preflight_keeps_the_commander_and_deletes_the_shadow() {
    let mut rig = Rig::new().a_stable();
    rig.spec(B);
    assert_eq!(rig.pass(100).create, vec![new_pod(B, 1)]);
    rig.up(B, 104);
    rig.pass(106);
    assert!(matches!(
        &rig.by_hand(107, None, Some("t1"))[..],
        [manual::Effect::Aborted(_)]
    ));
    let p = rig.pass(108);
    assert_eq!(p.target, A);
    assert!(p.takeover.is_none());
    assert_eq!(p.delete, vec![pod_name(B)]);
    assert_eq!(rig.state.failed.as_deref(), Some(B));
    // Not run again while the spec asks for it...
    for t in (110..140).step_by(2) {
        let p = rig.pass(t);
        assert!(p.create.is_empty() && p.takeover.is_none(), "t={t}");
    }
    // ...until retried.
    rig.retry = Some("r1".into());
    assert_eq!(rig.pass(140).create, vec![new_pod(B, 1)]);
}

#[test]
fn abort_after_the_handover_hands_command_back_to_the_kept_stable_pod() {
    let mut rig = Rig::new().b_commands();
    assert!(matches!(
        &rig.by_hand(116, None, Some("t1"))[..],
        [manual::Effect::Aborted(_)]
    ));
    let p = rig.pass(116);
    assert_eq!(p.target, A);
    assert_eq!(p.takeover, Some(order_to((A, 0), Some((B, 1)), 3, REASON_ROLLBACK)));
    let rb = rig.state.last_rollback.as_ref().expect("a rollback record");
    assert_eq!(
        (rb.from.as_str(), rb.to.as_str(), rb.reason.as_str()),
        (B, A, "Aborted")
    );
}
