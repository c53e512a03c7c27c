//! The hot standby's rules (README, "Hot standby") as functions of values: when an
//! armed standby takes command, with which term and seq, and when an active controller
//! that stalled must stay silent and read the topic before it publishes again. Nothing
//! here does I/O; the controller's control thread asks these at each step.

use std::time::{Duration, Instant};

/// What the operator armed a standby with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Arm {
    /// The commanding term the standby guards; a failover takes the next one.
    pub term: u64,
    /// Silence on the command topic before it takes command.
    pub failover_after: Duration,
}

/// Why an arm or a hold was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StandbyRefusal {
    /// The term is below one the controller has seen: an operator that lost its lease,
    /// or a retried call from before a failover.
    StaleTerm { asked: u64, seen: u64 },
    /// Only a shadow can stand by.
    Active,
    /// A failover period shorter than two control periods would take every late command
    /// for a dead commander.
    FailoverTooShort { asked: Duration, least: Duration },
    /// A hold for a standby that is not armed.
    NotArmed,
}

impl std::fmt::Display for StandbyRefusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StandbyRefusal::StaleTerm { asked, seen } => {
                write!(f, "stale term {asked}: this controller has seen term {seen}")
            }
            StandbyRefusal::Active => write!(f, "this controller commands: only a shadow can stand by"),
            StandbyRefusal::FailoverTooShort { asked, least } => write!(
                f,
                "failoverAfter {} ms is below two control periods ({} ms)",
                asked.as_millis(),
                least.as_millis()
            ),
            StandbyRefusal::NotArmed => write!(f, "this controller is not armed as a standby"),
        }
    }
}

/// The standby side of one controller: disarmed, armed, or armed and held.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Standby {
    arm: Option<Arm>,
    held_until: Option<Instant>,
}

/// What an armed standby does at a control step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StandbyStep {
    /// Not armed: an ordinary shadow.
    Disarmed,
    /// Commands arrive (or the silence is shorter than `failover_after`).
    Watching,
    /// Silent long enough, but the operator holds it (a planned change of commander).
    Held,
    /// No command for `failover_after`: take command from this step on.
    Failover(Failover),
}

/// A failover: the term and the first seq the standby commands with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Failover {
    pub term: u64,
    pub first_seq: u32,
    /// How long the topic was silent, as this controller saw it.
    pub silence: Duration,
}

impl Standby {
    /// The arm in force, if any.
    pub fn arm(&self) -> Option<Arm> {
        self.arm
    }

    /// Until when the operator holds it.
    pub fn held_until(&self) -> Option<Instant> {
        self.held_until
    }

    /// Arms (or re-arms) the standby. `seen_term` is the highest term the controller has
    /// seen (its own and on the topic), `active` whether it commands now.
    pub fn arm_with(&mut self, arm: Arm, seen_term: u64, active: bool, period: Duration) -> Result<(), StandbyRefusal> {
        if active {
            return Err(StandbyRefusal::Active);
        }
        if arm.term < seen_term {
            return Err(StandbyRefusal::StaleTerm {
                asked: arm.term,
                seen: seen_term,
            });
        }
        let least = period * 2;
        if arm.failover_after < least {
            return Err(StandbyRefusal::FailoverTooShort {
                asked: arm.failover_after,
                least,
            });
        }
        self.arm = Some(arm);
        Ok(())
    }

    /// Holds the armed standby until `now + hold`: the operator is about to move command
    /// on purpose, and the silence of a handover must not look like a dead commander.
    pub fn hold(&mut self, term: u64, hold: Duration, now: Instant) -> Result<Instant, StandbyRefusal> {
        let arm = self.arm.ok_or(StandbyRefusal::NotArmed)?;
        if term < arm.term {
            return Err(StandbyRefusal::StaleTerm {
                asked: term,
                seen: arm.term,
            });
        }
        let until = now + hold;
        self.held_until = Some(self.held_until.map_or(until, |h| h.max(until)));
        Ok(until)
    }

    /// Disarms: an ordinary shadow again (after a failover, or when the operator says so).
    pub fn disarm(&mut self) {
        self.arm = None;
        self.held_until = None;
    }

