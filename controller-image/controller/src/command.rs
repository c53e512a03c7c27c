//! Who commands: the controller's side of the handover protocol (README, "Handover
//! protocol") as a state machine free of I/O. The HTTP handlers, the command topic's
//! callback and the control thread feed it events with the time they happened and act
//! on what it answers; every rule of the protocol (terms, yield, acceptance bound,
//! silence, reclaim, fencing) is decided here.
//!
//! The `header.seq` of the commands is one sequence across commanders and the fencing
//! token: an active controller that sees another controller's command later in that
//! sequence than its own last one stops commanding. Two commands with the same seq
//! (two controllers that both continued from the same command) are ordered by their
//! stamps: the earlier one wins, so both controllers settle on the same commander.

use std::time::{Duration, Instant};

use crate::handover::{HandoverRecord, Refusal, Role, TakeoverRequest, YieldRequest, YieldResponse};
use crate::law::Input;
use crate::standby::{Arm, Failover, STALL_LISTEN_PERIODS, Standby, StandbyStep, silent_periods_after_own_gap};
use edge_mpc_api::standby::{FailoverRecord, StandbyState};

/// Periods without a command from the incoming controller after which the outgoing
/// one takes command back.
pub const RECLAIM_PERIODS: u32 = 3;
/// Periods of silence on the command topic before a takeover without a yield, unless the
/// request says otherwise.
pub const DEFAULT_SILENCE_PERIODS: u32 = 3;
/// The incoming controller's yield call times out after this many periods.
pub const YIELD_CALL_PERIODS: u32 = 20;
/// How long the outgoing controller waits for its control thread to publish its last
/// command before it gives the yield up (well inside the caller's timeout).
pub const YIELD_ANSWER_PERIODS: u32 = 10;
/// How long a takeover waits for the silence past `silence_periods` before it refuses.
pub const SILENCE_GRACE_PERIODS: u32 = 20;
/// How long the incoming controller waits for its first command before it answers anyway.
pub const FIRST_COMMAND_PERIODS: u32 = 20;

/// The time of an event, on both clocks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Now {
    /// Monotonic: every duration is measured on it.
    pub at: Instant,
    /// Wall clock, nanoseconds since the Unix epoch: stamps and records.
    pub wall_ns: i64,
}

/// A command on the topic, by its place in the sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stamped {
    pub seq: u32,
    /// `header.stamp`, nanoseconds since the Unix epoch.
    pub stamp_ns: i64,
}

impl Stamped {
    /// Whether this command comes after `other` in the one sequence of commands.
    fn after(&self, other: &Stamped) -> bool {
        self.seq > other.seq || (self.seq == other.seq && self.stamp_ns < other.stamp_ns)
    }
}

/// How a takeover got command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum How {
    /// The outgoing controller yielded.
    Yielded,
    /// Nobody commanded for the silence periods.
    Silence,
    /// As the armed standby, nobody commanded for `failover_after`: no operator asked.
    Failover,
    /// Its container restarted while it commanded, and nobody commanded since: it took
    /// command back by itself (see [`crate::resume`]).
    Resumed,
}

impl How {
    pub fn as_str(self) -> &'static str {
        match self {
            How::Yielded => "yielded",
            How::Silence => "silence",
            How::Failover => "failover",
            How::Resumed => "resumed",
        }
    }
}

/// A refused request: the HTTP status and the JSON body.
#[derive(Debug, Clone, PartialEq)]
pub struct Refused {
    pub status: u16,
    pub refusal: Refusal,
}

/// What a takeover request does next.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TakeoverStart {
    /// Call `yield` on the outgoing controller at this URL.
    CallOutgoing { url: String, term: u64 },
    /// No outgoing controller named: wait for silence on the topic.
    AwaitSilence { term: u64 },
}

/// What one control step does with its command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepPlan {
    /// Publish it (`active`), or not (`shadow`).
    pub publish: bool,
    /// Set the publisher's next `header.seq` first (a takeover continues the sequence).
    pub next_seq: Option<u32>,
    /// The input actually applied, and since when (ns): the law's last input and the
    /// delay compensation's history take it instead of the controller's own.
    pub applied: Option<(i64, Input)>,
}

/// The outgoing controller's last command, for the yield answer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LastCommand {
    pub term: u64,
    pub seq: u32,
    pub stamp_ns: i64,
    pub input: Input,
    /// When it was published (the answer's `since_last_ms` is measured from here).
    pub published_at: Instant,
}

/// The incoming controller's first command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FirstCommand {
    pub term: u64,
    pub seq: u32,
    pub stamp_ns: i64,
    /// Its stamp minus the previous commander's last stamp, milliseconds.
    pub gap_ms: Option<f64>,
    pub how: How,
}

/// A change of role or a handover event, for the caller to act on (answer a waiting
/// call, count, log).
#[derive(Debug, Clone, PartialEq)]
pub enum Change {
    /// It published its last command and is `shadow`: answer the yield call.
    Yielded(LastCommand),
    /// It published its first command after a takeover: answer the takeover call.
    TookOver(FirstCommand),
    /// It yielded, the incoming controller sent nothing, and it commands again.
    Reclaimed { term: u64, last_seq: u32 },
    /// It saw `by`, a command after its own last one: it is `shadow` now. A yield or
    /// takeover in progress ended with it.
    Fenced { term: u64, by: Stamped },
    /// The takeover waited for silence on the topic and commands kept coming.
    SilenceRefused {
        term: u64,
        last: Option<Stamped>,
        quiet_ms: Option<f64>,
    },
    /// It commands, and its own steps stopped for `gap` (a paused process, a starved
    /// CPU): it publishes nothing while it reads the topic for another commander.
    Stalled { term: u64, gap: Duration },
    /// Nobody commanded while it stalled: it publishes again.
    ResumedAfterStall { term: u64 },
}

/// A command this controller published.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Published {
    cmd: Stamped,
    at: Instant,
    input: Input,
}

/// What it has seen of other controllers' commands.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Foreign {
    /// Commands seen that it did not send.
    pub count: u64,
    /// The one with the highest seq.
    pub highest: Option<Stamped>,
    /// The newest to arrive, and when.
    pub last: Option<(Stamped, Instant)>,
    /// The input of the newest (the command actually applied), stamped.
    pub newest_input: Option<(i64, Input)>,
}

#[derive(Debug, Clone, PartialEq)]
enum Phase {
    Steady,
    /// Outgoing: its next command is its last.
    YieldRequested {
        term: u64,
        peer: Option<String>,
    },
    /// Outgoing: yielded after `last`; takes command back unless a later command
    /// arrives within the reclaim time.
    Yielded {
        term: u64,
        last: Published,
    },
    /// Incoming: calling the outgoing controller.
    Contacting {
        term: u64,
        peer: Option<String>,
        silence: Duration,
    },
    /// Incoming: waiting for the topic to fall silent.
    AwaitingSilence {
        term: u64,
        peer: Option<String>,
        silence: Duration,
        give_up: Instant,
    },
    /// Active after a stall of its own: publishes nothing until `until`, and is fenced by
    /// any later command it reads meanwhile.
    Listening {
        until: Instant,
    },
    /// Incoming: `active`; its next step publishes its first command.
    TakingOver {
        term: u64,
        peer: Option<String>,
        how: How,
        next_seq: Option<u32>,
        applied: Option<(i64, Input)>,
        /// Stamp of the previous commander's last command.
        after: Option<i64>,
        /// When the first command is due: one period after the outgoing controller's
        /// last (estimated on this controller's clock).
        due: Option<Instant>,
    },
}

/// The role, the term and the handover in progress of one controller.
#[derive(Debug, Clone)]
pub struct Handover {
    role: Role,
    term: u64,
    period: Duration,
    phase: Phase,
    /// The last command of the sequence it commands: its own last, or the one it
    /// continues from after a takeover. Fencing compares against it.
    holder: Option<Stamped>,
    own_last: Option<Published>,
    foreign: Foreign,
    started: Instant,
    last_handover: Option<HandoverRecord>,
    /// The standby side: armed by the operator, held over planned handovers.
    standby: Standby,
    /// When the arm in force was given.
    armed_at: Option<Instant>,
    /// Start of its last control step: a gap above 3 periods is a stall.
    last_step: Option<Instant>,
    /// Start of the step before it: [`Handover::may_publish`] measures the gap from it
    /// to the moment the command goes out, so a stop during the solve counts too.
    step_before: Option<Instant>,
    /// A standby that stalled itself does not fail over before this: the commands queued
    /// while it was stopped must be read first.
    quiet_until: Option<Instant>,
    /// The failover whose first command is due: its record is made when it is published.
    failing_over: Option<(Failover, u32)>,
    last_failover: Option<FailoverRecord>,
    /// The arm in force is its own, from the record of a command it gave before its
    /// container restarted: its takeover is a resume, not a failover.
    resuming: bool,
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn refuse(status: u16, error: String, role: Role, term: u64) -> Refused {
    Refused {
        status,
        refusal: Refusal { error, role, term },
    }
}

impl Handover {
    /// A controller starting in `role`, stepping every `period`.
    pub fn new(role: Role, period: Duration, now: Instant) -> Self {
        Self {
            role,
            term: 0,
            period,
            phase: Phase::Steady,
            holder: None,
            own_last: None,
            foreign: Foreign::default(),
            started: now,
            last_handover: None,
            standby: Standby::default(),
            armed_at: None,
            last_step: None,
            step_before: None,
            quiet_until: None,
            failing_over: None,
            last_failover: None,
            resuming: false,
        }
    }

    pub fn role(&self) -> Role {
        self.role
    }

    /// The highest term it has seen.
    pub fn term(&self) -> u64 {
        self.term
    }

    pub fn period(&self) -> Duration {
        self.period
    }

    pub fn last_handover(&self) -> Option<&HandoverRecord> {
        self.last_handover.as_ref()
    }

    pub fn foreign(&self) -> &Foreign {
        &self.foreign
    }

    /// How long after its last command a yielded controller waits before it takes command back.
    pub fn reclaim_after(&self) -> Duration {
        self.period * RECLAIM_PERIODS
    }

    fn periods(&self, n: u32) -> Duration {
        self.period * n
    }

    /// Timeout of the incoming controller's yield call.
    pub fn yield_call_timeout(&self) -> Duration {
        self.periods(YIELD_CALL_PERIODS)
    }

