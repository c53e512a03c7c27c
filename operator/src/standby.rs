//! The hot standby, planned: which pod stands by for the commander, whether to make one,
//! arm it, hold it over a planned handover or disarm it, and what the `StandbyReady`
//! condition says. A pure function of the pods observed (README, "Hot standby").
//!
//! The rules:
//! 1. The standby is a pod of the commanding revision other than the commander, not
//!    reporting `active` and not on a lost node: the one armed for the commander's term
//!    first, then a ready shadow, then any (starting, or not answering). Without one, one
//!    is made (so a standby on a lost node is replaced once Kubernetes says the node is
//!    not Ready).
//! 2. A ready standby that reports its state arriving and has not failed its last SLO
//!    evaluation in shadow is armed for the commander's term; it is disarmed when it fails
//!    one. Every other armed pod (another revision, a spare) is disarmed.
//! 3. Before a planned change of commander (a takeover this pass) every armed pod is held,
//!    so that the planned silence never looks like a dead commander.
//! 4. Without a commander nothing is armed or disarmed: a failover, or a restarted
//!    commander's resume, may be under way. Without `standby.enabled`, every armed pod is
//!    disarmed once a controller commands.

use jiff::Timestamp;
use k8s_openapi::apimachinery::pkg::apis::meta::v1::Time;

use crate::crd::{SloEvaluation, SloSpec, StandbySpec, StandbyStatus};
use crate::plan::{MpcPod, NewPod, Takeover};
use crate::slo::{self, Evaluation, Verdict};
use edge_mpc_api::handover::Role;

/// `StandbyReady` reasons.
pub const ARMED: &str = "Armed";
pub const ARMING: &str = "Arming";
pub const NO_COMMANDER: &str = "NoCommander";
pub const CREATING: &str = "Creating";
pub const STARTING: &str = "Starting";
pub const NO_STATUS: &str = "NoStatus";
pub const UNABLE: &str = "Unable";
pub const SLOS_FAILING: &str = "SLOsFailing";
pub const HELD: &str = "Held";

/// A call to one pod's standby endpoint.
#[derive(Clone, Debug, PartialEq)]
pub struct Call {
    pub pod: String,
    pub url: String,
}

/// Arm `pod` for the commander of `term`.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmOrder {
    pub call: Call,
    pub term: u64,
    pub failover_after_ms: f64,
    pub active_pod: String,
}

/// Hold `pod`, armed for `term`.
#[derive(Clone, Debug, PartialEq)]
pub struct HoldOrder {
    pub call: Call,
    pub term: u64,
}

/// What to do about the standby this pass.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct StandbyPlan {
    pub create: Option<NewPod>,
    pub arm: Option<ArmOrder>,
    pub hold: Vec<HoldOrder>,
    pub disarm: Vec<Call>,
    /// The standby pod: never deleted.
    pub pod: Option<String>,
    /// For the status; `None` when the spec asks for no standby.
    pub status: Option<StandbyStatus>,
}

impl StandbyPlan {
    /// Whether the StandbyReady condition is True.
    pub fn ready(&self) -> bool {
        self.status.as_ref().is_some_and(|s| s.reason == ARMED)
    }
}

fn armed_for(p: &MpcPod) -> Option<u64> {
    p.report
        .as_ref()
        .filter(|r| r.standby.armed)
        .and_then(|r| r.standby.guarded_term)
}

/// The pod that stands by for `commander` (rule 1), if any.
pub fn candidate<'a>(pods: &'a [MpcPod], commander: &MpcPod) -> Option<&'a MpcPod> {
    let term = commander.report.as_ref().map_or(0, |r| r.term);
    pods.iter()
        .filter(|p| {
            !p.terminating
                && !p.node_lost
                && p.name != commander.name
                && p.revision == commander.revision
                && p.report.as_ref().is_none_or(|r| r.role != Role::Active)
        })
        .min_by_key(|p| {
            let rank = if armed_for(p) == Some(term) {
                0
            } else if p.ready && p.report.is_some() {
                1
            } else if p.ready {
                2
            } else {
                3
            };
            (rank, p.name.clone())
        })
}

/// The inputs of [`plan`] besides the pods.
#[derive(Clone, Debug)]
pub struct Inputs<'a> {
    pub spec: &'a StandbySpec,
    pub rate_hz: f64,
    pub pods: &'a [MpcPod],
    pub commander: Option<&'a MpcPod>,
    /// The takeover asked for this pass.
    pub takeover: Option<&'a Takeover>,
    /// The standby's SLO evaluation in shadow this pass, if one was due.
    pub evaluation: Option<&'a Evaluation>,
    /// The status recorded last pass (for the last evaluation).
    pub previous: Option<&'a StandbyStatus>,
    pub slo: &'a SloSpec,
    /// A free slot for a new pod, if pods may be made.
    pub free_slot: Option<u16>,
    pub now: Timestamp,
}

