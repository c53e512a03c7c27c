//! What a person asks for by hand, through annotations (`kubectl mpc promote|abort|pause`),
//! as pure functions of the rollout state. Each ask is a token: the operator acts on a
//! value once and records it (`status.observedPromote`, `status.observedAbort`), as it
//! does for `edgempc.io/retry`.
//!
//! - Promote ends the pre-flight under way as passed (its pod takes command as soon as it
//!   stands by), or, without one, makes the commanding revision under analysis stable now.
//! - Abort stops a rollout: a revision in pre-flight is recorded failed and the commanding
//!   one flies on; a revision that already took command and is not stable yet is rolled
//!   back to the stable one, as on a breach (`lastRollback.reason: Aborted`). Either way
//!   the spec's revision is not run again until the spec changes or it is retried.
//! - Either is refused, with the reason, when there is nothing to act on. The plugin asks
//!   the same functions first, so it refuses before it writes anything.
//!
//! Pause is not a token: [`paused`] reads the annotation, and [`crate::plan`] withholds
//! every pod it would create or delete while it is set.

use jiff::Timestamp;
use k8s_openapi::apimachinery::pkg::apis::meta::v1::Time;

use crate::crd::RollbackRecord;
use crate::names::{
    ABORT_ANNOTATION, ABORTED, PAUSED_ANNOTATION, PREFLIGHT_FAILED_PHASE, PREFLIGHT_PASSED, PROMOTE_ANNOTATION,
    REASON_ROLLBACK, REASON_ROLLOUT, WATCHING,
};
use crate::rollout::RolloutState;

/// The tokens of the annotations, as found on the object.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Asked<'a> {
    pub promote: Option<&'a str>,
    pub abort: Option<&'a str>,
}

impl<'a> Asked<'a> {
    /// The tokens in a set of annotations.
    pub fn from_annotations(annotations: &'a std::collections::BTreeMap<String, String>) -> Self {
        Self {
            promote: annotations.get(PROMOTE_ANNOTATION).map(String::as_str),
            abort: annotations.get(ABORT_ANNOTATION).map(String::as_str),
        }
    }
}

/// Whether the pause annotation is set: `true` (any case), `1` or `yes`.
pub fn paused(annotations: &std::collections::BTreeMap<String, String>) -> bool {
    annotations
        .get(PAUSED_ANNOTATION)
        .is_some_and(|v| matches!(v.trim().to_ascii_lowercase().as_str(), "true" | "1" | "yes"))
}

/// What a promote would do now.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Promotion {
    /// End the pre-flight of this revision as passed.
    Preflight { revision: String },
    /// Make the commanding revision, under analysis, stable.
    Analysis { revision: String },
}

/// What an abort would do now.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Abort {
    /// Fail the pre-flight of `revision`; `commanding` flies on.
    Preflight {
        revision: String,
        commanding: Option<String>,
    },
    /// Roll the commanding revision under analysis back to `stable`.
    Analysis { revision: String, stable: String },
}

/// What a promote would do, or why there is nothing to promote.
pub fn promotion(state: &RolloutState) -> Result<Promotion, String> {
    if let Some(pf) = state.preflight.as_ref().filter(|p| p.phase != PREFLIGHT_FAILED_PHASE) {
        if pf.phase == PREFLIGHT_PASSED || pf.promoted {
            return Err(format!(
                "the pre-flight of revision {} has already passed: it takes command as soon as it stands by",
                pf.revision
            ));
        }
        return Ok(Promotion::Preflight {
            revision: pf.revision.clone(),
        });
    }
    let commanding = state.commanding.as_ref().map(|c| c.revision.as_str());
    match commanding {
        Some(r) if state.failed.as_deref() == Some(r) => Err(format!(
            "revision {r} failed and is being rolled back; retry it (kubectl mpc retry) to fly it again"
        )),
        Some(r) if state.stable.as_deref() != Some(r) => Ok(Promotion::Analysis { revision: r.to_owned() }),
        Some(r) => Err(format!(
            "no pre-flight or analysis is under way: revision {r} commands and is stable"
        )),
        None => Err("no controller commands yet, and no pre-flight is under way".to_owned()),
    }
}