    /// How long the outgoing controller waits for its last command.
    pub fn yield_answer_timeout(&self) -> Duration {
        self.periods(YIELD_ANSWER_PERIODS).max(Duration::from_millis(50))
    }

    /// How long the incoming controller waits for its first command.
    pub fn first_command_timeout(&self) -> Duration {
        self.periods(FIRST_COMMAND_PERIODS).max(Duration::from_millis(100))
    }

    /// The longest a silence takeover can wait, for `silence_periods` (0: the default).
    pub fn silence_timeout(&self, silence_periods: u32) -> Duration {
        self.periods(silence_periods_or_default(silence_periods) + SILENCE_GRACE_PERIODS)
    }

    pub fn last_failover(&self) -> Option<&FailoverRecord> {
        self.last_failover.as_ref()
    }

    /// The operator arms it as the standby of the commander of `arm.term`. Refused (409)
    /// for a term below one it has seen, while it commands or takes part in a handover,
    /// and for a failover period below two control periods. Arming again with the same
    /// arm keeps the silence it has counted.
    pub fn arm_standby(&mut self, arm: Arm, now: Instant) -> Result<(), Refused> {
        let (role, term) = (self.role, self.term);
        if self.busy() {
            return Err(refuse(409, "a handover is in progress".into(), role, term));
        }
        let unchanged = self.standby.arm() == Some(arm);
        self.standby
            .arm_with(arm, self.term, self.role == Role::Active, self.period)
            .map_err(|e| refuse(409, e.to_string(), role, term))?;
        if !unchanged || self.armed_at.is_none() {
            self.armed_at = Some(now);
        }
        // Armed by the operator: a failover from now on, not the resume of its own command.
        self.resuming = false;
        Ok(())
    }

    /// The operator holds the armed standby: no failover for `hold` (a planned change of
    /// commander is under way).
    pub fn hold_standby(&mut self, term: u64, hold: Duration, now: Instant) -> Result<Instant, Refused> {
        let (role, term_now) = (self.role, self.term);
        self.standby
            .hold(term, hold, now)
            .map_err(|e| refuse(409, e.to_string(), role, term_now))
    }

    /// An ordinary shadow again.
    pub fn disarm_standby(&mut self) {
        self.standby.disarm();
        self.armed_at = None;
        self.resuming = false;
    }

    /// At start, after its container restarted while it commanded: every command it sends
    /// from now on, however it gets command (its resume, or a takeover the operator asks
    /// for first), continues above `seq_floor`, so the UAV never sees the sequence go back.
    pub fn seed_seq_floor(&mut self, seq_floor: u32, stamp_ns: i64) {
        if self.foreign.highest.is_none_or(|h| h.seq < seq_floor) {
            self.foreign.highest = Some(Stamped {
                seq: seq_floor,
                stamp_ns,
            });
        }
    }

    /// At start, after its container restarted while it commanded: it stands by for its
    /// own term and takes command back once the topic is silent for `failover_after` and
    /// the UAV's state arrives, continuing above every seq it can have sent.
    pub fn resume(&mut self, r: crate::resume::Resume, failover_after: Duration, now: Instant) -> Result<(), Refused> {
        if self.standby.arm().is_some() || self.role == Role::Active {
            // The operator armed it (or gave it command) first: that arm, for the
            // commander's term, stands.
            self.seed_seq_floor(r.seq_floor, r.last_stamp_ns);
            return Ok(());
        }
        let arm = Arm {
            term: r.term,
            failover_after,
        };
        self.arm_standby(arm, now)?;
        self.foreign.highest = Some(Stamped {
            seq: r.seq_floor,
            stamp_ns: r.last_stamp_ns,
        });
        self.resuming = true;
        Ok(())
    }

    /// The standby side as the status shows it. `state_fresh`: the UAV's state arrives.
    pub fn standby_state(&self, now: Instant, state_fresh: bool) -> StandbyState {
        let arm = self.standby.arm();
        let held = self.standby.held_until().filter(|h| *h > now);
        let unable = if arm.is_none() {
            Some("not armed".to_owned())
        } else if self.role == Role::Active {
            Some("it commands".to_owned())
        } else if !state_fresh {
            Some("the UAV's state is not arriving".to_owned())
        } else if held.is_some() {
            Some("held over a planned handover".to_owned())
        } else {
            None
        };
        StandbyState {
            armed: arm.is_some(),
            guarded_term: arm.map(|a| a.term),
            failover_after_ms: arm.map(|a| ms(a.failover_after)),
            active_pod: None,
            held_for_ms: held.map(|h| ms(h - now)),
            last_command_age_ms: self.foreign.last.map(|(_, at)| ms(now.saturating_duration_since(at))),
            unable,
        }
    }

    fn busy(&self) -> bool {
        !matches!(self.phase, Phase::Steady | Phase::Yielded { .. })
    }

    fn record(&mut self, side: &str, term: u64, peer: Option<String>, gap_ms: Option<f64>, at_ns: i64) {
        self.last_handover = Some(HandoverRecord {
            side: side.into(),
            term,
            peer_revision: peer,
            gap_ms,
            at_ns,
            how: None,
        });
    }

    /// The operator asks it to take command. `ready`: registered, solver set up and the
    /// UAV's state arriving.
    pub fn takeover(&mut self, req: &TakeoverRequest, ready: bool, now: Now) -> Result<TakeoverStart, Refused> {
        let (role, term) = (self.role, self.term);
        if req.term <= self.term {
            return Err(refuse(
                409,
                format!("stale term {}: it has seen term {}", req.term, self.term),
                role,
                term,
            ));
        }
        if self.role == Role::Active {
            return Err(refuse(409, "already active".into(), role, term));
        }
        if self.busy() {
            return Err(refuse(409, "a handover is in progress".into(), role, term));
        }
        if !ready {
            return Err(refuse(
                503,
                "cannot command yet: not registered with the ROS master, solver not set up, or (taking over from a commanding controller) no state from the UAV"
                    .into(),
                role,
                term,
            ));
        }
        self.term = req.term;
        // Asked to command: whatever it stood by for is over.
        self.disarm_standby();
        let silence = self.periods(silence_periods_or_default(req.silence_periods));
        let peer = req.from_revision.clone();
        match req.from.as_deref().filter(|u| !u.is_empty()) {
            Some(url) => {
                self.phase = Phase::Contacting {
                    term: req.term,
                    peer,
                    silence,
                };
                Ok(TakeoverStart::CallOutgoing {
                    url: url.into(),
                    term: req.term,
                })
            }
            None => {
                self.await_silence(req.term, peer, silence, now.at);
                Ok(TakeoverStart::AwaitSilence { term: req.term })
            }
        }
    }

    fn await_silence(&mut self, term: u64, peer: Option<String>, silence: Duration, now: Instant) {
        self.phase = Phase::AwaitingSilence {
            term,
            peer,
            silence,
            give_up: now + silence + self.periods(SILENCE_GRACE_PERIODS),
        };
    }

    /// The outgoing controller answered the yield call of `term` after `round_trip`, at
    /// `now`. Accepted only if it cannot have taken command back before this controller's
    /// first command reaches it: `since_last_ms` + round trip < `reclaim_after_ms` - period.
    /// The first command is then due one period after the outgoing's last, and never
    /// earlier by either clock: the round trip's estimate, or the last command's stamp
    /// (exact on one node; behind by the clock offset across nodes).
    pub fn yield_answered(
        &mut self,
        term: u64,
        answer: &YieldResponse,
        round_trip: Duration,
        now_at: Now,
    ) -> Result<(), Refused> {
        let now = now_at.at;
        let Phase::Contacting { term: t, peer, .. } = &self.phase else {
            return Err(refuse(409, "no takeover in progress".into(), self.role, self.term));
        };
        if *t != term {
            return Err(refuse(
                409,
                "another takeover is in progress".into(),
                self.role,
                self.term,
            ));
        }
        let peer = peer.clone();
        if answer.idle {
            // The outgoing controller commanded nothing and will not reclaim: command
            // passes at once; the first command goes out with the first state.
            self.role = Role::Active;
            let last = (answer.last_stamp_ns > 0).then_some(Stamped {
                seq: answer.last_seq,
                stamp_ns: answer.last_stamp_ns,
            });
            self.holder = last;
            self.phase = Phase::TakingOver {
                term,
                peer,
                how: How::Yielded,
                next_seq: last.map(|l| l.seq.wrapping_add(1)),
                applied: None,
                after: last.map(|l| l.stamp_ns),
                due: None,
            };
            return Ok(());
        }
        let elapsed = answer.since_last_ms + ms(round_trip);
        let bound = answer.reclaim_after_ms - answer.period_ms;
        // Written so that a NaN in the answer refuses too.
        let in_time = elapsed < bound;
        if !in_time {
            self.phase = Phase::Steady;
            return Err(refuse(
                502,
                format!(
                    "the yield answer came too late: {elapsed:.1} ms since the outgoing controller's last command \
                     (answer {:.1} ms + round trip {:.1} ms), it may take command back after {:.1} ms",
                    answer.since_last_ms,
                    ms(round_trip),
                    bound
                ),
                self.role,
                self.term,
            ));
        }
        let last = Stamped {
            seq: answer.last_seq,
            stamp_ns: answer.last_stamp_ns,
        };
        // The answer left the outgoing `since_last_ms` after its last command and took
        // about half the round trip to come back.
        let ago = Duration::from_secs_f64((answer.since_last_ms.max(0.0) / 1e3) + round_trip.as_secs_f64() / 2.0);
        // A request held up on its way out makes half the round trip too long and the
        // estimate early; the stamp says when the last command really went out (capped
        // at one period from now, against a clock far ahead).
        let due_wall_ns = answer.last_stamp_ns.saturating_add(self.period.as_nanos() as i64);
        let by_stamp = (due_wall_ns > now_at.wall_ns)
            .then(|| now + Duration::from_nanos((due_wall_ns - now_at.wall_ns) as u64).min(self.period));
        let due = now
            .checked_sub(ago)
            .map(|t| (t + self.period).max(now))
            .map(|d| by_stamp.map_or(d, |b| d.max(b)));
        self.role = Role::Active;
        self.holder = Some(last);
        self.phase = Phase::TakingOver {
            term,
            peer,
            how: How::Yielded,
            next_seq: Some(last.seq.wrapping_add(1)),
            applied: Some((last.stamp_ns, answer.last_input)),
            after: Some(last.stamp_ns),
            due,
        };
        Ok(())
    }

