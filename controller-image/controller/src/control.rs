//! The control step, free of I/O: odometry to MPC state, reference to horizon, the
//! law's input to a RotorS command, and the decisions (stale state, fallback, hover).

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use crate::law::{ControlLaw, Input, State};
use edge_mpc_ros::msgs::{MultiDofTrajectory, Odometry, PoseStamped, RollPitchYawrateThrust};
use edge_mpc_ros::wire::Time;

/// Gain of the yaw-holding command: yaw rate per radian of yaw error, 1/s.
pub const YAW_GAIN: f64 = 1.5;
/// Largest yaw rate commanded, rad/s.
pub const MAX_YAW_RATE: f64 = 1.0;

/// Roll, pitch and yaw (z-y'-x'') of a quaternion `[x, y, z, w]`.
pub fn quat_to_rpy(q: [f64; 4]) -> [f64; 3] {
    let [x, y, z, w] = q;
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [roll, pitch, yaw]
}

/// Rotates `v` by the unit quaternion `q` (body to world).
pub fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let n = (q.iter().map(|c| c * c).sum::<f64>()).sqrt();
    let [x, y, z, w] = q.map(|c| c / n);
    // v' = v + 2w (u x v) + 2 u x (u x v), u = (x, y, z)
    let u = [x, y, z];
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let t = cross(u, v).map(|c| 2.0 * c);
    let ut = cross(u, t);
    [
        v[0] + w * t[0] + ut[0],
        v[1] + w * t[1] + ut[1],
        v[2] + w * t[2] + ut[2],
    ]
}

/// Wraps an angle to (-pi, pi].
pub fn wrap(a: f64) -> f64 {
    let r = (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    if r <= -std::f64::consts::PI {
        r + std::f64::consts::TAU
    } else {
        r
    }
}

/// A state of the UAV as the MPC sees it, with its yaw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UavState {
    /// The MPC state: world-frame position and velocity, roll and pitch in the yaw-free frame.
    pub x: State,
    /// Heading, rad.
    pub yaw: f64,
}

/// Converts RotorS odometry (body-frame twist) into the MPC's state.
pub fn odometry_to_state(odom: &Odometry) -> UavState {
    let q = odom.orientation;
    let v = rotate(q, odom.linear);
    let [roll_b, pitch_b, yaw] = quat_to_rpy(q);
    let (s, c) = yaw.sin_cos();
    // Roll and pitch about the heading frame's axes, expressed in the yaw-free world frame.
    let pitch_w = pitch_b * c + roll_b * s;
    let roll_w = roll_b * c - pitch_b * s;
    let p = odom.position;
    UavState {
        x: [p[0], p[1], p[2], v[0], v[1], v[2], roll_w, pitch_w],
        yaw,
    }
}

/// The RotorS command for an input: roll and pitch rotated into the heading frame,
/// thrust in newtons, yaw held at `yaw_ref` by a rate command.
pub fn command(input: &Input, yaw: f64, yaw_ref: f64, mass_kg: f64) -> RollPitchYawrateThrust {
    let (s, c) = yaw.sin_cos();
    let [thrust, roll_w, pitch_w] = *input;
    RollPitchYawrateThrust {
        roll: pitch_w * s + roll_w * c,
        pitch: pitch_w * c - roll_w * s,
        yaw_rate: (YAW_GAIN * wrap(yaw_ref - yaw)).clamp(-MAX_YAW_RATE, MAX_YAW_RATE),
        thrust: [0.0, 0.0, mass_kg * thrust],
        ..RollPitchYawrateThrust::default()
    }
}

/// The input behind a RotorS command, the inverse of [`command`]: thrust in m/s^2
/// (newtons over the mass), roll and pitch rotated back from the heading frame at `yaw`
/// into the yaw-free frame. (The yaw rate is not part of the input.)
pub fn input_of(cmd: &RollPitchYawrateThrust, yaw: f64, mass_kg: f64) -> Input {
    let (s, c) = yaw.sin_cos();
    [
        cmd.thrust[2] / mass_kg,
        cmd.roll * c - cmd.pitch * s,
        cmd.roll * s + cmd.pitch * c,
    ]
}

