//! Reference trajectories: the paper's circle, spiral and helix, and a hover point.
//!
//! Each gives position, velocity and acceleration as smooth functions of time; the
//! reference state adds the roll and pitch that hold that acceleration on the model
//! ([`UavModel::attitude_for`]), so the MPC's angle weights pull towards the attitude the
//! flight needs rather than towards level. Before `start_time` each trajectory holds its
//! first point; the angular rate then ramps up over `ramp` seconds so the velocity is
//! continuous.

use std::f64::consts::TAU;

use crate::State;
use crate::model::UavModel;

/// A reference trajectory.
pub trait Trajectory {
    /// The reference state at time `t` (seconds from the start of the flight).
    fn state_at(&self, t: f64) -> State;
}

/// Fills `out` with the `n + 1` reference states at `t0 + k * step`, k = 0..=n, reusing
/// its allocation.
pub fn horizon_reference(traj: &dyn Trajectory, t0: f64, step: f64, n: usize, out: &mut Vec<State>) {
    out.clear();
    out.extend((0..=n).map(|k| traj.state_at(t0 + k as f64 * step)));
}

/// Builds a reference state from position, velocity and acceleration.
pub fn reference_state(model: &UavModel, p: [f64; 3], v: [f64; 3], a: [f64; 3]) -> State {
    let (_, roll, pitch) = model.attitude_for(&a, &v);
    [p[0], p[1], p[2], v[0], v[1], v[2], roll, pitch]
}

/// Phase, phase rate and phase acceleration of a motion that starts at `start`, ramps its
/// rate linearly to `rate` over `ramp` seconds and then keeps it.
pub fn ramped_phase(t: f64, start: f64, ramp: f64, rate: f64) -> (f64, f64, f64) {
    let s = t - start;
    if s <= 0.0 {
        (0.0, 0.0, 0.0)
    } else if s < ramp {
        (rate * s * s / (2.0 * ramp), rate * s / ramp, rate / ramp)
    } else {
        (rate * (s - ramp / 2.0), rate, 0.0)
    }
}

/// Holds one position.
#[derive(Debug, Clone, PartialEq)]
pub struct Hover {
    /// The position, m.
    pub position: [f64; 3],
}

impl Trajectory for Hover {
    fn state_at(&self, _t: f64) -> State {
        let p = self.position;
        [p[0], p[1], p[2], 0.0, 0.0, 0.0, 0.0, 0.0]
    }
}

/// A horizontal circle, counter-clockwise seen from above, starting at `center + [radius, 0, 0]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Circle {
    /// Centre of the circle; its z is the altitude, m.
    pub center: [f64; 3],
    /// Radius, m.
    pub radius: f64,
    /// Time of one lap at full speed, s.
    pub period: f64,
    /// When the motion starts, s.
    pub start_time: f64,
    /// How long the angular rate takes to reach full speed, s.
    pub ramp: f64,
    /// Model used for the feed-forward attitude.
    pub model: UavModel,
}

impl Circle {
    /// A circle of `radius` at `altitude` around the origin, one lap per `period`,
    /// starting after 3 s of hover and ramping up over 2 s.
    pub fn new(radius: f64, altitude: f64, period: f64) -> Self {
        Self {
            center: [0.0, 0.0, altitude],
            radius,
            period,
            start_time: 3.0,
            ramp: 2.0,
            model: UavModel::default(),
        }
    }
}

impl Default for Circle {
    /// 2 m radius at 1.5 m altitude, 20 s per lap (0.63 m/s).
    fn default() -> Self {
        Self::new(2.0, 1.5, 20.0)
    }
}

fn circle_kinematics(radius: f64, (ph, w, dw): (f64, f64, f64)) -> ([f64; 2], [f64; 2], [f64; 2]) {
    let (s, c) = ph.sin_cos();
    (
        [radius * c, radius * s],
        [-radius * w * s, radius * w * c],
        [
            -radius * dw * s - radius * w * w * c,
            radius * dw * c - radius * w * w * s,
        ],
    )
}

impl Trajectory for Circle {
    fn state_at(&self, t: f64) -> State {
        let phase = ramped_phase(t, self.start_time, self.ramp, TAU / self.period);
        let (p, v, a) = circle_kinematics(self.radius, phase);
        let c = self.center;
        reference_state(
            &self.model,
            [c[0] + p[0], c[1] + p[1], c[2]],
            [v[0], v[1], 0.0],
            [a[0], a[1], 0.0],
        )
    }
}

/// A horizontal spiral whose radius grows from `start_radius` to `end_radius` over `turns`
/// laps (Archimedean), then continues as a circle.
#[derive(Debug, Clone, PartialEq)]
pub struct Spiral {
    /// Centre; its z is the altitude, m.
    pub center: [f64; 3],
    /// Radius at the start, m.
    pub start_radius: f64,
    /// Radius after `turns` laps, m.
    pub end_radius: f64,
    /// Laps over which the radius grows.
    pub turns: f64,
    /// Time of one lap at full angular speed, s.
    pub period: f64,
    /// When the motion starts, s.
    pub start_time: f64,
    /// Ramp of the angular rate, s.
    pub ramp: f64,
    /// Model used for the feed-forward attitude.
    pub model: UavModel,
}

