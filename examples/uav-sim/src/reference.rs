//! The reference trajectories flown (the paper's circle, spiral and helix, a figure-eight
//! and a hover point) and the `trajectory_msgs/MultiDOFJointTrajectory` the controller reads.
//!
//! The controller takes each point's first transform and velocity, at the time
//! `header.stamp + time_from_start`, interpolates between points and holds the ends. The
//! publisher therefore sends, several times a second, a window of points from just before
//! now to well past the MPC's horizon, all relative to one `header.stamp`: the flight's start.

use std::f64::consts::TAU;
use std::str::FromStr;

use edge_mpc_ros::msgs::{Header, MultiDofTrajectory, TrajectoryPoint};
use edge_mpc_ros::wire::Time;
use mpc::State;
use mpc::model::UavModel;
use mpc::trajectory::{Circle, Helix, Hover, Spiral, Trajectory, ramped_phase, reference_state};

/// Which trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Kind {
    Circle,
    Spiral,
    Helix,
    #[value(name = "figure8")]
    #[serde(rename = "figure8")]
    Figure8,
    Hover,
}

impl Kind {
    pub fn name(self) -> &'static str {
        match self {
            Kind::Circle => "circle",
            Kind::Spiral => "spiral",
            Kind::Helix => "helix",
            Kind::Figure8 => "figure8",
            Kind::Hover => "hover",
        }
    }
}

impl FromStr for Kind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        <Kind as clap::ValueEnum>::from_str(s, true)
    }
}

/// The trajectory's parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TrajectoryParams {
    pub kind: Kind,
    /// Radius (circle, helix; the figure-eight's half width; the spiral's final radius), m.
    pub radius: f64,
    /// The spiral's first radius, m.
    pub start_radius: f64,
    /// Ground speed at full speed, m/s (on the spiral: at its final radius).
    pub speed: f64,
    /// Climb rate of the helix, m/s.
    pub climb: f64,
    /// Centre; its z is the altitude, m.
    pub center: [f64; 3],
    /// Hover at the first point for this long before moving, s.
    pub start_time: f64,
    /// Ramp from rest to full speed, s.
    pub ramp: f64,
}

impl Default for TrajectoryParams {
    /// A 2 m circle at 1.5 m, 0.63 m/s (20 s per lap), moving after 3 s.
    fn default() -> Self {
        Self {
            kind: Kind::Circle,
            radius: 2.0,
            start_radius: 0.5,
            speed: TAU * 2.0 / 20.0,
            climb: 0.1,
            center: [0.0, 0.0, 1.5],
            start_time: 3.0,
            ramp: 2.0,
        }
    }
}

/// A horizontal figure-eight (lemniscate of Gerono): `x = c + r sin(ph)`, `y = c + r/2 sin(2 ph)`,
/// starting at its centre.
#[derive(Debug, Clone, PartialEq)]
pub struct FigureEight {
    pub center: [f64; 3],
    pub radius: f64,
    /// Time of one full eight at full speed, s.
    pub period: f64,
    pub start_time: f64,
    pub ramp: f64,
    pub model: UavModel,
}

impl Trajectory for FigureEight {
    fn state_at(&self, t: f64) -> State {
        let (ph, w, dw) = ramped_phase(t, self.start_time, self.ramp, TAU / self.period);
        let r = self.radius;
        let (s1, c1) = ph.sin_cos();
        let (s2, c2) = (2.0 * ph).sin_cos();
        let p = [r * s1, r / 2.0 * s2];
        let v = [r * c1 * w, r * c2 * w];
        let a = [r * (c1 * dw - s1 * w * w), r * (c2 * dw - 2.0 * s2 * w * w)];
        let c = self.center;
        reference_state(
            &self.model,
            [c[0] + p[0], c[1] + p[1], c[2]],
            [v[0], v[1], 0.0],
            [a[0], a[1], 0.0],
        )
    }
}

impl TrajectoryParams {
    /// The trajectory, as a function of the flight's time.
    pub fn build(&self) -> Box<dyn Trajectory + Send + Sync> {
        let model = UavModel::default();
        let period = |length: f64| (length / self.speed.max(1e-3)).max(1.0);
        let circle = Circle {
            center: self.center,
            radius: self.radius,
            period: period(TAU * self.radius),
            start_time: self.start_time,
            ramp: self.ramp,
            model: model.clone(),
        };
        match self.kind {
            Kind::Circle => Box::new(circle),
            Kind::Helix => Box::new(Helix {
                circle,
                climb_rate: self.climb,
            }),
            Kind::Spiral => Box::new(Spiral {
                center: self.center,
                start_radius: self.start_radius,
                end_radius: self.radius,
                turns: 2.0,
                period: period(TAU * self.radius),
                start_time: self.start_time,
                ramp: self.ramp,
                model,
            }),
            Kind::Figure8 => Box::new(FigureEight {
                center: self.center,
                radius: self.radius,
                // the eight is about 6.1 radii long
                period: period(6.097 * self.radius),
                start_time: self.start_time,
                ramp: self.ramp,
                model,
            }),
            Kind::Hover => Box::new(Hover { position: self.center }),
        }
    }
}

