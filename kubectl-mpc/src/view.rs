//! What `kubectl mpc status` shows, gathered from the MpcController, its
//! ControllerRevisions and its Events: a pure function of those objects and the time, so
//! the screen and `-o json|yaml` say the same and can be tested without a cluster.

use edge_mpc_operator::crd::{
    FailoverStatus, HandoverStatus, MpcController, PodStatusSummary, RollbackRecord, SloMeasurement,
};
use edge_mpc_operator::names::{PAUSED, STANDBY_READY};
use edge_mpc_operator::{manual, revisions};
use jiff::Timestamp;
use k8s_openapi::api::apps::v1::ControllerRevision;
use k8s_openapi::api::core::v1::Event;
use kube::ResourceExt;
use serde::Serialize;

/// Events shown, newest first.
pub const EVENTS_SHOWN: usize = 8;
/// Evaluations shown, newest first.
pub const EVALUATIONS_SHOWN: usize = 5;

/// One screen about one MpcController.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct StatusView {
    pub name: String,
    pub namespace: String,
    /// The UAV: its name and ROS namespace.
    pub uav: String,
    pub uav_namespace: String,
    pub phase: String,
    pub paused: bool,
    /// Horizon and rate the spec asks for.
    pub horizon: u32,
    pub rate_hz: f64,
    pub ros_master_uri: Option<String>,
    pub ros_master: Option<PodLine>,
    /// The commanding controller, a shadow (pre-flight or the previous commander) and the
    /// hot standby.
    pub pods: Vec<PodLine>,
    /// The revision the spec asks for, the commanding one, the stable and the failed one.
    pub update_revision: Option<String>,
    pub current_revision: Option<String>,
    pub stable_revision: Option<String>,
    pub failed_revision: Option<String>,
    /// What the objectives measured in the commanding revision's latest evaluation.
    pub objectives: Vec<SloMeasurement>,
    pub objectives_at: Option<String>,
    /// A pre-flight under way or failed.
    pub preflight: Option<PreflightLine>,
    /// Latest evaluations of the commanding revision, newest first.
    pub evaluations: Vec<EvaluationLine>,
    /// Revisions in order, newest first.
    pub revisions: Vec<RevisionLine>,
    pub last_rollback: Option<RollbackRecord>,
    pub last_handover: Option<HandoverStatus>,
    pub last_failover: Option<FailoverStatus>,
    pub handovers: u64,
    pub failovers: u64,
    pub conditions: Vec<ConditionLine>,
    /// Recent Events, newest first.
    pub events: Vec<EventLine>,
    /// What `kubectl mpc promote` / `abort` would do now, or why not.
    pub promote: String,
    pub abort: String,
}

