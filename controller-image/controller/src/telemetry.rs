//! Every measurement of the controller, kept once and read two ways: Prometheus
//! histograms and counters on `/metrics`, and the JSON [`StatusReport`] with exact
//! windowed quantiles on `/status`.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::Histogram;
use prometheus_client::registry::Registry;

use crate::status::{self, CpuTime, DelaySummary, DistanceSummary, Quality, StatusReport};

/// Bucket bounds of the delay histograms, seconds: 25 us to 1 s.
const DELAY_BUCKETS: &[f64] = &[
    0.000025, 0.00005, 0.0001, 0.0002, 0.0003, 0.0005, 0.00075, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5,
    1.0,
];

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct StatusLabel {
    status: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct TopicLabel {
    topic: String,
}

/// Bucket bounds of the handover gap histogram, seconds: 1 ms to 1 s.
const GAP_BUCKETS: &[f64] = &[0.001, 0.002, 0.005, 0.01, 0.015, 0.02, 0.03, 0.05, 0.1, 0.2, 0.5, 1.0];

/// Samples of the last `window` seconds.
#[derive(Debug)]
struct Window<T = f64> {
    samples: VecDeque<(Instant, T)>,
}

impl<T> Default for Window<T> {
    fn default() -> Self {
        Self {
            samples: VecDeque::new(),
        }
    }
}

impl<T: Copy> Window<T> {
    fn push(&mut self, now: Instant, v: T, window: Duration) {
        self.samples.push_back((now, v));
        self.prune(now, window);
    }
    fn prune(&mut self, now: Instant, window: Duration) {
        while self
            .samples
            .front()
            .is_some_and(|(t, _)| now.saturating_duration_since(*t) > window)
        {
            self.samples.pop_front();
        }
    }
    fn values(&self) -> Vec<T> {
        self.samples.iter().map(|(_, v)| *v).collect()
    }
}

/// How one control step went, for the windowed counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StepMarks {
    /// Its command (published or not, in shadow) was late.
    pub missed: bool,
    /// It had a fresh state to solve for.
    pub with_state: bool,
    /// With a fresh state, it did not send a fresh solution: the previous plan's input or a hover.
    pub fallback: bool,
    /// Its solve failed or hit a limit.
    pub solver_failed: bool,
}

#[derive(Debug, Default)]
struct Windows {
    uplink: Window,
    execution: Window,
    downlink: Window,
    solve: Window,
    steps: Window<StepMarks>,
    /// Distance of each state from the reference, metres.
    tracking: Window,
}

/// The counters of [`status::Counters`], as Prometheus counters.
#[derive(Debug, Default)]
pub struct CounterSet {
    pub steps: Counter,
    pub deadline_misses: Counter,
    pub commands: Counter,
    pub states: Counter,
    pub stale_states: Counter,
    pub hover_commands: Counter,
    pub fallbacks: Counter,
    pub solver_failures: Counter,
    pub solve_overruns: Counter,
    pub references: Counter,
    pub latency_feedback: Counter,
    pub latency_feedback_unmatched: Counter,
    pub master_reregistrations: Counter,
    pub peer_registrations_restored: Counter,
    pub unsynchronised_stamps: Counter,
    pub foreign_commands: Counter,
    pub takeovers: Counter,
    pub yields: Counter,
    pub reclaims: Counter,
    pub fenced: Counter,
    pub failovers: Counter,
    pub stalls: Counter,
    pub resumes: Counter,
}

