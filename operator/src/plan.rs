//! The make-before-break plan: given the MpcController's rollout state and the MPC pods
//! observed (their readiness and what each one's `/status` says about its role), what to
//! create, what to delete, whom to ask to take command, and what to record. A pure
//! function; the reconciler applies it (README: "Make-before-break rollouts" and
//! "Handover protocol").
//!
//! The rules, in order:
//! 1. The commander is the pod that reports `active` (the highest term if, for a moment,
//!    two do). Never the operator's memory: a handover the operator asked for and did not
//!    see finish is recorded once the incoming pod reports `active` at its term.
//! 2. The commanding revision is analysed by [`rollout::step`], which says which revision
//!    should command (the spec's, or the stable one after a breach).
//! 3. No commander: a ready shadow takes command without an outgoing peer (it waits for
//!    the command topic to be silent first): the pod that commanded last (its container
//!    restarted), else the target's, else the stable one's. Without one, the target's pod
//!    is created.
//! 4. The commander runs another revision than the target: after a breach, the previous
//!    commander kept in shadow takes command back at once when it is the stable
//!    revision; otherwise the target flies a pre-flight in shadow ([`preflight`]) and
//!    takes command when it passes.
//! 5. A pod is deleted only when it reports `shadow` or is not running, and it is
//!    neither the commander, nor under pre-flight, nor the previous commander within
//!    `rollout.keepPrevious`, nor being handed command.

use std::collections::BTreeMap;

use edge_mpc_api::handover::{HandoverRecord, Role, TakeoverResponse};
use jiff::{SignedDuration, Timestamp};
use k8s_openapi::apimachinery::pkg::apis::meta::v1::Time;

use crate::crd::{
    CommanderStatus, FailoverStatus, HandoverStatus, PreflightStatus, RolloutSpec, SloEvaluation, SloSpec, StandbySpec,
};
use crate::names::{
    PREFLIGHT_ANALYZING, PREFLIGHT_FAILED_PHASE, PREFLIGHT_PASSED, PREFLIGHT_STARTING, REASON_RESTORE, REASON_ROLLBACK,
    REASON_ROLLOUT,
};
use crate::rollout::{self, Effect as RolloutEffect, PodView, RolloutState};
use crate::slo::{self, Evaluation};
use crate::standby::{self as hot_standby, StandbyPlan};
use edge_mpc_api::standby::{FailoverRecord, StandbyState};

/// How long a handover asked for may stay unseen before it is asked again.
pub const HANDOVER_SETTLE_SECONDS: f64 = 3.0;
/// Takeover calls for one pre-flown revision before its pre-flight fails.
pub const MAX_HANDOVER_ATTEMPTS: u32 = 5;

/// What one MPC pod's `/status` said this pass.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct RoleReport {
    pub role: Role,
    pub term: u64,
    pub revision: String,
    pub last_handover: Option<HandoverRecord>,
    /// Its standby side.
    pub standby: StandbyState,
    pub last_failover: Option<FailoverRecord>,
    /// Whether the UAV's state arrives at it.
    pub state_arriving: bool,
}

/// One MPC pod as observed.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct MpcPod {
    pub name: String,
    pub revision: String,
    pub slot: Option<u16>,
    /// Being deleted.
    pub terminating: bool,
    pub ready: bool,
    /// When its Ready condition became True, while it is.
    pub ready_since: Option<Timestamp>,
    /// Why it does not run and will not by itself (see [`crate::pods::failure`]).
    pub failure: Option<String>,
    /// Its `/status`, when it could be read this pass.
    pub report: Option<RoleReport>,
    /// Base URL of its HTTP server, once it has a host IP.
    pub url: Option<String>,
    /// The node it runs on.
    pub node: Option<String>,
    /// Its node is lost: not Ready (unreachable, or its kubelet stopped reporting). Such a
    /// pod cannot be relied on to stand by, whatever its own status said last.
    pub node_lost: bool,
}

impl MpcPod {
    fn role(&self) -> Option<Role> {
        self.report.as_ref().map(|r| r.role)
    }

    /// Ready and reporting `shadow`: it can be handed command.
    fn standing_by(&self) -> bool {
        !self.terminating && self.ready && self.role() == Some(Role::Shadow) && self.url.is_some()
    }
}

