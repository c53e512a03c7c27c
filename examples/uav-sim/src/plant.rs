//! The simulated hummingbird: the paper's nonlinear quadrotor model (equation 1) with
//! yaw, the RotorS thrust limits, a first-order motor lag, wind and a ground.
//!
//! ```text
//! p' = v
//! v' = R(roll, pitch, yaw) [0, 0, F / m] + [0, 0, -g] - diag(Ax, Ay, Az) (v - wind)
//! roll'  = (K roll_cmd  - roll)  / tau_roll       (the attitude loop of RotorS'
//! pitch' = (K pitch_cmd - pitch) / tau_pitch       roll_pitch_yawrate_thrust controller,
//! yaw'   = yaw_rate_cmd                            identified as first order)
//! F'     = (clamp(F_cmd, 0, F_max) - F) / tau_motor
//! ```
//!
//! `R = Rz(yaw) Ry(pitch) Rx(roll)` (body to world, ZYX Euler angles as in ROS): the
//! command's roll and pitch are about the heading frame's axes, as RotorS reads them.
//! Mass 0.716 kg, the RotorS hummingbird's total (body 0.68 kg plus four 9 g rotors),
//! which is also what the controller assumes; 24 N maximum total thrust (four rotors of
//! about 6 N). Integrated by RK4 at a fine step (1 ms by default). Below z = 0 is the
//! ground: the UAV rests there until the thrust lifts it.

use mpc::sim::Rng;

/// Physical parameters of the simulated UAV.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantParams {
    /// Total mass, kg.
    pub mass_kg: f64,
    /// Largest total thrust, N.
    pub max_thrust_n: f64,
    /// Time constant of the rotors' thrust, s (0: instantaneous).
    pub motor_tau: f64,
    /// Gravitational acceleration, m/s^2.
    pub gravity: f64,
    /// Linear drag Ax, Ay, Az, 1/s.
    pub drag: [f64; 3],
    /// Roll and pitch time constants, s.
    pub tau: [f64; 2],
    /// Roll and pitch gains.
    pub gain: [f64; 2],
    /// Largest roll and pitch the attitude loop follows, rad.
    pub max_tilt: f64,
}

impl Default for PlantParams {
    fn default() -> Self {
        Self {
            mass_kg: 0.716,
            max_thrust_n: 24.0,
            motor_tau: 0.0125,
            gravity: 9.81,
            drag: [0.1, 0.1, 0.2],
            tau: [0.2, 0.2],
            gain: [1.0, 1.0],
            max_tilt: 0.8,
        }
    }
}

/// A command as the UAV applies it: RotorS `RollPitchYawrateThrust`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Command {
    /// Roll reference, rad (heading frame).
    pub roll: f64,
    /// Pitch reference, rad (heading frame).
    pub pitch: f64,
    /// Yaw rate, rad/s.
    pub yaw_rate: f64,
    /// Total thrust, N.
    pub thrust_n: f64,
}

/// The full state of the simulated UAV.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlantState {
    /// Position in the world frame, m.
    pub position: [f64; 3],
    /// Velocity in the world frame, m/s.
    pub velocity: [f64; 3],
    /// Roll, pitch, yaw (ZYX Euler angles), rad.
    pub rpy: [f64; 3],
    /// Total thrust the rotors produce now, N.
    pub thrust_n: f64,
}

impl PlantState {
    /// Resting on the ground at `(x, y)`.
    pub fn on_ground(x: f64, y: f64) -> Self {
        Self {
            position: [x, y, 0.0],
            ..Self::default()
        }
    }

    fn add(&self, k: &PlantState, h: f64) -> PlantState {
        let f = |a: [f64; 3], b: [f64; 3]| [a[0] + h * b[0], a[1] + h * b[1], a[2] + h * b[2]];
        PlantState {
            position: f(self.position, k.position),
            velocity: f(self.velocity, k.velocity),
            rpy: f(self.rpy, k.rpy),
            thrust_n: self.thrust_n + h * k.thrust_n,
        }
    }
}