/// The controller's measurements.
#[derive(Debug)]
pub struct Telemetry {
    window: Duration,
    registry: Registry,
    uplink: Histogram,
    execution: Histogram,
    downlink: Histogram,
    solve: Histogram,
    iterations: Histogram,
    solver_status: Family<StatusLabel, Counter>,
    malformed: Family<TopicLabel, Counter>,
    non_finite: Family<TopicLabel, Counter>,
    malformed_total: AtomicU64,
    non_finite_total: AtomicU64,
    cpu_user: Gauge<f64, AtomicU64>,
    cpu_system: Gauge<f64, AtomicU64>,
    role: Gauge,
    term: Gauge,
    period: Gauge<f64, AtomicU64>,
    last_command_age: Gauge<f64, AtomicU64>,
    started: Instant,
    /// When the last command was published: nanoseconds after `started`, plus one (0: none yet).
    last_command: AtomicU64,
    handover_gap: Histogram,
    /// Counters since start.
    pub counters: CounterSet,
    windows: Mutex<Windows>,
    last: Mutex<(String, u32)>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Telemetry {
    /// Creates the metrics; `window` is the span of the JSON status's quantiles.
    pub fn new(window: Duration) -> Self {
        let delay = || Histogram::new(DELAY_BUCKETS.iter().copied());
        let mut t = Telemetry {
            window,
            registry: Registry::with_prefix("edge_mpc"),
            uplink: delay(),
            execution: delay(),
            downlink: delay(),
            solve: delay(),
            iterations: Histogram::new([1.0, 2.0, 3.0, 5.0, 8.0, 12.0, 20.0, 30.0, 50.0, 100.0]),
            solver_status: Family::default(),
            malformed: Family::default(),
            non_finite: Family::default(),
            malformed_total: AtomicU64::new(0),
            non_finite_total: AtomicU64::new(0),
            cpu_user: Gauge::default(),
            cpu_system: Gauge::default(),
            role: Gauge::default(),
            term: Gauge::default(),
            period: Gauge::default(),
            last_command_age: Gauge::default(),
            started: Instant::now(),
            last_command: AtomicU64::new(0),
            handover_gap: Histogram::new(GAP_BUCKETS.iter().copied()),
            counters: CounterSet::default(),
            windows: Mutex::default(),
            last: Mutex::new(("none".into(), 0)),
        };
        let r = &mut t.registry;
        for (name, help, histogram) in [
            ("uplink_delay", "d1: state arrival minus its header stamp", &t.uplink),
            (
                "execution_time",
                "d2: control step start to command publication",
                &t.execution,
            ),
            (
                "downlink_delay",
                "d3: command arrival at the UAV minus its header stamp (latency feedback)",
                &t.downlink,
            ),
            ("solve_time", "time of the solver alone, part of d2", &t.solve),
            (
                "handover_gap",
                "time between the previous commander's last command and this controller's first, at each takeover",
                &t.handover_gap,
            ),
        ] {
            r.register_with_unit(
                name,
                help,
                prometheus_client::registry::Unit::Seconds,
                histogram.clone(),
            );
        }
        r.register("solver_iterations", "solver iterations per step", t.iterations.clone());
        r.register("solver_status", "solves by how they ended", t.solver_status.clone());
        r.register(
            "malformed_messages",
            "messages that did not decode, dropped",
            t.malformed.clone(),
        );
        r.register(
            "non_finite_messages",
            "messages with NaN or infinite numbers, dropped",
            t.non_finite.clone(),
        );
        r.register_with_unit(
            "process_cpu_user",
            "user CPU time of the controller process",
            prometheus_client::registry::Unit::Seconds,
            t.cpu_user.clone(),
        );
        r.register_with_unit(
            "process_cpu_system",
            "system CPU time of the controller process",
            prometheus_client::registry::Unit::Seconds,
            t.cpu_system.clone(),
        );
        r.register(
            "role",
            "1 while the controller commands (active), 0 in shadow",
            t.role.clone(),
        );
        r.register(
            "term",
            "the highest handover term the controller has seen",
            t.term.clone(),
        );
        r.register_with_unit(
            "control_period",
            "the control period, 1 / mpc.rateHz",
            prometheus_client::registry::Unit::Seconds,
            t.period.clone(),
        );
        r.register_with_unit(
            "last_command_age",
            "time since this controller last published a command (since it started, if it has not), at the scrape",
            prometheus_client::registry::Unit::Seconds,
            t.last_command_age.clone(),
        );
        let c = &t.counters;
        for (name, help, counter) in [
            ("steps", "control steps", &c.steps),
            (
                "deadline_misses",
                "steps whose command went out after the step's deadline",
                &c.deadline_misses,
            ),
            ("commands", "commands published", &c.commands),
            ("states", "states accepted", &c.states),
            (
                "stale_states",
                "steps that found the state stale or absent and hovered",
                &c.stale_states,
            ),
            ("hover_commands", "steps that commanded a hover", &c.hover_commands),
            (
                "fallbacks",
                "steps that sent the previous plan's next input",
                &c.fallbacks,
            ),
            (
                "solver_failures",
                "solves that failed or hit the time limit",
                &c.solver_failures,
            ),
            (
                "solve_overruns",
                "solves longer than the solve budget",
                &c.solve_overruns,
            ),
            ("references", "reference messages accepted", &c.references),
            (
                "latency_feedback",
                "latency feedback messages accepted",
                &c.latency_feedback,
            ),
            (
                "latency_feedback_unmatched",
                "latency feedback for unknown commands, ignored",
                &c.latency_feedback_unmatched,
            ),
            (
                "master_reregistrations",
                "registrations again after a master restart",
                &c.master_reregistrations,
            ),
            (
                "peer_registrations_restored",
                "registrations made again on behalf of linked peers after master restarts",
                &c.peer_registrations_restored,
            ),
            (
                "unsynchronised_stamps",
                "states whose stamp is unset or off the controller's clock by more than a second",
                &c.unsynchronised_stamps,
            ),
            (
                "foreign_commands",
                "commands on the command topic that this controller did not send",
                &c.foreign_commands,
            ),
            ("takeovers", "handovers in which it took command", &c.takeovers),
            ("yields", "handovers in which it gave command up", &c.yields),
            (
                "reclaims",
                "times it took command back after yielding, the incoming controller silent",
                &c.reclaims,
            ),
            (
                "fenced",
                "times it stopped commanding on seeing a later command of another controller",
                &c.fenced,
            ),
            (
                "failovers",
                "times it took command as the armed standby, the command topic silent",
                &c.failovers,
            ),
            (
                "resumes",
                "times it took command back by itself after its container restarted",
                &c.resumes,
            ),
            (
                "stalls",
                "times it commanded, stalled for more than 3 periods, and listened before publishing again",
                &c.stalls,
            ),
        ] {
            r.register(name, help, counter.clone());
        }
        t
    }

    fn push(&self, now: Instant, f: impl FnOnce(&mut Windows) -> &mut Window, v: f64) {
        let mut w = lock(&self.windows);
        f(&mut w).push(now, v, self.window);
    }

    /// Records d1 of an accepted state.
    pub fn uplink(&self, now: Instant, seconds: f64) {
        self.uplink.observe(seconds.max(0.0));
        self.push(now, |w| &mut w.uplink, seconds);
    }

    /// Records d3 from a latency feedback message.
    pub fn downlink(&self, now: Instant, seconds: f64) {
        self.downlink.observe(seconds.max(0.0));
        self.push(now, |w| &mut w.downlink, seconds);
        self.counters.latency_feedback.inc();
    }

    /// Records the distance of an accepted state from the reference at its stamp.
    pub fn tracking_error(&self, now: Instant, metres: f64) {
        self.push(now, |w| &mut w.tracking, metres);
    }

    /// Sets the role (`active`: 1) and the term.
    pub fn set_role(&self, active: bool, term: u64) {
        self.role.set(i64::from(active));
        self.term.set(i64::try_from(term).unwrap_or(i64::MAX));
    }

    /// Sets the control period.
    pub fn set_period(&self, period: Duration) {
        self.period.set(period.as_secs_f64());
    }

    /// Counts a command published at `at`.
    pub fn command_published(&self, at: Instant) {
        self.counters.commands.inc();
        let nanos = u64::try_from(at.saturating_duration_since(self.started).as_nanos()).unwrap_or(u64::MAX - 1);
        self.last_command.store(nanos + 1, Ordering::Relaxed);
    }

    /// Time from the last command this controller published (from its start, if none) to `now`.
    pub fn command_age(&self, now: Instant) -> Duration {
        let last = match self.last_command.load(Ordering::Relaxed) {
            0 => self.started,
            n => self.started + Duration::from_nanos(n - 1),
        };
        now.saturating_duration_since(last)
    }

    /// Records the command gap of a takeover.
    pub fn handover_gap(&self, seconds: f64) {
        self.handover_gap.observe(seconds.max(0.0));
    }

    /// Records a step: d2, how it went, and the solve.
    pub fn step(&self, now: Instant, execution: f64, marks: StepMarks, solve: Option<(f64, u32, &'static str)>) {
        self.execution.observe(execution);
        self.counters.steps.inc();
        if marks.missed {
            self.counters.deadline_misses.inc();
        }
        let mut w = lock(&self.windows);
        w.execution.push(now, execution, self.window);
        w.steps.push(now, marks, self.window);
        if let Some((seconds, iterations, status)) = solve {
            self.solve.observe(seconds);
            self.iterations.observe(f64::from(iterations));
            w.solve.push(now, seconds, self.window);
            drop(w);
            self.solver_status
                .get_or_create(&StatusLabel { status: status.into() })
                .inc();
            *lock(&self.last) = (status.into(), iterations);
        }
    }

    /// Counts a message that did not decode.
    pub fn malformed(&self, topic: &str) {
        self.malformed.get_or_create(&TopicLabel { topic: topic.into() }).inc();
        self.malformed_total.fetch_add(1, Ordering::Relaxed);
    }

    /// Counts a message with non-finite numbers.
    pub fn non_finite(&self, topic: &str) {
        self.non_finite.get_or_create(&TopicLabel { topic: topic.into() }).inc();
        self.non_finite_total.fetch_add(1, Ordering::Relaxed);
    }

    /// The Prometheus text exposition.
    pub fn prometheus_text(&self) -> String {
        let cpu = cpu_time();
        self.cpu_user.set(cpu.user_seconds);
        self.cpu_system.set(cpu.system_seconds);
        self.last_command_age
            .set(self.command_age(Instant::now()).as_secs_f64());
        let mut out = String::new();
        if prometheus_client::encoding::text::encode(&mut out, &self.registry).is_err() {
            out.clear();
        }
        out
    }

    /// The JSON status at `now`; the caller fills the link and identity fields.
    pub fn report(&self, now: Instant) -> StatusReport {
        let mut guard = lock(&self.windows);
        let w = &mut *guard;
        let window = self.window;
        for win in [
            &mut w.uplink,
            &mut w.execution,
            &mut w.downlink,
            &mut w.solve,
            &mut w.tracking,
        ] {
            win.prune(now, window);
        }
        w.steps.prune(now, window);
        let steps = w.steps.samples.len() as u64;
        let count = |f: fn(&StepMarks) -> bool| w.steps.samples.iter().filter(|(_, m)| f(m)).count() as u64;
        let misses = count(|m| m.missed);
        let fallbacks = count(|m| m.fallback);
        let solver_failures = count(|m| m.solver_failed);
        let with_state = count(|m| m.with_state);
        let ratio = |n: u64| if steps == 0 { 0.0 } else { n as f64 / steps as f64 };
        let quality_ratio = |n: u64| {
            if with_state == 0 {
                0.0
            } else {
                n as f64 / with_state as f64
            }
        };
        // Copied under the lock the control thread takes for every step; sorted for the
        // quantiles after it is released.
        let tracking = w.tracking.values();
        let delays = [&w.uplink, &w.execution, &w.downlink, &w.solve].map(Window::values);
        drop(guard);
        let quality = Quality {
            steps_with_state: with_state,
            tracking_error: DistanceSummary::from_metres(&tracking),
            fallbacks,
            fallback_ratio: quality_ratio(fallbacks),
            solver_failures,
            solver_failure_ratio: quality_ratio(solver_failures),
        };
        let [uplink, execution, downlink, solve] = delays.map(|v| DelaySummary::from_seconds(&v));
        let c = &self.counters;
        let (last_status, last_iterations) = lock(&self.last).clone();
        StatusReport {
            window_seconds: window.as_secs_f64(),
            uplink,
            execution,
            downlink,
            solve,
            steps,
            deadline_misses: misses,
            deadline_miss_ratio: ratio(misses),
            quality,
            solver: status::SolverSummary {
                last_status,
                last_iterations,
            },
            cpu: cpu_time(),
            counters: status::Counters {
                steps_total: c.steps.get(),
                deadline_misses_total: c.deadline_misses.get(),
                commands_total: c.commands.get(),
                states_total: c.states.get(),
                stale_states_total: c.stale_states.get(),
                hover_commands_total: c.hover_commands.get(),
                fallbacks_total: c.fallbacks.get(),
                solver_failures_total: c.solver_failures.get(),
                solve_overruns_total: c.solve_overruns.get(),
                malformed_messages_total: self.malformed_total.load(Ordering::Relaxed),
                non_finite_messages_total: self.non_finite_total.load(Ordering::Relaxed),
                references_total: c.references.get(),
                latency_feedback_total: c.latency_feedback.get(),
                latency_feedback_unmatched_total: c.latency_feedback_unmatched.get(),
                master_reregistrations_total: c.master_reregistrations.get(),
                peer_registrations_restored_total: c.peer_registrations_restored.get(),
                unsynchronised_stamps_total: c.unsynchronised_stamps.get(),
                foreign_commands_total: c.foreign_commands.get(),
                takeovers_total: c.takeovers.get(),
                yields_total: c.yields.get(),
                reclaims_total: c.reclaims.get(),
                fenced_total: c.fenced.get(),
                failovers_total: c.failovers.get(),
                stalls_total: c.stalls.get(),
                resumes_total: c.resumes.get(),
            },
            ..StatusReport::default()
        }
    }
}

/// User and system CPU time of this process, from `/proc/self/stat` (in USER_HZ = 100 ticks).
pub fn cpu_time() -> CpuTime {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    parse_proc_stat(&stat).unwrap_or_default()
}

/// Parses `utime` and `stime` (fields 14 and 15) of a `/proc/<pid>/stat` line.
pub fn parse_proc_stat(stat: &str) -> Option<CpuTime> {
    // The command name (field 2) may hold spaces and parentheses: split after the last ')'.
    let rest = &stat[stat.rfind(')')? + 1..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|f| f.parse::<u64>().ok())
            .map(|t| t as f64 / 100.0)
    };
    Some(CpuTime {
        user_seconds: ticks(11)?,
        system_seconds: ticks(12)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_quantiles_forget_old_samples() {
        let t = Telemetry::new(Duration::from_secs(10));
        let t0 = Instant::now();
        t.uplink(t0, 0.100);
        for i in 1..=100 {
            t.uplink(t0 + Duration::from_secs(5), f64::from(i) * 1e-3);
        }
        t.counters.states.inc_by(101);
        let r = t.report(t0 + Duration::from_secs(5));
        assert_eq!(r.uplink.samples, 101);
        assert_eq!(r.uplink.max_ms, Some(100.0));
        let r = t.report(t0 + Duration::from_secs(11));
        assert_eq!(r.uplink.samples, 100);
        assert_eq!(r.uplink.p50_ms, Some(50.0));
        assert_eq!(r.uplink.p99_ms, Some(99.0));
        assert_eq!(r.counters.states_total, 101);
    }

    #[test]
    fn deadline_miss_ratio_and_prometheus_agree() {
        let t = Telemetry::new(Duration::from_secs(10));
        let now = Instant::now();
        for i in 0..10 {
            // Step 0 had no state: not a sample of the quality ratios.
            let marks = StepMarks {
                missed: i == 3,
                with_state: i != 0,
                fallback: i >= 8,
                solver_failed: i == 9,
            };
            t.step(now, 0.001, marks, Some((0.0005, 4, "solved")));
        }
        t.tracking_error(now, 0.02);
        t.tracking_error(now, 0.01);
        t.set_role(true, 3);
        t.handover_gap(0.0101);
        t.malformed("/odom");
        let r = t.report(now);
        assert_eq!((r.steps, r.deadline_misses, r.deadline_miss_ratio), (10, 1, 0.1));
        let q = &r.quality;
        assert_eq!(
            (
                q.steps_with_state,
                q.fallbacks,
                q.fallback_ratio,
                q.solver_failures,
                q.solver_failure_ratio
            ),
            (9, 2, 2.0 / 9.0, 1, 1.0 / 9.0)
        );
        assert_eq!(
            (q.tracking_error.samples, q.tracking_error.p50_m, q.tracking_error.max_m),
            (2, Some(0.01), Some(0.02))
        );
        assert_eq!(r.solver.last_iterations, 4);
        assert_eq!(r.counters.malformed_messages_total, 1);
        let text = t.prometheus_text();
        assert!(text.contains("edge_mpc_execution_time_seconds_count 10"), "{text}");
        assert!(text.contains("edge_mpc_deadline_misses_total 1"), "{text}");
        assert!(
            text.contains("edge_mpc_solver_status_total{status=\"solved\"} 10"),
            "{text}"
        );
        assert!(
            text.contains("edge_mpc_malformed_messages_total{topic=\"/odom\"} 1"),
            "{text}"
        );
        assert!(text.contains("edge_mpc_process_cpu_user_seconds"), "{text}");
        assert!(
            text.contains("edge_mpc_role 1") && text.contains("edge_mpc_term 3"),
            "{text}"
        );
        assert!(text.contains("edge_mpc_handover_gap_seconds_count 1"), "{text}");
        assert!(text.contains("edge_mpc_reclaims_total 0"), "{text}");
    }

    #[test]
    fn command_age_counts_from_the_last_command() {
        let t = Telemetry::new(Duration::from_secs(10));
        t.set_period(Duration::from_millis(10));
        let start = t.started;
        // None yet: from the start.
        assert_eq!(
            t.command_age(start + Duration::from_millis(30)),
            Duration::from_millis(30)
        );
        t.command_published(start + Duration::from_millis(100));
        t.command_published(start + Duration::from_millis(110));
        assert_eq!(
            t.command_age(start + Duration::from_millis(150)),
            Duration::from_millis(40)
        );
        // A clock read before the command: no negative age.
        assert_eq!(t.command_age(start), Duration::ZERO);
        let text = t.prometheus_text();
        assert!(text.contains("edge_mpc_commands_total 2"), "{text}");
        assert!(text.contains("edge_mpc_control_period_seconds 0.01"), "{text}");
        let age: f64 = text
            .lines()
            .find_map(|l| l.strip_prefix("edge_mpc_last_command_age_seconds "))
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("no command age in {text}"));
        // The scrape is now, at least as late as the second command.
        let elapsed = t.started.elapsed().as_secs_f64();
        assert!((0.0..=elapsed).contains(&age), "{age} {elapsed}");
    }

    #[test]
    fn proc_stat_parses() {
        let line = "42 (a b) c) S 1 42 42 0 -1 4194560 1000 0 0 0 250 37 0 0 20 0 4 0 100 0 0";
        assert_eq!(
            parse_proc_stat(line),
            Some(CpuTime {
                user_seconds: 2.5,
                system_seconds: 0.37
            })
        );
        assert!(cpu_time().user_seconds >= 0.0);
    }
}
