//! The status an `MpcController` should report, as a pure function of what was observed.

use k8s_openapi::api::core::v1::Pod;
use k8s_openapi::apimachinery::pkg::apis::meta::v1::{Condition, Time};
use kube::ResourceExt;

use crate::crd::{MpcController, MpcControllerStatus, PodStatusSummary};
use crate::desired;

pub const READY: &str = "Ready";
pub const PROGRESSING: &str = "Progressing";
pub const DEGRADED: &str = "Degraded";

/// Container waiting reasons that mean the pod will not become ready by itself.
const FAILING_REASONS: &[&str] = &[
    "CrashLoopBackOff",
    "ImagePullBackOff",
    "ErrImagePull",
    "ErrImageNeverPull",
    "InvalidImageName",
    "CreateContainerConfigError",
    "CreateContainerError",
    "RunContainerError",
];

/// What the reconciler saw and did in one pass.
#[derive(Debug, Clone, Default)]
pub struct Observed<'a> {
    /// The ROS master pod, when one exists.
    pub master: Option<&'a Pod>,
    /// The MPC pod, when one exists.
    pub controller: Option<&'a Pod>,
    /// The master URI, once known.
    pub master_uri: Option<String>,
    /// The revision the spec asks for, once the master URI is known.
    pub update_revision: Option<String>,
    /// An error of this pass, for the Degraded condition.
    pub error: Option<String>,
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

/// Whether the pod's Ready condition is True (and it is not being deleted).
pub fn is_ready(pod: &Pod) -> bool {
    pod.metadata.deletion_timestamp.is_none()
        && pod
            .status
            .as_ref()
            .and_then(|s| s.conditions.as_ref())
            .is_some_and(|cs| cs.iter().any(|c| c.type_ == "Ready" && c.status == "True"))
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

/// The status to write: conditions, phase, pods, revisions.
///
/// `previous` is the status already stored; a condition whose status did not change
/// keeps its `lastTransitionTime`. The latency summary is carried over untouched (the
/// SLO analysis owns it).
pub fn compute(
    mpc: &MpcController,
    observed: &Observed<'_>,
    previous: Option<&MpcControllerStatus>,
    now: Time,
) -> MpcControllerStatus {
    let generation = mpc.metadata.generation;
    let managed = mpc.spec.ros_master.managed;
    let master = observed.master.map(summarize);
    let controller = observed.controller.map(summarize);
    let current_revision = observed.controller.and_then(desired::pod_revision).map(str::to_owned);
    let master_ready = !managed || master.as_ref().is_some_and(|m| m.ready);
    let controller_ready = controller.as_ref().is_some_and(|c| c.ready);
    let up_to_date = observed.update_revision.is_some() && current_revision == observed.update_revision;

    let failure = observed
        .error
        .clone()
        .or_else(|| master.as_ref().and_then(failing))
        .or_else(|| controller.as_ref().and_then(failing));

    let (ready_reason, ready_message) = if controller_ready && master_ready && up_to_date {
        (
            "ControllerReady",
            format!(
                "MPC pod ready at revision {}",
                current_revision.as_deref().unwrap_or("?")
            ),
        )
    } else if !master_ready {
        ("WaitingForRosMaster", "the ROS master pod is not ready yet".to_owned())
    } else if controller.is_none() {
        ("ControllerPodMissing", "the MPC pod is being created".to_owned())
    } else if !up_to_date {
        (
            "Replacing",
            "the MPC pod is being replaced with the new configuration".to_owned(),
        )
    } else {
        ("ControllerNotReady", "the MPC pod is not ready yet".to_owned())
    };
    let ready = ready_reason == "ControllerReady";
    let progressing = !ready && failure.is_none();
    let (progressing_reason, progressing_message) = if ready {
        (
            "RolloutComplete",
            format!("revision {} is running", current_revision.as_deref().unwrap_or("?")),
        )
    } else if failure.is_some() {
        (
            "RolloutStalled",
            "the rollout cannot progress until the failure is fixed".to_owned(),
        )
    } else {
        (ready_reason, ready_message.clone())
    };
    let (degraded_reason, degraded_message) = match &failure {
        Some(message) => ("PodFailing", message.clone()),
        None => ("AsExpected", "no failure observed".to_owned()),
    };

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
        condition(
            DEGRADED,
            failure.is_some(),
            degraded_reason,
            degraded_message,
            generation,
            &now,
        ),
    ];
    let old_conditions = previous.map(|p| p.conditions.as_slice()).unwrap_or_default();
    let phase = if failure.is_some() {
        "Degraded"
    } else if ready {
        "Running"
    } else if controller.is_some() {
        "Progressing"
    } else {
        "Pending"
    };

    MpcControllerStatus {
        observed_generation: generation,
        conditions: merge_conditions(old_conditions, new_conditions),
        phase: Some(phase.into()),
        ros_master_uri: observed.master_uri.clone(),
        current_revision,
        update_revision: observed.update_revision.clone(),
        ros_master: master,
        controller,
        latency: previous.and_then(|p| p.latency.clone()),
    }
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

/// The condition of a type, if present.
pub fn find<'a>(conditions: &'a [Condition], type_: &str) -> Option<&'a Condition> {
    conditions.iter().find(|c| c.type_ == type_)
}