/// The standby plan of one pass.
pub fn plan(i: &Inputs<'_>) -> StandbyPlan {
    let mut out = StandbyPlan::default();
    let call = |p: &MpcPod| {
        p.url.clone().map(|url| Call {
            pod: p.name.clone(),
            url,
        })
    };
    if !i.spec.enabled {
        // A pod may have armed itself (a restarted commander resuming): left alone while
        // nobody commands, disarmed once somebody does.
        if i.commander.is_some() {
            out.disarm = i
                .pods
                .iter()
                .filter(|p| armed_for(p).is_some())
                .filter_map(call)
                .collect();
        }
        return out;
    }
    let mut status = StandbyStatus::default();
    let Some(commander) = i.commander else {
        status.reason = NO_COMMANDER.into();
        status.message = "no controller commands: a failover or a restore is under way".into();
        out.status = Some(status);
        return out;
    };
    let term = commander.report.as_ref().map_or(0, |r| r.term);
    let chosen = candidate(i.pods, commander);
    out.disarm = i
        .pods
        .iter()
        .filter(|p| armed_for(p).is_some() && Some(p.name.as_str()) != chosen.map(|c| c.name.as_str()))
        .filter(|p| p.name != commander.name)
        .filter_map(call)
        .collect();
    if i.takeover.is_some() {
        out.hold = i
            .pods
            .iter()
            .filter_map(|p| Some((armed_for(p)?, p)))
            .filter_map(|(t, p)| call(p).map(|c| HoldOrder { call: c, term: t }))
            .collect();
    }
    let Some(pod) = chosen else {
        status.reason = CREATING.into();
        status.message = format!("making a standby pod of revision {}", commander.revision);
        out.create = i.free_slot.map(|slot| NewPod {
            revision: commander.revision.clone(),
            slot,
            standby: true,
        });
        if out.create.is_none() {
            status.message = format!(
                "no free slot for a standby pod of revision {}: other revisions' pods take them",
                commander.revision
            );
        }
        out.status = Some(status);
        return out;
    };
    out.pod = Some(pod.name.clone());
    status.pod = Some(pod.name.clone());
    status.revision = Some(pod.revision.clone());
    status.node = pod.node.clone();
    status.last_evaluation = i.previous.and_then(|s| s.last_evaluation.clone());
    if let Some(e) = i.evaluation {
        let counted = slo::counted_as(e.verdict, i.slo.no_data);
        status.last_evaluation = Some(SloEvaluation {
            time: Time(i.now),
            verdict: e.verdict.as_str().into(),
            counted_as: counted.as_str().into(),
            message: e.message(),
            measurements: e.records(),
        });
    }
    let armed = armed_for(pod);
    status.armed = armed == Some(term);
    status.guarded_term = armed;
    let failing = status
        .last_evaluation
        .as_ref()
        .filter(|e| Verdict::parse(&e.counted_as) == Some(Verdict::Fail));
    let report = pod.report.as_ref();
    let (reason, message) = if !pod.ready {
        let why = pod.failure.clone().unwrap_or_else(|| "its pod is not ready".into());
        (STARTING, format!("standby {} is starting: {why}", pod.name))
    } else if report.is_none() {
        (NO_STATUS, format!("standby {} does not answer on /status", pod.name))
    } else if let Some(e) = failing {
        if armed.is_some()
            && let Some(c) = call(pod)
        {
            out.disarm.push(c);
        }
        status.armed = false;
        (
            SLOS_FAILING,
            format!("standby {} fails its SLOs in shadow: {}", pod.name, e.message),
        )
    } else if armed == Some(term) {
        match report.and_then(|r| r.standby.unable.clone()) {
            None => (ARMED, format!("standby {} is armed for term {term}", pod.name)),
            Some(u) if u.starts_with("held") => (HELD, format!("standby {} is {u}", pod.name)),
            Some(u) => (UNABLE, format!("standby {} cannot take command: {u}", pod.name)),
        }
    } else if !report.is_some_and(|r| r.state_arriving) {
        (
            UNABLE,
            format!(
                "standby {} cannot take command: the UAV's state is not arriving",
                pod.name
            ),
        )
    } else {
        if i.takeover.is_none()
            && let Some(c) = call(pod)
        {
            out.arm = Some(ArmOrder {
                call: c,
                term,
                failover_after_ms: i.spec.failover_after_at(i.rate_hz).as_secs_f64() * 1e3,
                active_pod: commander.name.clone(),
            });
        }
        (ARMING, format!("arming standby {} for term {term}", pod.name))
    };
    status.reason = reason.into();
    status.message = message;
    out.status = Some(status);
    out
}