/// What an abort would do, or why there is nothing to abort. `update` is the spec's revision.
pub fn abort(state: &RolloutState, update: &str) -> Result<Abort, String> {
    let commanding = state.commanding.as_ref().map(|c| c.revision.clone());
    if let Some(pf) = state.preflight.as_ref().filter(|p| p.phase != PREFLIGHT_FAILED_PHASE) {
        if pf.reason == REASON_ROLLBACK {
            return Err(format!(
                "revision {} flies in pre-flight to take command back after a rollback; aborting it would leave the failed revision commanding",
                pf.revision
            ));
        }
        if commanding.as_deref() != Some(pf.revision.as_str()) {
            return Ok(Abort::Preflight {
                revision: pf.revision.clone(),
                commanding,
            });
        }
    }
    let under_analysis = commanding.as_deref() == Some(update)
        && state.stable.as_deref() != Some(update)
        && state.failed.as_deref() != Some(update);
    match (under_analysis, state.stable.as_ref()) {
        (true, Some(stable)) => Ok(Abort::Analysis {
            revision: update.to_owned(),
            stable: stable.clone(),
        }),
        (true, None) => Err(format!(
            "revision {update} commands under analysis, but no revision has been stable yet: there is nothing to go back to"
        )),
        _ if state.failed.as_deref() == Some(update) => Err(format!(
            "revision {update} has already failed; the revision that commands flies on"
        )),
        _ => Err(match commanding {
            Some(r) => format!("no rollout is under way: revision {r} commands"),
            None => "no rollout is under way: no controller commands yet".to_owned(),
        }),
    }
}

/// What [`apply`] did, for Events and logs.
#[derive(Clone, Debug, PartialEq)]
pub enum Effect {
    Promoted(Promotion),
    Aborted(Abort),
    /// An ask with nothing to act on: which (promote, abort) and why.
    Refused {
        ask: &'static str,
        reason: String,
    },
}

/// The message a pre-flight aborted by hand carries.
pub fn aborted_message(revision: &str) -> String {
    format!("the rollout of revision {revision} was aborted by hand ({ABORT_ANNOTATION})")
}

