//! Rollout and rollback on SLO breach, as a pure state machine: the stored rollout state,
//! what was observed and the latest evaluation in; the new state, the revision the MPC pod
//! must run and what happened out.
//!
//! - The spec's revision is analysed once its pod is ready. It becomes stable when the
//!   analysis period (`rollout.analysis`) has passed since then, it is not in breach, and
//!   its latest counted evaluation passed.
//! - A breach is `slo.consecutiveBreaches` failed evaluations in a row; inconclusive ones
//!   (after `slo.noData`) neither count nor break the run, a pass breaks it.
//! - On a breach of a revision under analysis, with `rollout.autoRollback` and a stable
//!   revision, the stable revision is put back at once (it is watched, not analysed again)
//!   and the breaching one is recorded as failed: it is not run again while the spec asks
//!   for it, until the `edgempc.io/retry` annotation changes.
//! - A breach of the stable revision (or one without anything to roll back to) is reported;
//!   it recovers after `slo.consecutiveBreaches` passes in a row, so a flapping
//!   measurement does not flap the conditions either.
//!
//! Everything the machine needs lives in the status, so an operator restarted at any point
//! continues where the last one stopped.

use jiff::Timestamp;
use k8s_openapi::api::core::v1::Pod;
use k8s_openapi::apimachinery::pkg::apis::meta::v1::Time;

use crate::crd::{
    AnalysisStatus, CommanderStatus, EvaluationRecord, HandoverStatus, MpcControllerStatus, PreflightStatus,
    RollbackRecord, RolloutSpec, SloEvaluation, SloSpec,
};
pub use crate::names::{ANALYZING, LATENCY_SLO_BREACHED, RECENT_EVALUATIONS, WATCHING};
use crate::slo::{self, Evaluation, Verdict};
use crate::{desired, pods};

/// The part of the status the rollout owns: the SLO analysis and rollback of the
/// commanding revision (this machine), and who commands, the pre-flight and the
/// handovers ([`crate::plan`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RolloutState {
    pub stable: Option<String>,
    pub failed: Option<String>,
    pub analysis: Option<AnalysisStatus>,
    pub last_rollback: Option<RollbackRecord>,
    pub observed_retry: Option<String>,
    pub observed_promote: Option<String>,
    pub observed_abort: Option<String>,
    pub term: u64,
    pub commanding: Option<CommanderStatus>,
    pub preflight: Option<PreflightStatus>,
    pub previous: Option<CommanderStatus>,
    pub handover: Option<HandoverStatus>,
    pub last_handover: Option<HandoverStatus>,
    pub handovers: u64,
    pub standby: Option<crate::crd::StandbyStatus>,
    pub last_failover: Option<crate::crd::FailoverStatus>,
    pub failovers: u64,
}

impl RolloutState {
    pub fn from_status(status: Option<&MpcControllerStatus>) -> Self {
        status.map_or_else(Self::default, |s| Self {
            stable: s.stable_revision.clone(),
            failed: s.failed_revision.clone(),
            analysis: s.analysis.clone(),
            last_rollback: s.last_rollback.clone(),
            observed_retry: s.observed_retry.clone(),
            observed_promote: s.observed_promote.clone(),
            observed_abort: s.observed_abort.clone(),
            term: s.term,
            commanding: s.commanding.clone(),
            preflight: s.preflight.clone(),
            previous: s.previous.clone(),
            handover: s.handover.clone(),
            last_handover: s.last_handover.clone(),
            handovers: s.handovers,
            standby: s.standby.clone(),
            last_failover: s.last_failover.clone(),
            failovers: s.failovers,
        })
    }

    /// Writes this state into a status.
    pub fn store(self, status: &mut MpcControllerStatus) {
        status.stable_revision = self.stable;
        status.failed_revision = self.failed;
        status.analysis = self.analysis;
        status.last_rollback = self.last_rollback;
        status.observed_retry = self.observed_retry;
        status.observed_promote = self.observed_promote;
        status.observed_abort = self.observed_abort;
        status.term = self.term;
        status.commanding = self.commanding;
        status.preflight = self.preflight;
        status.previous = self.previous;
        status.handover = self.handover;
        status.last_handover = self.last_handover;
        status.handovers = self.handovers;
        status.standby = self.standby;
        status.last_failover = self.last_failover;
        status.failovers = self.failovers;
    }
}