/// Whether the standby's SLO evaluation in shadow is due: every `slo.interval`.
pub fn evaluation_due(previous: Option<&StandbyStatus>, slo_spec: &SloSpec, now: Timestamp) -> bool {
    let interval = slo_spec.interval.as_secs_f64();
    previous
        .and_then(|s| s.last_evaluation.as_ref())
        .is_none_or(|e| now.duration_since(e.time.0).as_secs_f64() >= interval * 0.9)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::RoleReport;
    use edge_mpc_api::standby::StandbyState;

    fn pod(name: &str, revision: &str, role: Role, term: u64) -> MpcPod {
        MpcPod {
            name: name.into(),
            revision: revision.into(),
            slot: Some(0),
            ready: true,
            report: Some(RoleReport {
                role,
                term,
                revision: revision.into(),
                state_arriving: true,
                ..RoleReport::default()
            }),
            url: Some(format!("http://{name}")),
            ..MpcPod::default()
        }
    }

    fn armed(mut p: MpcPod, term: u64, unable: Option<&str>) -> MpcPod {
        if let Some(r) = p.report.as_mut() {
            r.standby = StandbyState {
                armed: true,
                guarded_term: Some(term),
                unable: unable.map(str::to_owned),
                ..StandbyState::default()
            };
        }
        p
    }

    fn run(pods: &[MpcPod], takeover: Option<&Takeover>, evaluation: Option<&Evaluation>) -> StandbyPlan {
        let spec = StandbySpec {
            enabled: true,
            ..StandbySpec::default()
        };
        let slo = SloSpec::default();
        let commander = crate::plan::commander(pods);
        plan(&Inputs {
            spec: &spec,
            rate_hz: 100.0,
            pods,
            commander,
            takeover,
            evaluation,
            previous: None,
            slo: &slo,
            free_slot: Some(2),
            now: Timestamp::UNIX_EPOCH,
        })
    }

    #[test]
    fn a_commander_alone_gets_a_standby_pod_of_its_revision() {
        let p = run(&[pod("a", "r1", Role::Active, 3)], None, None);
        assert_eq!(
            p.create,
            Some(NewPod {
                revision: "r1".into(),
                slot: 2,
                standby: true
            })
        );
        assert!(!p.ready());
        assert_eq!(p.status.map(|s| s.reason), Some(CREATING.into()));
    }

    #[test]
    fn a_ready_shadow_of_the_commanding_revision_is_armed_for_its_term_at_three_periods() {
        let pods = [pod("a", "r1", Role::Active, 3), pod("b", "r1", Role::Shadow, 0)];
        let p = run(&pods, None, None);
        let arm = p.arm.unwrap_or_else(|| panic!("no arm"));
        assert_eq!(
            (arm.call.pod.as_str(), arm.term, arm.active_pod.as_str()),
            ("b", 3, "a")
        );
        assert!((arm.failover_after_ms - 30.0).abs() < 1e-9);
        assert_eq!((p.pod.as_deref(), p.create), (Some("b"), None));
        // Once it reports armed for term 3 the condition is true and nothing is asked.
        let pods = [
            pod("a", "r1", Role::Active, 3),
            armed(pod("b", "r1", Role::Shadow, 0), 3, None),
        ];
        let p = run(&pods, None, None);
        assert!(p.ready() && p.arm.is_none() && p.disarm.is_empty(), "{p:?}");
        // Armed for an older term (a handover since): armed again.
        let pods = [
            pod("a", "r1", Role::Active, 4),
            armed(pod("b", "r1", Role::Shadow, 0), 3, None),
        ];
        assert_eq!(run(&pods, None, None).arm.map(|a| a.term), Some(4));
    }

    #[test]
    fn a_standby_not_ready_without_state_or_failing_its_slos_is_not_armed_and_says_why() {
        let mut starting = pod("b", "r1", Role::Shadow, 0);
        starting.ready = false;
        starting.failure = Some("CrashLoopBackOff (3 restarts)".into());
        let p = run(&[pod("a", "r1", Role::Active, 1), starting], None, None);
        let s = p.status.clone().unwrap_or_default();
        assert_eq!(s.reason, STARTING);
        assert!(s.message.contains("CrashLoopBackOff"), "{s:?}");
        assert!(p.arm.is_none() && p.create.is_none());

        let mut blind = pod("b", "r1", Role::Shadow, 0);
        if let Some(r) = blind.report.as_mut() {
            r.state_arriving = false;
        }
        let p = run(&[pod("a", "r1", Role::Active, 1), blind], None, None);
        assert_eq!(p.status.map(|s| s.reason), Some(UNABLE.into()));
        assert!(p.arm.is_none());

        let failing = Evaluation {
            verdict: Verdict::Fail,
            measurements: vec![],
            no_reading: Some("execution p99 12.0ms > 8.0ms".into()),
        };
        let pods = [
            pod("a", "r1", Role::Active, 1),
            armed(pod("b", "r1", Role::Shadow, 0), 1, None),
        ];
        let p = run(&pods, None, Some(&failing));
        assert_eq!(p.status.as_ref().map(|s| s.reason.as_str()), Some(SLOS_FAILING));
        assert_eq!(p.disarm.iter().map(|c| c.pod.as_str()).collect::<Vec<_>>(), ["b"]);
        assert!(!p.ready());

        // Armed, but it says it cannot take command: reported.
        let pods = [
            pod("a", "r1", Role::Active, 1),
            armed(
                pod("b", "r1", Role::Shadow, 0),
                1,
                Some("the UAV's state is not arriving"),
            ),
        ];
        let s = run(&pods, None, None).status.unwrap_or_default();
        assert_eq!(s.reason, UNABLE);
        assert!(s.message.contains("state is not arriving"), "{s:?}");
    }

    #[test]
    fn armed_pods_are_held_over_a_takeover_and_spares_and_other_revisions_disarmed() {
        let pods = [
            pod("a", "r1", Role::Active, 5),
            armed(pod("b", "r1", Role::Shadow, 0), 5, None),
            armed(pod("c", "r1", Role::Shadow, 0), 4, None),
            armed(pod("old", "r0", Role::Shadow, 0), 2, None),
            pod("new", "r2", Role::Shadow, 0),
        ];
        let p = run(&pods, None, None);
        let mut disarmed: Vec<&str> = p.disarm.iter().map(|c| c.pod.as_str()).collect();
        disarmed.sort();
        assert_eq!(disarmed, ["c", "old"]);
        assert_eq!(p.pod.as_deref(), Some("b"));
        let takeover = Takeover {
            pod: "new".into(),
            url: "http://new".into(),
            revision: "r2".into(),
            from_pod: Some("a".into()),
            from_url: Some("http://a".into()),
            from_revision: Some("r1".into()),
            term: 6,
            reason: "Rollout",
        };
        let p = run(&pods, Some(&takeover), None);
        let mut held: Vec<(&str, u64)> = p.hold.iter().map(|h| (h.call.pod.as_str(), h.term)).collect();
        held.sort();
        assert_eq!(held, [("b", 5), ("c", 4), ("old", 2)]);
    }

    #[test]
    fn without_a_commander_nothing_is_armed_or_disarmed_and_disabled_disarms_once_one_commands() {
        let pods = [armed(pod("b", "r1", Role::Shadow, 0), 5, None)];
        let p = run(&pods, None, None);
        assert!(p.arm.is_none() && p.disarm.is_empty() && p.create.is_none());
        assert_eq!(p.status.map(|s| s.reason), Some(NO_COMMANDER.into()));
        let slo = SloSpec::default();
        let off = |commander: Option<&MpcPod>| {
            plan(&Inputs {
                spec: &StandbySpec::default(),
                rate_hz: 100.0,
                pods: &pods,
                commander,
                takeover: None,
                evaluation: None,
                previous: None,
                slo: &slo,
                free_slot: Some(1),
                now: Timestamp::UNIX_EPOCH,
            })
        };
        assert_eq!(
            off(None),
            StandbyPlan::default(),
            "a resume may be under way: left alone"
        );
        let c = pod("a", "r1", Role::Active, 6);
        let p = off(Some(&c));
        assert_eq!((p.disarm.len(), p.status, p.create), (1, None, None));
    }

    #[test]
    fn a_pod_on_a_lost_node_is_no_standby_and_a_new_one_is_made() {
        let mut lost = pod("b", "r1", Role::Shadow, 0);
        lost.report = None;
        lost.node_lost = true;
        let p = run(&[pod("a", "r1", Role::Active, 2), lost], None, None);
        assert_eq!(p.pod, None);
        assert_eq!(p.create.map(|n| (n.revision, n.standby)), Some(("r1".into(), true)));
    }

    #[test]
    fn a_paused_old_commander_that_does_not_answer_is_the_standby_to_be_not_a_reason_for_a_new_pod() {
        let mut paused = pod("a", "r1", Role::Active, 1);
        paused.report = None;
        let pods = [paused, pod("b", "r1", Role::Active, 2)];
        let p = run(&pods, None, None);
        assert_eq!((p.pod.as_deref(), p.create.clone()), (Some("a"), None));
        assert_eq!(p.status.map(|s| s.reason), Some(NO_STATUS.into()));
    }
}
