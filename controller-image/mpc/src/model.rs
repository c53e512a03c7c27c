//! The UAV model of the paper's equation 1, its forward-Euler discretisation and its
//! analytic Jacobians.
//!
//! ```text
//! p' = v
//! v' = R(roll, pitch) [0, 0, T] + [0, 0, -g] - diag(Ax, Ay, Az) v
//! roll'  = (K_roll  roll_d  - roll)  / tau_roll
//! pitch' = (K_pitch pitch_d - pitch) / tau_pitch
//! ```
//!
//! `R` rotates the body frame into the world frame with yaw zero, `R = Ry(pitch) Rx(roll)`,
//! so the thrust direction is `[cos(roll) sin(pitch), -sin(roll), cos(roll) cos(pitch)]`:
//! a positive pitch accelerates towards +x and a positive roll towards -y (the RotorS
//! and ROS conventions).

use edge_mpc_config::ModelParams;
use nalgebra::{SMatrix, SVector};

use crate::{INPUT_DIM, Input, STATE_DIM, State};

/// Index of each state in [`State`].
pub mod ix {
    /// Position x, y, z.
    pub const PX: usize = 0;
    /// Velocity x (world frame); y and z follow.
    pub const VX: usize = 3;
    /// Roll angle.
    pub const ROLL: usize = 6;
    /// Pitch angle.
    pub const PITCH: usize = 7;
}

/// The continuous-time UAV model with the forward-Euler prediction step of the MPC.
#[derive(Debug, Clone, PartialEq)]
pub struct UavModel {
    /// Gravitational acceleration, m/s^2.
    pub gravity: f64,
    /// Linear drag Ax, Ay, Az, 1/s.
    pub drag: [f64; 3],
    /// Roll and pitch time constants, s.
    pub tau: [f64; 2],
    /// Roll and pitch gains.
    pub gain: [f64; 2],
}

impl From<&ModelParams> for UavModel {
    fn from(p: &ModelParams) -> Self {
        Self {
            gravity: p.gravity,
            drag: p.drag,
            tau: p.tau,
            gain: p.gain,
        }
    }
}

impl Default for UavModel {
    fn default() -> Self {
        Self::from(&ModelParams::default())
    }
}

/// Thrust direction in the world frame for the given roll and pitch.
#[inline]
pub fn thrust_direction(roll: f64, pitch: f64) -> [f64; 3] {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    [cr * sp, -sr, cr * cp]
}

/// The Jacobians of one forward-Euler step `x+ = x + dt f(x, u)`, stored by their
/// structure (every other entry is zero, whatever the linearisation point):
///
/// ```text
///     | I3  dt*I3      0      |        |  0    0     |
/// A = | 0   diag(dv)   av     |    B = |  bt   0     |
///     | 0   0          diag(da)|       |  0    diag(ba)|
/// ```
///
/// with the blocks ordered position (3), velocity (3), angles (2) and the input columns
/// thrust (1), angle references (2).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Jacobian {
    /// The step, s (the position-velocity block of A is `dt * I`).
    pub dt: f64,
    /// Diagonal of the velocity-velocity block, `1 - dt * drag`.
    pub dv: [f64; 3],
    /// Velocity rows against roll and pitch, `dt * d(v')/d(roll, pitch)`.
    pub av: [[f64; 2]; 3],
    /// Diagonal of the angle-angle block, `1 - dt / tau`.
    pub da: [f64; 2],
    /// Velocity rows against thrust, `dt * thrust_direction`.
    pub bt: [f64; 3],
    /// Angle rows against the angle references, `dt * gain / tau`.
    pub ba: [f64; 2],
}

impl Jacobian {
    /// `A x`.
    #[inline]
    pub fn a_mul(&self, x: &[f64; 8]) -> [f64; 8] {
        let dt = self.dt;
        [
            x[0] + dt * x[3],
            x[1] + dt * x[4],
            x[2] + dt * x[5],
            self.dv[0] * x[3] + self.av[0][0] * x[6] + self.av[0][1] * x[7],
            self.dv[1] * x[4] + self.av[1][0] * x[6] + self.av[1][1] * x[7],
            self.dv[2] * x[5] + self.av[2][0] * x[6] + self.av[2][1] * x[7],
            self.da[0] * x[6],
            self.da[1] * x[7],
        ]
    }

    /// `A' y`.
    #[inline]
    pub fn at_mul(&self, y: &[f64; 8]) -> [f64; 8] {
        let dt = self.dt;
        [
            y[0],
            y[1],
            y[2],
            dt * y[0] + self.dv[0] * y[3],
            dt * y[1] + self.dv[1] * y[4],
            dt * y[2] + self.dv[2] * y[5],
            self.av[0][0] * y[3] + self.av[1][0] * y[4] + self.av[2][0] * y[5] + self.da[0] * y[6],
            self.av[0][1] * y[3] + self.av[1][1] * y[4] + self.av[2][1] * y[5] + self.da[1] * y[7],
        ]
    }