/// Where the reference comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum Reference {
    /// Nothing received yet: hold the first state's position and yaw.
    Hold { position: [f64; 3], yaw: f64 },
    /// A `PoseStamped` setpoint.
    Setpoint { position: [f64; 3], yaw: f64 },
    /// A `MultiDOFJointTrajectory`: points (time, position, velocity, yaw), time in ns since the epoch.
    Trajectory {
        points: Vec<(i64, [f64; 3], [f64; 3], f64)>,
    },
}

impl Reference {
    /// The reference of a setpoint message.
    pub fn from_setpoint(m: &PoseStamped) -> Self {
        Reference::Setpoint {
            position: m.position,
            yaw: quat_to_rpy(m.orientation)[2],
        }
    }

    /// The reference of a trajectory message (first joint of each point); `None` when it has no usable point.
    /// `received` stands in for an unset `header.stamp`.
    pub fn from_trajectory(m: &MultiDofTrajectory, received: Time) -> Option<Self> {
        let start = if m.header.stamp.is_zero() {
            received
        } else {
            m.header.stamp
        }
        .as_nanos();
        let points: Vec<_> = m
            .points
            .iter()
            .filter_map(|p| {
                let (t, q) = p.transforms.first()?;
                let v = p.velocities.first().map(|(l, _)| *l).unwrap_or([0.0; 3]);
                Some((start + p.time_from_start_ns, *t, v, quat_to_rpy(*q)[2]))
            })
            .collect();
        (!points.is_empty()).then_some(Reference::Trajectory { points })
    }

    /// Position, velocity and yaw wanted at `t_ns` (linear interpolation, held at the ends).
    pub fn at(&self, t_ns: i64) -> ([f64; 3], [f64; 3], f64) {
        match self {
            Reference::Hold { position, yaw } | Reference::Setpoint { position, yaw } => (*position, [0.0; 3], *yaw),
            Reference::Trajectory { points } => {
                let i = points.partition_point(|p| p.0 <= t_ns);
                if i == 0 {
                    let p = &points[0];
                    return (p.1, if points.len() == 1 { [0.0; 3] } else { p.2 }, p.3);
                }
                if i == points.len() {
                    let p = &points[i - 1];
                    return (p.1, [0.0; 3], p.3);
                }
                let (a, b) = (&points[i - 1], &points[i]);
                let s = (t_ns - a.0) as f64 / (b.0 - a.0).max(1) as f64;
                let lerp = |x: [f64; 3], y: [f64; 3]| [0, 1, 2].map(|k| x[k] + s * (y[k] - x[k]));
                (lerp(a.1, b.1), lerp(a.2, b.2), a.3 + s * wrap(b.3 - a.3))
            }
        }
    }

    /// Fills `out` with N + 1 states from `t0_ns` on, `step` seconds apart.
    pub fn horizon(&self, t0_ns: i64, step: f64, n: usize, out: &mut Vec<State>) {
        out.clear();
        for k in 0..=n {
            let (p, v, _) = self.at(t0_ns + (k as f64 * step * 1e9) as i64);
            out.push([p[0], p[1], p[2], v[0], v[1], v[2], 0.0, 0.0]);
        }
    }
}

/// The newest state and when it arrived.
#[derive(Debug, Clone, Copy)]
pub struct StateSample {
    pub state: UavState,
    /// `header.stamp` of the odometry.
    pub stamp: Time,
    /// When it arrived (wall clock).
    pub received: Time,
    /// When it arrived (monotonic).
    pub arrived: Instant,
}

/// Why a step commanded what it did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepKind {
    /// The law's fresh input.
    Solved,
    /// The previous plan's next input, because the solve failed or overran.
    Fallback,
    /// Hover, because the state was stale or absent.
    HoverStale,
    /// Hover, because no usable input existed (non-finite, or no plan to fall back on).
    HoverNoInput,
}