    /// The outgoing controller refused the yield (409): it stays `shadow`.
    pub fn yield_refused(&mut self, term: u64) {
        if matches!(self.phase, Phase::Contacting { term: t, .. } if t == term) {
            self.phase = Phase::Steady;
        }
    }

    /// The yield call failed (refused, timed out, 5xx): take command once the topic is silent.
    pub fn yield_failed(&mut self, term: u64, now: Instant) {
        if let Phase::Contacting { term: t, peer, silence } = &self.phase
            && *t == term
        {
            let (peer, silence) = (peer.clone(), *silence);
            self.await_silence(term, peer, silence, now);
        }
    }

    /// The incoming controller asks it to yield.
    pub fn yield_requested(&mut self, req: &YieldRequest, now: Now) -> Result<(), Refused> {
        let (role, term) = (self.role, self.term);
        if req.term <= self.term {
            return Err(refuse(
                409,
                format!("stale term {}: it has seen term {}", req.term, self.term),
                role,
                term,
            ));
        }
        if req.sent_at_ns > 0 && req.timeout_ms > 0.0 {
            let age_ms = (now.wall_ns - req.sent_at_ns) as f64 / 1e6;
            if age_ms > req.timeout_ms {
                return Err(refuse(
                    409,
                    format!(
                        "the request is {age_ms:.1} ms old, its caller gave up after {} ms",
                        req.timeout_ms
                    ),
                    role,
                    term,
                ));
            }
        }
        if self.role != Role::Active {
            return Err(refuse(409, "not active".into(), role, term));
        }
        if self.busy() {
            return Err(refuse(409, "a handover is in progress".into(), role, term));
        }
        self.term = req.term;
        self.phase = Phase::YieldRequested {
            term: req.term,
            peer: req.to_revision.clone(),
        };
        Ok(())
    }

    /// Right after an accepted yield request: a controller that is not commanding the UAV
    /// (it has published nothing for the reclaim time, or never: no state from the UAV)
    /// has no command stream to keep continuous. It yields at once, without a reclaim
    /// (it would reclaim nothing), and answers with its last command if it has one.
    pub fn yield_if_idle(&mut self, now: Now) -> Option<LastCommand> {
        let Phase::YieldRequested { term, peer } = self.phase.clone() else {
            return None;
        };
        if self
            .own_last
            .is_some_and(|p| now.at.saturating_duration_since(p.at) <= self.reclaim_after())
        {
            return None;
        }
        self.role = Role::Shadow;
        self.phase = Phase::Steady;
        let last = self.own_last;
        self.record("outgoing", term, peer, None, now.wall_ns);
        if let Some(r) = self.last_handover.as_mut() {
            r.how = Some("idle".to_owned());
        }
        let newest = [self.foreign.highest, last.map(|p| p.cmd)]
            .into_iter()
            .flatten()
            .max_by_key(|c| c.seq);
        Some(LastCommand {
            term,
            seq: newest.map_or(0, |c| c.seq),
            stamp_ns: newest.map_or(0, |c| c.stamp_ns),
            input: last.map_or([0.0; 3], |p| p.input),
            published_at: last.map_or(now.at, |p| p.at),
        })
    }

    /// Whether no command has been seen on the topic (from anyone) for the reclaim time:
    /// nobody commands the UAV now.
    pub fn topic_quiet(&self, now: Instant) -> bool {
        let newest = [self.foreign.last.map(|(_, at)| at), self.own_last.map(|p| p.at)]
            .into_iter()
            .flatten()
            .max();
        newest.is_none_or(|at| now.saturating_duration_since(at) > self.reclaim_after())
    }

    /// The yield of `term` could not be answered in time: it keeps command if it has not
    /// yielded yet.
    pub fn yield_abandoned(&mut self, term: u64) {
        if matches!(self.phase, Phase::YieldRequested { term: t, .. } if t == term) {
            self.phase = Phase::Steady;
        }
    }

    /// The plan of the control step starting `now`, the UAV's state arriving.
    pub fn plan_step(&mut self, now: Now) -> (StepPlan, Option<Change>) {
        self.plan_step_with(now, true)
    }

    /// The plan of the control step starting `now`; `state_fresh`: the UAV's state
    /// arrives (a standby without it never takes command).
    pub fn plan_step_with(&mut self, now: Now, state_fresh: bool) -> (StepPlan, Option<Change>) {
        let own_gap = self.last_step.map(|l| now.at.saturating_duration_since(l));
        self.step_before = self.last_step;
        self.last_step = Some(now.at);
        let stalled = own_gap.filter(|g| silent_periods_after_own_gap(*g, self.period) > 0);
        let listen = self.period * STALL_LISTEN_PERIODS;
        let quiet = StepPlan {
            publish: false,
            next_seq: None,
            applied: None,
        };
        let shadow = StepPlan {
            publish: false,
            next_seq: None,
            applied: self.foreign.newest_input,
        };
        let active = StepPlan {
            publish: true,
            next_seq: None,
            applied: None,
        };
        match &mut self.phase {
            Phase::Steady if self.role == Role::Active => match stalled {
                Some(gap) => (quiet, Some(self.listen_after_stall(now.at, gap))),
                None => (active, None),
            },
            Phase::Steady => {
                if stalled.is_some() {
                    self.quiet_until = Some(now.at + listen);
                }
                match self.standby_failover(now.at, state_fresh) {
                    Some(f) => {
                        self.fail_over(f);
                        let plan = StepPlan {
                            next_seq: Some(f.first_seq),
                            ..active
                        };
                        (plan, None)
                    }
                    None => (shadow, None),
                }
            }
            Phase::YieldRequested { .. } => {
                let plan = if self.role == Role::Active { active } else { shadow };
                (plan, None)
            }
            Phase::Listening { until } => {
                if now.at + self.period / 4 >= *until {
                    self.phase = Phase::Steady;
                    (active, Some(Change::ResumedAfterStall { term: self.term }))
                } else {
                    (quiet, None)
                }
            }
            Phase::Contacting { .. } => (shadow, None),
            Phase::Yielded { term, last } => {
                // A quarter period of slack: the step that falls due at the reclaim time
                // may start a little before it.
                if now.at + self.period / 4 >= last.at + self.period * RECLAIM_PERIODS {
                    let (term, last) = (*term, *last);
                    self.role = Role::Active;
                    self.holder = Some(last.cmd);
                    self.phase = Phase::Steady;
                    self.record("reclaimed", term, None, None, now.wall_ns);
                    (
                        active,
                        Some(Change::Reclaimed {
                            term,
                            last_seq: last.cmd.seq,
                        }),
                    )
                } else {
                    (shadow, None)
                }
            }
            Phase::AwaitingSilence {
                term,
                peer,
                silence,
                give_up,
            } => {
                let quiet_since = self.foreign.last.map(|(_, at)| at).unwrap_or(self.started);
                let quiet = now.at.saturating_duration_since(quiet_since);
                if quiet >= *silence {
                    // Continue the sequence after the newest command anyone sent.
                    let newest = [self.foreign.highest, self.own_last.map(|p| p.cmd)]
                        .into_iter()
                        .flatten()
                        .max_by_key(|c| c.seq);
                    let (term, peer) = (*term, peer.take());
                    self.role = Role::Active;
                    self.holder = newest;
                    // It publishes at this step: the phase keeps only what `published` needs.
                    self.phase = Phase::TakingOver {
                        term,
                        peer,
                        how: How::Silence,
                        next_seq: None,
                        applied: None,
                        after: self.foreign.last.map(|(c, _)| c.stamp_ns),
                        due: None,
                    };
                    let plan = StepPlan {
                        next_seq: newest.map(|c| c.seq.wrapping_add(1)),
                        ..active
                    };
                    (plan, None)
                } else if now.at >= *give_up {
                    let term = *term;
                    self.phase = Phase::Steady;
                    let last = self.foreign.last.map(|(c, _)| c);
                    let quiet_ms = self
                        .foreign
                        .last
                        .map(|(_, at)| ms(now.at.saturating_duration_since(at)));
                    (shadow, Some(Change::SilenceRefused { term, last, quiet_ms }))
                } else {
                    (shadow, None)
                }
            }
            Phase::TakingOver {
                next_seq, applied, due, ..
            } => {
                // Half a period of slack: a step triggered by the state after the
                // outgoing's last one comes about a period later, give or take its jitter.
                if due.is_some_and(|d| now.at + self.period / 2 < d) {
                    return (shadow, None);
                }
                let plan = StepPlan {
                    publish: true,
                    next_seq: next_seq.take(),
                    applied: applied.take(),
                };
                (plan, None)
            }
        }
    }

    /// Whether the command of a step planned to publish goes out `now`, its last moment
    /// before the write: the step's plan was made before the solve, and the process can
    /// stop in between (SIGSTOP, a starved CPU) while a standby fails over. Not if it was
    /// fenced while the step ran; not if, commanding steadily, the gap from the start of
    /// its step before to now exceeds 3 periods: the same stall as at the start of a
    /// step, it listens first (`Stalled`). A takeover's first command is not held back:
    /// the controller it takes over from has stopped commanding.
    pub fn may_publish(&mut self, now: Instant) -> (bool, Option<Change>) {
        if self.role != Role::Active {
            return (false, None);
        }
        let gap = self.step_before.map(|b| now.saturating_duration_since(b));
        match (&self.phase, gap) {
            (Phase::Steady, Some(gap)) if silent_periods_after_own_gap(gap, self.period) > 0 => {
                (false, Some(self.listen_after_stall(now, gap)))
            }
            _ => (true, None),
        }
    }

    /// A commander whose own steps stopped for `gap` publishes nothing for
    /// [`STALL_LISTEN_PERIODS`] from `now` and reads the topic meanwhile.
    fn listen_after_stall(&mut self, now: Instant, gap: Duration) -> Change {
        self.phase = Phase::Listening {
            until: now + self.period * STALL_LISTEN_PERIODS,
        };
        Change::Stalled { term: self.term, gap }
    }