/// What one reconcile observed.
#[derive(Clone, Debug)]
pub struct World<'a> {
    /// The spec's revision.
    pub update: &'a str,
    /// The `edgempc.io/retry` annotation.
    pub retry: Option<&'a str>,
    /// Every MPC pod of the MpcController.
    pub pods: &'a [MpcPod],
    /// Evaluations made this pass, by pod name.
    pub evaluations: &'a BTreeMap<String, Evaluation>,
    /// Whether pods may be created (the ROS master is known and ready).
    pub can_create: bool,
    pub now: Timestamp,
    /// The hot standby asked for, and the control rate its default silence counts in.
    pub standby: &'a StandbySpec,
    pub rate_hz: f64,
    /// The pause annotation is set: no pod is created or deleted, and no revision takes
    /// command for a rollout ([`crate::manual`]).
    pub paused: bool,
}

/// A pod to make.
#[derive(Clone, Debug, PartialEq)]
pub struct NewPod {
    pub revision: String,
    pub slot: u16,
    /// A standby pod: a second pod of its revision, placed away from the first.
    pub standby: bool,
}

/// A takeover to ask for.
#[derive(Clone, Debug, PartialEq)]
pub struct Takeover {
    /// The incoming pod and its base URL.
    pub pod: String,
    pub url: String,
    pub revision: String,
    /// The outgoing pod, its URL and revision; none when no controller commands.
    pub from_pod: Option<String>,
    pub from_url: Option<String>,
    pub from_revision: Option<String>,
    pub term: u64,
    /// Rollout, Rollback or Restore.
    pub reason: &'static str,
}

/// What happened, for Events, metrics and logs.
#[derive(Clone, Debug, PartialEq)]
pub enum Effect {
    /// Of the SLO analysis of the commanding revision.
    Rollout(RolloutEffect),
    PreflightStarted {
        revision: String,
        reason: String,
    },
    PreflightPassed {
        revision: String,
        seconds: f64,
        message: String,
    },
    PreflightFailed {
        revision: String,
        message: String,
    },
    /// A handover completed.
    HandedOver(Box<HandoverStatus>),
    /// A takeover call failed; it is asked again.
    HandoverRefused {
        to: String,
        error: String,
    },
    /// A pod commands that the operator did not hand command to (for example the
    /// previous commander took command back after a failed handover).
    CommanderChanged {
        from: Option<String>,
        to: String,
    },
    /// The armed standby took command by itself: the commander fell silent.
    FailedOver(Box<FailoverStatus>),
    /// The commanding pod's container restarted and took command back by itself.
    Resumed {
        pod: String,
        term: u64,
    },
}

/// The plan of one reconcile.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Plan {
    pub state: RolloutState,
    pub create: Vec<NewPod>,
    /// Pod names.
    pub delete: Vec<String>,
    pub takeover: Option<Takeover>,
    pub effects: Vec<Effect>,
    /// The revision that should command.
    pub target: String,
    /// The commanding pod, if any.
    pub commander: Option<String>,
    /// The pod in shadow the status shows (under pre-flight, else the previous commander).
    pub shadow: Option<String>,
    /// Whether the next reconcile should come soon (a handover or a pod start in flight).
    pub soon: bool,
    /// The hot standby: its pod, and the calls to make.
    pub standby: StandbyPlan,
    /// What the pause withheld this pass, in words (empty when not paused).
    pub withheld: Vec<String>,
}

fn secs(from: &Time, to: Timestamp) -> f64 {
    to.duration_since(from.0).as_secs_f64()
}

fn after(t: Timestamp, d: std::time::Duration) -> Timestamp {
    t.checked_add(SignedDuration::try_from(d).unwrap_or(SignedDuration::ZERO))
        .unwrap_or(t)
}

/// The pod that commands: the one that reports `active`, the highest term first.
pub fn commander(pods: &[MpcPod]) -> Option<&MpcPod> {
    pods.iter()
        .filter(|p| !p.terminating && p.role() == Some(Role::Active))
        .max_by_key(|p| p.report.as_ref().map_or(0, |r| r.term))
}

/// The pod of `revision` that is not being deleted.
fn pod_of<'a>(pods: &'a [MpcPod], revision: &str) -> Option<&'a MpcPod> {
    pods.iter().find(|p| !p.terminating && p.revision == revision)
}

