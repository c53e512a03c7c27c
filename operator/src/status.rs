//! The status an `MpcController` should report, as a pure function of what was observed.

use k8s_openapi::api::core::v1::Pod;
use k8s_openapi::apimachinery::pkg::apis::meta::v1::{Condition, Time};
use kube::ResourceExt;

use edge_mpc_api::status::DelaySummary;

use crate::crd::{LatencySummary, MpcController, MpcControllerStatus, PodStatusSummary, Quantiles};
use crate::rollout::{self, RolloutState};
use crate::slo::{self, Reading, Verdict};
use crate::{desired, names};

pub use crate::names::{
    DEGRADED, PAUSED, PAUSED_ANNOTATION, PROGRESSING, READY, RETRY_ANNOTATION, ROLLED_BACK, SLOS_MET, STANDBY_READY,
};
use crate::pods::FAILING_REASONS;
pub use crate::pods::is_ready;

/// What the reconciler saw and did in one pass.
#[derive(Debug, Clone, Default)]
pub struct Observed<'a> {
    /// The ROS master pod, when one exists.
    pub master: Option<&'a Pod>,
    /// The MPC pod that commands, when one does.
    pub controller: Option<&'a Pod>,
    /// The MPC pod in shadow the status shows (pre-flight, or the previous commander).
    pub shadow: Option<&'a Pod>,
    /// The master URI, once known.
    pub master_uri: Option<String>,
    /// The revision the spec asks for, once the master URI is known.
    pub update_revision: Option<String>,
    /// An error of this pass, for the Degraded condition.
    pub error: Option<String>,
    /// The revision the MPC pod must run (the spec's, or the stable one after a rollback);
    /// the spec's when unset.
    pub target_revision: Option<String>,
    /// The rollout state after this pass; the stored one is kept when unset.
    pub rollout: Option<RolloutState>,
    /// A new latency summary read from the controller; the stored one is kept when unset.
    pub latency: Option<LatencySummary>,
    /// The pause annotation is set, and what it withheld this pass.
    pub paused: bool,
    pub withheld: Vec<String>,
    /// Why nothing is made of this MpcController: a rule of [`crate::validation`] it
    /// breaks (InvalidSpec), or one of [`crate::policy`] (its namespace, an image...).
    pub refused: Option<crate::policy::Refusal>,
}

/// A summary of a pod for the status.
pub fn summarize(pod: &Pod) -> PodStatusSummary {
    let status = pod.status.as_ref();
    let containers = status.and_then(|s| s.container_statuses.as_deref()).unwrap_or_default();
    PodStatusSummary {
        name: pod.name_any(),
        phase: status.and_then(|s| s.phase.clone()),
        ready: is_ready(pod),
        host_ip: status.and_then(|s| s.host_ip.clone()),
        node_name: pod.spec.as_ref().and_then(|s| s.node_name.clone()),
        restarts: containers.iter().map(|c| c.restart_count).sum(),
        waiting_reason: containers
            .iter()
            .find_map(|c| c.state.as_ref()?.waiting.as_ref()?.reason.clone())
            .filter(|r| r != "ContainerCreating" && r != "PodInitializing"),
    }
}

fn failing(summary: &PodStatusSummary) -> Option<String> {
    if summary.phase.as_deref() == Some("Failed") {
        return Some(format!("pod {} failed", summary.name));
    }
    let reason = summary.waiting_reason.as_deref()?;
    FAILING_REASONS
        .contains(&reason)
        .then(|| format!("pod {} is {reason} ({} restarts)", summary.name, summary.restarts))
}

fn condition(type_: &str, ok: bool, reason: &str, message: String, generation: Option<i64>, now: &Time) -> Condition {
    Condition {
        type_: type_.into(),
        status: if ok { "True" } else { "False" }.into(),
        reason: reason.into(),
        message,
        observed_generation: generation,
        last_transition_time: now.clone(),
    }
}