    /// The failover an armed standby makes at this step, if it makes one.
    fn standby_failover(&self, now: Instant, state_fresh: bool) -> Option<Failover> {
        if !state_fresh || self.quiet_until.is_some_and(|u| now < u) {
            return None;
        }
        let armed_at = self.armed_at?;
        // The newest arrival and the highest seq known (a resume knows a seq before any
        // command arrived: its own last one).
        let highest = self.foreign.highest.map_or(0, |h| h.seq);
        let last = match (self.foreign.last, self.foreign.highest) {
            (Some((_, at)), _) => Some((at, highest)),
            (None, Some(_)) => Some((armed_at, highest)),
            (None, None) => None,
        };
        match self.standby.step(now, armed_at, last, self.period) {
            StandbyStep::Failover(f) => Some(f),
            _ => None,
        }
    }

    /// Takes command as the standby: active at the failover's term, continuing after the
    /// highest seq seen (skipping the silent periods), publishing at this step.
    fn fail_over(&mut self, f: Failover) {
        let highest = self.foreign.highest;
        let how = if self.resuming { How::Resumed } else { How::Failover };
        self.role = Role::Active;
        self.term = self.term.max(f.term);
        self.holder = highest;
        self.disarm_standby();
        self.failing_over = Some((f, highest.map_or(0, |h| h.seq)));
        self.phase = Phase::TakingOver {
            term: f.term,
            peer: None,
            how,
            next_seq: None,
            applied: None,
            after: self.foreign.last.map(|(c, _)| c.stamp_ns),
            due: None,
        };
    }

    /// When a step is due off the control timer's beat: the first command of a takeover
    /// (one period after the outgoing's last), the end of the silence a takeover waits
    /// for, or the reclaim time of a yielded controller. A timer-driven loop wakes then,
    /// so these gaps do not depend on how its ticks fall against the other controller's.
    pub fn step_due(&self) -> Option<Instant> {
        match &self.phase {
            Phase::TakingOver { due, .. } => *due,
            Phase::AwaitingSilence { silence, .. } => {
                let quiet_since = self.foreign.last.map(|(_, at)| at).unwrap_or(self.started);
                Some(quiet_since + *silence)
            }
            Phase::Yielded { last, .. } => Some(last.at + self.reclaim_after()),
            Phase::Listening { until } => Some(*until),
            Phase::Steady if self.role == Role::Shadow => {
                // The armed standby's failover time, once: a step at or after it that
                // could not fail over (held, no state) is not asked for again.
                let arm = self.standby.arm()?;
                let armed_at = self.armed_at?;
                let since = self.foreign.last.map_or(armed_at, |(_, at)| at.max(armed_at));
                let due = [
                    Some(since + arm.failover_after),
                    self.standby.held_until(),
                    self.quiet_until,
                ]
                .into_iter()
                .flatten()
                .max()?;
                self.last_step.is_none_or(|l| l < due).then_some(due)
            }
            _ => None,
        }
    }

    /// It published a command (after a step planned to publish).
    pub fn published(&mut self, seq: u32, stamp_ns: i64, input: Input, now: Now) -> Option<Change> {
        let p = Published {
            cmd: Stamped { seq, stamp_ns },
            at: now.at,
            input,
        };
        self.own_last = Some(p);
        if self.role != Role::Active {
            // Fenced between `may_publish` and the write: this was its one overlapping command.
            return None;
        }
        self.holder = Some(p.cmd);
        match std::mem::replace(&mut self.phase, Phase::Steady) {
            Phase::YieldRequested { term, peer } => {
                self.role = Role::Shadow;
                self.phase = Phase::Yielded { term, last: p };
                self.record("outgoing", term, peer, None, stamp_ns);
                Some(Change::Yielded(LastCommand {
                    term,
                    seq,
                    stamp_ns,
                    input,
                    published_at: now.at,
                }))
            }
            Phase::TakingOver {
                term, peer, how, after, ..
            } => {
                let gap_ms = after.map(|a| (stamp_ns - a) as f64 / 1e6);
                self.record("incoming", term, peer, gap_ms, stamp_ns);
                if let Some((f, last_seen_seq)) = self.failing_over.take().filter(|_| how == How::Failover) {
                    self.last_failover = Some(FailoverRecord {
                        term: f.term,
                        first_seq: seq,
                        last_seen_seq,
                        silence_ms: ms(f.silence),
                        gap_ms,
                        at_ns: stamp_ns,
                    });
                }
                if let Some(r) = self.last_handover.as_mut() {
                    r.how = Some(how.as_str().to_owned());
                }
                Some(Change::TookOver(FirstCommand {
                    term,
                    seq,
                    stamp_ns,
                    gap_ms,
                    how,
                }))
            }
            other => {
                self.phase = other;
                None
            }
        }
    }

    /// A command it did not send arrived on the topic; `input` is the input behind it.
    pub fn foreign_command(&mut self, cmd: Stamped, input: Option<Input>, now: Now) -> Option<Change> {
        let f = &mut self.foreign;
        f.count += 1;
        if f.highest.is_none_or(|h| cmd.seq > h.seq) {
            f.highest = Some(cmd);
        }
        f.last = Some((cmd, now.at));
        if let Some(u) = input {
            f.newest_input = Some((cmd.stamp_ns, u));
        }
        if let Phase::Yielded { last, .. } = &self.phase
            && cmd.seq > last.cmd.seq
        {
            // The incoming controller commands: the handover is complete.
            self.phase = Phase::Steady;
        }
        if self.role == Role::Active && self.holder.is_none_or(|h| cmd.after(&h)) {
            self.role = Role::Shadow;
            self.phase = Phase::Steady;
            let term = self.term;
            self.record("fenced", term, None, None, now.wall_ns);
            return Some(Change::Fenced { term, by: cmd });
        }
        None
    }