    /// The decision at one control step. `last_command` is when the newest command on the
    /// topic arrived and the highest seq seen (`None`: none yet), `started` when the
    /// standby was armed (the silence counts from the later of the two: a standby armed
    /// after a long silence waits `failover_after` first), `period` the control period.
    pub fn step(
        &self,
        now: Instant,
        started: Instant,
        last_command: Option<(Instant, u32)>,
        period: Duration,
    ) -> StandbyStep {
        let Some(arm) = self.arm else {
            return StandbyStep::Disarmed;
        };
        let since = last_command.map_or(started, |(at, _)| at.max(started));
        let silence = now.saturating_duration_since(since);
        if silence < arm.failover_after {
            return StandbyStep::Watching;
        }
        if self.held_until.is_some_and(|h| now < h) {
            return StandbyStep::Held;
        }
        let highest = last_command.map_or(0, |(_, seq)| seq);
        StandbyStep::Failover(Failover {
            term: arm.term + 1,
            first_seq: failover_seq(highest, silence, period),
            silence,
        })
    }
}

/// The first seq of a failover: after the highest seen, skipping one seq for every period
/// nobody commanded, so that a late command of the old commander (at most `highest + 1`
/// plus the periods it was stalled, which the silence counts) is below it and loses by
/// the fencing rule.
pub fn failover_seq(highest_seen: u32, silence: Duration, period: Duration) -> u32 {
    let silent_periods = if period.is_zero() {
        0
    } else {
        (silence.as_nanos() / period.as_nanos()).min(u128::from(u32::MAX / 2)) as u32
    };
    highest_seen.saturating_add(1).saturating_add(silent_periods)
}

/// Periods an active controller stays silent after a gap in its own steps: a controller
/// stalled for more than [`STALL_PERIODS`] (a paused process, a starved CPU) may have
/// been replaced meanwhile; it publishes nothing for [`STALL_LISTEN_PERIODS`] and reads
/// the command topic, where a failover's commands fence it. A shorter gap is scheduling.
pub fn silent_periods_after_own_gap(own_gap: Duration, period: Duration) -> u32 {
    if own_gap > period * STALL_PERIODS {
        STALL_LISTEN_PERIODS
    } else {
        0
    }
}

/// An own step gap above this many periods counts as a stall.
pub const STALL_PERIODS: u32 = 3;
/// Periods a stalled active controller listens before it publishes again.
pub const STALL_LISTEN_PERIODS: u32 = 2;

#[cfg(test)]
mod tests {
    use super::*;

    const P: Duration = Duration::from_millis(10);

    fn armed(term: u64) -> Standby {
        let mut s = Standby::default();
        let arm = Arm {
            term,
            failover_after: 3 * P,
        };
        assert_eq!(s.arm_with(arm, term, false, P), Ok(()));
        s
    }

    #[test]
    fn a_disarmed_shadow_never_fails_over() {
        let s = Standby::default();
        let t0 = Instant::now();
        assert_eq!(s.step(t0 + Duration::from_secs(10), t0, None, P), StandbyStep::Disarmed);
    }