/// The status to write: conditions, phase, pods, revisions, the rollout state.
///
/// `previous` is the status already stored; a condition whose status did not change
/// keeps its `lastTransitionTime`.
pub fn compute(
    mpc: &MpcController,
    observed: &Observed<'_>,
    previous: Option<&MpcControllerStatus>,
    now: Time,
) -> MpcControllerStatus {
    let generation = mpc.metadata.generation;
    if let Some(crate::policy::Refusal { reason, message }) = &observed.refused {
        // Nothing was observed: the rest of the status stays as it was.
        let mut status = previous.cloned().unwrap_or_default();
        status.observed_generation = generation;
        let new = [READY, PROGRESSING, DEGRADED]
            .into_iter()
            .map(|t| condition(t, t == DEGRADED, reason, message.clone(), generation, &now))
            .collect();
        status.conditions = merge_conditions(&status.conditions, new);
        status.phase = Some("Degraded".into());
        return status;
    }
    let managed = mpc.spec.ros_master.managed;
    let master = observed.master.map(summarize);
    let controller = observed.controller.map(summarize);
    let shadow = observed.shadow.map(summarize);
    let current_revision = observed.controller.and_then(desired::pod_revision).map(str::to_owned);
    let shadow_revision = observed.shadow.and_then(desired::pod_revision).map(str::to_owned);
    let rollout = observed
        .rollout
        .clone()
        .unwrap_or_else(|| RolloutState::from_status(previous));
    let update = observed.update_revision.clone();
    let target = observed.target_revision.clone().or_else(|| update.clone());
    let master_ready = !managed || master.as_ref().is_some_and(|m| m.ready);
    let controller_ready = controller.as_ref().is_some_and(|c| c.ready);
    let at_target = target.is_some() && current_revision == target;
    let preflight_failed = rollout
        .preflight
        .as_ref()
        .filter(|p| p.phase == names::PREFLIGHT_FAILED_PHASE && update.as_deref() == Some(p.revision.as_str()))
        .filter(|_| rollout.failed == update);
    let rolled_back = update.is_some() && rollout.failed == update && target != update && preflight_failed.is_none();
    let preflight = rollout
        .preflight
        .as_ref()
        .filter(|p| p.phase != names::PREFLIGHT_FAILED_PHASE && target.as_deref() == Some(p.revision.as_str()));
    let analysis = rollout
        .analysis
        .as_ref()
        .filter(|a| current_revision.as_deref() == Some(a.revision.as_str()));
    let breached = analysis.filter(|a| a.breached_since.is_some());
    let last_eval = analysis.and_then(|a| a.last_evaluation.as_ref());
    let rev = |r: &Option<String>| r.clone().unwrap_or_else(|| "?".into());

    // Why the ROS master pod does not run (the scheduler's or the kubelet's words).
    let master_failure = observed.master.and_then(crate::pods::failure);
    let failure = observed
        .error
        .clone()
        .or_else(|| master.as_ref().and_then(failing))
        .or_else(|| controller.as_ref().and_then(failing))
        .or_else(|| {
            let name = observed.master.map(|p| p.name_any()).unwrap_or_default();
            master_failure
                .as_ref()
                .map(|why| format!("ROS master pod {name}: {why}"))
        });

    let (ready_reason, ready_message) = if controller_ready && master_ready && !at_target {
        (
            "ControllerReady",
            match (preflight, &rollout.handover) {
                (_, Some(h)) => format!(
                    "revision {} commands the UAV; command is being handed to revision {}",
                    rev(&current_revision),
                    h.to
                ),
                (Some(p), None) => format!(
                    "revision {} commands the UAV; revision {} flies in shadow (pre-flight)",
                    rev(&current_revision),
                    p.revision
                ),
                (None, None) => format!("revision {} commands the UAV", rev(&current_revision)),
            },
        )
    } else if controller_ready && master_ready && at_target {
        if rolled_back {
            (
                "ControllerReady",
                format!(
                    "MPC pod ready at stable revision {}; revision {} was rolled back",
                    rev(&target),
                    rev(&update)
                ),
            )
        } else {
            (
                "ControllerReady",
                format!("MPC pod ready at revision {}", rev(&current_revision)),
            )
        }
    } else if !master_ready {
        (
            "WaitingForRosMaster",
            match &master_failure {
                Some(why) => format!("the ROS master pod is not ready: {why}"),
                None if observed.master.is_none() => match &failure {
                    Some(why) => format!("the ROS master pod cannot be made: {why}"),
                    None => "the ROS master pod does not exist yet".to_owned(),
                },
                None => "the ROS master pod is not ready yet".to_owned(),
            },
        )
    } else if controller.is_none() {
        (
            "NoCommander",
            match &failure {
                Some(why) => format!("no MPC pod commands the UAV: {why}"),
                None => "no MPC pod commands the UAV yet: one is being started or handed command".to_owned(),
            },
        )
    } else {
        ("ControllerNotReady", "the MPC pod is not ready yet".to_owned())
    };
    let ready = ready_reason == "ControllerReady";
    let analyzing = ready && !rolled_back && analysis.is_some_and(|a| a.phase == rollout::ANALYZING);

    let (progressing, progressing_reason, progressing_message) = if failure.is_some() {
        (
            false,
            "RolloutStalled",
            "the rollout cannot progress until the failure is fixed".to_owned(),
        )
    } else if observed.paused && !observed.withheld.is_empty() {
        (
            false,
            names::PAUSED,
            format!(
                "paused ({PAUSED_ANNOTATION}): waiting: {}",
                observed.withheld.join("; ")
            ),
        )
    } else if !ready {
        (true, ready_reason, ready_message.clone())
    } else if let Some(h) = &rollout.handover {
        (
            true,
            "HandingOver",
            format!(
                "handing command from revision {} to {} (term {}, {})",
                h.from.as_deref().unwrap_or("none"),
                h.to,
                h.term,
                h.reason
            ),
        )
    } else if let Some(p) = preflight.filter(|p| p.promoted) {
        (
            true,
            "Preflight",
            format!(
                "revision {} was promoted by hand ({}): it takes command as soon as its pod stands by",
                p.revision,
                names::PROMOTE_ANNOTATION
            ),
        )
    } else if let Some(p) = preflight {
        let since = p
            .ready_at
            .as_ref()
            .map_or_else(|| "from when its pod is ready".to_owned(), |t| format!("since {}", t.0));
        (
            true,
            "Preflight",
            format!(
                "revision {} flies in shadow ({}), {since}: it takes command once it has met its SLOs for {}",
                p.revision,
                p.reason,
                mpc.spec.rollout.preflight_for(&mpc.spec.slo)
            ),
        )
    } else if let Some(p) = preflight_failed {
        (
            false,
            names::PREFLIGHT_FAILED,
            format!(
                "{}; revision {} commands on. Change the spec, or set the {RETRY_ANNOTATION} annotation to a new value to try it again",
                p.message.as_deref().unwrap_or("the pre-flight failed"),
                rev(&current_revision)
            ),
        )
    } else if rolled_back {
        (
            false,
            "RolledBack",
            format!(
                "revision {} was rolled back to stable revision {}; change the spec, or set the {RETRY_ANNOTATION} annotation to a new value to try it again",
                rev(&update),
                rev(&target)
            ),
        )
    } else if analyzing {
        let a = analysis.expect("analyzing has an analysis");
        let since = a
            .started_at
            .as_ref()
            .map_or_else(|| "its pod became ready".to_owned(), as_stored);
        (
            true,
            "Analyzing",
            format!(
                "revision {} is under analysis since {since}: it becomes stable once it has met its SLOs for {}",
                a.revision, mpc.spec.rollout.analysis
            ),
        )
    } else {
        (
            false,
            "RolloutComplete",
            format!("revision {} is running", rev(&current_revision)),
        )
    };

    let (degraded_reason, degraded_message) = match (&failure, breached, rolled_back) {
        (Some(message), _, _) => ("PodFailing", message.clone()),
        (None, Some(a), _) => (
            rollout::LATENCY_SLO_BREACHED,
            format!(
                "revision {} breaches its latency SLOs: {}",
                a.revision,
                a.last_evaluation.as_ref().map_or("", |e| e.message.as_str())
            ),
        ),
        (None, None, true) => (
            if rollout
                .last_rollback
                .as_ref()
                .is_some_and(|r| r.reason == names::ABORTED)
            {
                names::ABORTED
            } else {
                rollout::LATENCY_SLO_BREACHED
            },
            rollout
                .last_rollback
                .as_ref()
                .filter(|r| Some(&r.from) == update.as_ref())
                .map_or_else(
                    || {
                        format!(
                            "revision {} breached its latency SLOs and was rolled back",
                            rev(&update)
                        )
                    },
                    |r| {
                        if r.reason == names::ABORTED {
                            format!("{} and was rolled back to {}", r.message, r.to)
                        } else {
                            format!(
                                "revision {} breached its latency SLOs ({}) and was rolled back to {}",
                                r.from, r.message, r.to
                            )
                        }
                    },
                ),
        ),
        (None, None, false) => match preflight_failed {
            Some(p) => (
                names::PREFLIGHT_FAILED,
                p.message.clone().unwrap_or_else(|| "the pre-flight failed".into()),
            ),
            None => ("AsExpected", "no failure observed".to_owned()),
        },
    };
    let degraded = degraded_reason != "AsExpected";

    let (rolled_back_reason, rolled_back_message) = match (&rollout.last_rollback, rolled_back) {
        (Some(r), true) => (
            if r.reason == names::ABORTED {
                names::ABORTED
            } else {
                rollout::LATENCY_SLO_BREACHED
            },
            format!(
                "rolled back from revision {} to {} at {}: {}",
                r.from, r.to, r.time.0, r.message
            ),
        ),
        (_, true) => (
            rollout::LATENCY_SLO_BREACHED,
            format!("revision {} was rolled back", rev(&update)),
        ),
        (_, false) => (
            "SpecRevisionRunning",
            "the revision the spec asks for is not rolled back".to_owned(),
        ),
    };

    let (slo_status, slo_reason, slo_message) = match (last_eval.map(|e| Verdict::parse(&e.verdict)), breached) {
        (_, Some(a)) => (
            "False",
            rollout::LATENCY_SLO_BREACHED,
            a.last_evaluation
                .as_ref()
                .map(|e| e.message.clone())
                .unwrap_or_default(),
        ),
        (Some(Some(Verdict::Pass)), None) => (
            "True",
            "SLOsMet",
            last_eval.map(|e| e.message.clone()).unwrap_or_default(),
        ),
        (Some(Some(Verdict::Fail)), None) => (
            "False",
            "SLOFailing",
            last_eval.map(|e| e.message.clone()).unwrap_or_default(),
        ),
        (Some(_), None) => (
            "Unknown",
            "NoData",
            last_eval.map(|e| e.message.clone()).unwrap_or_default(),
        ),
        (None, None) => (
            "Unknown",
            "NotEvaluated",
            "the SLOs have not been evaluated for this revision yet".to_owned(),
        ),
    };

    let mut slo_condition = condition(SLOS_MET, false, slo_reason, slo_message, generation, &now);
    slo_condition.status = slo_status.into();
    let new_conditions = vec![
        condition(READY, ready, ready_reason, ready_message, generation, &now),
        condition(
            PROGRESSING,
            progressing,
            progressing_reason,
            progressing_message,
            generation,
            &now,
        ),
        condition(DEGRADED, degraded, degraded_reason, degraded_message, generation, &now),
        condition(
            ROLLED_BACK,
            rolled_back,
            rolled_back_reason,
            rolled_back_message,
            generation,
            &now,
        ),
        slo_condition,
    ];
    // The hot standby's condition, while the spec asks for one.
    let mut new_conditions = new_conditions;
    if mpc.spec.standby.enabled {
        let (ok, reason, message) = rollout.standby.as_ref().map_or_else(
            || {
                (
                    false,
                    "NotObserved".to_owned(),
                    "the standby has not been observed yet".to_owned(),
                )
            },
            |s| (s.reason == crate::standby::ARMED, s.reason.clone(), s.message.clone()),
        );
        new_conditions.push(condition(STANDBY_READY, ok, &reason, message, generation, &now));
    }
    new_conditions.push(paused_condition(observed, generation, &now));
    let old_conditions: Vec<Condition> = previous
        .map(|p| p.conditions.as_slice())
        .unwrap_or_default()
        .iter()
        .filter(|c| mpc.spec.standby.enabled || c.type_ != STANDBY_READY)
        .cloned()
        .collect();
    let old_conditions = old_conditions.as_slice();
    let phase = if failure.is_some() || breached.is_some() {
        "Degraded"
    } else if observed.paused {
        "Paused"
    } else if rollout.handover.is_some() {
        "HandingOver"
    } else if preflight.is_some() {
        "Preflight"
    } else if rolled_back {
        "RolledBack"
    } else if analyzing {
        "Analyzing"
    } else if ready {
        "Running"
    } else if controller.is_some() {
        "Progressing"
    } else {
        "Pending"
    };

    let mut status = MpcControllerStatus {
        observed_generation: generation,
        conditions: merge_conditions(old_conditions, new_conditions),
        phase: Some(phase.into()),
        ros_master_uri: observed.master_uri.clone(),
        current_revision,
        shadow_revision,
        update_revision: update,
        ros_master: master,
        controller,
        shadow,
        latency: observed
            .latency
            .clone()
            .or_else(|| previous.and_then(|p| p.latency.clone())),
        ..MpcControllerStatus::default()
    };
    rollout.store(&mut status);
    status
}