/// The plan of one reconcile.
pub fn plan(state: &RolloutState, world: &World<'_>, slo_spec: &SloSpec, rollout_spec: &RolloutSpec) -> Plan {
    let now = world.now;
    let mut state = state.clone();
    let mut effects = Vec::new();
    let commander = commander(world.pods);

    // 1. Who commands, as the pods say.
    observe_commander(
        &mut state,
        commander,
        rollout_spec.keep_previous().std(),
        now,
        &mut effects,
    );

    // 2. The SLO analysis of the commanding revision, and the revision that should command.
    let view = commander.map(|c| PodView {
        revision: Some(c.revision.clone()),
        ready: c.ready,
        // The analysis of a revision counts from when it took command, not from when
        // its pod became ready in shadow.
        ready_since: match (c.ready_since, state.commanding.as_ref().and_then(|s| s.since.as_ref())) {
            (Some(r), Some(s)) => Some(r.max(s.0)),
            (r, s) => r.or(s.map(|t| t.0)),
        },
    });
    let pod_view = view.clone().unwrap_or_default();
    let evaluation = commander.and_then(|c| world.evaluations.get(&c.name));
    let inputs = rollout::Inputs {
        update: world.update,
        retry: world.retry,
        pod: &pod_view,
        commanding: commander.map(|c| c.revision.as_str()),
        evaluation,
        now,
    };
    let decision = rollout::step(&state, &inputs, slo_spec, rollout_spec);
    state = decision.state;
    effects.extend(decision.effects.into_iter().map(Effect::Rollout));
    let target = decision.target;

    let mut out = Plan {
        target: target.clone(),
        commander: commander.map(|c| c.name.clone()),
        ..Plan::default()
    };

    // The previous commander is let go after keepPrevious.
    if state
        .previous
        .as_ref()
        .is_some_and(|p| p.until.as_ref().is_some_and(|u| u.0 <= now) || Some(&p.pod) == out.commander.as_ref())
    {
        state.previous = None;
    }

    match commander {
        None => restore(&mut state, world, &target, &mut out),
        Some(c) if c.revision == target => {
            // Flying what it should: a pre-flight of another revision is moot (a failed
            // one stays on record until the spec changes).
            if state.preflight.as_ref().is_some_and(|p| {
                p.revision != target
                    && (p.phase != PREFLIGHT_FAILED_PHASE || state.failed.as_ref() != Some(&p.revision))
            }) {
                state.preflight = None;
            }
        }
        Some(c) => change(
            &mut state,
            world,
            c,
            &target,
            slo_spec,
            rollout_spec,
            &mut out,
            &mut effects,
        ),
    }

    // A handover neither under way nor asked again is let go, unless its revision is still
    // to take command as soon as it stands by: its calls count towards
    // MAX_HANDOVER_ATTEMPTS.
    if out.takeover.is_none()
        && !handover_in_flight(&state, now)
        && state.handover.as_ref().is_some_and(|h| {
            h.to != out.target
                || state
                    .preflight
                    .as_ref()
                    .is_some_and(|p| p.revision == h.to && p.phase != PREFLIGHT_PASSED)
        })
    {
        state.handover = None;
    }

    // The hot standby of the commander.
    let used: Vec<u16> = world
        .pods
        .iter()
        .filter_map(|p| p.slot)
        .chain(out.create.iter().map(|n| n.slot))
        .collect();
    let standby_pod = commander.and_then(|c| hot_standby::candidate(world.pods, c));
    out.standby = hot_standby::plan(&hot_standby::Inputs {
        spec: world.standby,
        rate_hz: world.rate_hz,
        pods: world.pods,
        commander,
        takeover: out.takeover.as_ref(),
        evaluation: standby_pod.and_then(|p| world.evaluations.get(&p.name)),
        previous: state.standby.as_ref(),
        slo: slo_spec,
        free_slot: if world.can_create && !world.paused {
            crate::desired::free_slot(&used)
        } else {
            None
        },
        now,
    });
    out.create.extend(out.standby.create.clone());
    state.standby = out.standby.status.clone();
    out.soon |= out.standby.status.is_some() && !out.standby.ready();

    // Pods to delete: never the commander; never one that reports active.
    let mut keep: Vec<&str> = Vec::new();
    keep.extend(out.standby.pod.as_deref());
    keep.extend(out.commander.as_deref());
    keep.extend(
        state
            .preflight
            .as_ref()
            .filter(|p| p.phase != PREFLIGHT_FAILED_PHASE)
            .map(|p| p.revision.as_str()),
    );
    keep.extend(state.previous.as_ref().map(|p| p.pod.as_str()));
    keep.extend(out.takeover.as_ref().map(|t| t.revision.as_str()));
    keep.extend(state.handover.as_ref().map(|h| h.to.as_str()));
    if commander.is_none() {
        // Until a controller commands again, every pod is a candidate.
        keep.extend(world.pods.iter().map(|p| p.revision.as_str()));
    }
    for p in world.pods {
        let kept = keep.contains(&p.revision.as_str()) || keep.contains(&p.name.as_str());
        let commanding = p.role() == Some(Role::Active) || Some(&p.name) == out.commander.as_ref();
        if !p.terminating && !kept && !commanding && !out.delete.contains(&p.name) {
            out.delete.push(p.name.clone());
        }
    }
    if world.paused {
        withhold(&mut out);
    }
    out.shadow = state
        .preflight
        .as_ref()
        .and_then(|pf| pod_of(world.pods, &pf.revision))
        .or_else(|| {
            state
                .previous
                .as_ref()
                .and_then(|p| world.pods.iter().find(|x| x.name == p.pod && !x.terminating))
        })
        .filter(|p| Some(&p.name) != out.commander.as_ref())
        .map(|p| p.name.clone());
    out.soon |= state.handover.is_some() || state.preflight.is_some() || commander.is_none();
    out.state = state;
    out.effects = effects;
    out
}