    #[test]
    fn an_armed_standby_fails_over_after_the_silence_with_the_next_term() {
        let s = armed(4);
        let t0 = Instant::now();
        let last = Some((t0, 100));
        assert_eq!(s.step(t0 + 2 * P, t0, last, P), StandbyStep::Watching);
        assert_eq!(
            s.step(t0 + 3 * P - Duration::from_micros(1), t0, last, P),
            StandbyStep::Watching
        );
        match s.step(t0 + 3 * P, t0, last, P) {
            StandbyStep::Failover(f) => {
                assert_eq!(f.term, 5);
                // 3 silent periods skipped after seq 100
                assert_eq!(f.first_seq, 104);
                assert_eq!(f.silence, 3 * P);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_standby_that_never_saw_a_command_counts_from_its_start() {
        let s = armed(1);
        let t0 = Instant::now();
        assert_eq!(s.step(t0 + 2 * P, t0, None, P), StandbyStep::Watching);
        assert!(matches!(s.step(t0 + 3 * P, t0, None, P), StandbyStep::Failover(f) if f.first_seq == 4));
    }

    #[test]
    fn a_held_standby_waits_out_a_planned_silence_then_fails_over() {
        let mut s = armed(2);
        let t0 = Instant::now();
        let until = s.hold(2, Duration::from_secs(3), t0).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(until, t0 + Duration::from_secs(3));
        let last = Some((t0, 7));
        assert_eq!(s.step(t0 + Duration::from_secs(1), t0, last, P), StandbyStep::Held);
        // a shorter hold does not cut a longer one short
        s.hold(2, Duration::from_millis(10), t0)
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(s.held_until(), Some(t0 + Duration::from_secs(3)));
        assert!(matches!(
            s.step(t0 + Duration::from_secs(3), t0, last, P),
            StandbyStep::Failover(f) if f.term == 3
        ));
    }

    #[test]
    fn commands_during_a_hold_keep_it_watching() {
        let mut s = armed(2);
        let t0 = Instant::now();
        s.hold(2, Duration::from_secs(3), t0).unwrap_or_else(|e| panic!("{e}"));
        let t = t0 + Duration::from_secs(1);
        assert_eq!(s.step(t, t0, Some((t - P, 50)), P), StandbyStep::Watching);
    }

    #[test]
    fn arming_refuses_stale_terms_an_active_controller_and_a_too_short_silence() {
        let mut s = Standby::default();
        let arm = |term, ms| Arm {
            term,
            failover_after: Duration::from_millis(ms),
        };
        assert_eq!(
            s.arm_with(arm(3, 30), 4, false, P),
            Err(StandbyRefusal::StaleTerm { asked: 3, seen: 4 })
        );
        assert_eq!(s.arm_with(arm(4, 30), 4, true, P), Err(StandbyRefusal::Active));
        assert_eq!(
            s.arm_with(arm(4, 15), 4, false, P),
            Err(StandbyRefusal::FailoverTooShort {
                asked: Duration::from_millis(15),
                least: 2 * P
            })
        );
        assert_eq!(s.arm(), None, "nothing refused is kept");
        assert_eq!(s.arm_with(arm(4, 20), 4, false, P), Ok(()));
        let msg = StandbyRefusal::StaleTerm { asked: 3, seen: 4 }.to_string();
        assert!(msg.contains("stale term 3") && msg.contains("term 4"), "{msg}");
    }

    #[test]
    fn a_hold_needs_an_arm_and_a_current_term() {
        let mut s = Standby::default();
        let t0 = Instant::now();
        assert_eq!(s.hold(1, Duration::from_secs(1), t0), Err(StandbyRefusal::NotArmed));
        let mut s2 = armed(5);
        assert_eq!(
            s2.hold(4, Duration::from_secs(1), t0),
            Err(StandbyRefusal::StaleTerm { asked: 4, seen: 5 })
        );
        s2.disarm();
        assert_eq!((s2.arm(), s2.held_until()), (None, None));
        s = s2;
        assert_eq!(s.step(t0 + Duration::from_secs(9), t0, None, P), StandbyStep::Disarmed);
    }

    #[test]
    fn the_failover_seq_is_above_any_late_command_of_a_stalled_commander() {
        // The old commander stalled after seq 100 and resumes with seq 101 at most: the
        // failover's first seq is above it whatever the silence.
        for silent in [3u32, 4, 10, 200] {
            let first = failover_seq(100, P * silent, P);
            assert_eq!(first, 101 + silent);
            assert!(first > 101);
        }
        assert_eq!(failover_seq(u32::MAX - 1, P * 5, P), u32::MAX, "saturates, never wraps");
        assert_eq!(failover_seq(9, Duration::from_secs(1), Duration::ZERO), 10);
    }

    #[test]
    fn a_stall_longer_than_three_periods_makes_the_active_listen_first() {
        assert_eq!(silent_periods_after_own_gap(P, P), 0);
        assert_eq!(silent_periods_after_own_gap(3 * P, P), 0, "three periods is scheduling");
        assert_eq!(silent_periods_after_own_gap(3 * P + Duration::from_micros(1), P), 2);
        assert_eq!(
            silent_periods_after_own_gap(Duration::from_secs(2), P),
            2,
            "SIGSTOP for 2 s"
        );
    }
}