/// The window of reference points published at flight time `now`: from `now - 0.2 s` to
/// `now + ahead`, `spacing` apart, stamped relative to the flight's start `t0`.
pub fn window_message(traj: &dyn Trajectory, t0: Time, now: f64, ahead: f64, spacing: f64) -> MultiDofTrajectory {
    let first = ((now - 0.2) / spacing).floor().max(0.0) as i64;
    let last = ((now + ahead) / spacing).ceil() as i64;
    let points = (first..=last)
        .map(|k| {
            let t = k as f64 * spacing;
            let x = traj.state_at(t);
            TrajectoryPoint {
                transforms: vec![([x[0], x[1], x[2]], [0.0, 0.0, 0.0, 1.0])],
                velocities: vec![([x[3], x[4], x[5]], [0.0; 3])],
                accelerations: vec![],
                time_from_start_ns: (t * 1e9).round() as i64,
            }
        })
        .collect();
    MultiDofTrajectory {
        header: Header {
            seq: 0,
            stamp: t0,
            frame_id: "world".into(),
        },
        joint_names: vec!["base_link".into()],
        points,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use edge_mpc_controller::control::Reference;

    #[test]
    fn the_controller_reads_the_window_as_the_trajectory() {
        let params = TrajectoryParams {
            kind: Kind::Helix,
            ..TrajectoryParams::default()
        };
        let traj = params.build();
        let t0 = Time {
            sec: 1_700_000_000,
            nsec: 0,
        };
        let msg = window_message(traj.as_ref(), t0, 10.0, 2.0, 0.02);
        let r = Reference::from_trajectory(&msg, Time::now()).unwrap_or_else(|| panic!("no reference"));
        for t in [9.9, 10.0, 10.37, 11.0, 11.99] {
            let (p, v, yaw) = r.at(t0.as_nanos() + (t * 1e9) as i64);
            let x = traj.state_at(t);
            for i in 0..3 {
                // linear interpolation over 20 ms of a 0.63 m/s circle: well under a millimetre
                assert!((p[i] - x[i]).abs() < 1e-3, "t {t} p[{i}] {} vs {}", p[i], x[i]);
                assert!((v[i] - x[3 + i]).abs() < 1e-2, "t {t} v[{i}]");
            }
            assert_eq!(yaw, 0.0);
        }
    }

    #[test]
    fn trajectories_have_their_speed_and_shape() {
        let speed = |k: Kind, t: f64| {
            let x = TrajectoryParams {
                kind: k,
                ..TrajectoryParams::default()
            }
            .build()
            .state_at(t);
            (x[3] * x[3] + x[4] * x[4]).sqrt()
        };
        assert!((speed(Kind::Circle, 20.0) - TAU * 2.0 / 20.0).abs() < 1e-9);
        assert_eq!(speed(Kind::Figure8, 1.0), 0.0, "hovers before the start");
        assert!(speed(Kind::Figure8, 12.0) > 0.2);
        let f8 = TrajectoryParams {
            kind: Kind::Figure8,
            ..TrajectoryParams::default()
        }
        .build();
        let far = (0..400)
            .map(|k| f8.state_at(k as f64 * 0.1))
            .map(|x| x[0].abs())
            .fold(0.0, f64::max);
        assert!((far - 2.0).abs() < 0.01, "half width {far}");
        let helix = TrajectoryParams {
            kind: Kind::Helix,
            climb: 0.2,
            ..TrajectoryParams::default()
        }
        .build();
        assert!((helix.state_at(20.0)[2] - helix.state_at(10.0)[2] - 2.0).abs() < 1e-9);
        assert_eq!("figure8".parse::<Kind>(), Ok(Kind::Figure8));
    }

    #[test]
    fn figure_eight_velocity_is_the_derivative_of_its_position() {
        let f8 = TrajectoryParams {
            kind: Kind::Figure8,
            ..TrajectoryParams::default()
        }
        .build();
        let h = 1e-5;
        for t in [3.5, 4.2, 7.0, 13.3] {
            let (a, b, x) = (f8.state_at(t - h), f8.state_at(t + h), f8.state_at(t));
            for i in 0..2 {
                assert!(((b[i] - a[i]) / (2.0 * h) - x[3 + i]).abs() < 1e-6);
            }
        }
    }
}