/// The MPC pod as the machine sees it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PodView {
    pub revision: Option<String>,
    pub ready: bool,
    /// When its Ready condition last became True.
    pub ready_since: Option<Timestamp>,
}

/// The MPC pod as the machine sees it: its revision label, readiness, and when its Ready
/// condition last became True.
pub fn pod_view(pod: Option<&Pod>) -> PodView {
    let Some(pod) = pod else {
        return PodView::default();
    };
    let ready_since = pod
        .status
        .as_ref()
        .and_then(|s| s.conditions.as_ref())
        .and_then(|cs| cs.iter().find(|c| c.type_ == "Ready" && c.status == "True"))
        .and_then(|c| c.last_transition_time.as_ref())
        .map(|t| t.0);
    PodView {
        revision: desired::pod_revision(pod).map(str::to_owned),
        ready: pods::is_ready(pod),
        ready_since,
    }
}

/// What happened in one step, for Events, metrics and logs.
#[derive(Clone, Debug, PartialEq)]
pub enum Effect {
    /// The `edgempc.io/retry` annotation cleared the failed revision.
    Retrying { revision: String },
    /// The revision met its SLOs for the analysis period and is stable now.
    Promoted { revision: String, analysed_seconds: f64 },
    /// The revision under analysis breached its SLOs and the stable one was put back.
    RolledBack(Box<RollbackRecord>),
    /// A breach without a rollback: of the stable revision, without a stable revision,
    /// or with `autoRollback` off.
    Breached {
        revision: String,
        message: String,
        why_no_rollback: String,
    },
    /// A breached revision met its SLOs again.
    Recovered { revision: String },
    /// The stable revision's pod is ready after a rollback: seconds since the breach began
    /// (the first failed evaluation of the run that made it).
    StableReady {
        revision: String,
        seconds_since_breach: Option<f64>,
    },
}

/// The result of one step.
#[derive(Clone, Debug, PartialEq)]
pub struct Decision {
    pub state: RolloutState,
    /// The revision the MPC pod must run.
    pub target: String,
    pub effects: Vec<Effect>,
}

/// The revision that should command given the stored state and the spec's revision,
/// after the spec or the retry annotation has released a failed revision.
pub fn target(state: &RolloutState, update: &str, retry: Option<&str>) -> String {
    let (state, _) = release_failed(state.clone(), update, retry);
    target_of(&state, update, None)
}

/// The spec's revision, unless it failed: then the stable one, or without one the
/// revision that commands now (a failed pre-flight of a first change leaves the first
/// revision flying).
fn target_of(state: &RolloutState, update: &str, commanding: Option<&str>) -> String {
    match (&state.failed, &state.stable, commanding) {
        (Some(failed), Some(stable), _) if failed == update => stable.clone(),
        (Some(failed), None, Some(now)) if failed == update => now.to_owned(),
        _ => update.to_owned(),
    }
}

/// Forgets a failed revision the spec no longer asks for, or that the retry annotation
/// asks to run again.
fn release_failed(mut state: RolloutState, update: &str, retry: Option<&str>) -> (RolloutState, Option<Effect>) {
    let mut effect = None;
    if state.failed.as_deref().is_some_and(|f| f != update) {
        state.failed = None;
    }
    if let Some(token) = retry
        && state.observed_retry.as_deref() != Some(token)
    {
        state.observed_retry = Some(token.to_owned());
        if let Some(failed) = state.failed.take() {
            effect = Some(Effect::Retrying { revision: failed });
        }
    }
    (state, effect)
}

fn fresh_analysis(revision: &str, stable: bool) -> AnalysisStatus {
    AnalysisStatus {
        revision: revision.to_owned(),
        phase: if stable { WATCHING } else { ANALYZING }.into(),
        ..AnalysisStatus::default()
    }
}

fn seconds_between(from: &Time, to: Timestamp) -> f64 {
    to.duration_since(from.0).as_secs_f64()
}