/// The outcome of one step.
#[derive(Debug, Clone)]
pub struct StepResult {
    pub kind: StepKind,
    /// The command (header left for the publisher to fill).
    pub command: RollPitchYawrateThrust,
    /// The input behind the command.
    pub input: Input,
    /// The solver's status label, `none` when no solve ran, `error` when the law refused.
    pub status: &'static str,
    pub iterations: u32,
    pub solve_time: Option<Duration>,
    /// The solve failed (error or a non-solved status).
    pub solver_failed: bool,
    /// The solve took longer than the budget.
    pub overrun: bool,
}

/// Settings of the step.
#[derive(Debug, Clone)]
pub struct StepSettings {
    pub mass_kg: f64,
    pub stale_after: Duration,
    pub solve_budget: Duration,
    pub delay_compensation: bool,
}

/// The control step with its memory: the law, the sent inputs, the reference.
pub struct Controller {
    law: Box<dyn ControlLaw>,
    settings: StepSettings,
    reference_buf: Vec<State>,
    /// Inputs sent, with their wall-clock time in ns, newest last (for delay compensation).
    sent: VecDeque<(i64, Input)>,
    was_stale: bool,
    /// In shadow its inputs are not sent: they stay out of `sent`.
    publishing: bool,
}

impl std::fmt::Debug for Controller {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Controller")
            .field("law", &self.law.name())
            .field("settings", &self.settings)
            .finish()
    }
}

impl Controller {
    pub fn new(law: Box<dyn ControlLaw>, settings: StepSettings) -> Self {
        let n = law.horizon();
        Self {
            law,
            settings,
            reference_buf: Vec::with_capacity(n + 1),
            sent: VecDeque::with_capacity(256),
            was_stale: true,
            publishing: true,
        }
    }

    /// Whether the next steps' inputs are sent (`active`) or not (`shadow`).
    pub fn set_publishing(&mut self, publishing: bool) {
        self.publishing = publishing;
    }

    /// The input actually applied since `stamp_ns` (another controller's command, seen on
    /// the command topic or handed over): the law's last input (input-rate limits) and
    /// the input history of the delay compensation take it instead of this controller's own.
    pub fn applied(&mut self, stamp_ns: i64, input: Input) {
        self.law.set_last_input(input);
        if self.sent.back().is_none_or(|(t, _)| *t < stamp_ns) {
            self.sent.push_back((stamp_ns, input));
        }
        self.prune_sent(stamp_ns);
    }

    fn prune_sent(&mut self, now_ns: i64) {
        while self.sent.front().is_some_and(|(t, _)| now_ns - t > 1_000_000_000) || self.sent.len() > 2048 {
            self.sent.pop_front();
        }
    }

    /// The inputs sent (or applied), with their wall-clock time in ns, oldest first.
    pub fn input_history(&self) -> impl Iterator<Item = &(i64, Input)> {
        self.sent.iter()
    }

    /// The hover command.
    pub fn hover_command(&self, yaw: f64) -> RollPitchYawrateThrust {
        command(&self.law.hover_input(), yaw, yaw, self.settings.mass_kg)
    }