/// Body-to-world rotation of ZYX Euler angles, as rows.
pub fn rotation(rpy: [f64; 3]) -> [[f64; 3]; 3] {
    let (sr, cr) = rpy[0].sin_cos();
    let (sp, cp) = rpy[1].sin_cos();
    let (sy, cy) = rpy[2].sin_cos();
    [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
}

/// The quaternion `[x, y, z, w]` of ZYX Euler angles.
pub fn quaternion(rpy: [f64; 3]) -> [f64; 4] {
    let (sr, cr) = (rpy[0] / 2.0).sin_cos();
    let (sp, cp) = (rpy[1] / 2.0).sin_cos();
    let (sy, cy) = (rpy[2] / 2.0).sin_cos();
    [
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ]
}

/// `R' v`: a world-frame vector in the body frame.
pub fn to_body(rpy: [f64; 3], v: [f64; 3]) -> [f64; 3] {
    let r = rotation(rpy);
    [0, 1, 2].map(|j| r[0][j] * v[0] + r[1][j] * v[1] + r[2][j] * v[2])
}

/// Body angular rates of Euler angle rates.
pub fn body_rates(rpy: [f64; 3], rpy_dot: [f64; 3]) -> [f64; 3] {
    let (sr, cr) = rpy[0].sin_cos();
    let (sp, cp) = rpy[1].sin_cos();
    let [dr, dp, dy] = rpy_dot;
    [dr - dy * sp, dp * cr + dy * cp * sr, -dp * sr + dy * cp * cr]
}

/// The simulated UAV.
#[derive(Debug, Clone)]
pub struct Plant {
    pub params: PlantParams,
    pub state: PlantState,
    /// The command held now.
    pub command: Command,
}

impl Plant {
    /// A plant at `state` holding `command`.
    pub fn new(params: PlantParams, state: PlantState, command: Command) -> Self {
        Self { params, state, command }
    }

    /// The thrust that holds a hover, N.
    pub fn hover_thrust(&self) -> f64 {
        self.params.mass_kg * self.params.gravity
    }

    /// The time derivative of `x` under the held command and `wind` (world frame, m/s).
    pub fn derivative(&self, x: &PlantState, wind: [f64; 3]) -> PlantState {
        let p = &self.params;
        let c = &self.command;
        let tilt = |a: f64| a.clamp(-p.max_tilt, p.max_tilt);
        let r = rotation(x.rpy);
        let thrust = x.thrust_n.max(0.0) / p.mass_kg;
        let acc: [f64; 3] = std::array::from_fn(|i| {
            r[i][2] * thrust - p.drag[i] * (x.velocity[i] - wind[i]) - if i == 2 { p.gravity } else { 0.0 }
        });
        let wanted = c.thrust_n.clamp(0.0, p.max_thrust_n);
        PlantState {
            position: x.velocity,
            velocity: acc,
            rpy: [
                (p.gain[0] * tilt(c.roll) - x.rpy[0]) / p.tau[0],
                (p.gain[1] * tilt(c.pitch) - x.rpy[1]) / p.tau[1],
                c.yaw_rate,
            ],
            thrust_n: if p.motor_tau > 0.0 {
                (wanted - x.thrust_n) / p.motor_tau
            } else {
                0.0
            },
        }
    }

    /// Advances by `dt` seconds (one RK4 step) in `wind`.
    pub fn step(&mut self, dt: f64, wind: [f64; 3]) {
        if self.params.motor_tau <= 0.0 {
            self.state.thrust_n = self.command.thrust_n.clamp(0.0, self.params.max_thrust_n);
        }
        let x = self.state;
        let k1 = self.derivative(&x, wind);
        let k2 = self.derivative(&x.add(&k1, dt / 2.0), wind);
        let k3 = self.derivative(&x.add(&k2, dt / 2.0), wind);
        let k4 = self.derivative(&x.add(&k3, dt), wind);
        let mut next = x;
        for (k, w) in [(k1, 1.0), (k2, 2.0), (k3, 2.0), (k4, 1.0)] {
            next = next.add(&k, dt * w / 6.0);
        }
        if next.position[2] <= 0.0 {
            // on the ground: no sinking, no sliding
            next.position[2] = 0.0;
            next.velocity = [0.0; 3];
        }
        self.state = next;
    }

    /// The Euler angle rates now (for the odometry's angular velocity).
    pub fn rpy_rates(&self) -> [f64; 3] {
        self.derivative(&self.state, [0.0; 3]).rpy
    }
}

/// Wind: a mean plus gusts, each axis an Ornstein-Uhlenbeck process.
#[derive(Debug, Clone)]
pub struct Wind {
    /// Mean wind, m/s (world frame).
    pub mean: [f64; 3],
    /// Standard deviation of the gusts, m/s.
    pub gust_sigma: f64,
    /// Correlation time of the gusts, s.
    pub gust_tau: f64,
    gust: [f64; 3],
}

impl Wind {
    pub fn new(mean: [f64; 3], gust_sigma: f64, gust_tau: f64) -> Self {
        Self {
            mean,
            gust_sigma,
            gust_tau,
            gust: [0.0; 3],
        }
    }

    /// Advances the gusts by `dt` and returns the wind now.
    pub fn step(&mut self, dt: f64, rng: &mut Rng) -> [f64; 3] {
        if self.gust_sigma > 0.0 && self.gust_tau > 0.0 {
            let a = (-dt / self.gust_tau).exp();
            let b = self.gust_sigma * (1.0 - a * a).sqrt();
            for g in &mut self.gust {
                *g = a * *g + b * rng.normal();
            }
        }
        [0, 1, 2].map(|i| self.mean[i] + self.gust[i])
    }
}

/// Standard deviations of the odometry's sensor noise.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SensorNoise {
    /// Position, m.
    pub position: f64,
    /// Velocity, m/s.
    pub velocity: f64,
    /// Roll, pitch and yaw, rad.
    pub attitude: f64,
}