/// One pod of the controller.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct PodLine {
    /// commanding, pre-flight, previous, standby or rosmaster.
    pub role: String,
    pub pod: String,
    pub revision: Option<String>,
    pub node: Option<String>,
    pub ready: bool,
    pub restarts: i32,
    /// Term, since when, armed: what the role adds.
    pub detail: String,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct PreflightLine {
    pub revision: String,
    pub reason: String,
    pub phase: String,
    pub passed: u64,
    pub failed: u64,
    pub inconclusive: u64,
    pub promoted: bool,
    pub message: Option<String>,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct EvaluationLine {
    pub time: String,
    pub counted_as: String,
    pub message: String,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct RevisionLine {
    pub number: i64,
    pub hash: String,
    /// spec, commanding, stable, failed, shadow.
    pub marks: Vec<String>,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct ConditionLine {
    #[serde(rename = "type")]
    pub type_: String,
    pub status: String,
    pub reason: String,
    pub message: String,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct EventLine {
    /// Seconds before `now`, from the Event's last time.
    pub age_seconds: i64,
    #[serde(rename = "type")]
    pub type_: String,
    pub reason: String,
    pub message: String,
    pub count: i32,
}

fn ts(t: &k8s_openapi::apimachinery::pkg::apis::meta::v1::Time) -> String {
    t.0.strftime("%Y-%m-%dT%H:%M:%SZ").to_string()
}

fn pod_line(role: &str, p: &PodStatusSummary, revision: Option<String>, detail: String) -> PodLine {
    PodLine {
        role: role.into(),
        pod: p.name.clone(),
        revision,
        node: p.node_name.clone(),
        ready: p.ready,
        restarts: p.restarts,
        detail,
    }
}

/// The time an Event last happened.
pub fn event_time(e: &Event) -> Option<Timestamp> {
    e.last_timestamp
        .as_ref()
        .map(|t| t.0)
        .or_else(|| e.event_time.as_ref().map(|t| t.0))
        .or_else(|| {
            e.series
                .as_ref()
                .and_then(|s| s.last_observed_time.as_ref())
                .map(|t| t.0)
        })
        .or_else(|| e.first_timestamp.as_ref().map(|t| t.0))
        .or_else(|| e.metadata.creation_timestamp.as_ref().map(|t| t.0))
}

/// The screen's contents. `update` is the spec's revision (`desired::revision(mpc).hash`).
pub fn build(
    mpc: &MpcController,
    update: &str,
    history: &[ControllerRevision],
    events: &[Event],
    now: Timestamp,
) -> StatusView {
    let status = mpc.status.clone().unwrap_or_default();
    let state = edge_mpc_operator::rollout::RolloutState::from_status(Some(&status));
    let update = update.to_owned();
    let shadow_revision = status.shadow_revision.clone();

    let mut pods = Vec::new();
    if let Some(c) = &status.controller {
        let detail = status.commanding.as_ref().map_or_else(String::new, |cm| {
            let since = cm
                .since
                .as_ref()
                .map(|t| format!(", since {}", ts(t)))
                .unwrap_or_default();
            format!("term {}{since}", cm.term)
        });
        pods.push(pod_line("commanding", c, status.current_revision.clone(), detail));
    }
    if let Some(s) = &status.shadow {
        let preflight = status
            .preflight
            .as_ref()
            .filter(|p| Some(&p.revision) == shadow_revision.as_ref());
        let (role, detail) = match (preflight, &status.previous) {
            (Some(p), _) => ("pre-flight", format!("{} ({})", p.phase, p.reason)),
            (None, Some(prev)) if prev.pod == s.name => (
                "previous",
                prev.until.as_ref().map_or_else(
                    || "kept in shadow".to_owned(),
                    |u| format!("kept in shadow until {}", ts(u)),
                ),
            ),
            _ => ("shadow", String::new()),
        };
        pods.push(pod_line(role, s, shadow_revision.clone(), detail));
    }
    if let Some(sb) = &status.standby
        && let Some(pod) = &sb.pod
    {
        let detail = if sb.armed {
            format!(
                "armed{}",
                sb.guarded_term.map(|t| format!(" for term {t}")).unwrap_or_default()
            )
        } else {
            format!("{}: {}", sb.reason, sb.message)
        };
        pods.push(PodLine {
            role: "standby".into(),
            pod: pod.clone(),
            revision: sb.revision.clone(),
            node: sb.node.clone(),
            ready: sb.armed,
            restarts: 0,
            detail,
        });
    }
    let ros_master = status
        .ros_master
        .as_ref()
        .map(|m| pod_line("rosmaster", m, None, String::new()));

    let analysis = status
        .analysis
        .as_ref()
        .filter(|a| status.current_revision.as_deref().is_none_or(|c| c == a.revision));
    let (objectives, objectives_at) = analysis
        .and_then(|a| a.last_evaluation.as_ref())
        .map_or((Vec::new(), None), |e| (e.measurements.clone(), Some(ts(&e.time))));
    let mut evaluations: Vec<EvaluationLine> = Vec::new();
    if let Some(a) = analysis {
        evaluations.extend(a.last_evaluation.iter().map(|e| EvaluationLine {
            time: ts(&e.time),
            counted_as: e.counted_as.clone(),
            message: e.message.clone(),
        }));
        evaluations.extend(a.recent_evaluations.iter().map(|e| EvaluationLine {
            time: ts(&e.time),
            counted_as: e.counted_as.clone(),
            message: e.message.clone(),
        }));
    }
    evaluations.truncate(EVALUATIONS_SHOWN);

    let mut revs: Vec<RevisionLine> = history
        .iter()
        .filter_map(|cr| {
            let hash = revisions::hash_of(cr)?.to_owned();
            let marks = crate::history::marks(&hash, &status, &update);
            Some(RevisionLine {
                number: cr.revision,
                hash,
                marks,
            })
        })
        .collect();
    revs.sort_by_key(|r| std::cmp::Reverse(r.number));

    let mut events: Vec<(Timestamp, &Event)> = events.iter().filter_map(|e| Some((event_time(e)?, e))).collect();
    events.sort_by_key(|(t, _)| std::cmp::Reverse(*t));
    let events = events
        .into_iter()
        .take(EVENTS_SHOWN)
        .map(|(t, e)| EventLine {
            age_seconds: now.duration_since(t).as_secs().max(0),
            type_: e.type_.clone().unwrap_or_default(),
            reason: e.reason.clone().unwrap_or_default(),
            message: e.message.clone().unwrap_or_default(),
            count: e.count.or_else(|| e.series.as_ref().and_then(|s| s.count)).unwrap_or(1),
        })
        .collect();

    let conditions = status
        .conditions
        .iter()
        .filter(|c| c.type_ != STANDBY_READY || mpc.spec.standby.enabled)
        .map(|c| ConditionLine {
            type_: c.type_.clone(),
            status: c.status.clone(),
            reason: c.reason.clone(),
            message: c.message.clone(),
        })
        .collect();
    let paused = manual::paused(mpc.annotations())
        || status
            .conditions
            .iter()
            .any(|c| c.type_ == PAUSED && c.status == "True");

    StatusView {
        name: mpc.name_any(),
        namespace: mpc.namespace().unwrap_or_default(),
        uav: mpc.spec.uav.name.clone(),
        uav_namespace: mpc.spec.uav.ros_namespace.clone(),
        phase: status.phase.clone().unwrap_or_else(|| "Unknown".into()),
        paused,
        horizon: mpc.spec.mpc.horizon,
        rate_hz: mpc.spec.mpc.rate_hz,
        ros_master_uri: status.ros_master_uri.clone(),
        ros_master,
        pods,
        update_revision: Some(update.clone()),
        current_revision: status.current_revision.clone(),
        stable_revision: status.stable_revision.clone(),
        failed_revision: status.failed_revision.clone(),
        objectives,
        objectives_at,
        preflight: status.preflight.as_ref().map(|p| PreflightLine {
            revision: p.revision.clone(),
            reason: p.reason.clone(),
            phase: p.phase.clone(),
            passed: p.passed,
            failed: p.failed,
            inconclusive: p.inconclusive,
            promoted: p.promoted,
            message: p.message.clone(),
        }),
        evaluations,
        revisions: revs,
        last_rollback: status.last_rollback.clone(),
        last_handover: status.last_handover.clone(),
        last_failover: status.last_failover.clone(),
        handovers: status.handovers,
        failovers: status.failovers,
        conditions,
        events,
        promote: match manual::promotion(&state) {
            Ok(manual::Promotion::Preflight { revision }) => {
                format!("ends the pre-flight of revision {revision} as passed")
            }
            Ok(manual::Promotion::Analysis { revision }) => format!("makes revision {revision} stable now"),
            Err(why) => format!("nothing to promote: {why}"),
        },
        abort: match manual::abort(&state, &update) {
            Ok(manual::Abort::Preflight { revision, commanding }) => format!(
                "stops the pre-flight of revision {revision}; revision {} commands on",
                commanding.as_deref().unwrap_or("none")
            ),
            Ok(manual::Abort::Analysis { revision, stable }) => {
                format!("rolls revision {revision} back to stable revision {stable}")
            }
            Err(why) => format!("nothing to abort: {why}"),
        },
    }
}
