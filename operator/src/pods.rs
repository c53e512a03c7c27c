//! Facts about pods that the plan and the status both read.

use jiff::Timestamp;
use k8s_openapi::api::core::v1::Pod;

/// Container waiting reasons that mean the pod will not become ready by itself.
pub const FAILING_REASONS: &[&str] = &[
    "CrashLoopBackOff",
    "ImagePullBackOff",
    "ErrImagePull",
    "ErrImageNeverPull",
    "InvalidImageName",
    "CreateContainerConfigError",
    "CreateContainerError",
    "RunContainerError",
];

/// Whether `live` already carries everything `want` would apply: the same spec (by the
/// spec-hash annotation, and the images and deadline a pod's spec may change to), every
/// label, annotation and owner reference of `want`. A
/// server-side apply of `want` would then change nothing.
pub fn carries(live: &Pod, want: &Pod) -> bool {
    fn covers(
        live: Option<&std::collections::BTreeMap<String, String>>,
        want: Option<&std::collections::BTreeMap<String, String>>,
    ) -> bool {
        want.into_iter()
            .flatten()
            .all(|(k, v)| live.and_then(|l| l.get(k)) == Some(v))
    }
    let hash = |p: &Pod| crate::desired::pod_spec_hash(p).map(str::to_owned);
    // what may change in a live pod's spec: its images and its deadline
    let mutable = |p: &Pod| {
        p.spec.as_ref().map(|s| {
            let images: Vec<Option<String>> = s.containers.iter().map(|c| c.image.clone()).collect();
            (images, s.active_deadline_seconds)
        })
    };
    let owners = |p: &Pod| p.metadata.owner_references.clone().unwrap_or_default();
    hash(want).is_some()
        && hash(live) == hash(want)
        && mutable(live) == mutable(want)
        && covers(live.metadata.labels.as_ref(), want.metadata.labels.as_ref())
        && covers(live.metadata.annotations.as_ref(), want.metadata.annotations.as_ref())
        && owners(want).iter().all(|o| {
            owners(live)
                .iter()
                .any(|l| l.uid == o.uid && l.controller == o.controller)
        })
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

/// When the pod's Ready condition last became True, while it is.
pub fn ready_since(pod: &Pod) -> Option<Timestamp> {
    pod.status
        .as_ref()
        .and_then(|s| s.conditions.as_ref())
        .and_then(|cs| cs.iter().find(|c| c.type_ == "Ready" && c.status == "True"))
        .and_then(|c| c.last_transition_time.as_ref())
        .map(|t| t.0)
}

/// Why the pod does not run and will not by itself, in words: a container waiting reason
/// of [`FAILING_REASONS`] with its message, a failed pod, or the scheduler's refusal.
pub fn failure(pod: &Pod) -> Option<String> {
    let status = pod.status.as_ref()?;
    if status.phase.as_deref() == Some("Failed") {
        return Some(format!(
            "the pod failed: {}",
            status.message.clone().unwrap_or_default()
        ));
    }
    let containers = status.container_statuses.as_deref().unwrap_or_default();
    let restarts: i32 = containers.iter().map(|c| c.restart_count).sum();
    for c in containers {
        let Some(waiting) = c.state.as_ref().and_then(|s| s.waiting.as_ref()) else {
            continue;
        };
        let Some(reason) = waiting.reason.as_deref().filter(|r| FAILING_REASONS.contains(r)) else {
            continue;
        };
        let last_exit = c
            .last_state
            .as_ref()
            .and_then(|s| s.terminated.as_ref())
            .map(|t| {
                let msg = t.message.as_deref().unwrap_or("").trim();
                let msg = msg.lines().last().unwrap_or("");
                format!(
                    "; last exit code {}{}",
                    t.exit_code,
                    if msg.is_empty() {
                        String::new()
                    } else {
                        format!(": {msg}")
                    }
                )
            })
            .unwrap_or_default();
        let message = waiting.message.as_deref().map(|m| format!(": {m}")).unwrap_or_default();
        return Some(format!("{reason}{message} ({restarts} restarts{last_exit})"));
    }
    let conditions = status.conditions.as_deref().unwrap_or_default();
    conditions
        .iter()
        .find(|c| c.type_ == "PodScheduled" && c.status == "False")
        .map(|c| {
            format!(
                "{}: {}",
                c.reason.as_deref().unwrap_or("Unschedulable"),
                c.message.as_deref().unwrap_or("")
            )
        })
}