/// What the odometry sensor reports: position, orientation, body-frame linear and angular velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    pub position: [f64; 3],
    pub orientation: [f64; 4],
    pub linear_body: [f64; 3],
    pub angular_body: [f64; 3],
}

/// Measures the plant with noise.
pub fn measure(plant: &Plant, noise: &SensorNoise, rng: &mut Rng) -> Measurement {
    let s = &plant.state;
    let mut n = |sigma: f64| if sigma > 0.0 { sigma * rng.normal() } else { 0.0 };
    let position = s.position.map(|p| p + n(noise.position));
    let velocity = s.velocity.map(|v| v + n(noise.velocity));
    let rpy = s.rpy.map(|a| a + n(noise.attitude));
    Measurement {
        position,
        orientation: quaternion(rpy),
        linear_body: to_body(rpy, velocity),
        angular_body: body_rates(s.rpy, plant.rpy_rates()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use edge_mpc_controller::control::{quat_to_rpy, rotate};

    fn fly(plant: &mut Plant, seconds: f64, dt: f64) {
        for _ in 0..(seconds / dt).round() as usize {
            plant.step(dt, [0.0; 3]);
        }
    }

    fn airborne(z: f64) -> PlantState {
        PlantState {
            position: [0.0, 0.0, z],
            ..PlantState::default()
        }
    }

    #[test]
    fn hover_thrust_holds_position() {
        let params = PlantParams::default();
        let hover = params.mass_kg * params.gravity;
        let mut state = airborne(1.5);
        state.thrust_n = hover;
        let mut plant = Plant::new(
            params,
            state,
            Command {
                thrust_n: hover,
                ..Command::default()
            },
        );
        fly(&mut plant, 10.0, 0.001);
        let s = plant.state;
        assert!((s.position[2] - 1.5).abs() < 1e-9, "z = {}", s.position[2]);
        assert!(
            s.position[..2].iter().chain(&s.velocity).all(|v| v.abs() < 1e-9),
            "{s:?}"
        );
    }

    #[test]
    fn free_fall_matches_the_drag_solution() {
        // Zero thrust: vz' = -g - Az vz, so vz(t) = -g/Az (1 - e^(-Az t)) and
        // z(t) = z0 - g/Az t + g/Az^2 (1 - e^(-Az t)).
        let params = PlantParams {
            motor_tau: 0.0,
            ..PlantParams::default()
        };
        let (g, az) = (params.gravity, params.drag[2]);
        let mut plant = Plant::new(params, airborne(100.0), Command::default());
        let t = 2.0;
        fly(&mut plant, t, 0.001);
        let vz = -g / az * (1.0 - (-az * t).exp());
        let z = 100.0 - g / az * t + g / (az * az) * (1.0 - (-az * t).exp());
        assert!(
            (plant.state.velocity[2] - vz).abs() < 1e-9,
            "vz {} vs {vz}",
            plant.state.velocity[2]
        );
        assert!(
            (plant.state.position[2] - z).abs() < 1e-9,
            "z {} vs {z}",
            plant.state.position[2]
        );
        // and the ground stops it
        fly(&mut plant, 10.0, 0.001);
        assert_eq!(plant.state.position[2], 0.0);
        assert_eq!(plant.state.velocity, [0.0; 3]);
    }

    #[test]
    fn constant_tilt_accelerates_as_the_thrust_vector_says() {
        // Pitch held at theta with thrust m g / cos(theta): no vertical acceleration, and
        // vx' = g tan(theta) - Ax vx, so vx(t) = g tan(theta) / Ax (1 - e^(-Ax t)).
        let params = PlantParams {
            motor_tau: 0.0,
            ..PlantParams::default()
        };
        let theta: f64 = 0.2;
        let (g, ax, m) = (params.gravity, params.drag[0], params.mass_kg);
        let mut state = airborne(2.0);
        state.rpy[1] = theta;
        let cmd = Command {
            pitch: theta,
            thrust_n: m * g / theta.cos(),
            ..Command::default()
        };
        let mut plant = Plant::new(params, state, cmd);
        let t = 3.0;
        fly(&mut plant, t, 0.001);
        let vx = g * theta.tan() / ax * (1.0 - (-ax * t).exp());
        let s = plant.state;
        assert!((s.velocity[0] - vx).abs() < 1e-9, "vx {} vs {vx}", s.velocity[0]);
        assert!(s.velocity[2].abs() < 1e-9 && (s.position[2] - 2.0).abs() < 1e-9);
        assert!((s.rpy[1] - theta).abs() < 1e-12 && s.velocity[1].abs() < 1e-12);
        // a positive roll accelerates towards -y (ROS / RotorS convention)
        let mut plant = Plant::new(
            PlantParams::default(),
            airborne(2.0),
            Command {
                roll: 0.2,
                thrust_n: 8.0,
                ..Command::default()
            },
        );
        fly(&mut plant, 1.0, 0.001);
        assert!(plant.state.velocity[1] < -0.1, "{:?}", plant.state.velocity);
    }

    #[test]
    fn thrust_is_limited_and_lags() {
        let params = PlantParams::default();
        let mut plant = Plant::new(
            params.clone(),
            airborne(1.0),
            Command {
                thrust_n: 100.0,
                ..Command::default()
            },
        );
        fly(&mut plant, params.motor_tau, 0.0001);
        // one time constant: 1 - 1/e of the way to the limit
        let expect = params.max_thrust_n * (1.0 - (-1.0f64).exp());
        assert!(
            (plant.state.thrust_n - expect).abs() < 1e-3,
            "{} vs {expect}",
            plant.state.thrust_n
        );
        fly(&mut plant, 0.5, 0.001);
        assert!((plant.state.thrust_n - params.max_thrust_n).abs() < 1e-6);
        // the climb is limited by 24 N: a' = 24 / m - g at most
        assert!(plant.state.velocity[2] < 0.51 * (24.0 / params.mass_kg - params.gravity));
    }

    #[test]
    fn odometry_is_in_the_controllers_conventions() {
        // the controller rotates the body-frame twist back with the orientation and reads
        // the Euler angles from the quaternion: both must give the plant's own values
        let rpy = [0.1, -0.2, 1.3];
        let state = PlantState {
            position: [1.0, 2.0, 3.0],
            velocity: [0.4, -0.5, 0.6],
            rpy,
            thrust_n: 7.0,
        };
        let plant = Plant::new(PlantParams::default(), state, Command::default());
        let m = measure(&plant, &SensorNoise::default(), &mut Rng::new(1));
        let back = rotate(m.orientation, m.linear_body);
        for i in 0..3 {
            assert!((back[i] - state.velocity[i]).abs() < 1e-12);
            assert!((quat_to_rpy(m.orientation)[i] - rpy[i]).abs() < 1e-12);
        }
    }
}