/// The pause: what the plan would create or delete is withheld, and said.
fn withhold(out: &mut Plan) {
    for n in out.create.drain(..) {
        let what = if n.standby { "a standby pod" } else { "a pod" };
        out.withheld.push(format!("create {what} of revision {}", n.revision));
    }
    for d in out.delete.drain(..) {
        out.withheld.push(format!("delete pod {d}"));
    }
    out.standby.create = None;
}

/// Updates the record of who commands from what the pods report, and completes a
/// handover seen done.
fn observe_commander(
    state: &mut RolloutState,
    commander: Option<&MpcPod>,
    keep_previous: std::time::Duration,
    now: Timestamp,
    effects: &mut Vec<Effect>,
) {
    if let Some(h) = state.handover.clone() {
        let done = commander.is_some_and(|c| c.name == h.to_pod && c.report.as_ref().is_some_and(|r| r.term >= h.term));
        if done {
            let c = commander.expect("done has a commander");
            let record = c
                .report
                .as_ref()
                .and_then(|r| r.last_handover.as_ref())
                .filter(|r| r.term == h.term);
            let response = TakeoverResponse {
                role: Role::Active,
                term: h.term,
                first_seq: 0,
                gap_ms: record.and_then(|r| r.gap_ms),
                how: record
                    .and_then(|r| r.how.clone())
                    .unwrap_or_else(|| "yielded".to_owned()),
            };
            complete(state, &h, &response, keep_previous, now, effects);
        }
        // Never seen done within the settle time: the plan asks again (with a new term);
        // the record stays until then, for its attempts.
    }
    let Some(c) = commander else {
        return;
    };
    let term = c.report.as_ref().map_or(0, |r| r.term);
    if state.commanding.as_ref().map(|s| s.pod.as_str()) != Some(c.name.as_str()) {
        let from = state.commanding.as_ref().map(|s| s.revision.clone());
        let failover = c
            .report
            .as_ref()
            .and_then(|r| r.last_failover.as_ref())
            .filter(|f| f.term == term);
        match failover {
            Some(f) => {
                let record = FailoverStatus {
                    from_pod: state.commanding.as_ref().map(|s| s.pod.clone()),
                    to_pod: c.name.clone(),
                    revision: c.revision.clone(),
                    term,
                    gap_ms: f.gap_ms,
                    silence_ms: f.silence_ms,
                    last_seen_seq: f.last_seen_seq,
                    first_seq: f.first_seq,
                    at: Time(Timestamp::from_nanosecond(i128::from(f.at_ns)).unwrap_or(now)),
                    observed_at: Time(now),
                };
                state.failovers += 1;
                state.last_failover = Some(record.clone());
                effects.push(Effect::FailedOver(Box::new(record)));
            }
            None => effects.push(Effect::CommanderChanged {
                from,
                to: c.revision.clone(),
            }),
        }
        state.commanding = Some(CommanderStatus {
            revision: c.revision.clone(),
            pod: c.name.clone(),
            term,
            since: Some(Time(now)),
            until: None,
        });
    } else if let Some(s) = state.commanding.as_mut() {
        let resumed = term > s.term
            && c.report
                .as_ref()
                .and_then(|r| r.last_handover.as_ref())
                .is_some_and(|h| h.term == term && h.side == "incoming" && h.how.as_deref() == Some("resumed"));
        if resumed {
            effects.push(Effect::Resumed {
                pod: c.name.clone(),
                term,
            });
        }
        s.term = term;
    }
    state.term = state.term.max(term);
}