    /// `B u`.
    #[inline]
    pub fn b_mul(&self, u: &[f64; 3]) -> [f64; 8] {
        [
            0.0,
            0.0,
            0.0,
            self.bt[0] * u[0],
            self.bt[1] * u[0],
            self.bt[2] * u[0],
            self.ba[0] * u[1],
            self.ba[1] * u[2],
        ]
    }

    /// `B' y`.
    #[inline]
    pub fn bt_mul(&self, y: &[f64; 8]) -> [f64; 3] {
        [
            self.bt[0] * y[3] + self.bt[1] * y[4] + self.bt[2] * y[5],
            self.ba[0] * y[6],
            self.ba[1] * y[7],
        ]
    }

    /// A as a dense matrix.
    pub fn dense_a(&self) -> SMatrix<f64, STATE_DIM, STATE_DIM> {
        SMatrix::from_fn(|i, j| {
            let mut e = [0.0; 8];
            e[j] = 1.0;
            self.a_mul(&e)[i]
        })
    }

    /// B as a dense matrix.
    pub fn dense_b(&self) -> SMatrix<f64, STATE_DIM, INPUT_DIM> {
        SMatrix::from_fn(|i, j| {
            let mut e = [0.0; 3];
            e[j] = 1.0;
            self.b_mul(&e)[i]
        })
    }

    /// The structurally non-zero entries of A, column by column with rows ascending:
    /// `(row, col, value)`. The pattern does not depend on the linearisation point.
    pub fn a_entries(&self) -> [(usize, usize, f64); 17] {
        let dt = self.dt;
        [
            (0, 0, 1.0),
            (1, 1, 1.0),
            (2, 2, 1.0),
            (0, 3, dt),
            (3, 3, self.dv[0]),
            (1, 4, dt),
            (4, 4, self.dv[1]),
            (2, 5, dt),
            (5, 5, self.dv[2]),
            (3, 6, self.av[0][0]),
            (4, 6, self.av[1][0]),
            (5, 6, self.av[2][0]),
            (6, 6, self.da[0]),
            (3, 7, self.av[0][1]),
            (4, 7, self.av[1][1]),
            (5, 7, self.av[2][1]),
            (7, 7, self.da[1]),
        ]
    }

    /// The structurally non-zero entries of B, column by column with rows ascending.
    pub fn b_entries(&self) -> [(usize, usize, f64); 5] {
        [
            (3, 0, self.bt[0]),
            (4, 0, self.bt[1]),
            (5, 0, self.bt[2]),
            (6, 1, self.ba[0]),
            (7, 2, self.ba[1]),
        ]
    }
}

impl UavModel {
    /// The hover input `[g, 0, 0]`.
    pub fn hover_input(&self) -> Input {
        [self.gravity, 0.0, 0.0]
    }

    /// The time derivative `f(x, u)` of the state.
    #[inline]
    pub fn derivative(&self, x: &State, u: &Input) -> State {
        let d = thrust_direction(x[ix::ROLL], x[ix::PITCH]);
        let t = u[0];
        [
            x[3],
            x[4],
            x[5],
            t * d[0] - self.drag[0] * x[3],
            t * d[1] - self.drag[1] * x[4],
            t * d[2] - self.gravity - self.drag[2] * x[5],
            (self.gain[0] * u[1] - x[6]) / self.tau[0],
            (self.gain[1] * u[2] - x[7]) / self.tau[1],
        ]
    }

    /// One forward-Euler step of length `dt`: the MPC's prediction model.
    #[inline]
    pub fn euler_step(&self, x: &State, u: &Input, dt: f64) -> State {
        let f = self.derivative(x, u);
        std::array::from_fn(|i| x[i] + dt * f[i])
    }