    /// The input of its own last command, and its seq (the yield answer of a controller
    /// that never published has none).
    pub fn own_last(&self) -> Option<(u32, i64, Input)> {
        self.own_last.map(|p| (p.cmd.seq, p.cmd.stamp_ns, p.input))
    }
}

fn silence_periods_or_default(n: u32) -> u32 {
    if n == 0 { DEFAULT_SILENCE_PERIODS } else { n }
}

/// The yield answer for `last`, given `now`.
pub fn yield_response(last: &LastCommand, period: Duration, now: Instant) -> YieldResponse {
    YieldResponse {
        last_seq: last.seq,
        last_stamp_ns: last.stamp_ns,
        last_input: last.input,
        since_last_ms: ms(now.saturating_duration_since(last.published_at)),
        period_ms: ms(period),
        reclaim_after_ms: ms(period * RECLAIM_PERIODS),
        idle: false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: Duration = Duration::from_millis(10);
    const HOVER: Input = [9.81, 0.0, 0.0];

    /// A clock for the tests: milliseconds after a start.
    #[derive(Clone, Copy)]
    struct Clock(Instant);

    impl Clock {
        fn new() -> Self {
            Clock(Instant::now())
        }
        fn at(&self, ms: f64) -> Now {
            Now {
                at: self.0 + Duration::from_secs_f64(ms / 1e3),
                wall_ns: 1_700_000_000_000_000_000 + (ms * 1e6) as i64,
            }
        }
    }

    /// `t` is within a microsecond of `want`.
    fn near(t: Option<Instant>, want: Now) -> bool {
        t.is_some_and(|t| {
            let d = if t > want.at { t - want.at } else { want.at - t };
            d < Duration::from_micros(1)
        })
    }

    fn takeover(term: u64, from: Option<&str>) -> TakeoverRequest {
        TakeoverRequest {
            term,
            from: from.map(str::to_owned),
            from_revision: Some("old".into()),
            silence_periods: 0,
        }
    }

    fn yield_req(term: u64) -> YieldRequest {
        YieldRequest {
            term,
            to_revision: Some("new".into()),
            ..YieldRequest::default()
        }
    }

    /// A controller with its publisher's seq counter; `wire` collects what it published.
    struct Ctl {
        h: Handover,
        next_seq: u32,
        wire: Vec<(Stamped, &'static str)>,
        name: &'static str,
    }

    impl Ctl {
        fn new(name: &'static str, role: Role, c: Clock) -> Self {
            Ctl {
                h: Handover::new(role, P, c.at(0.0).at),
                next_seq: 0,
                wire: vec![],
                name,
            }
        }

        /// One step at `now`: the command it published, and the changes.
        fn step(&mut self, now: Now) -> (Option<Stamped>, Vec<Change>) {
            self.step_stopped_in_solve(now, now)
        }

        /// One step planned at `now` whose command is due at `out` (the solve ran, or
        /// the process was stopped, in between).
        fn step_stopped_in_solve(&mut self, now: Now, out: Now) -> (Option<Stamped>, Vec<Change>) {
            let (plan, change) = self.h.plan_step(now);
            let mut changes: Vec<Change> = change.into_iter().collect();
            if !plan.publish {
                return (None, changes);
            }
            let (publish, change) = self.h.may_publish(out.at);
            changes.extend(change);
            if !publish {
                return (None, changes);
            }
            let now = out;
            if let Some(s) = plan.next_seq {
                self.next_seq = s;
            }
            let cmd = Stamped {
                seq: self.next_seq,
                stamp_ns: now.wall_ns,
            };
            self.next_seq += 1;
            self.wire.push((cmd, self.name));
            changes.extend(self.h.published(cmd.seq, cmd.stamp_ns, HOVER, now));
            (Some(cmd), changes)
        }
    }

    /// What two controllers did in [`fly`].
    #[derive(Debug, Default)]
    struct Flight {
        /// Every command published, in order: (command, by whom, when in ms).
        wire: Vec<(Stamped, &'static str, f64)>,
        changes: Vec<Change>,
        /// After each event: (ms, a active, b active).
        roles: Vec<(f64, bool, bool)>,
    }

    /// Steps two controllers from `from` to `to` ms (`a` on the period, `b` `b_offset`
    /// ms later), delivering each command to the other one 0.2 ms after it was published.
    /// A controller that is not alive neither steps nor receives (killed, or paused).
    #[allow(clippy::too_many_arguments)]
    fn fly(
        c: Clock,
        a: &mut Ctl,
        b: &mut Ctl,
        from: f64,
        to: f64,
        b_offset: f64,
        a_alive: bool,
        b_alive: bool,
    ) -> Flight {
        let latency = 0.2;
        let mut steps: Vec<(f64, usize)> = vec![];
        let mut t = from;
        while t < to {
            if a_alive {
                steps.push((t, 0));
            }
            if b_alive {
                steps.push((t + b_offset, 1));
            }
            t += 10.0;
        }
        steps.sort_by(|x, y| x.0.total_cmp(&y.0));
        let mut in_flight: Vec<(f64, usize, Stamped)> = vec![];
        let mut out = Flight::default();
        for (t, who) in steps {
            in_flight.sort_by(|x, y| x.0.total_cmp(&y.0));
            while in_flight.first().is_some_and(|f| f.0 <= t) {
                let (at, to_whom, cmd) = in_flight.remove(0);
                let (target, alive) = if to_whom == 0 {
                    (&mut *a, a_alive)
                } else {
                    (&mut *b, b_alive)
                };
                if alive {
                    out.changes.extend(target.h.foreign_command(cmd, Some(HOVER), c.at(at)));
                }
            }
            let ctl = if who == 0 { &mut *a } else { &mut *b };
            let (cmd, ch) = ctl.step(c.at(t));
            out.changes.extend(ch);
            if let Some(cmd) = cmd {
                out.wire.push((cmd, ctl.name, t));
                in_flight.push((t + latency, 1 - who, cmd));
            }
            out.roles
                .push((t, a.h.role() == Role::Active, b.h.role() == Role::Active));
        }
        out
    }

    /// Every command follows the previous one's seq by one: no gap, no duplicate.
    fn continuous(wire: &[(Stamped, &'static str, f64)]) -> bool {
        wire.windows(2).all(|w| w[1].0.seq == w[0].0.seq + 1)
    }

    fn largest_gap(wire: &[(Stamped, &'static str, f64)]) -> f64 {
        wire.windows(2).map(|w| w[1].2 - w[0].2).fold(0.0, f64::max)
    }

    fn answer(last: &LastCommand, period: Duration, now: Instant) -> YieldResponse {
        yield_response(last, period, now)
    }

    /// Runs the normal handover up to the outgoing's answer: `a` commands, `b` shadows.
    fn yielded(c: Clock, a: &mut Ctl, b: &mut Ctl, term: u64) -> LastCommand {
        fly(c, a, b, 0.0, 100.0, 3.0, true, true);
        let start = b.h.takeover(&takeover(term, Some("http://a")), true, c.at(100.5));
        assert_eq!(
            start,
            Ok(TakeoverStart::CallOutgoing {
                url: "http://a".into(),
                term
            })
        );
        assert_eq!(a.h.yield_requested(&yield_req(term), c.at(101.0)), Ok(()));
        assert_eq!(a.h.role(), Role::Active, "active until its next command");
        let (cmd, changes) = a.step(c.at(110.0));
        let cmd = cmd.unwrap_or_else(|| panic!("no last command"));
        b.h.foreign_command(cmd, Some(HOVER), c.at(110.2));
        let Some(Change::Yielded(last)) = changes.first().cloned() else {
            panic!("no yield: {changes:?}");
        };
        assert_eq!((a.h.role(), last.seq, last.term), (Role::Shadow, cmd.seq, term));
        last
    }

    /// `yielded`, and b reads a's answer, sent at `sent` (ms on the test clock) after a
    /// 1 ms round trip, half a millisecond later.
    fn answered(c: Clock, a: &mut Ctl, b: &mut Ctl, term: u64, sent: f64) -> LastCommand {
        let last = yielded(c, a, b, term);
        b.h.yield_answered(
            term,
            &answer(&last, P, c.at(sent).at),
            Duration::from_millis(1),
            c.at(sent + 0.5),
        )
        .unwrap_or_else(|r| panic!("{r:?}"));
        last
    }

    #[test]
    fn a_controller_that_commands_nothing_yields_at_once_and_never_reclaims() {
        // Neither has a state (the UAV is on the ground): a never published, b shadow.
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        assert!(b.h.topic_quiet(c.at(100.0).at), "nothing on the topic");
        assert!(matches!(
            b.h.takeover(&takeover(1, Some("http://a")), true, c.at(100.0)),
            Ok(TakeoverStart::CallOutgoing { .. })
        ));
        assert_eq!(a.h.yield_requested(&yield_req(1), c.at(100.5)), Ok(()));
        let last = a.h.yield_if_idle(c.at(100.5)).expect("idle: yields at once");
        assert_eq!((a.h.role(), last.seq, last.stamp_ns), (Role::Shadow, 0, 0));
        let ans = YieldResponse {
            idle: true,
            ..answer(&last, P, c.at(100.5).at)
        };
        assert_eq!(
            b.h.yield_answered(1, &ans, Duration::from_millis(1), c.at(101.0)),
            Ok(())
        );
        assert_eq!(b.h.role(), Role::Active);
        // The state arrives: b commands from its first step, a never takes command back.
        let f = fly(c, &mut a, &mut b, 200.0, 400.0, 3.0, true, true);
        assert!(f.wire.iter().all(|w| w.1 == "b") && !f.wire.is_empty(), "{:?}", f.wire);
        assert_eq!(a.h.role(), Role::Shadow);
        // A controller that published within the reclaim time is not idle.
        let mut a = Ctl::new("a", Role::Active, c);
        a.step(c.at(500.0));
        assert_eq!(a.h.yield_requested(&yield_req(2), c.at(505.0)), Ok(()));
        assert_eq!(a.h.yield_if_idle(c.at(505.0)), None);
        assert!(!a.h.topic_quiet(c.at(505.0).at));
    }

    #[test]
    fn a_yield_request_held_up_on_its_way_does_not_make_the_first_command_early() {
        // The request took 13.8 ms to reach a (a loaded node), the answer 0.2 ms back:
        // half the 14 ms round trip overestimates the answer's way by 6.8 ms. The stamp of
        // a's last command keeps b's first command one period after it.
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        let last = yielded(c, &mut a, &mut b, 1);
        let ans = answer(&last, P, c.at(110.4).at);
        assert_eq!(
            b.h.yield_answered(1, &ans, Duration::from_millis(14), c.at(110.6)),
            Ok(())
        );
        assert!(near(b.h.step_due(), c.at(120.0)), "due at {:?}", b.h.step_due());
        assert!(
            !b.h.plan_step(c.at(113.2)).0.publish,
            "3.2 ms after a's last: too early"
        );
    }

    #[test]
    fn the_normal_run_hands_over_with_one_continuous_sequence_and_a_gap_of_one_period() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        let last = yielded(c, &mut a, &mut b, 1);
        let ans = answer(&last, P, c.at(110.4).at);
        assert!((ans.since_last_ms - 0.4).abs() < 1e-9 && ans.reclaim_after_ms == 30.0);
        assert_eq!(
            b.h.yield_answered(1, &ans, Duration::from_micros(800), c.at(110.8)),
            Ok(())
        );
        assert_eq!(b.h.role(), Role::Active);
        // The first command is due one period after a's last: b's timer tick 3 ms after
        // a's does not publish yet, the step at the due time does, k + 1 with a's input.
        assert!(near(b.h.step_due(), c.at(120.0)));
        assert!(!b.h.plan_step(c.at(113.0)).0.publish);
        let (plan, _) = b.h.plan_step(c.at(120.0));
        assert_eq!(
            (plan.publish, plan.next_seq, plan.applied),
            (true, Some(last.seq + 1), Some((last.stamp_ns, HOVER)))
        );
        let first_cmd = Stamped {
            seq: last.seq + 1,
            stamp_ns: c.at(120.0).wall_ns,
        };
        b.wire.push((first_cmd, "b"));
        b.next_seq = last.seq + 2;
        let first = b.h.published(first_cmd.seq, first_cmd.stamp_ns, HOVER, c.at(120.0));
        let Some(Change::TookOver(f)) = first else {
            panic!("{first:?}")
        };
        assert_eq!((f.seq, f.how, f.term), (last.seq + 1, How::Yielded, 1));
        assert!((f.gap_ms.unwrap_or_default() - 10.0).abs() < 1e-6, "{f:?}");
        assert_eq!(b.h.last_handover().map(|r| r.side.as_str()), Some("incoming"));
        assert_eq!(a.h.last_handover().map(|r| r.side.as_str()), Some("outgoing"));
        // On the wire, from the start: one sequence, one commander at a time, and a keeps quiet.
        let Flight { wire, changes, .. } = fly(c, &mut a, &mut b, 120.0, 400.0, 3.0, true, true);
        assert!(wire.iter().all(|w| w.1 == "b") && changes.is_empty(), "{changes:?}");
        let mut all: Vec<_> = a.wire.iter().chain(b.wire.iter()).map(|(s, n)| (*s, *n, 0.0)).collect();
        all.sort_by_key(|w| w.0.stamp_ns);
        assert!(continuous(&all), "{all:?}");
        assert_eq!(a.h.role(), Role::Shadow);
    }

    #[test]
    fn a_term_not_above_every_term_seen_is_refused_and_a_retry_cannot_move_command_twice() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        answered(c, &mut a, &mut b, 4, 110.2);
        b.step(c.at(120.0));
        // The same call again (a retry), and an older term: refused, 409, with role and term.
        for term in [4, 3] {
            let r = b.h.takeover(&takeover(term, Some("http://a")), true, c.at(120.0));
            assert_eq!(r.as_ref().map_err(|e| e.status), Err(409), "{r:?}");
            let r = a.h.takeover(&takeover(term, Some("http://b")), true, c.at(120.0));
            let e = r.expect_err("stale");
            assert_eq!((e.status, e.refusal.role, e.refusal.term), (409, Role::Shadow, 4));
            assert_eq!(
                b.h.yield_requested(&yield_req(term), c.at(120.0)).map_err(|e| e.status),
                Err(409)
            );
        }
        assert_eq!((a.h.role(), b.h.role()), (Role::Shadow, Role::Active));
        // The operator's next term hands command back (a rollback is a handover too).
        assert!(a.h.takeover(&takeover(5, Some("http://b")), true, c.at(130.0)).is_ok());
        assert_eq!(b.h.yield_requested(&yield_req(5), c.at(130.2)), Ok(()));
        assert_eq!(b.h.term(), 5);
    }

    #[test]
    fn requests_in_the_wrong_role_or_before_it_can_command_are_refused() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        let e = b.h.yield_requested(&yield_req(1), c.at(0.0)).expect_err("shadow");
        assert_eq!((e.status, e.refusal.error.as_str()), (409, "not active"));
        let e = a.h.takeover(&takeover(1, None), true, c.at(0.0)).expect_err("active");
        assert_eq!((e.status, e.refusal.error.as_str()), (409, "already active"));
        let e =
            b.h.takeover(&takeover(1, None), false, c.at(0.0))
                .expect_err("not ready");
        assert_eq!(e.status, 503);
        assert_eq!(b.h.term(), 0, "a refused request does not raise the term");
        assert!(b.h.takeover(&takeover(1, Some("http://a")), true, c.at(0.0)).is_ok());
        let e = b.h.takeover(&takeover(2, None), true, c.at(0.0)).expect_err("busy");
        assert_eq!(e.status, 409);
        // A yield request its caller has given up on (it waited in a paused process's socket).
        let old = YieldRequest {
            sent_at_ns: c.at(0.0).wall_ns,
            timeout_ms: 200.0,
            ..yield_req(1)
        };
        let e = a.h.yield_requested(&old, c.at(250.0)).expect_err("expired");
        assert!(e.refusal.error.contains("gave up"), "{e:?}");
        assert_eq!(a.h.yield_requested(&old, c.at(150.0)), Ok(()));
        a.h.yield_abandoned(1);
        assert_eq!(a.step(c.at(160.0)).1, vec![], "abandoned: it keeps command");
        assert_eq!(a.h.role(), Role::Active);
    }

    #[test]
    fn incoming_cannot_reach_the_outgoing_while_commands_flow_stays_shadow() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        fly(c, &mut a, &mut b, 0.0, 100.0, 3.0, true, true);
        b.h.takeover(&takeover(1, Some("http://a")), true, c.at(100.0))
            .unwrap_or_else(|r| panic!("{r:?}"));
        // a commands on while b's call to it goes unanswered.
        let f = fly(c, &mut a, &mut b, 100.0, 300.0, 3.0, true, true);
        assert!(f.changes.is_empty(), "{:?}", f.changes);
        b.h.yield_failed(1, c.at(300.0).at); // timed out after 20 periods
        let Flight { wire, changes, .. } = fly(c, &mut a, &mut b, 300.0, 600.0, 3.0, true, true);
        assert!(
            matches!(changes.as_slice(), [Change::SilenceRefused { term: 1, last: Some(_), quiet_ms: Some(q) }] if *q < 10.0),
            "{changes:?}"
        );
        assert!(wire.iter().all(|w| w.1 == "a") && continuous(&wire));
        assert_eq!((a.h.role(), b.h.role()), (Role::Active, Role::Shadow));
        // Without `from` it is the same: commands flow, it refuses.
        b.h.takeover(&takeover(2, None), true, c.at(600.0))
            .unwrap_or_else(|r| panic!("{r:?}"));
        let Flight { changes, .. } = fly(c, &mut a, &mut b, 600.0, 900.0, 3.0, true, true);
        assert!(
            matches!(changes.as_slice(), [Change::SilenceRefused { term: 2, .. }]),
            "{changes:?}"
        );
        assert_eq!(b.h.role(), Role::Shadow);
    }

    #[test]
    fn outgoing_refusal_leaves_the_incoming_shadow() {
        let c = Clock::new();
        let mut b = Ctl::new("b", Role::Shadow, c);
        b.h.takeover(&takeover(1, Some("http://a")), true, c.at(0.0))
            .unwrap_or_else(|r| panic!("{r:?}"));
        b.h.yield_refused(1);
        assert_eq!(b.step(c.at(10.0)), (None, vec![]));
        assert_eq!((b.h.role(), b.h.term()), (Role::Shadow, 1));
        // It can be asked again, with a new term.
        assert!(b.h.takeover(&takeover(2, None), true, c.at(20.0)).is_ok());
    }

    #[test]
    fn a_late_yield_answer_is_refused_and_the_outgoing_reclaims_within_three_periods() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        let last = yielded(c, &mut a, &mut b, 1);
        // since_last 15 ms + round trip 6 ms = 21 ms: not below 30 - 10.
        let ans = answer(&last, P, c.at(125.0).at);
        let e =
            b.h.yield_answered(1, &ans, Duration::from_millis(6), c.at(128.0))
                .expect_err("late");
        assert_eq!(e.status, 502);
        assert_eq!(b.h.role(), Role::Shadow);
        let Flight { wire, changes, .. } = fly(c, &mut a, &mut b, 120.0, 300.0, 3.0, true, true);
        assert_eq!(
            changes,
            vec![Change::Reclaimed {
                term: 1,
                last_seq: last.seq
            }]
        );
        assert_eq!(
            wire.first().map(|w| (w.0.seq, w.1, w.2)),
            Some((last.seq + 1, "a", 140.0))
        );
        assert_eq!(a.h.role(), Role::Active);
        assert_eq!(a.h.last_handover().map(|r| r.side.as_str()), Some("reclaimed"));
        let mut all = vec![(
            Stamped {
                seq: last.seq,
                stamp_ns: 0,
            },
            "a",
            110.0,
        )];
        all.extend(wire);
        assert!(continuous(&all) && largest_gap(&all) <= 30.0, "{all:?}");
    }

    #[test]
    fn incoming_killed_after_the_yield_before_its_first_command_the_outgoing_reclaims() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        let last = yielded(c, &mut a, &mut b, 1);
        // b got the answer and died: it never steps again.
        let Flight { wire, changes, .. } = fly(c, &mut a, &mut b, 120.0, 300.0, 3.0, true, false);
        assert_eq!(
            changes,
            vec![Change::Reclaimed {
                term: 1,
                last_seq: last.seq
            }]
        );
        assert!(wire[0].0.seq == last.seq + 1 && wire[0].2 - 110.0 <= 30.0 && continuous(&wire));
        // The same when the reclaim step starts a little early.
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        yielded(c, &mut a, &mut b, 1);
        assert_eq!(a.step(c.at(139.0)).0.map(|s| s.seq), Some(last.seq + 1));
    }

    #[test]
    fn a_reclaimed_outgoing_goes_back_to_shadow_when_the_incoming_commands_after_all() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        let last = yielded(c, &mut a, &mut b, 1);
        let (cmd, _) = a.step(c.at(140.0));
        assert_eq!(a.h.role(), Role::Active);
        // b's first command, published before a's reclaim: the same seq, earlier: b wins.
        let b_first = Stamped {
            seq: last.seq + 1,
            stamp_ns: c.at(139.5).wall_ns,
        };
        assert_eq!(cmd.map(|c| c.seq), Some(b_first.seq));
        let ch = a.h.foreign_command(b_first, Some(HOVER), c.at(140.2));
        assert_eq!(ch, Some(Change::Fenced { term: 1, by: b_first }));
        // A later seq fences as well.
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        let last = yielded(c, &mut a, &mut b, 1);
        a.step(c.at(140.0));
        let later = Stamped {
            seq: last.seq + 2,
            stamp_ns: c.at(150.0).wall_ns,
        };
        assert!(matches!(
            a.h.foreign_command(later, None, c.at(150.2)),
            Some(Change::Fenced { .. })
        ));
        assert_eq!(a.h.role(), Role::Shadow);
    }

    #[test]
    fn incoming_killed_after_its_first_command_leaves_no_commander_and_no_reclaim() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        let last = answered(c, &mut a, &mut b, 1, 110.5);
        b.next_seq = 0;
        let (first, _) = b.step(c.at(120.0));
        let first = first.unwrap_or(Stamped { seq: 0, stamp_ns: 0 });
        assert_eq!(first.seq, last.seq + 1);
        a.h.foreign_command(first, Some(HOVER), c.at(120.2));
        // b dies now: a (shadow) sees commands stop and does not take command by itself.
        let Flight { wire, changes, .. } = fly(c, &mut a, &mut b, 120.0, 1000.0, 3.0, true, false);
        assert!(wire.is_empty() && changes.is_empty(), "{wire:?} {changes:?}");
        assert_eq!(a.h.role(), Role::Shadow);
    }