/// Records a completed handover: the incoming pod commands, the outgoing one is kept.
fn complete(
    state: &mut RolloutState,
    h: &HandoverStatus,
    response: &TakeoverResponse,
    keep_previous: std::time::Duration,
    now: Timestamp,
    effects: &mut Vec<Effect>,
) {
    let mut done = h.clone();
    done.completed_at = Some(Time(now));
    done.gap_ms = response.gap_ms;
    done.how = Some(response.how.clone());
    let previous = state.commanding.take();
    state.commanding = Some(CommanderStatus {
        revision: h.to.clone(),
        pod: h.to_pod.clone(),
        term: response.term.max(h.term),
        since: Some(Time(now)),
        until: None,
    });
    state.previous = previous.filter(|p| Some(&p.pod) == h.from_pod.as_ref()).map(|mut p| {
        p.until = Some(Time(after(now, keep_previous)));
        p
    });
    state.term = state.term.max(response.term);
    state.handover = None;
    state.last_handover = Some(done.clone());
    state.handovers += 1;
    if state.preflight.as_ref().is_some_and(|p| p.revision == h.to) {
        state.preflight = None;
    }
    effects.push(Effect::HandedOver(Box::new(done)));
}

/// The outcome of a takeover call, recorded: on success the incoming pod commands and
/// the outgoing one is kept in shadow for `rollout.keepPrevious`.
pub fn record_takeover(
    state: &RolloutState,
    order: &Takeover,
    result: Result<TakeoverResponse, String>,
    rollout_spec: &RolloutSpec,
    now: Timestamp,
) -> (RolloutState, Vec<Effect>) {
    let mut state = state.clone();
    let mut effects = Vec::new();
    let Some(h) = state.handover.clone().filter(|h| h.term == order.term) else {
        return (state, effects);
    };
    match result {
        Ok(response) => complete(
            &mut state,
            &h,
            &response,
            rollout_spec.keep_previous().std(),
            now,
            &mut effects,
        ),
        Err(error) => {
            if let Some(h) = state.handover.as_mut() {
                h.last_error = Some(error.clone());
            }
            effects.push(Effect::HandoverRefused {
                to: order.revision.clone(),
                error,
            });
        }
    }
    (state, effects)
}

/// The handover to ask for next, recorded in the state before it is asked for.
fn ask(
    state: &mut RolloutState,
    to: &MpcPod,
    from: Option<&MpcPod>,
    reason: &'static str,
    now: Timestamp,
) -> Option<Takeover> {
    let url = to.url.clone()?;
    let attempts = state
        .handover
        .as_ref()
        .filter(|h| h.to == to.revision)
        .map_or(0, |h| h.attempts);
    state.term += 1;
    let term = state.term;
    state.handover = Some(HandoverStatus {
        from: from.map(|f| f.revision.clone()),
        from_pod: from.map(|f| f.name.clone()),
        to: to.revision.clone(),
        to_pod: to.name.clone(),
        term,
        reason: reason.into(),
        requested_at: Time(now),
        completed_at: None,
        gap_ms: None,
        how: None,
        attempts: attempts + 1,
        last_error: None,
    });
    Some(Takeover {
        pod: to.name.clone(),
        url,
        revision: to.revision.clone(),
        from_pod: from.map(|f| f.name.clone()),
        from_url: from.and_then(|f| f.url.clone()),
        from_revision: from.map(|f| f.revision.clone()),
        term,
        reason,
    })
}

fn handover_in_flight(state: &RolloutState, now: Timestamp) -> bool {
    state
        .handover
        .as_ref()
        .is_some_and(|h| secs(&h.requested_at, now) <= HANDOVER_SETTLE_SECONDS && h.last_error.is_none())
}

/// How long after the last command it saw an armed standby is left to take command by
/// itself before the operator hands command by silence (it fails over within
/// `failoverAfter` of the silence; this is for one that cannot).
pub const STANDBY_FAILOVER_GRACE_MS: f64 = 2000.0;

/// No controller commands: hand command to a ready shadow, or make the target's pod.
fn restore(state: &mut RolloutState, world: &World<'_>, target: &str, out: &mut Plan) {
    if handover_in_flight(state, world.now) {
        return;
    }
    // An armed standby that could take command saw the silence begin a moment ago: it
    // takes command by itself; a takeover now would race it (the commander's pod deleted,
    // say, while its process still publishes).
    let failing_over = world.pods.iter().any(|p| {
        !p.terminating
            && p.report.as_ref().is_some_and(|r| {
                r.standby.armed
                    && r.standby.unable.is_none()
                    && r.standby
                        .last_command_age_ms
                        .is_some_and(|a| a < STANDBY_FAILOVER_GRACE_MS)
            })
    });
    if failing_over {
        out.soon = true;
        return;
    }
    let last = state.commanding.as_ref().map(|c| c.pod.clone());
    let stable = state.stable.clone();
    let candidate = world.pods.iter().filter(|p| p.standing_by()).min_by_key(|p| {
        if Some(&p.name) == last.as_ref() {
            0
        } else if p.revision == target {
            1
        } else if Some(&p.revision) == stable.as_ref() {
            2
        } else {
            3
        }
    });
    if let Some(c) = candidate {
        let reason = if last.is_some() { REASON_RESTORE } else { REASON_ROLLOUT };
        out.takeover = ask(state, c, None, reason, world.now);
        return;
    }
    if pod_of(world.pods, target).is_none() && world.can_create {
        // Withheld at the end of the plan while paused.
        create(world, target, out);
    }
}