/// The Paused condition: whether the operator keeps its hands off the pods, and what it
/// holds back.
fn paused_condition(observed: &Observed<'_>, generation: Option<i64>, now: &Time) -> Condition {
    if !observed.paused {
        return condition(
            PAUSED,
            false,
            "NotPaused",
            format!(
                "the operator manages the pods; set the {PAUSED_ANNOTATION} annotation to true (kubectl mpc pause) to keep its hands off them"
            ),
            generation,
            now,
        );
    }
    let waiting = if observed.withheld.is_empty() {
        "nothing waits".to_owned()
    } else {
        format!("waiting: {}", observed.withheld.join("; "))
    };
    condition(
        PAUSED,
        true,
        "Paused",
        format!(
            "the {PAUSED_ANNOTATION} annotation is set: the operator creates, deletes and replaces no pod (it still hands command to a ready pod when none commands, and reports); {waiting}. kubectl mpc resume NAME lets it carry on"
        ),
        generation,
        now,
    )
}

/// Keeps the `lastTransitionTime` of conditions whose status did not change, and any
/// condition of another owner (types not in `new`).
pub fn merge_conditions(old: &[Condition], new: Vec<Condition>) -> Vec<Condition> {
    let mut merged: Vec<Condition> = new
        .into_iter()
        .map(|mut c| {
            if let Some(prev) = old.iter().find(|o| o.type_ == c.type_)
                && prev.status == c.status
            {
                c.last_transition_time = prev.last_transition_time.clone();
            }
            c
        })
        .collect();
    for o in old {
        if !merged.iter().any(|c| c.type_ == o.type_) {
            merged.push(o.clone());
        }
    }
    merged
}