    /// One classic Runge-Kutta step of length `dt` with the input held: the plant of the simulator.
    pub fn rk4_step(&self, x: &State, u: &Input, dt: f64) -> State {
        let k1 = self.derivative(x, u);
        let x2: State = std::array::from_fn(|i| x[i] + 0.5 * dt * k1[i]);
        let k2 = self.derivative(&x2, u);
        let x3: State = std::array::from_fn(|i| x[i] + 0.5 * dt * k2[i]);
        let k3 = self.derivative(&x3, u);
        let x4: State = std::array::from_fn(|i| x[i] + dt * k3[i]);
        let k4 = self.derivative(&x4, u);
        std::array::from_fn(|i| x[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
    }

    /// Integrates `duration` seconds with the input held, by RK4 steps of at most `max_step`.
    pub fn integrate(&self, x: &State, u: &Input, duration: f64, max_step: f64) -> State {
        if duration <= 0.0 {
            return *x;
        }
        let n = (duration / max_step).ceil().max(1.0) as usize;
        let h = duration / n as f64;
        let mut x = *x;
        for _ in 0..n {
            x = self.rk4_step(&x, u, h);
        }
        x
    }

    /// The Jacobians of the forward-Euler step at `(x, u)`.
    #[inline]
    pub fn jacobian(&self, x: &State, u: &Input, dt: f64) -> Jacobian {
        let (sr, cr) = x[ix::ROLL].sin_cos();
        let (sp, cp) = x[ix::PITCH].sin_cos();
        let t = u[0];
        Jacobian {
            dt,
            dv: [
                1.0 - dt * self.drag[0],
                1.0 - dt * self.drag[1],
                1.0 - dt * self.drag[2],
            ],
            av: [
                [-dt * t * sr * sp, dt * t * cr * cp],
                [-dt * t * cr, 0.0],
                [-dt * t * sr * cp, -dt * t * cr * sp],
            ],
            da: [1.0 - dt / self.tau[0], 1.0 - dt / self.tau[1]],
            bt: [dt * cr * sp, -dt * sr, dt * cr * cp],
            ba: [dt * self.gain[0] / self.tau[0], dt * self.gain[1] / self.tau[1]],
        }
    }

    /// The Euler step linearised at `(x, u)`: `x+ ~ A x + B u + c`.
    #[inline]
    pub fn linearize(&self, x: &State, u: &Input, dt: f64) -> (Jacobian, State) {
        let jac = self.jacobian(x, u, dt);
        let next = self.euler_step(x, u, dt);
        let ax = jac.a_mul(x);
        let bu = jac.b_mul(u);
        (jac, std::array::from_fn(|i| next[i] - ax[i] - bu[i]))
    }

    /// The roll and pitch (and thrust) that hold an acceleration `acc` at velocity `vel`
    /// (the feed-forward attitude of a reference): `T dir = acc + drag v + [0, 0, g]`.
    pub fn attitude_for(&self, acc: &[f64; 3], vel: &[f64; 3]) -> (f64, f64, f64) {
        let f = [
            acc[0] + self.drag[0] * vel[0],
            acc[1] + self.drag[1] * vel[1],
            acc[2] + self.drag[2] * vel[2] + self.gravity,
        ];
        let thrust = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
        if thrust < 1e-9 {
            return (0.0, 0.0, 0.0);
        }
        let roll = (-f[1] / thrust).clamp(-1.0, 1.0).asin();
        let pitch = f[0].atan2(f[2]);
        (thrust, roll, pitch)
    }
}

/// A [`State`] as an nalgebra vector.
pub fn vector(x: &State) -> SVector<f64, STATE_DIM> {
    SVector::from_column_slice(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> UavModel {
        UavModel::default()
    }

    #[test]
    fn jacobians_match_finite_differences() {
        let m = model();
        let dt = 0.01;
        let points: [(State, Input); 3] = [
            ([0.0; 8], m.hover_input()),
            ([1.0, -2.0, 3.0, 0.5, -0.3, 0.2, 0.3, -0.25], [12.0, 0.2, -0.3]),
            ([-1.0, 0.5, 0.1, -1.5, 2.0, -0.7, -0.35, 0.4], [4.0, -0.4, 0.1]),
        ];
        for (x, u) in points {
            let jac = m.jacobian(&x, &u, dt);
            let (a, b) = (jac.dense_a(), jac.dense_b());
            let h = 1e-6;
            for j in 0..8 {
                let (mut xp, mut xm) = (x, x);
                xp[j] += h;
                xm[j] -= h;
                let (fp, fm) = (m.euler_step(&xp, &u, dt), m.euler_step(&xm, &u, dt));
                for i in 0..8 {
                    let fd = (fp[i] - fm[i]) / (2.0 * h);
                    assert!(
                        (fd - a[(i, j)]).abs() < 1e-7,
                        "A[{i},{j}] = {} but finite difference {fd}",
                        a[(i, j)]
                    );
                }
            }
            for j in 0..3 {
                let (mut up, mut um) = (u, u);
                up[j] += h;
                um[j] -= h;
                let (fp, fm) = (m.euler_step(&x, &up, dt), m.euler_step(&x, &um, dt));
                for i in 0..8 {
                    let fd = (fp[i] - fm[i]) / (2.0 * h);
                    assert!(
                        (fd - b[(i, j)]).abs() < 1e-7,
                        "B[{i},{j}] = {} but finite difference {fd}",
                        b[(i, j)]
                    );
                }
            }
            // the transposed products agree with the dense matrices
            let y = [0.3, -1.0, 2.0, 0.7, -0.2, 0.9, 1.1, -0.6];
            let aty = a.transpose() * vector(&y);
            let bty = b.transpose() * vector(&y);
            for i in 0..8 {
                assert!((jac.at_mul(&y)[i] - aty[i]).abs() < 1e-12);
            }
            for i in 0..3 {
                assert!((jac.bt_mul(&y)[i] - bty[i]).abs() < 1e-12);
            }
            // the sparse entry lists hold every non-zero of the dense matrices
            let mut rebuilt = SMatrix::<f64, 8, 8>::zeros();
            for (r, c, v) in jac.a_entries() {
                rebuilt[(r, c)] = v;
            }
            assert_eq!(rebuilt, a);
            let mut rebuilt = SMatrix::<f64, 8, 3>::zeros();
            for (r, c, v) in jac.b_entries() {
                rebuilt[(r, c)] = v;
            }
            assert_eq!(rebuilt, b);
            // the affine term reproduces the nonlinear step at the linearisation point
            let (jac2, c) = m.linearize(&x, &u, dt);
            let lin: Vec<f64> = (0..8).map(|i| jac2.a_mul(&x)[i] + jac2.b_mul(&u)[i] + c[i]).collect();
            let next = m.euler_step(&x, &u, dt);
            for i in 0..8 {
                assert!((lin[i] - next[i]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn hover_is_an_equilibrium() {
        let m = model();
        let x = [1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let f = m.derivative(&x, &m.hover_input());
        assert!(f.iter().all(|v| v.abs() < 1e-12), "{f:?}");
        let later = m.integrate(&x, &m.hover_input(), 10.0, 0.001);
        assert!(later.iter().zip(x).all(|(a, b)| (a - b).abs() < 1e-9), "{later:?}");
    }

    #[test]
    fn free_fall_follows_the_drag_solution() {
        let m = model();
        let x0 = [0.0, 0.0, 100.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let t = 2.0;
        let x = m.integrate(&x0, &[0.0, 0.0, 0.0], t, 0.001);
        // vz' = -g - Az vz: vz(t) = -(g/Az)(1 - exp(-Az t)), z(t) = z0 - (g/Az)(t - (1 - exp(-Az t))/Az)
        let (g, az) = (m.gravity, m.drag[2]);
        let vz = -(g / az) * (1.0 - (-az * t).exp());
        let z = 100.0 - (g / az) * (t - (1.0 - (-az * t).exp()) / az);
        assert!((x[5] - vz).abs() < 1e-8, "vz {} vs {vz}", x[5]);
        assert!((x[2] - z).abs() < 1e-8, "z {} vs {z}", x[2]);
        assert!(x[0].abs() < 1e-12 && x[1].abs() < 1e-12 && x[3].abs() < 1e-12);
    }

    #[test]
    fn roll_reference_step_is_first_order_and_accelerates_towards_minus_y() {
        let m = model();
        let u = [m.gravity, 0.2, 0.0];
        let x = m.integrate(&[0.0; 8], &u, m.tau[0], 0.001);
        // one time constant: 1 - 1/e of the gain times the reference
        let expected = m.gain[0] * 0.2 * (1.0 - (-1.0f64).exp());
        assert!((x[6] - expected).abs() < 1e-9, "roll {} vs {expected}", x[6]);
        assert!(x[4] < 0.0 && x[1] < 0.0, "a positive roll moves towards -y: {x:?}");
        assert!(x[7].abs() < 1e-12 && x[3].abs() < 1e-12);
        // the Euler step approaches the same response
        let mut xe = [0.0; 8];
        for _ in 0..200 {
            xe = m.euler_step(&xe, &u, 0.001);
        }
        assert!((xe[6] - expected).abs() < 1e-3);
    }

    #[test]
    fn feed_forward_attitude_holds_the_acceleration() {
        let m = model();
        let (acc, vel) = ([0.5, -0.8, 0.3], [1.0, 0.5, -0.2]);
        let (t, roll, pitch) = m.attitude_for(&acc, &vel);
        let x = [0.0, 0.0, 0.0, vel[0], vel[1], vel[2], roll, pitch];
        let f = m.derivative(&x, &[t, roll, pitch]);
        for i in 0..3 {
            assert!((f[3 + i] - acc[i]).abs() < 1e-12, "{f:?}");
        }
    }
}