fn create(world: &World<'_>, revision: &str, out: &mut Plan) -> bool {
    let used: Vec<u16> = world.pods.iter().filter_map(|p| p.slot).collect();
    match crate::desired::free_slot(&used) {
        Some(slot) => {
            out.create.push(NewPod {
                revision: revision.to_owned(),
                slot,
                standby: false,
            });
            true
        }
        None => false,
    }
}

/// The commander flies another revision than the target: hand back, or pre-fly the target.
#[allow(clippy::too_many_arguments)]
fn change(
    state: &mut RolloutState,
    world: &World<'_>,
    commander: &MpcPod,
    target: &str,
    slo_spec: &SloSpec,
    rollout_spec: &RolloutSpec,
    out: &mut Plan,
    effects: &mut Vec<Effect>,
) {
    let now = world.now;
    if handover_in_flight(state, now) {
        return;
    }
    let rolling_back =
        state.failed.as_deref() == Some(commander.revision.as_str()) && state.stable.as_deref() == Some(target);
    // A breach in keepPrevious: the previous commander takes command back at once.
    if rolling_back
        && let Some(prev) = state.previous.clone().filter(|p| p.revision == target)
        && let Some(pod) = world.pods.iter().find(|p| p.name == prev.pod && p.standing_by())
    {
        out.takeover = ask(state, pod, Some(commander), REASON_ROLLBACK, now);
        return;
    }
    let reason = if rolling_back { REASON_ROLLBACK } else { REASON_ROLLOUT };
    // Paused: no pre-flight starts (its pod would have to be made).
    if world.paused
        && !state
            .preflight
            .as_ref()
            .is_some_and(|p| p.revision == target && p.phase != PREFLIGHT_FAILED_PHASE)
    {
        out.withheld
            .push(format!("start the pre-flight of revision {target} ({reason})"));
        return;
    }
    let mut pf = match state.preflight.take() {
        Some(p) if p.revision == target && p.phase != PREFLIGHT_FAILED_PHASE => p,
        _ => {
            effects.push(Effect::PreflightStarted {
                revision: target.to_owned(),
                reason: reason.into(),
            });
            PreflightStatus {
                revision: target.to_owned(),
                reason: reason.into(),
                phase: PREFLIGHT_STARTING.into(),
                started_at: Some(Time(now)),
                ..PreflightStatus::default()
            }
        }
    };
    let shadow = pod_of(world.pods, target);
    let outcome = preflight::judge(&mut pf, shadow, world.evaluations, slo_spec, rollout_spec, now);
    match outcome {
        preflight::Outcome::NeedsPod if world.paused => {
            // Its progress deadline counts from when its pod may be made.
            pf.started_at = Some(Time(now));
            out.withheld.push(format!("create a pod of revision {target}"));
        }
        preflight::Outcome::NeedsPod => {
            if world.can_create && !create(world, target, out) {
                // Every slot is taken: the previous commander makes room.
                state.previous = None;
            }
            out.soon = true;
        }
        preflight::Outcome::Waiting => {}
        preflight::Outcome::Failed(message) => {
            effects.push(Effect::PreflightFailed {
                revision: target.to_owned(),
                message: message.clone(),
            });
            pf.phase = PREFLIGHT_FAILED_PHASE.into();
            pf.message = Some(message);
            if reason == REASON_ROLLOUT {
                // Never run again while the spec asks for it, until retried; the
                // commanding revision flies on. The record stays for the status; its pod
                // goes (a failed pre-flight keeps no pod, rule 5).
                state.failed = Some(target.to_owned());
                state.preflight = Some(pf);
                out.target = commander.revision.clone();
            }
            // The stable revision failed to start for a rollback: it starts again.
            return;
        }
        preflight::Outcome::Passed { seconds, message } => {
            if pf.phase != PREFLIGHT_PASSED {
                effects.push(Effect::PreflightPassed {
                    revision: target.to_owned(),
                    seconds,
                    message,
                });
                pf.phase = PREFLIGHT_PASSED.into();
            }
            let attempts = state
                .handover
                .as_ref()
                .filter(|h| h.to == target)
                .map_or(0, |h| h.attempts);
            if attempts >= MAX_HANDOVER_ATTEMPTS {
                let error = state
                    .handover
                    .as_ref()
                    .and_then(|h| h.last_error.clone())
                    .unwrap_or_default();
                let message = format!("the handover was refused {attempts} times: {error}");
                effects.push(Effect::PreflightFailed {
                    revision: target.to_owned(),
                    message: message.clone(),
                });
                pf.phase = PREFLIGHT_FAILED_PHASE.into();
                pf.message = Some(message);
                state.handover = None;
                if reason == REASON_ROLLOUT {
                    state.failed = Some(target.to_owned());
                    out.target = commander.revision.clone();
                    state.preflight = Some(pf);
                }
                return;
            }
            if world.paused && reason == REASON_ROLLOUT {
                out.withheld.push(format!("hand command to revision {target}"));
            } else if let Some(pod) = shadow.filter(|p| p.standing_by()) {
                out.takeover = ask(state, pod, Some(commander), reason, now);
            }
        }
    }
    state.preflight = Some(pf);
}