/// The latency summary of a reading of the controller of `revision`, as the status shows
/// it; `None` without a report of that revision.
pub fn latency_summary(reading: &Reading, revision: &str) -> Option<LatencySummary> {
    let Reading::Report(report) = reading else {
        return None;
    };
    if report.revision != revision {
        return None;
    }
    let q = |d: &DelaySummary| Quantiles {
        p50: d.p50_ms.map(slo::format_ms),
        p99: d.p99_ms.map(slo::format_ms),
        max: d.max_ms.map(slo::format_ms),
        samples: d.samples,
    };
    let window = (report.window_seconds.is_finite() && report.window_seconds >= 0.0).then(|| {
        edge_mpc_config::Duration::from(std::time::Duration::from_secs_f64(report.window_seconds)).to_string()
    });
    Some(LatencySummary {
        uplink: q(&report.uplink),
        execution: q(&report.execution),
        downlink: q(&report.downlink),
        deadline_miss_ratio: Some(report.deadline_miss_ratio),
        window,
    })
}

/// The condition of a type, if present.
pub fn find<'a>(conditions: &'a [Condition], type_: &str) -> Option<&'a Condition> {
    conditions.iter().find(|c| c.type_ == type_)
}

/// A time as the API server stores it in a status (RFC 3339 in whole seconds): a message
/// that names a time the pass just set must read the same when a later pass makes it from
/// the stored one, or a pass with nothing to do would rewrite the status.
fn as_stored(t: &Time) -> String {
    t.0.strftime("%Y-%m-%dT%H:%M:%SZ").to_string()
}