/// Whether the pod is one to evaluate: it runs the target revision and is ready, or its
/// analysis has already started (a pod that was ready and no longer is gives no data).
pub fn evaluable(state: &RolloutState, target: &str, pod: &PodView) -> bool {
    pod.revision.as_deref() == Some(target)
        && (pod.ready
            || state
                .analysis
                .as_ref()
                .is_some_and(|a| a.revision == target && a.started_at.is_some()))
}

/// Whether an evaluation is due: `slo.interval` has passed since the last evaluation of
/// the target revision. Returns the wait otherwise.
pub fn evaluation_due(state: &RolloutState, target: &str, slo: &SloSpec, now: Timestamp) -> Result<(), f64> {
    let interval = slo.interval.as_secs_f64();
    let last = state
        .analysis
        .as_ref()
        .filter(|a| a.revision == target)
        .and_then(|a| a.last_evaluation.as_ref());
    match last {
        None => Ok(()),
        Some(e) => {
            let since = seconds_between(&e.time, now);
            // A reconcile that comes a little early (watch events, timer jitter) still evaluates.
            if since >= interval * 0.9 {
                Ok(())
            } else {
                Err(interval - since)
            }
        }
    }
}

/// What one reconcile observed.
#[derive(Clone, Debug)]
pub struct Inputs<'a> {
    /// The spec's revision.
    pub update: &'a str,
    /// The `edgempc.io/retry` annotation.
    pub retry: Option<&'a str>,
    /// The MPC pod analysed: the commanding one.
    pub pod: &'a PodView,
    /// The revision that commands now, when it is known: it is the one analysed, while
    /// another (the target) may be under pre-flight. `None`: the target's pod is analysed.
    pub commanding: Option<&'a str>,
    /// The evaluation made in this reconcile, if one was due and the pod of the target
    /// revision was ready.
    pub evaluation: Option<&'a Evaluation>,
    pub now: Timestamp,
}