pub mod preflight {
    //! The pre-flight of one revision in shadow, judged: pure.

    use std::collections::BTreeMap;

    use jiff::Timestamp;
    use k8s_openapi::apimachinery::pkg::apis::meta::v1::Time;

    use super::{MpcPod, secs};
    use crate::crd::{PreflightStatus, RolloutSpec, SloEvaluation, SloSpec};
    use crate::names::{PREFLIGHT_ANALYZING, PREFLIGHT_PASSED, PROMOTE_ANNOTATION, REASON_ROLLBACK};
    use crate::slo::{self, Evaluation, Verdict};

    /// Where a pre-flight stands after one pass.
    #[derive(Clone, Debug, PartialEq)]
    pub enum Outcome {
        /// Its pod does not exist: make it.
        NeedsPod,
        /// Its pod is starting, or the period is not over.
        Waiting,
        /// It may take command.
        Passed { seconds: f64, message: String },
        /// It may not, and why, with the numbers.
        Failed(String),
    }

    /// Judges the pre-flight `pf` of the revision whose pod is `shadow`, with this pass's
    /// evaluation of it, and updates its record.
    pub fn judge(
        pf: &mut PreflightStatus,
        shadow: Option<&MpcPod>,
        evaluations: &BTreeMap<String, Evaluation>,
        slo_spec: &SloSpec,
        rollout_spec: &RolloutSpec,
        now: Timestamp,
    ) -> Outcome {
        if pf.phase == PREFLIGHT_PASSED {
            return match shadow {
                Some(p) if p.ready => Outcome::Passed {
                    seconds: pf.ready_at.as_ref().map_or(0.0, |t| secs(t, now)),
                    message: pf
                        .last_evaluation
                        .as_ref()
                        .map(|e| e.message.clone())
                        .unwrap_or_default(),
                },
                // It stopped being ready before it took command: judge it again.
                _ => {
                    pf.phase = PREFLIGHT_ANALYZING.into();
                    pf.ready_at = None;
                    Outcome::Waiting
                }
            };
        }
        let started = pf.started_at.clone().unwrap_or(Time(now));
        let Some(pod) = shadow else {
            return Outcome::NeedsPod;
        };
        let deadline = rollout_spec.progress_deadline.as_secs_f64();
        if !pod.ready {
            if pf.ready_at.is_some() {
                // It was ready in this pre-flight and is not any more (a crash, say).
                pf.ready_at = None;
                pf.consecutive_failures = 0;
            }
            if secs(&started, now) >= deadline {
                let why = pod.failure.clone().unwrap_or_else(|| "the pod is not ready".to_owned());
                return Outcome::Failed(format!(
                    "revision {} did not become ready within rollout.progressDeadline {}: {why}",
                    pf.revision, rollout_spec.progress_deadline
                ));
            }
            return Outcome::Waiting;
        }
        if pf.ready_at.is_none() {
            pf.ready_at = Some(Time(pod.ready_since.unwrap_or(now).max(started.0).min(now)));
            pf.phase = PREFLIGHT_ANALYZING.into();
        }
        if pf.promoted {
            return Outcome::Passed {
                seconds: pf.ready_at.as_ref().map_or(0.0, |t| secs(t, now)),
                message: format!("promoted by hand ({PROMOTE_ANNOTATION})"),
            };
        }
        if let Some(e) = evaluations.get(&pod.name) {
            let counted = slo::counted_as(e.verdict, slo_spec.no_data);
            pf.last_evaluation = Some(SloEvaluation {
                time: Time(now),
                verdict: e.verdict.as_str().into(),
                counted_as: counted.as_str().into(),
                message: e.message(),
                measurements: e.records(),
            });
            match counted {
                Verdict::Pass => {
                    pf.passed += 1;
                    pf.consecutive_failures = 0;
                }
                Verdict::Fail => {
                    pf.failed += 1;
                    pf.consecutive_failures += 1;
                }
                Verdict::Inconclusive | Verdict::NotMeasured => pf.inconclusive += 1,
            }
            if pf.consecutive_failures >= slo_spec.consecutive_breaches.max(1) {
                return Outcome::Failed(format!(
                    "revision {} failed its pre-flight in shadow: {}",
                    pf.revision,
                    e.message()
                ));
            }
        }
        let last_passed = pf
            .last_evaluation
            .as_ref()
            .is_some_and(|e| Verdict::parse(&e.counted_as) == Some(Verdict::Pass));
        let flown = pf.ready_at.as_ref().map_or(0.0, |t| secs(t, now));
        // The stable revision is known good: ready and one passing evaluation will do.
        let needed = if pf.reason == REASON_ROLLBACK {
            0.0
        } else {
            rollout_spec.preflight_for(slo_spec).as_secs_f64()
        };
        if last_passed && pf.consecutive_failures == 0 && flown >= needed {
            return Outcome::Passed {
                seconds: flown,
                message: pf
                    .last_evaluation
                    .as_ref()
                    .map(|e| e.message.clone())
                    .unwrap_or_default(),
            };
        }
        Outcome::Waiting
    }
}