    /// One control step at `now` (monotonic) / `now_wall`, from the newest state, towards
    /// `reference`. `expected_downlink` (s) is added to the prediction when delay compensation is on.
    pub fn step(
        &mut self,
        state: Option<&StateSample>,
        reference: &Reference,
        now: Instant,
        now_wall: Time,
        expected_downlink: f64,
    ) -> StepResult {
        let fresh = state.filter(|s| now.saturating_duration_since(s.arrived) <= self.settings.stale_after);
        let Some(sample) = fresh else {
            if !self.was_stale {
                self.law.reset();
            }
            self.was_stale = true;
            let hover = self.law.hover_input();
            let yaw = state.map(|s| s.state.yaw).unwrap_or(0.0);
            return self.finish(
                StepKind::HoverStale,
                hover,
                yaw,
                yaw,
                "none",
                0,
                None,
                false,
                false,
                now_wall,
            );
        };
        self.was_stale = false;
        let yaw = sample.state.yaw;
        let (x0, t0) = if self.settings.delay_compensation {
            let age = now_wall.seconds_since(sample.stamp).max(0.0);
            let delay = (age + expected_downlink.max(0.0)).min(1.0);
            let stamp_ns = sample.stamp.as_nanos();
            let inputs: Vec<(f64, Input)> = self
                .sent
                .iter()
                .map(|(t, u)| ((t - stamp_ns) as f64 * 1e-9, *u))
                .collect();
            (
                self.law.predict(&sample.state.x, delay, &inputs),
                stamp_ns + (delay * 1e9) as i64,
            )
        } else {
            (sample.state.x, sample.stamp.as_nanos())
        };
        let n = self.law.horizon();
        reference.horizon(t0, self.law.step_seconds(), n, &mut self.reference_buf);
        let (_, _, yaw_ref) = reference.at(t0);
        match self.law.step(&x0, &self.reference_buf) {
            Ok(out) => {
                let overrun = out.solve_time > self.settings.solve_budget;
                let finite = out.input.iter().all(|v| v.is_finite());
                let (kind, input) = if !finite {
                    (StepKind::HoverNoInput, self.law.hover_input())
                } else if out.plan_used {
                    (StepKind::Fallback, out.input)
                } else if out.failed {
                    // The law did not fall back itself: take its plan's next input if it has one.
                    match self.law.planned_input(1) {
                        Some(u) if u.iter().all(|v| v.is_finite()) => (StepKind::Fallback, u),
                        _ => (StepKind::HoverNoInput, self.law.hover_input()),
                    }
                } else {
                    // Solved, even if late: the fresh input beats the old plan's. (The MPC stops
                    // at its budget itself, reports `time_limit` and falls back to its plan.)
                    (StepKind::Solved, out.input)
                };
                if kind != StepKind::Solved {
                    self.law.set_last_input(input);
                }
                let failed = out.failed || !finite;
                self.finish(
                    kind,
                    input,
                    yaw,
                    yaw_ref,
                    out.status,
                    out.iterations,
                    Some(out.solve_time),
                    failed,
                    overrun,
                    now_wall,
                )
            }
            Err(_) => {
                let (kind, input) = match self.law.planned_input(1) {
                    Some(u) if u.iter().all(|v| v.is_finite()) => (StepKind::Fallback, u),
                    _ => (StepKind::HoverNoInput, self.law.hover_input()),
                };
                self.law.set_last_input(input);
                self.finish(kind, input, yaw, yaw_ref, "error", 0, None, true, false, now_wall)
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn finish(
        &mut self,
        kind: StepKind,
        input: Input,
        yaw: f64,
        yaw_ref: f64,
        status: &'static str,
        iterations: u32,
        solve_time: Option<Duration>,
        solver_failed: bool,
        overrun: bool,
        now_wall: Time,
    ) -> StepResult {
        let now_ns = now_wall.as_nanos();
        if self.publishing {
            self.sent.push_back((now_ns, input));
        }
        self.prune_sent(now_ns);
        let command = command(&input, yaw, yaw_ref, self.settings.mass_kg);
        StepResult {
            kind,
            command,
            input,
            status,
            iterations,
            solve_time,
            solver_failed,
            overrun,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::law::{LawOutput, PdLaw};
    use edge_mpc_config::MpcParams;
    use std::f64::consts::FRAC_PI_2;

    fn yaw_quat(yaw: f64) -> [f64; 4] {
        [0.0, 0.0, (yaw / 2.0).sin(), (yaw / 2.0).cos()]
    }

    #[test]
    fn body_twist_is_rotated_into_the_world() {
        let odom = Odometry {
            orientation: yaw_quat(FRAC_PI_2),
            linear: [1.0, 0.0, 0.0],
            ..Odometry::default()
        };
        let s = odometry_to_state(&odom);
        assert!((s.x[3]).abs() < 1e-12 && (s.x[4] - 1.0).abs() < 1e-12, "{:?}", s.x);
        assert!((s.yaw - FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn angles_round_trip_through_the_heading_frame() {
        // A command built at some yaw, flown as body roll/pitch, reads back as the same world angles.
        for yaw in [0.0, 0.7, -2.0, 3.0] {
            let cmd = command(&[9.81, 0.1, -0.05], yaw, yaw, 0.716);
            let (sr, cr) = (cmd.roll / 2.0).sin_cos();
            let (sp, cp) = (cmd.pitch / 2.0).sin_cos();
            let (sy, cy) = (yaw / 2.0).sin_cos();
            let q = [
                sr * cp * cy - cr * sp * sy,
                cr * sp * cy + sr * cp * sy,
                cr * cp * sy - sr * sp * cy,
                cr * cp * cy + sr * sp * sy,
            ];
            let s = odometry_to_state(&Odometry {
                orientation: q,
                ..Odometry::default()
            });
            assert!(
                (s.x[6] - 0.1).abs() < 1e-9 && (s.x[7] + 0.05).abs() < 1e-9,
                "yaw {yaw}: {:?}",
                s.x
            );
        }
    }

    #[test]
    fn input_of_inverts_command_at_any_yaw() {
        for yaw in [0.0, 0.7, -2.0, 3.0, FRAC_PI_2] {
            for u in [[9.81, 0.1, -0.05], [12.0, -0.3, 0.2], [5.0, 0.0, 0.0]] {
                let back = input_of(&command(&u, yaw, yaw + 0.3, 0.716), yaw, 0.716);
                assert!(
                    back.iter().zip(u).all(|(a, b)| (a - b).abs() < 1e-12),
                    "yaw {yaw}: {u:?} -> {back:?}"
                );
            }
        }
    }

    #[test]
    fn a_shadow_step_keeps_the_applied_input_not_its_own() {
        let seen = std::sync::Arc::new(std::sync::Mutex::new(None));
        let mut c = Controller::new(Box::new(Recorder(seen, PdLaw::new(&MpcParams::default()))), settings());
        let now = Instant::now();
        let wall = Time::now();
        let s = sample(now, wall, [0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let hold = Reference::Hold {
            position: [0.0, 0.0, 1.0],
            yaw: 0.0,
        };
        c.set_publishing(false);
        let applied = [9.0, 0.01, 0.02];
        c.applied(wall.as_nanos() - 5_000_000, applied);
        let r = c.step(Some(&s), &hold, now, wall, 0.0);
        assert_ne!(r.input, applied, "it computes its own input");
        let history: Vec<_> = c.input_history().copied().collect();
        assert_eq!(
            history,
            vec![(wall.as_nanos() - 5_000_000, applied)],
            "but only the applied one is history"
        );
        assert_eq!(
            c.law.planned_input(1),
            Some(r.input),
            "the PD law keeps its step's input..."
        );
        c.applied(wall.as_nanos() - 5_000_000, applied);
        assert_eq!(
            c.law.planned_input(1),
            Some(applied),
            "...until the applied one is set again"
        );
        assert_eq!(c.input_history().count(), 1, "the same command once");
        c.set_publishing(true);
        let r = c.step(Some(&s), &hold, now, wall, 0.0);
        assert_eq!(c.input_history().last().map(|h| h.1), Some(r.input));
    }

    #[test]
    fn thrust_is_in_newtons_and_yaw_is_held() {
        let cmd = command(&[10.0, 0.0, 0.0], 0.2, 0.0, 0.716);
        assert!((cmd.thrust[2] - 7.16).abs() < 1e-12);
        assert!((cmd.yaw_rate + YAW_GAIN * 0.2).abs() < 1e-12);
        assert_eq!(
            command(&[10.0, 0.0, 0.0], 3.0, -3.0, 1.0).yaw_rate,
            (YAW_GAIN * wrap(-6.0)).clamp(-1.0, 1.0)
        );
        assert!(
            command(&[10.0, 0.0, 0.0], 3.1, -3.1, 1.0).yaw_rate > 0.0,
            "the short way round"
        );
    }

    #[test]
    fn trajectory_interpolates_and_holds_its_ends() {
        let r = Reference::Trajectory {
            points: vec![
                (0, [0.0; 3], [1.0, 0.0, 0.0], 0.0),
                (1_000_000_000, [1.0, 0.0, 0.0], [1.0, 0.0, 0.0], 0.0),
            ],
        };
        assert_eq!(r.at(500_000_000).0, [0.5, 0.0, 0.0]);
        assert_eq!(r.at(5_000_000_000), ([1.0, 0.0, 0.0], [0.0; 3], 0.0));
        let mut out = vec![];
        r.horizon(0, 0.25, 4, &mut out);
        assert_eq!(out.len(), 5);
        assert_eq!(out[2][0], 0.5);
    }

    fn settings() -> StepSettings {
        StepSettings {
            mass_kg: 0.716,
            stale_after: Duration::from_millis(100),
            solve_budget: Duration::from_millis(8),
            delay_compensation: true,
        }
    }

    fn sample(now: Instant, wall: Time, x: State) -> StateSample {
        StateSample {
            state: UavState { x, yaw: 0.0 },
            stamp: wall,
            received: wall,
            arrived: now,
        }
    }

    #[test]
    fn stale_or_missing_state_commands_hover() {
        let mut c = Controller::new(Box::new(PdLaw::new(&MpcParams::default())), settings());
        let now = Instant::now();
        let wall = Time::now();
        let hold = Reference::Hold {
            position: [0.0, 0.0, 1.0],
            yaw: 0.0,
        };
        let r = c.step(None, &hold, now, wall, 0.0);
        assert_eq!(r.kind, StepKind::HoverStale);
        assert!((r.command.thrust[2] - 0.716 * 9.81).abs() < 1e-9);
        let old = sample(now, wall, [0.0; 8]);
        let r = c.step(Some(&old), &hold, now + Duration::from_millis(101), wall, 0.0);
        assert_eq!(r.kind, StepKind::HoverStale);
        let r = c.step(Some(&old), &hold, now + Duration::from_millis(50), wall, 0.0);
        assert_eq!(r.kind, StepKind::Solved);
        assert!(r.command.thrust[2] > 0.716 * 9.81, "climbs to the reference");
    }

    /// A law that fails on demand, to exercise the fallback.
    struct Flaky {
        fail: bool,
        plan: Option<Input>,
        slow: bool,
    }

    impl ControlLaw for Flaky {
        fn name(&self) -> &'static str {
            "flaky"
        }
        fn horizon(&self) -> usize {
            3
        }
        fn step_seconds(&self) -> f64 {
            0.01
        }
        fn step(&mut self, _: &State, _: &[State]) -> Result<LawOutput, String> {
            if self.fail {
                return Err("broken".into());
            }
            let solve_time = if self.slow {
                Duration::from_secs(1)
            } else {
                Duration::ZERO
            };
            Ok(LawOutput {
                input: [11.0, 0.0, 0.0],
                status: "solved",
                failed: false,
                iterations: 4,
                solve_time,
                plan_used: false,
            })
        }
        fn planned_input(&self, _: usize) -> Option<Input> {
            self.plan
        }
        fn hover_input(&self) -> Input {
            [9.81, 0.0, 0.0]
        }
        fn set_last_input(&mut self, _: Input) {}
        fn predict(&self, x: &State, _: f64, _: &[(f64, Input)]) -> State {
            *x
        }
        fn reset(&mut self) {}
    }

    /// A law that records the state it was asked to control.
    struct Recorder(std::sync::Arc<std::sync::Mutex<Option<State>>>, PdLaw);

    impl ControlLaw for Recorder {
        fn name(&self) -> &'static str {
            "recorder"
        }
        fn horizon(&self) -> usize {
            self.1.horizon()
        }
        fn step_seconds(&self) -> f64 {
            self.1.step_seconds()
        }
        fn step(&mut self, x0: &State, r: &[State]) -> Result<LawOutput, String> {
            *self.0.lock().unwrap_or_else(|p| p.into_inner()) = Some(*x0);
            self.1.step(x0, r)
        }
        fn planned_input(&self, k: usize) -> Option<Input> {
            self.1.planned_input(k)
        }
        fn hover_input(&self) -> Input {
            self.1.hover_input()
        }
        fn set_last_input(&mut self, u: Input) {
            self.1.set_last_input(u)
        }
        fn predict(&self, x: &State, d: f64, u: &[(f64, Input)]) -> State {
            self.1.predict(x, d, u)
        }
        fn reset(&mut self) {}
    }

    #[test]
    fn delay_compensation_predicts_over_the_state_age_and_the_downlink() {
        let seen = std::sync::Arc::new(std::sync::Mutex::new(None));
        let law = Recorder(seen.clone(), PdLaw::new(&MpcParams::default()));
        let mut c = Controller::new(Box::new(law), settings());
        let now = Instant::now();
        let stamp = Time { sec: 1000, nsec: 0 };
        let wall = Time {
            sec: 1000,
            nsec: 30_000_000,
        };
        let s = StateSample {
            state: UavState {
                x: [0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0],
                yaw: 0.0,
            },
            stamp,
            received: wall,
            arrived: now,
        };
        let hold = Reference::Hold {
            position: [0.0, 0.0, 1.0],
            yaw: 0.0,
        };
        c.step(Some(&s), &hold, now, wall, 0.020);
        let x0 = seen.lock().unwrap_or_else(|p| p.into_inner()).unwrap_or_default();
        // 30 ms of age plus 20 ms of downlink at 1 m/s (a little drag): about 5 cm ahead.
        assert!((x0[0] - 0.05).abs() < 0.002, "{x0:?}");
        let mut c = Controller::new(
            Box::new(Recorder(seen.clone(), PdLaw::new(&MpcParams::default()))),
            StepSettings {
                delay_compensation: false,
                ..settings()
            },
        );
        c.step(Some(&s), &hold, now, wall, 0.020);
        assert_eq!(seen.lock().unwrap_or_else(|p| p.into_inner()).map(|x| x[0]), Some(0.0));
    }

    #[test]
    fn failed_solves_fall_back_to_the_plan_then_hover_and_overruns_are_counted() {
        let now = Instant::now();
        let wall = Time::now();
        let s = sample(now, wall, [0.0; 8]);
        let hold = Reference::Hold {
            position: [0.0; 3],
            yaw: 0.0,
        };
        let mut c = Controller::new(
            Box::new(Flaky {
                fail: true,
                plan: Some([10.0, 0.1, 0.0]),
                slow: false,
            }),
            settings(),
        );
        let r = c.step(Some(&s), &hold, now, wall, 0.0);
        assert_eq!(
            (r.kind, r.input, r.solver_failed),
            (StepKind::Fallback, [10.0, 0.1, 0.0], true)
        );
        let mut c = Controller::new(
            Box::new(Flaky {
                fail: true,
                plan: None,
                slow: false,
            }),
            settings(),
        );
        assert_eq!(c.step(Some(&s), &hold, now, wall, 0.0).kind, StepKind::HoverNoInput);
        let mut c = Controller::new(
            Box::new(Flaky {
                fail: false,
                plan: Some([10.0, 0.0, 0.0]),
                slow: true,
            }),
            settings(),
        );
        let r = c.step(Some(&s), &hold, now, wall, 0.0);
        assert_eq!(
            (r.kind, r.input, r.overrun),
            (StepKind::Solved, [11.0, 0.0, 0.0], true),
            "late but solved: counted, sent"
        );
        let mut c = Controller::new(
            Box::new(Flaky {
                fail: false,
                plan: None,
                slow: false,
            }),
            settings(),
        );
        assert_eq!(c.step(Some(&s), &hold, now, wall, 0.0).kind, StepKind::Solved);
    }
}