/// Acts on the tokens not acted on yet. `update` is the spec's revision.
pub fn apply(state: &RolloutState, asked: &Asked<'_>, update: &str, now: Timestamp) -> (RolloutState, Vec<Effect>) {
    let mut state = state.clone();
    let mut effects = Vec::new();
    if let Some(token) = asked.promote
        && state.observed_promote.as_deref() != Some(token)
    {
        state.observed_promote = Some(token.to_owned());
        match promotion(&state) {
            Ok(p) => {
                match &p {
                    Promotion::Preflight { .. } => {
                        if let Some(pf) = state.preflight.as_mut() {
                            pf.promoted = true;
                        }
                    }
                    Promotion::Analysis { revision } => {
                        state.stable = Some(revision.clone());
                        if let Some(a) = state.analysis.as_mut().filter(|a| &a.revision == revision) {
                            a.phase = WATCHING.into();
                        }
                    }
                }
                effects.push(Effect::Promoted(p));
            }
            Err(reason) => effects.push(Effect::Refused { ask: "promote", reason }),
        }
    }
    if let Some(token) = asked.abort
        && state.observed_abort.as_deref() != Some(token)
    {
        state.observed_abort = Some(token.to_owned());
        match abort(&state, update) {
            Ok(a) => {
                match &a {
                    Abort::Preflight { revision, .. } => {
                        if let Some(pf) = state.preflight.as_mut() {
                            pf.phase = PREFLIGHT_FAILED_PHASE.into();
                            pf.message = Some(aborted_message(revision));
                            if pf.reason == REASON_ROLLOUT {
                                state.failed = Some(revision.clone());
                            }
                        }
                        if state.handover.as_ref().is_some_and(|h| &h.to == revision) {
                            state.handover = None;
                        }
                    }
                    Abort::Analysis { revision, stable } => {
                        let last = state.analysis.as_ref().and_then(|a| a.last_evaluation.as_ref());
                        state.last_rollback = Some(RollbackRecord {
                            time: Time(now),
                            from: revision.clone(),
                            to: stable.clone(),
                            reason: ABORTED.into(),
                            message: aborted_message(revision),
                            breach_started_at: None,
                            stable_ready_at: None,
                            measurements: last.map(|e| e.measurements.clone()).unwrap_or_default(),
                        });
                        state.failed = Some(revision.clone());
                    }
                }
                effects.push(Effect::Aborted(a));
            }
            Err(reason) => effects.push(Effect::Refused { ask: "abort", reason }),
        }
    }
    (state, effects)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::crd::{AnalysisStatus, CommanderStatus, PreflightStatus};
    use crate::names::{ANALYZING, PREFLIGHT_ANALYZING, PREFLIGHT_STARTING};

    fn now() -> Timestamp {
        "2026-12-17T10:00:00Z".parse().unwrap()
    }

    fn commanding(rev: &str) -> Option<CommanderStatus> {
        Some(CommanderStatus {
            revision: rev.into(),
            pod: format!("m-mpc-{rev}-0"),
            term: 1,
            ..CommanderStatus::default()
        })
    }

    fn analysis(rev: &str, phase: &str) -> Option<AnalysisStatus> {
        Some(AnalysisStatus {
            revision: rev.into(),
            phase: phase.into(),
            ..AnalysisStatus::default()
        })
    }

    fn preflight(rev: &str, phase: &str, reason: &str) -> Option<PreflightStatus> {
        Some(PreflightStatus {
            revision: rev.into(),
            reason: reason.into(),
            phase: phase.into(),
            ..PreflightStatus::default()
        })
    }

    /// `a` stable and commanding, `b` in pre-flight.
    fn in_preflight(phase: &str) -> RolloutState {
        RolloutState {
            stable: Some("a".into()),
            commanding: commanding("a"),
            analysis: analysis("a", WATCHING),
            preflight: preflight("b", phase, REASON_ROLLOUT),
            ..RolloutState::default()
        }
    }

    /// `b` took command from stable `a` and is under analysis.
    fn under_analysis() -> RolloutState {
        RolloutState {
            stable: Some("a".into()),
            commanding: commanding("b"),
            analysis: analysis("b", ANALYZING),
            ..RolloutState::default()
        }
    }

    fn ask(promote: Option<&'static str>, abort: Option<&'static str>) -> Asked<'static> {
        Asked { promote, abort }
    }

    #[test]
    fn promote_ends_a_preflight_as_passed_once_per_token() {
        let state = in_preflight(PREFLIGHT_ANALYZING);
        let (after, effects) = apply(&state, &ask(Some("t1"), None), "b", now());
        assert!(after.preflight.as_ref().unwrap().promoted);
        assert_eq!(after.observed_promote.as_deref(), Some("t1"));
        assert_eq!(
            effects,
            vec![Effect::Promoted(Promotion::Preflight { revision: "b".into() })]
        );
        // The same token again does nothing, not even a refusal.
        let (again, effects) = apply(&after, &ask(Some("t1"), None), "b", now());
        assert_eq!(again, after);
        assert!(effects.is_empty());
        // A new one is refused: it has passed already.
        let (_, effects) = apply(&after, &ask(Some("t2"), None), "b", now());
        assert!(
            matches!(&effects[..], [Effect::Refused { ask: "promote", reason }] if reason.contains("already passed"))
        );
    }

    #[test]
    fn promote_makes_the_commanding_revision_under_analysis_stable() {
        let (after, effects) = apply(&under_analysis(), &ask(Some("t"), None), "b", now());
        assert_eq!(after.stable.as_deref(), Some("b"));
        assert_eq!(after.analysis.as_ref().unwrap().phase, WATCHING);
        assert_eq!(
            effects,
            vec![Effect::Promoted(Promotion::Analysis { revision: "b".into() })]
        );
    }

    #[test]
    fn promote_with_nothing_under_way_is_refused_with_the_reason() {
        let state = RolloutState {
            stable: Some("a".into()),
            commanding: commanding("a"),
            analysis: analysis("a", WATCHING),
            ..RolloutState::default()
        };
        let (after, effects) = apply(&state, &ask(Some("t"), None), "a", now());
        assert_eq!(after.stable, state.stable);
        assert_eq!(after.observed_promote.as_deref(), Some("t"));
        match &effects[..] {
            [Effect::Refused { ask: "promote", reason }] => {
                assert!(reason.contains("revision a commands and is stable"), "{reason}")
            }
            other => panic!("{other:?}"),
        }
        assert!(
            promotion(&RolloutState::default())
                .unwrap_err()
                .contains("no controller commands")
        );
    }

    #[test]
    fn abort_fails_a_preflight_and_the_commander_flies_on() {
        for phase in [PREFLIGHT_STARTING, PREFLIGHT_ANALYZING, PREFLIGHT_PASSED] {
            let (after, effects) = apply(&in_preflight(phase), &ask(None, Some("t")), "b", now());
            let pf = after.preflight.as_ref().unwrap();
            assert_eq!(pf.phase, PREFLIGHT_FAILED_PHASE, "{phase}");
            assert!(pf.message.as_ref().unwrap().contains("aborted by hand"));
            assert_eq!(after.failed.as_deref(), Some("b"));
            assert_eq!(after.commanding, in_preflight(phase).commanding);
            assert_eq!(
                effects,
                vec![Effect::Aborted(Abort::Preflight {
                    revision: "b".into(),
                    commanding: Some("a".into())
                })]
            );
        }
    }

    #[test]
    fn abort_after_the_handover_rolls_back_to_the_stable_revision() {
        let (after, effects) = apply(&under_analysis(), &ask(None, Some("t")), "b", now());
        assert_eq!(after.failed.as_deref(), Some("b"));
        let rb = after.last_rollback.as_ref().unwrap();
        assert_eq!(
            (rb.from.as_str(), rb.to.as_str(), rb.reason.as_str()),
            ("b", "a", ABORTED)
        );
        assert_eq!(
            effects,
            vec![Effect::Aborted(Abort::Analysis {
                revision: "b".into(),
                stable: "a".into()
            })]
        );
        // The rollout machine then wants the stable revision.
        assert_eq!(crate::rollout::target(&after, "b", None), "a");
    }

    #[test]
    fn abort_is_refused_for_a_rollback_a_first_revision_or_a_stable_one() {
        let mut rollback = in_preflight(PREFLIGHT_ANALYZING);
        rollback.preflight = preflight("a", PREFLIGHT_ANALYZING, REASON_ROLLBACK);
        rollback.commanding = commanding("b");
        rollback.failed = Some("b".into());
        assert!(
            abort(&rollback, "b")
                .unwrap_err()
                .contains("failed revision commanding")
        );

        let first = RolloutState {
            commanding: commanding("a"),
            analysis: analysis("a", ANALYZING),
            ..RolloutState::default()
        };
        assert!(abort(&first, "a").unwrap_err().contains("nothing to go back to"));

        let stable = RolloutState {
            stable: Some("a".into()),
            commanding: commanding("a"),
            analysis: analysis("a", WATCHING),
            ..RolloutState::default()
        };
        let (after, effects) = apply(&stable, &ask(None, Some("t")), "a", now());
        assert_eq!(after.failed, None);
        assert!(
            matches!(&effects[..], [Effect::Refused { ask: "abort", reason }] if reason.contains("no rollout is under way"))
        );
    }

    #[test]
    fn paused_reads_the_annotation() {
        let mut a = std::collections::BTreeMap::new();
        assert!(!paused(&a));
        for (v, want) in [
            ("true", true),
            ("True", true),
            ("1", true),
            ("false", false),
            ("", false),
        ] {
            a.insert(PAUSED_ANNOTATION.to_owned(), v.to_owned());
            assert_eq!(paused(&a), want, "{v}");
        }
    }
}