impl Default for Spiral {
    /// From 0.5 m to 2.5 m radius over 2 laps of 20 s at 1.5 m altitude.
    fn default() -> Self {
        Self {
            center: [0.0, 0.0, 1.5],
            start_radius: 0.5,
            end_radius: 2.5,
            turns: 2.0,
            period: 20.0,
            start_time: 3.0,
            ramp: 2.0,
            model: UavModel::default(),
        }
    }
}

impl Trajectory for Spiral {
    fn state_at(&self, t: f64) -> State {
        let (ph, w, dw) = ramped_phase(t, self.start_time, self.ramp, TAU / self.period);
        let growth = (self.end_radius - self.start_radius) / (TAU * self.turns);
        let (r, dr, ddr) = if ph < TAU * self.turns {
            (self.start_radius + growth * ph, growth * w, growth * dw)
        } else {
            (self.end_radius, 0.0, 0.0)
        };
        let (s, c) = ph.sin_cos();
        let p = [r * c, r * s];
        let v = [dr * c - r * w * s, dr * s + r * w * c];
        let a = [
            ddr * c - 2.0 * dr * w * s - r * dw * s - r * w * w * c,
            ddr * s + 2.0 * dr * w * c + r * dw * c - r * w * w * s,
        ];
        let o = self.center;
        reference_state(
            &self.model,
            [o[0] + p[0], o[1] + p[1], o[2]],
            [v[0], v[1], 0.0],
            [a[0], a[1], 0.0],
        )
    }
}

/// A circle that climbs at a constant rate.
#[derive(Debug, Clone, PartialEq)]
pub struct Helix {
    /// The horizontal circle; its centre's z is the starting altitude.
    pub circle: Circle,
    /// Climb rate at full speed, m/s (ramped like the angular rate).
    pub climb_rate: f64,
}

impl Default for Helix {
    /// The default circle climbing 0.1 m/s.
    fn default() -> Self {
        Self {
            circle: Circle::default(),
            climb_rate: 0.1,
        }
    }
}

impl Trajectory for Helix {
    fn state_at(&self, t: f64) -> State {
        let c = &self.circle;
        let phase = ramped_phase(t, c.start_time, c.ramp, TAU / c.period);
        let (p, v, a) = circle_kinematics(c.radius, phase);
        let (z, vz, az) = ramped_phase(t, c.start_time, c.ramp, self.climb_rate);
        reference_state(
            &c.model,
            [c.center[0] + p[0], c.center[1] + p[1], c.center[2] + z],
            [v[0], v[1], vz],
            [a[0], a[1], az],
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Velocity is the derivative of position, and the attitude holds the acceleration.
    fn check_consistent(traj: &dyn Trajectory, t_end: f64) {
        let model = UavModel::default();
        let h = 1e-5;
        let mut t = 0.1;
        while t < t_end {
            let (a, b, x) = (traj.state_at(t - h), traj.state_at(t + h), traj.state_at(t));
            for i in 0..3 {
                let fd = (b[i] - a[i]) / (2.0 * h);
                assert!(
                    (fd - x[3 + i]).abs() < 1e-5,
                    "t = {t}: d/dt p[{i}] = {fd} but v = {}",
                    x[3 + i]
                );
            }
            let acc: [f64; 3] = std::array::from_fn(|i| (b[3 + i] - a[3 + i]) / (2.0 * h));
            let (_, roll, pitch) = model.attitude_for(&acc, &[x[3], x[4], x[5]]);
            assert!(
                (roll - x[6]).abs() < 1e-4 && (pitch - x[7]).abs() < 1e-4,
                "t = {t}: attitude"
            );
            t += 0.37;
        }
    }

    #[test]
    fn trajectories_are_consistent() {
        check_consistent(&Circle::default(), 40.0);
        check_consistent(&Spiral::default(), 60.0);
        check_consistent(&Helix::default(), 40.0);
    }

    #[test]
    fn circle_keeps_its_radius_and_speed() {
        let c = Circle::default();
        for t in [6.0, 10.0, 17.5, 33.0] {
            let x = c.state_at(t);
            assert!(((x[0].powi(2) + x[1].powi(2)).sqrt() - c.radius).abs() < 1e-12);
            assert!((x[2] - 1.5).abs() < 1e-12);
            let speed = (x[3].powi(2) + x[4].powi(2)).sqrt();
            assert!((speed - c.radius * TAU / c.period).abs() < 1e-12);
        }
        assert_eq!(
            c.state_at(0.0),
            c.state_at(2.9),
            "holds its first point before the start"
        );
    }

    #[test]
    fn spiral_grows_and_helix_climbs() {
        let s = Spiral::default();
        let r = |x: State| (x[0].powi(2) + x[1].powi(2)).sqrt();
        assert!(r(s.state_at(10.0)) < r(s.state_at(20.0)));
        assert!((r(s.state_at(100.0)) - s.end_radius).abs() < 1e-9);
        let h = Helix::default();
        assert!((h.state_at(15.0)[2] - h.state_at(5.0)[2] - 1.0).abs() < 1e-9);
    }

    #[test]
    fn horizon_reference_samples_the_trajectory() {
        let c = Circle::default();
        let mut out = Vec::new();
        horizon_reference(&c, 7.0, 0.01, 100, &mut out);
        assert_eq!(out.len(), 101);
        assert_eq!(out[0], c.state_at(7.0));
        assert_eq!(out[100], c.state_at(7.0 + 100.0 * 0.01));
        let cap = out.capacity();
        horizon_reference(&c, 8.0, 0.01, 100, &mut out);
        assert_eq!(out.capacity(), cap);
    }
}