    #[test]
    fn outgoing_killed_before_it_answered_the_incoming_takes_command_after_silence() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        let last = yielded(c, &mut a, &mut b, 1);
        // a published its last command and died; b's call fails at once (connection reset).
        b.h.yield_failed(1, c.at(110.6).at);
        let Flight { wire, changes, .. } = fly(c, &mut a, &mut b, 120.0, 300.0, 3.0, false, true);
        let first = wire.first().map(|w| (w.0.seq, w.1, w.2));
        assert_eq!(first, Some((last.seq + 1, "b", 143.0)), "{wire:?}");
        let took = changes.iter().find_map(|c| match c {
            Change::TookOver(f) => Some(*f),
            _ => None,
        });
        let took = took.unwrap_or_else(|| panic!("{changes:?}"));
        assert_eq!((took.how, took.seq), (How::Silence, last.seq + 1));
        assert!((took.gap_ms.unwrap_or_default() - 33.0).abs() < 1e-6, "{took:?}");
        assert!(continuous(&wire));
        assert_eq!(b.h.role(), Role::Active);
    }

    #[test]
    fn outgoing_killed_after_it_answered_the_incoming_takes_command_normally() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        let last = answered(c, &mut a, &mut b, 1, 110.5);
        b.next_seq = 0;
        let Flight { wire, changes, .. } = fly(c, &mut a, &mut b, 120.0, 200.0, 3.0, false, true);
        assert_eq!(wire.first().map(|w| (w.0.seq, w.2)), Some((last.seq + 1, 123.0)));
        assert!(matches!(
            changes.as_slice(),
            [Change::TookOver(FirstCommand { how: How::Yielded, .. })]
        ));
        assert!(continuous(&wire));
    }

    #[test]
    fn the_next_operator_reads_the_roles_and_calls_again_with_a_new_term() {
        // Operator killed before the call: nothing moved; the next one's call works.
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        fly(c, &mut a, &mut b, 0.0, 100.0, 3.0, true, true);
        assert_eq!(
            (a.h.role(), b.h.role(), a.h.term(), b.h.term()),
            (Role::Active, Role::Shadow, 0, 0)
        );
        answered(c, &mut a, &mut b, 2, 110.5);
        b.next_seq = 0;
        // Operator killed during the call: the controllers finish it alone, and after
        // every event exactly one of them is active.
        let f = fly(c, &mut a, &mut b, 120.0, 400.0, 3.0, true, true);
        assert!(f.roles.iter().all(|(_, a, b)| a != b), "{:?}", f.roles);
        assert!(f.wire.iter().all(|w| w.1 == "b") && continuous(&f.wire));
        assert_eq!(
            b.h.last_handover().map(|r| (r.side.as_str(), r.term)),
            Some(("incoming", 2))
        );
    }

    #[test]
    fn a_paused_outgoing_that_resumes_after_a_silence_takeover_is_fenced() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        fly(c, &mut a, &mut b, 0.0, 100.0, 3.0, true, true);
        let a_last = a.wire.last().map(|w| w.0).unwrap_or(Stamped { seq: 0, stamp_ns: 0 });
        // a is paused at 100 ms: b's yield call times out after 200 ms, the topic is silent.
        b.h.takeover(&takeover(1, Some("http://a")), true, c.at(101.0))
            .unwrap_or_else(|r| panic!("{r:?}"));
        b.h.yield_failed(1, c.at(301.0).at);
        let Flight { wire, changes, .. } = fly(c, &mut a, &mut b, 300.0, 500.0, 3.0, false, true);
        assert!(matches!(
            changes.as_slice(),
            [Change::TookOver(FirstCommand { how: How::Silence, .. })]
        ));
        assert_eq!(wire[0].0.seq, a_last.seq + 1);
        // a resumes after 400 ms without a step of its own: a stall. It publishes nothing
        // before it has read the topic, and b's newer seq fences it: no overlap.
        let (resumed, ch) = a.step(c.at(500.0));
        assert_eq!(resumed, None, "a stalled commander listens first");
        assert!(matches!(ch.as_slice(), [Change::Stalled { term: 0, .. }]), "{ch:?}");
        let newest = b.wire.last().map(|w| w.0).unwrap_or(a_last);
        let ch = a.h.foreign_command(newest, Some(HOVER), c.at(500.3));
        assert_eq!(ch, Some(Change::Fenced { term: 0, by: newest }));
        assert_eq!(a.h.last_handover().map(|r| r.side.as_str()), Some("fenced"));
        // b is not fenced by a late command of a's (a lower seq), and a stays quiet.
        let stale = Stamped {
            seq: a_last.seq + 1,
            stamp_ns: c.at(500.0).wall_ns,
        };
        assert_eq!(b.h.foreign_command(stale, Some(HOVER), c.at(500.3)), None);
        let Flight { wire, changes, .. } = fly(c, &mut a, &mut b, 510.0, 700.0, 3.0, true, true);
        assert!(wire.iter().all(|w| w.1 == "b") && changes.is_empty() && continuous(&wire));
        assert_eq!((a.h.role(), b.h.role()), (Role::Shadow, Role::Active));
    }

    #[test]
    fn equal_seqs_are_ordered_by_stamp_so_both_sides_pick_the_same_commander() {
        let c = Clock::new();
        let mut x = Handover::new(Role::Active, P, c.at(0.0).at);
        let mut y = Handover::new(Role::Active, P, c.at(0.0).at);
        let xs = Stamped { seq: 7, stamp_ns: 100 };
        let ys = Stamped { seq: 7, stamp_ns: 200 };
        x.published(xs.seq, xs.stamp_ns, HOVER, c.at(1.0));
        y.published(ys.seq, ys.stamp_ns, HOVER, c.at(1.0));
        assert_eq!(x.foreign_command(ys, None, c.at(1.1)), None);
        assert!(matches!(
            y.foreign_command(xs, None, c.at(1.1)),
            Some(Change::Fenced { .. })
        ));
        // Its own command coming back (same seq and stamp) is not later.
        assert_eq!(x.foreign_command(xs, None, c.at(1.2)), None);
        assert_eq!((x.role(), y.role()), (Role::Active, Role::Shadow));
    }

    #[test]
    fn steps_fall_due_at_the_first_command_the_end_of_the_silence_and_the_reclaim_time() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        assert_eq!((a.h.step_due(), b.h.step_due()), (None, None));
        let last = yielded(c, &mut a, &mut b, 1);
        assert!(near(a.h.step_due(), c.at(140.0)), "the reclaim time");
        // b could not reach a: its silence ends 3 periods after a's last command arrived.
        b.h.yield_failed(1, c.at(111.0).at);
        assert!(near(b.h.step_due(), c.at(140.2)));
        let (cmd, _) = b.step(c.at(140.2));
        assert_eq!(cmd.map(|s| s.seq), Some(last.seq + 1));
        // A late answer: the first command is due at once.
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        let last = yielded(c, &mut a, &mut b, 1);
        let ans = answer(&last, P, c.at(121.0).at);
        assert_eq!(
            b.h.yield_answered(1, &ans, Duration::from_millis(2), c.at(122.0)),
            Ok(())
        );
        assert!(near(b.h.step_due(), c.at(122.0)));
    }

    #[test]
    fn a_shadow_applies_the_newest_foreign_input_and_counts_what_it_saw() {
        let c = Clock::new();
        let mut b = Handover::new(Role::Shadow, P, c.at(0.0).at);
        assert_eq!(b.plan_step(c.at(1.0)).0.applied, None);
        b.foreign_command(Stamped { seq: 9, stamp_ns: 5 }, Some([10.0, 0.1, 0.2]), c.at(2.0));
        b.foreign_command(Stamped { seq: 8, stamp_ns: 4 }, Some([11.0, 0.0, 0.0]), c.at(3.0));
        let (plan, change) = b.plan_step(c.at(4.0));
        assert_eq!(
            (plan.publish, plan.applied, change),
            (false, Some((4, [11.0, 0.0, 0.0])), None)
        );
        let f = b.foreign();
        assert_eq!(
            (f.count, f.highest.map(|h| h.seq), f.last.map(|l| l.0.seq)),
            (2, Some(9), Some(8))
        );
    }

    #[test]
    fn a_silence_takeover_with_no_command_ever_seen_waits_the_silence_from_its_start() {
        let c = Clock::new();
        let mut b = Ctl::new("b", Role::Shadow, c);
        b.h.takeover(&takeover(1, None), true, c.at(5.0))
            .unwrap_or_else(|r| panic!("{r:?}"));
        assert_eq!(b.step(c.at(20.0)).0, None);
        let (cmd, changes) = b.step(c.at(30.0));
        assert_eq!(cmd.map(|s| s.seq), Some(0));
        assert!(matches!(
            changes.as_slice(),
            [Change::TookOver(FirstCommand {
                how: How::Silence,
                gap_ms: None,
                ..
            })]
        ));
    }

    fn arm(term: u64, ms: u64) -> Arm {
        Arm {
            term,
            failover_after: Duration::from_millis(ms),
        }
    }

    /// `a` commands, `b` shadows and is armed for term `term` after 100 ms of flight.
    fn standing_by(c: Clock, a: &mut Ctl, b: &mut Ctl, term: u64) {
        fly(c, a, b, 0.0, 100.0, 3.0, true, true);
        assert_eq!(b.h.arm_standby(arm(term, 30), c.at(100.0).at), Ok(()));
        let f = fly(c, a, b, 100.0, 300.0, 3.0, true, true);
        assert!(f.wire.iter().all(|w| w.1 == "a") && f.changes.is_empty(), "{f:?}");
        assert!(b.h.standby_state(c.at(300.0).at, true).unable.is_none());
    }

    #[test]
    fn an_armed_standby_takes_command_when_the_commander_dies_skipping_the_silent_seqs() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        standing_by(c, &mut a, &mut b, 1);
        let last_a = a.wire.last().map(|w| w.0).unwrap_or_else(|| panic!("a sent nothing"));
        // a dies (kill -9) after its command at 290 ms: b's steps at 293, 303, ... see the silence.
        let f = fly(c, &mut a, &mut b, 300.0, 500.0, 3.0, false, true);
        let first = f.wire.first().unwrap_or_else(|| panic!("b never commanded"));
        // The silence counts from the arrival of a's last (290.2 ms): b's step at 323 ms
        // is the first past 30 ms; 3 periods skipped after a's last seq.
        assert_eq!((first.1, first.2), ("b", 323.0));
        assert_eq!(first.0.seq, last_a.seq + 1 + 3);
        assert!(continuous(&f.wire), "b's own commands follow each other");
        assert!(matches!(
            f.changes.as_slice(),
            [Change::TookOver(FirstCommand {
                how: How::Failover,
                term: 2,
                ..
            })]
        ));
        let r = b.h.last_failover().cloned().unwrap_or_else(|| panic!("no record"));
        assert_eq!((r.term, r.first_seq, r.last_seen_seq), (2, last_a.seq + 4, last_a.seq));
        assert!((r.gap_ms.unwrap_or_default() - 33.0).abs() < 1e-6, "{r:?}");
        assert_eq!(b.h.last_handover().and_then(|h| h.how.as_deref()), Some("failover"));
        // Disarmed once it commands: one failover per arm.
        assert!(!b.h.standby_state(c.at(500.0).at, true).armed);
        assert_eq!((b.h.role(), b.h.term()), (Role::Active, 2));
    }

    #[test]
    fn a_standby_without_the_uavs_state_or_unarmed_never_takes_command() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        standing_by(c, &mut a, &mut b, 1);
        for k in 0..70 {
            let t = 303.0 + 10.0 * f64::from(k);
            let (plan, change) = b.h.plan_step_with(c.at(t), false);
            assert!(!plan.publish && change.is_none(), "no state: no failover at {t} ms");
        }
        assert_eq!(
            b.h.standby_state(c.at(993.0).at, false).unable.as_deref(),
            Some("the UAV's state is not arriving")
        );
        // The failover time passed without a failover: not asked for again (no busy loop).
        assert_eq!(b.h.step_due(), None);
        // With the state back, the next step takes command.
        let last_a = a.wire.last().map_or(0, |w| w.0.seq);
        let (plan, _) = b.h.plan_step_with(c.at(1003.0), true);
        // 712.8 ms of silence since a's last: 71 seqs skipped.
        assert_eq!((plan.publish, plan.next_seq), (true, Some(last_a + 1 + 71)));
        // A shadow never armed stays a shadow however long the silence.
        let mut d = Ctl::new("d", Role::Shadow, c);
        for t in [0.0, 100.0, 10_000.0] {
            assert_eq!(d.step(c.at(t)).0, None);
        }
        assert_eq!(
            d.h.standby_state(c.at(10_000.0).at, true).unable.as_deref(),
            Some("not armed")
        );
    }

    #[test]
    fn a_held_standby_lets_a_planned_handover_through_and_guards_again_after() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        standing_by(c, &mut a, &mut b, 1);
        assert!(b.h.hold_standby(1, Duration::from_millis(3000), c.at(300.0).at).is_ok());
        // a goes quiet for 200 ms (its planned handover's reclaim window and more): b holds.
        let f = fly(c, &mut a, &mut b, 300.0, 500.0, 3.0, false, true);
        assert!(f.wire.is_empty(), "held: {:?}", f.wire);
        assert_eq!(
            b.h.standby_state(c.at(500.0).at, true).unable.as_deref(),
            Some("held over a planned handover")
        );
        // The hold is due as a step: at its end b fails over if still nobody commands.
        assert!(near(b.h.step_due(), c.at(3300.0)), "{:?}", b.h.step_due());
        let f = fly(c, &mut a, &mut b, 500.0, 3400.0, 3.0, false, true);
        assert_eq!(f.wire.first().map(|w| (w.1, w.2)), Some(("b", 3303.0)));
        // Refusals: a hold of a stale term, an arm while commanding, a too short silence.
        let mut s = Ctl::new("s", Role::Shadow, c);
        assert_eq!(s.h.arm_standby(arm(5, 30), c.at(0.0).at), Ok(()));
        assert_eq!(
            s.h.hold_standby(4, Duration::from_secs(1), c.at(0.0).at)
                .map_err(|r| r.status),
            Err(409)
        );
        assert_eq!(
            a.h.arm_standby(arm(9, 30), c.at(0.0).at).map_err(|r| r.status),
            Err(409)
        );
        let short = s.h.arm_standby(arm(5, 15), c.at(0.0).at).map_err(|r| r.refusal.error);
        assert!(short.is_err_and(|e| e.contains("below two control periods")));
    }

    #[test]
    fn a_paused_commander_listens_after_it_resumes_and_never_commands_again() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        standing_by(c, &mut a, &mut b, 1);
        // SIGSTOP of a for 2 s: b fails over.
        let f = fly(c, &mut a, &mut b, 300.0, 2300.0, 3.0, false, true);
        assert_eq!(f.wire.first().map(|w| w.1), Some("b"));
        // SIGCONT: a's first step after 2 s of its own silence publishes nothing; b's next
        // command (3 ms later) fences it.
        let f = fly(c, &mut a, &mut b, 2300.0, 3000.0, 3.0, true, true);
        assert!(
            f.wire.iter().all(|w| w.1 == "b"),
            "a published after its stall: {:?}",
            f.wire
        );
        assert!(
            matches!(f.changes.as_slice(), [Change::Stalled { .. }, Change::Fenced { .. }]),
            "{:?}",
            f.changes
        );
        assert_eq!((a.h.role(), b.h.role()), (Role::Shadow, Role::Active));
        let mut all: Vec<_> = f.wire.clone();
        all.sort_by_key(|w| w.0.seq);
        assert!(continuous(&all));
    }

    #[test]
    fn a_commander_stopped_during_its_solve_publishes_nothing_when_it_resumes() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        standing_by(c, &mut a, &mut b, 1);
        // A solve of 5 ms is a step like any other: its command goes out.
        let (cmd, ch) = a.step_stopped_in_solve(c.at(300.0), c.at(305.0));
        assert!(cmd.is_some() && ch.is_empty(), "{ch:?}");
        // SIGSTOP after the plan of the step at 310 ms, before its command: b fails over.
        let (plan, _) = a.h.plan_step(c.at(310.0));
        assert!(plan.publish, "the step was planned to publish");
        let f = fly(c, &mut a, &mut b, 313.0, 2300.0, 3.0, false, true);
        let newest = f
            .wire
            .last()
            .map(|w| w.0)
            .unwrap_or_else(|| panic!("b never commanded"));
        // SIGCONT at 2300 ms: the command of the step planned 2 s ago does not go out; a
        // listens and b's command fences it.
        let (publish, ch) = a.h.may_publish(c.at(2300.0).at);
        assert!(!publish, "a published the step it planned before its stop");
        assert!(matches!(ch, Some(Change::Stalled { term: 0, .. })), "{ch:?}");
        assert_eq!(
            a.h.foreign_command(newest, Some(HOVER), c.at(2301.0)),
            Some(Change::Fenced { term: 0, by: newest })
        );
        let f = fly(c, &mut a, &mut b, 2310.0, 2600.0, 3.0, true, true);
        assert!(f.wire.iter().all(|w| w.1 == "b") && f.changes.is_empty(), "{f:?}");
        assert_eq!((a.h.role(), b.h.role()), (Role::Shadow, Role::Active));
    }

    #[test]
    fn a_commander_fenced_while_its_step_ran_does_not_send_that_step_command() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        assert!(a.step(c.at(0.0)).0.is_some());
        let (plan, _) = a.h.plan_step(c.at(10.0));
        assert!(plan.publish);
        let later = Stamped {
            seq: 7,
            stamp_ns: c.at(10.5).wall_ns,
        };
        assert!(matches!(
            a.h.foreign_command(later, Some(HOVER), c.at(10.6)),
            Some(Change::Fenced { .. })
        ));
        assert_eq!(a.h.may_publish(c.at(11.0).at), (false, None));
    }

    #[test]
    fn a_step_whose_command_goes_out_more_than_three_periods_after_the_step_before_is_a_stall() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        assert!(a.step(c.at(0.0)).0.is_some());
        // Planned 10 ms after the step before, out at 29 ms: within 3 periods.
        assert!(a.step_stopped_in_solve(c.at(10.0), c.at(29.0)).0.is_some());
        // Planned at 20 ms, out at 41 ms: 31 ms after the start of the step at 10 ms.
        let (cmd, ch) = a.step_stopped_in_solve(c.at(20.0), c.at(41.0));
        assert!(
            cmd.is_none() && matches!(ch.as_slice(), [Change::Stalled { .. }]),
            "{ch:?}"
        );
        assert!(
            near(a.h.step_due(), c.at(61.0)),
            "listens 2 periods from the stop's end"
        );
        assert_eq!(a.step(c.at(51.0)).0, None);
        let (cmd, ch) = a.step(c.at(61.0));
        assert_eq!(cmd.map(|s| s.seq), Some(2), "nobody commanded: its sequence goes on");
        assert!(matches!(ch.as_slice(), [Change::ResumedAfterStall { .. }]));
    }

    #[test]
    fn a_commander_that_stalled_unnoticed_commands_again_after_listening_two_periods() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        assert!(a.step(c.at(0.0)).0.is_some());
        assert!(a.step(c.at(10.0)).0.is_some());
        // 35 ms without a step of its own (above 3 periods): listen for 2 periods.
        let (cmd, changes) = a.step(c.at(45.0));
        assert!(cmd.is_none() && matches!(changes.as_slice(), [Change::Stalled { .. }]));
        assert!(near(a.h.step_due(), c.at(65.0)));
        assert_eq!(a.step(c.at(55.0)).0, None);
        let (cmd, changes) = a.step(c.at(65.0));
        assert_eq!(cmd.map(|s| s.seq), Some(2), "its sequence goes on");
        assert!(matches!(changes.as_slice(), [Change::ResumedAfterStall { .. }]));
        // 30 ms is scheduling, not a stall.
        assert!(a.step(c.at(95.0)).0.is_some());
        assert_eq!(a.h.role(), Role::Active);
    }

    #[test]
    fn a_standby_that_stalled_itself_reads_the_queued_commands_before_it_can_fail_over() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        standing_by(c, &mut a, &mut b, 1);
        // b's own steps stop for 100 ms while a goes on; the commands queue up in b's
        // socket and arrive after its first step.
        fly(c, &mut a, &mut b, 300.0, 400.0, 3.0, true, false);
        assert!(!b.h.plan_step(c.at(403.0)).0.publish, "b's first step after its stall");
        let queued = Stamped {
            seq: 99,
            stamp_ns: c.at(400.0).wall_ns,
        };
        b.h.foreign_command(queued, Some(HOVER), c.at(404.0));
        let f = fly(c, &mut a, &mut b, 410.0, 600.0, 3.0, true, true);
        assert!(f.wire.iter().all(|w| w.1 == "a") && f.changes.is_empty(), "{f:?}");
    }

    #[test]
    fn a_planned_takeover_disarms_the_standby() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Active, c);
        let mut b = Ctl::new("b", Role::Shadow, c);
        standing_by(c, &mut a, &mut b, 1);
        assert!(b.h.takeover(&takeover(2, Some("http://a")), true, c.at(300.0)).is_ok());
        assert!(!b.h.standby_state(c.at(300.0).at, true).armed);
        // A stale arm after the takeover is refused.
        b.h.yield_refused(2);
        assert_eq!(
            b.h.arm_standby(arm(1, 30), c.at(301.0).at).map_err(|r| r.status),
            Err(409)
        );
    }

    #[test]
    fn a_restarted_commander_handed_command_by_silence_before_its_resume_continues_above_its_floor() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Shadow, c);
        a.h.seed_seq_floor(700, c.at(0.0).wall_ns);
        assert!(a.h.takeover(&takeover(3, None), true, c.at(1.0)).is_ok());
        let (plan, _) = a.h.plan_step(c.at(40.0));
        assert_eq!((plan.publish, plan.next_seq), (true, Some(701)));
    }

    #[test]
    fn a_late_resume_leaves_the_operators_arm_in_force() {
        let c = Clock::new();
        let mut a = Ctl::new("a", Role::Shadow, c);
        assert_eq!(a.h.arm_standby(arm(2, 30), c.at(0.0).at), Ok(()));
        let r = crate::resume::Resume {
            term: 1,
            seq_floor: 500,
            last_stamp_ns: c.at(0.0).wall_ns,
            since: Duration::from_millis(900),
        };
        assert_eq!(a.h.resume(r, 3 * P, c.at(5.0).at), Ok(()));
        assert_eq!(a.h.standby_state(c.at(5.0).at, true).guarded_term, Some(2));
        // Its failover is the operator's standby's (term 3), above the floor.
        let (plan, _) = a.h.plan_step(c.at(40.0));
        assert_eq!((plan.publish, plan.next_seq), (true, Some(500 + 1 + 4)));
        assert_eq!(a.h.term(), 3);
    }
}