/// One step of the machine.
pub fn step(state: &RolloutState, inputs: &Inputs<'_>, slo_spec: &SloSpec, rollout: &RolloutSpec) -> Decision {
    let Inputs {
        update,
        retry,
        pod,
        commanding,
        evaluation,
        now,
    } = *inputs;
    let mut effects = Vec::new();
    let (mut state, retried) = release_failed(state.clone(), update, retry);
    effects.extend(retried);
    let wanted = target_of(&state, update, commanding);
    // The revision analysed is the one that flies the UAV.
    let mut target = commanding.map_or_else(|| wanted.clone(), str::to_owned);
    let is_stable = state.stable.as_deref() == Some(target.as_str());

    let mut analysis = match state.analysis.take() {
        Some(a) if a.revision == target => a,
        _ => fresh_analysis(&target, is_stable),
    };
    if is_stable {
        analysis.phase = WATCHING.into();
    }
    let at_target = pod.revision.as_deref() == Some(target.as_str()) && pod.ready;
    if at_target && analysis.started_at.is_none() {
        analysis.started_at = Some(Time(pod.ready_since.unwrap_or(now).min(now)));
    }

    // The stable pod is back after a rollback.
    if at_target
        && let Some(rb) = state.last_rollback.as_mut()
        && rb.to == target
        && rb.stable_ready_at.is_none()
        && state.failed.as_deref() == Some(rb.from.as_str())
    {
        let ready = pod.ready_since.unwrap_or(now).max(rb.time.0).min(now);
        rb.stable_ready_at = Some(Time(ready));
        effects.push(Effect::StableReady {
            revision: target.clone(),
            seconds_since_breach: rb.breach_started_at.as_ref().map(|t| seconds_between(t, ready)),
        });
    }

    // Once the analysis has started, a pod of the target that is not ready (crashed,
    // restarting) is evaluated too: as no data, which `slo.noData` governs.
    let evaluable = pod.revision.as_deref() == Some(target.as_str()) && analysis.started_at.is_some();
    let mut rolled_back_to = None;
    if let (Some(eval), true) = (evaluation, evaluable) {
        let counted = slo::counted_as(eval.verdict, slo_spec.no_data);
        if let Some(previous) = analysis.last_evaluation.take() {
            analysis.recent_evaluations.insert(
                0,
                EvaluationRecord {
                    time: previous.time,
                    counted_as: previous.counted_as,
                    message: previous.message,
                },
            );
            analysis.recent_evaluations.truncate(RECENT_EVALUATIONS);
        }
        analysis.last_evaluation = Some(SloEvaluation {
            time: Time(now),
            verdict: eval.verdict.as_str().into(),
            counted_as: counted.as_str().into(),
            message: eval.message(),
            measurements: eval.records(),
        });
        match counted {
            Verdict::Pass => {
                analysis.passed += 1;
                analysis.consecutive_passes += 1;
                analysis.consecutive_failures = 0;
                analysis.failing_since = None;
            }
            Verdict::Fail => {
                analysis.failed += 1;
                analysis.consecutive_failures += 1;
                analysis.consecutive_passes = 0;
                analysis.failing_since.get_or_insert(Time(now));
            }
            Verdict::Inconclusive | Verdict::NotMeasured => analysis.inconclusive += 1,
        }
        let needed = slo_spec.consecutive_breaches.max(1);
        let stable = state.stable.clone().filter(|s| *s != target);
        let can_roll_back = !is_stable && rollout.auto_rollback && stable.is_some();
        // A revision still failing in breach is rolled back once that becomes possible
        // (autoRollback switched on, say).
        // A revision still failing in breach is rolled back once that becomes possible
        // (autoRollback switched on, say), once: a rolled-back revision that still
        // commands while the stable one comes back is not rolled back again.
        let already_rolled_back = state.failed.as_deref() == Some(target.as_str());
        let breach = analysis.consecutive_failures >= needed
            && !already_rolled_back
            && (analysis.breached_since.is_none() || can_roll_back);
        if breach {
            match stable {
                Some(stable) if can_roll_back => {
                    let record = RollbackRecord {
                        time: Time(now),
                        from: target.clone(),
                        to: stable.clone(),
                        reason: LATENCY_SLO_BREACHED.into(),
                        message: eval.message(),
                        breach_started_at: analysis.failing_since.clone(),
                        stable_ready_at: None,
                        measurements: eval.records(),
                    };
                    state.failed = Some(target.clone());
                    state.last_rollback = Some(record.clone());
                    effects.push(Effect::RolledBack(Box::new(record)));
                    rolled_back_to = Some(stable.clone());
                    if commanding.is_none() {
                        target = stable;
                        analysis = fresh_analysis(&target, true);
                    }
                }
                _ => {
                    analysis.breached_since = Some(Time(now));
                    let why_no_rollback = if is_stable {
                        "it is the stable revision"
                    } else if !rollout.auto_rollback {
                        "rollout.autoRollback is false"
                    } else {
                        "no revision has met its SLOs yet"
                    };
                    effects.push(Effect::Breached {
                        revision: target.clone(),
                        message: eval.message(),
                        why_no_rollback: why_no_rollback.into(),
                    });
                }
            }
        } else if analysis.breached_since.is_some() && analysis.consecutive_passes >= needed {
            analysis.breached_since = None;
            if !is_stable {
                // The analysis period starts again: it must be met as a whole.
                analysis.started_at = Some(Time(now));
            }
            effects.push(Effect::Recovered {
                revision: target.clone(),
            });
        }
    }

    // Promotion.
    let analysed = analysis.started_at.as_ref().map(|t| seconds_between(t, now));
    let last_passed = analysis
        .last_evaluation
        .as_ref()
        .is_some_and(|e| Verdict::parse(&e.counted_as) == Some(Verdict::Pass));
    if analysis.phase == ANALYZING
        && at_target
        && analysis.breached_since.is_none()
        && analysis.consecutive_failures == 0
        && last_passed
        && let Some(seconds) = analysed.filter(|s| *s >= rollout.analysis.as_secs_f64())
    {
        state.stable = Some(target.clone());
        analysis.phase = WATCHING.into();
        effects.push(Effect::Promoted {
            revision: target.clone(),
            analysed_seconds: seconds,
        });
    }

    state.analysis = Some(analysis);
    let target = match (commanding, rolled_back_to) {
        (None, _) => target,
        (Some(_), Some(stable)) => stable,
        (Some(_), None) => wanted,
    };
    Decision { state, target, effects }
}