/// The pods to read and judge this pass: the commander as commanding when the rollout
/// machine wants an evaluation, the pre-flight shadow when its interval has passed.
pub fn evaluations_due(
    state: &RolloutState,
    pods: &[MpcPod],
    slo_spec: &SloSpec,
    now: Timestamp,
) -> Vec<(String, slo::Mode)> {
    let interval = slo_spec.interval.as_secs_f64();
    let mut due = Vec::new();
    if let Some(c) = commander(pods) {
        let last = state
            .analysis
            .as_ref()
            .filter(|a| a.revision == c.revision)
            .and_then(|a| a.last_evaluation.as_ref());
        if last.is_none_or(|e| secs(&e.time, now) >= interval * 0.9) {
            due.push((c.name.clone(), slo::Mode::Commanding));
        }
    }
    if let Some(pf) = state.preflight.as_ref().filter(|p| p.phase != PREFLIGHT_FAILED_PHASE)
        && let Some(p) = pods
            .iter()
            .find(|p| p.revision == pf.revision && p.ready && !p.terminating)
        && p.role() != Some(Role::Active)
    {
        let last: Option<&SloEvaluation> = pf.last_evaluation.as_ref();
        if last.is_none_or(|e| secs(&e.time, now) >= interval * 0.9) {
            due.push((p.name.clone(), slo::Mode::Shadow));
        }
    }
    // The hot standby, in shadow: one that fails its SLOs is disarmed.
    if let Some(c) = commander(pods)
        && let Some(p) = hot_standby::candidate(pods, c).filter(|p| p.ready)
        && state.standby.is_some()
        && hot_standby::evaluation_due(state.standby.as_ref(), slo_spec, now)
        && !due.iter().any(|(n, _)| n == &p.name)
    {
        due.push((p.name.clone(), slo::Mode::Shadow));
    }
    due
}

/// Seconds until the next evaluation is due, `None` when nothing is evaluated (no
/// revision commands and no pre-flight analyses).
pub fn next_evaluation_in(state: &RolloutState, slo_spec: &SloSpec, now: Timestamp) -> Option<f64> {
    let interval = slo_spec.interval.as_secs_f64();
    let wait = |e: Option<&SloEvaluation>| e.map_or(0.0, |e| (interval - secs(&e.time, now)).max(0.05));
    let a = state.analysis.as_ref().map(|a| wait(a.last_evaluation.as_ref()));
    let p = state
        .preflight
        .as_ref()
        .filter(|p| p.phase == PREFLIGHT_ANALYZING)
        .map(|p| wait(p.last_evaluation.as_ref()));
    let due = match (a, p) {
        (Some(a), Some(p)) => a.min(p),
        (a, p) => a.or(p)?,
    };
    Some(due.max(0.05))
}
