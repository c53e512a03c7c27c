//! The RotorS hummingbird as the paper flew it in Gazebo: a rigid body with four rotors,
//! motor lag, rotor drag, and RotorS' geometric attitude controller (after Lee et al.)
//! between the `RollPitchYawrateThrust` command and the rotor speeds.
//!
//! ```text
//! p' = v
//! v' = R F_b / m + [0, 0, -g]                      F_b = sum_i (k_f w_i^2 e3 + D_i)
//! q' = q (x) [omega / 2, 0]                        (body to world, [x, y, z, w])
//! J omega' = tau_b - omega x J omega               tau_b = sum_i r_i x (k_f w_i^2 e3 + D_i)
//!                                                        - dir_i k_m k_f w_i^2 e3 - |w_i| c_rm v_perp,i
//! w_i' = (w_ref,i - w_i) / tau_up   (w_ref,i > w_i), or / tau_down
//! D_i  = -|w_i| c_d v_perp,i                       v_perp,i: rotor i's air velocity in the body
//!                                                  frame (v - wind, plus omega x r_i), its x, y
//! ```
//!
//! The rotor speed references come from [`attitude_controller`] (RotorS'
//! `roll_pitch_yawrate_thrust_controller`): the command's roll and pitch about the
//! heading frame (`R_des = Rz(yaw) Rx(roll) Ry(pitch)`), its yaw rate, its thrust in
//! newtons, through the allocation matrix of the "+" layout; clipped at 0 and at the
//! rotor speed limit (838 rad/s: 6.0 N a rotor, 24.0 N in all). Every figure is in
//! [`RotorsParams::default`].
//!
//! The rigid body is the base link and the four rotors (9 g each, point masses at the
//! rotor positions) as Gazebo assembles them, so its inertia is the base link's plus the
//! rotors' (Ixx = Iyy = 0.00752, Izz = 0.01304 kg m^2); the controller divides its gains
//! by the base link's (0.007, 0.007, 0.012), as RotorS' controller parameters do. The
//! rotors' own spin (gyroscopic) moments are left out: two turn each way and cancel at
//! equal speeds.
//!
//! **Integration.** RK4 at the plant step (1 ms by default), the attitude controller
//! run once a step and its rotor speeds held over it. The fastest dynamics are the
//! motors' (time constant 12.5 ms speeding up): 1 ms is 0.08 of it, where RK4's error
//! per step is of order 0.08^5 and far from its stability limit (2.8 time constants a
//! step); the attitude loop is slower (roll and pitch: natural frequency 9.6 rad/s,
//! yaw: 0.52 s), and holding the rotor speeds for 1 ms is a delay of 0.5 ms, 4 % of the
//! motor lag. `tests::halving_the_step_changes_the_trajectory_by_little` bounds what
//! halving the step changes.
//!
//! Two consequences of these figures worth knowing (both tested): rotor drag is taken
//! at each rotor, so a yaw rate drags the rotors sideways and the yaw rate settles at
//! 0.855 of the command; and since `R_des = Rz(yaw) Rx(roll) Ry(pitch)` with the yaw read
//! as ZYX, a held roll and pitch together keep turning the heading (0.128 rad/s at 0.3
//! rad each, negligible at a flight's small angles, and the controller's yaw hold
//! commands it back).
//!
//! **Ground.** Below z = 0 the UAV rests: level at its heading, no velocity, no rotation,
//! until the thrust lifts it. Before its first command the rotors stand still.
//!
//! **Odometry** as RotorS' odometry sensor publishes it ([`RotorsPlant::odometry`]):
//! pose in the world frame, twist in the body frame, optionally with RotorS' noise
//! ([`RotorsNoise`]).

use edge_mpc_controller::control::quat_to_rpy;
use mpc::sim::Rng;

use crate::plant::{Command, Measurement};

type Vec3 = [f64; 3];
type Mat3 = [[f64; 3]; 3];

/// The figures of the RotorS hummingbird and of its attitude controller.
#[derive(Debug, Clone, PartialEq)]
pub struct RotorsParams {
    /// Mass of the base link, kg.
    pub body_mass_kg: f64,
    /// Mass of one rotor, kg.
    pub rotor_mass_kg: f64,
    /// Diagonal inertia of the base link, kg m^2.
    pub body_inertia: Vec3,
    /// Distance of each rotor from the centre, m.
    pub arm_m: f64,
    /// Height of the rotors above the centre, m.
    pub rotor_height_m: f64,
    /// Angle of each rotor's arm from the body's x axis, rad.
    pub rotor_angles: [f64; 4],
    /// Turning direction of each rotor: -1 clockwise, +1 counter-clockwise.
    pub rotor_directions: [f64; 4],
    /// Thrust of a rotor per squared speed, N / (rad/s)^2.
    pub thrust_constant: f64,
    /// Yaw moment of a rotor per newton of its thrust, m.
    pub moment_constant: f64,
    /// Largest rotor speed, rad/s.
    pub max_rotor_speed: f64,
    /// Time constant of a rotor speeding up, s.
    pub motor_tau_up: f64,
    /// Time constant of a rotor slowing down, s.
    pub motor_tau_down: f64,
    /// Rotor drag: force per rotor speed per unit of perpendicular air speed, N s / (rad m).
    pub rotor_drag_coefficient: f64,
    /// Rolling moment per rotor speed per unit of perpendicular air speed.
    pub rolling_moment_coefficient: f64,
    /// Gravitational acceleration, m/s^2.
    pub gravity: f64,
    /// Attitude gains k_R (roll, pitch, yaw).
    pub attitude_gain: Vec3,
    /// Angular rate gains k_omega (roll, pitch, yaw).
    pub angular_rate_gain: Vec3,
    /// The inertia the controller assumes (its gains are divided by it), kg m^2.
    pub controller_inertia: Vec3,
}

impl Default for RotorsParams {
    /// The hummingbird (`hummingbird.xacro`, `hummingbird.yaml`) and the gains of
    /// `roll_pitch_yawrate_thrust_controller_hummingbird.yaml`.
    fn default() -> Self {
        use std::f64::consts::{FRAC_PI_2, PI};
        Self {
            body_mass_kg: 0.68,
            rotor_mass_kg: 0.009,
            body_inertia: [0.007, 0.007, 0.012],
            arm_m: 0.17,
            rotor_height_m: 0.01,
            rotor_angles: [0.0, FRAC_PI_2, PI, -FRAC_PI_2],
            rotor_directions: [-1.0, 1.0, -1.0, 1.0],
            thrust_constant: 8.54858e-06,
            moment_constant: 0.016,
            max_rotor_speed: 838.0,
            motor_tau_up: 0.0125,
            motor_tau_down: 0.025,
            rotor_drag_coefficient: 8.06428e-05,
            rolling_moment_coefficient: 1e-6,
            gravity: 9.81,
            attitude_gain: [0.7, 0.7, 0.035],
            angular_rate_gain: [0.1, 0.1, 0.025],
            controller_inertia: [0.007, 0.007, 0.012],
        }
    }
}

impl RotorsParams {
    /// Total mass, kg (0.716 for the hummingbird).
    pub fn mass_kg(&self) -> f64 {
        self.body_mass_kg + 4.0 * self.rotor_mass_kg
    }

    /// Rotor `i`'s position in the body frame, m.
    pub fn rotor_position(&self, i: usize) -> Vec3 {
        let (s, c) = self.rotor_angles[i].sin_cos();
        [self.arm_m * c, self.arm_m * s, self.rotor_height_m]
    }

    /// The rigid body's diagonal inertia: the base link's plus the rotors' as point
    /// masses (the off-diagonal terms cancel in the symmetric layout), kg m^2.
    pub fn inertia(&self) -> Vec3 {
        let mut j = self.body_inertia;
        for i in 0..4 {
            let [x, y, z] = self.rotor_position(i);
            j[0] += self.rotor_mass_kg * (y * y + z * z);
            j[1] += self.rotor_mass_kg * (x * x + z * z);
            j[2] += self.rotor_mass_kg * (x * x + y * y);
        }
        j
    }

    /// Thrust of one rotor at its largest speed, N.
    pub fn max_rotor_thrust(&self) -> f64 {
        self.thrust_constant * self.max_rotor_speed * self.max_rotor_speed
    }

    /// The rotor speed that holds a hover, `sqrt(m g / (4 k_f))`, rad/s.
    pub fn hover_rotor_speed(&self) -> f64 {
        (self.mass_kg() * self.gravity / (4.0 * self.thrust_constant)).sqrt()
    }

    /// The allocation matrix: rows roll moment, pitch moment, yaw moment, total thrust,
    /// per unit squared rotor speed; a column per rotor.
    pub fn allocation(&self) -> [[f64; 4]; 4] {
        let k = self.thrust_constant;
        std::array::from_fn(|row| {
            std::array::from_fn(|i| {
                let (s, c) = self.rotor_angles[i].sin_cos();
                match row {
                    0 => s * self.arm_m * k,
                    1 => -c * self.arm_m * k,
                    2 => -self.rotor_directions[i] * k * self.moment_constant,
                    _ => k,
                }
            })
        })
    }

    /// `A^T (A A^T)^-1`, which maps moments and thrust to squared rotor speeds, as
    /// RotorS computes it. `None` if the layout cannot produce every moment.
    pub fn allocation_inverse(&self) -> Option<[[f64; 4]; 4]> {
        let a = self.allocation();
        let mut aat = [[0.0; 4]; 4];
        for (r, row) in aat.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = (0..4).map(|k| a[r][k] * a[c][k]).sum();
            }
        }
        let inv = invert4(aat)?;
        let mut out = [[0.0; 4]; 4];
        for (r, row) in out.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = (0..4).map(|k| a[k][r] * inv[k][c]).sum();
            }
        }
        Some(out)
    }
}

/// Gauss-Jordan inverse with partial pivoting.
fn invert4(mut m: [[f64; 4]; 4]) -> Option<[[f64; 4]; 4]> {
    let mut inv = [[0.0; 4]; 4];
    for (i, row) in inv.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    // each row scaled to a largest entry of 1 first: the rows differ by orders of
    // magnitude (moments per w^2 against thrust per w^2)
    for (row, irow) in m.iter_mut().zip(inv.iter_mut()) {
        let s = row.iter().fold(0.0f64, |s, v| s.max(v.abs()));
        if s == 0.0 {
            return None;
        }
        row.iter_mut().for_each(|v| *v /= s);
        irow.iter_mut().for_each(|v| *v /= s);
    }
    for col in 0..4 {
        let pivot = (col..4).max_by(|&a, &b| m[a][col].abs().total_cmp(&m[b][col].abs()))?;
        if m[pivot][col].abs() <= 1e-12 {
            return None;
        }
        m.swap(col, pivot);
        inv.swap(col, pivot);
        let p = m[col][col];
        for k in 0..4 {
            m[col][k] /= p;
            inv[col][k] /= p;
        }
        for r in 0..4 {
            if r != col {
                let f = m[r][col];
                for k in 0..4 {
                    m[r][k] -= f * m[col][k];
                    inv[r][k] -= f * inv[col][k];
                }
            }
        }
    }
    Some(inv)
}

/// The state of the rigid body and its rotors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RotorsState {
    /// Position in the world frame, m.
    pub position: Vec3,
    /// Velocity in the world frame, m/s.
    pub velocity: Vec3,
    /// Orientation, body to world, `[x, y, z, w]`.
    pub orientation: [f64; 4],
    /// Angular velocity in the body frame, rad/s.
    pub angular_velocity: Vec3,
    /// Rotor speeds, rad/s.
    pub rotor_speeds: [f64; 4],
}

impl Default for RotorsState {
    fn default() -> Self {
        Self {
            position: [0.0; 3],
            velocity: [0.0; 3],
            orientation: [0.0, 0.0, 0.0, 1.0],
            angular_velocity: [0.0; 3],
            rotor_speeds: [0.0; 4],
        }
    }
}

impl RotorsState {
    /// Resting on the ground at `(x, y)`, rotors still.
    pub fn on_ground(x: f64, y: f64) -> Self {
        Self {
            position: [x, y, 0.0],
            ..Self::default()
        }
    }

    /// Hovering at `position`, level, the rotors at hover speed.
    pub fn hovering(params: &RotorsParams, position: Vec3) -> Self {
        Self {
            position,
            rotor_speeds: [params.hover_rotor_speed(); 4],
            ..Self::default()
        }
    }

    /// Roll, pitch, yaw (ZYX Euler angles, as the controller reads the odometry), rad.
    pub fn rpy(&self) -> Vec3 {
        quat_to_rpy(self.orientation)
    }

    /// Body to world rotation.
    pub fn rotation(&self) -> Mat3 {
        rotation_of(self.orientation)
    }

    fn add(&self, k: &RotorsState, h: f64) -> RotorsState {
        let f3 = |a: Vec3, b: Vec3| [0, 1, 2].map(|i| a[i] + h * b[i]);
        let f4 = |a: [f64; 4], b: [f64; 4]| [0, 1, 2, 3].map(|i| a[i] + h * b[i]);
        RotorsState {
            position: f3(self.position, k.position),
            velocity: f3(self.velocity, k.velocity),
            orientation: f4(self.orientation, k.orientation),
            angular_velocity: f3(self.angular_velocity, k.angular_velocity),
            rotor_speeds: f4(self.rotor_speeds, k.rotor_speeds),
        }
    }
}

fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn mat_vec(m: &Mat3, v: Vec3) -> Vec3 {
    [0, 1, 2].map(|i| m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2])
}

fn mat_t_vec(m: &Mat3, v: Vec3) -> Vec3 {
    [0, 1, 2].map(|j| m[0][j] * v[0] + m[1][j] * v[1] + m[2][j] * v[2])
}

fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

fn transpose(a: &Mat3) -> Mat3 {
    std::array::from_fn(|i| std::array::from_fn(|j| a[j][i]))
}

/// The rotation of a unit quaternion `[x, y, z, w]`.
pub fn rotation_of(q: [f64; 4]) -> Mat3 {
    let [x, y, z, w] = q;
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// Hamilton product of quaternions `[x, y, z, w]`.
pub fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

fn normalized(q: [f64; 4]) -> [f64; 4] {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    q.map(|v| v / n)
}

/// The quaternion of a rotation about z.
pub fn yaw_quaternion(yaw: f64) -> [f64; 4] {
    let (s, c) = (yaw / 2.0).sin_cos();
    [0.0, 0.0, s, c]
}

fn rot_x(a: f64) -> Mat3 {
    let (s, c) = a.sin_cos();
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}

fn rot_y(a: f64) -> Mat3 {
    let (s, c) = a.sin_cos();
    [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
}

fn rot_z(a: f64) -> Mat3 {
    let (s, c) = a.sin_cos();
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

/// RotorS' `roll_pitch_yawrate_thrust_controller`: the squared-speed allocation of the
/// angular acceleration that corrects the attitude and rate errors, and of the thrust;
/// returns the rotor speed references, rad/s (before the motors' speed limit).
///
/// `allocation_inverse` is [`RotorsParams::allocation_inverse`], computed once.
pub fn attitude_controller(
    params: &RotorsParams,
    allocation_inverse: &[[f64; 4]; 4],
    orientation: [f64; 4],
    angular_velocity: Vec3,
    command: &Command,
) -> [f64; 4] {
    let r = rotation_of(orientation);
    let yaw = r[1][0].atan2(r[0][0]);
    let r_des = mat_mul(&mat_mul(&rot_z(yaw), &rot_x(command.roll)), &rot_y(command.pitch));
    let rdt_r = mat_mul(&transpose(&r_des), &r);
    let rt_rd = transpose(&rdt_r);
    // e_R = vee(0.5 (R_des' R - R' R_des))
    let e = |i: usize, j: usize| 0.5 * (rdt_r[i][j] - rt_rd[i][j]);
    let e_r = [e(2, 1), e(0, 2), e(1, 0)];
    let rate_des = mat_vec(&rdt_r, [0.0, 0.0, command.yaw_rate]);
    let e_w = [0, 1, 2].map(|i| angular_velocity[i] - rate_des[i]);
    let j = params.controller_inertia;
    let (kr, kw) = (params.attitude_gain, params.angular_rate_gain);
    // angular acceleration -e_R k_R / J - e_w k_w / J, times J: the moments wanted
    let moments: Vec3 = [0, 1, 2].map(|i| j[i] * (-e_r[i] * kr[i] / j[i] - e_w[i] * kw[i] / j[i]));
    let wanted = [moments[0], moments[1], moments[2], command.thrust_n];
    allocation_inverse.map(|row| {
        let w2: f64 = (0..4).map(|k| row[k] * wanted[k]).sum();
        w2.max(0.0).sqrt()
    })
}

/// The simulated RotorS hummingbird.
#[derive(Debug, Clone)]
pub struct RotorsPlant {
    pub params: RotorsParams,
    pub state: RotorsState,
    /// The command the attitude controller follows; `None` before the first (rotors off).
    pub command: Option<Command>,
    allocation_inverse: [[f64; 4]; 4],
    inertia: Vec3,
}

impl RotorsPlant {
    /// A plant at `state` with no command yet. Fails if the rotor layout cannot produce
    /// every moment.
    pub fn new(params: RotorsParams, state: RotorsState) -> anyhow::Result<Self> {
        let allocation_inverse = params
            .allocation_inverse()
            .ok_or_else(|| anyhow::anyhow!("the rotor layout's allocation matrix is singular"))?;
        anyhow::ensure!(
            params.mass_kg() > 0.0 && params.inertia().iter().all(|&j| j > 0.0),
            "mass and inertia must be positive"
        );
        anyhow::ensure!(
            params.motor_tau_up > 0.0 && params.motor_tau_down > 0.0,
            "the motor time constants must be positive"
        );
        Ok(Self {
            inertia: params.inertia(),
            params,
            state,
            command: None,
            allocation_inverse,
        })
    }

    /// The hummingbird at `state`.
    pub fn hummingbird(state: RotorsState) -> Self {
        Self::new(RotorsParams::default(), state).unwrap_or_else(|e| unreachable!("the hummingbird's figures: {e}"))
    }

    /// The thrust that holds a hover, N.
    pub fn hover_thrust(&self) -> f64 {
        self.params.mass_kg() * self.params.gravity
    }

    /// The rotor speeds the motors are driven towards now, rad/s: the attitude
    /// controller's, limited to the rotor speed limit; all 0 before the first command.
    pub fn rotor_references(&self) -> [f64; 4] {
        match &self.command {
            None => [0.0; 4],
            Some(c) => attitude_controller(
                &self.params,
                &self.allocation_inverse,
                self.state.orientation,
                self.state.angular_velocity,
                c,
            )
            .map(|w| w.clamp(0.0, self.params.max_rotor_speed)),
        }
    }

    /// The total thrust of the rotors now, N.
    pub fn total_thrust(&self) -> f64 {
        let k = self.params.thrust_constant;
        self.state.rotor_speeds.iter().map(|w| k * w * w).sum()
    }

    /// The force and moment on the body (body frame) at `x` in `wind` (world frame, m/s).
    pub fn wrench(&self, x: &RotorsState, wind: Vec3) -> (Vec3, Vec3) {
        let p = &self.params;
        let r = rotation_of(x.orientation);
        let air = mat_t_vec(&r, [0, 1, 2].map(|i| x.velocity[i] - wind[i]));
        let mut force = [0.0; 3];
        let mut moment = [0.0; 3];
        for i in 0..4 {
            let w = x.rotor_speeds[i];
            let thrust = p.thrust_constant * w * w;
            let at = p.rotor_position(i);
            let v_rotor = cross(x.angular_velocity, at);
            let v_perp = [air[0] + v_rotor[0], air[1] + v_rotor[1], 0.0];
            let drag = v_perp.map(|v| -w.abs() * p.rotor_drag_coefficient * v);
            let f = [drag[0], drag[1], thrust];
            let arm = cross(at, f);
            for k in 0..3 {
                force[k] += f[k];
                moment[k] += arm[k] - w.abs() * p.rolling_moment_coefficient * v_perp[k];
            }
            moment[2] += -p.rotor_directions[i] * p.moment_constant * thrust;
        }
        (force, moment)
    }

    /// The time derivative of `x` with the motors driven to `references` in `wind`.
    pub fn derivative(&self, x: &RotorsState, references: &[f64; 4], wind: Vec3) -> RotorsState {
        let p = &self.params;
        let (force, moment) = self.wrench(x, wind);
        let r = rotation_of(x.orientation);
        let fw = mat_vec(&r, force);
        let m = p.mass_kg();
        let w = x.angular_velocity;
        let j = self.inertia;
        let jw = [j[0] * w[0], j[1] * w[1], j[2] * w[2]];
        let gyro = cross(w, jw);
        let q_dot = quat_mul(x.orientation, [w[0], w[1], w[2], 0.0]).map(|v| 0.5 * v);
        RotorsState {
            position: x.velocity,
            velocity: [fw[0] / m, fw[1] / m, fw[2] / m - p.gravity],
            orientation: q_dot,
            angular_velocity: [0, 1, 2].map(|i| (moment[i] - gyro[i]) / j[i]),
            rotor_speeds: std::array::from_fn(|i| {
                let tau = if references[i] > x.rotor_speeds[i] {
                    p.motor_tau_up
                } else {
                    p.motor_tau_down
                };
                (references[i] - x.rotor_speeds[i]) / tau
            }),
        }
    }

    /// Advances by `dt` seconds in `wind` (world frame, m/s): the attitude controller
    /// once, then one RK4 step with its rotor speeds held.
    pub fn step(&mut self, dt: f64, wind: Vec3) {
        let refs = self.rotor_references();
        let x = self.state;
        let k1 = self.derivative(&x, &refs, wind);
        let k2 = self.derivative(&x.add(&k1, dt / 2.0), &refs, wind);
        let k3 = self.derivative(&x.add(&k2, dt / 2.0), &refs, wind);
        let k4 = self.derivative(&x.add(&k3, dt), &refs, wind);
        let mut next = x;
        for (k, w) in [(k1, 1.0), (k2, 2.0), (k3, 2.0), (k4, 1.0)] {
            next = next.add(&k, dt * w / 6.0);
        }
        next.orientation = normalized(next.orientation);
        if next.position[2] <= 0.0 {
            // resting on the ground: level at its heading, still
            next.position[2] = 0.0;
            next.velocity = [0.0; 3];
            next.angular_velocity = [0.0; 3];
            next.orientation = yaw_quaternion(next.rpy()[2]);
        }
        self.state = next;
    }

    /// What RotorS' odometry sensor publishes: position and orientation in the world
    /// frame, linear and angular velocity in the body frame; with `noise`, RotorS' noise.
    pub fn odometry(&self, noise: Option<&RotorsNoise>, rng: &mut Rng) -> Measurement {
        rotors_odometry(
            self.state.position,
            self.state.orientation,
            self.state.velocity,
            self.state.angular_velocity,
            noise,
            rng,
        )
    }
}

/// The noise of RotorS' odometry sensor when switched on: Gaussian, per axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RotorsNoise {
    /// Position, m.
    pub position: f64,
    /// The vector part of a small rotation quaternion composed with the orientation.
    pub orientation: f64,
    /// Linear velocity (body frame), m/s.
    pub linear_velocity: f64,
    /// Angular velocity (body frame), rad/s.
    pub angular_velocity: f64,
}

impl Default for RotorsNoise {
    /// `mav_generic_odometry_sensor.gazebo` with noise on.
    fn default() -> Self {
        Self {
            position: 0.01,
            orientation: 0.017,
            linear_velocity: 0.01,
            angular_velocity: 0.0,
        }
    }
}

/// The odometry of a true state (world position, orientation `[x, y, z, w]` body to
/// world, world velocity, body angular velocity) as RotorS publishes it.
pub fn rotors_odometry(
    position: Vec3,
    orientation: [f64; 4],
    velocity: Vec3,
    angular_velocity: Vec3,
    noise: Option<&RotorsNoise>,
    rng: &mut Rng,
) -> Measurement {
    let linear_body = mat_t_vec(&rotation_of(orientation), velocity);
    let Some(n) = noise else {
        return Measurement {
            position,
            orientation,
            linear_body,
            angular_body: angular_velocity,
        };
    };
    let mut g = |sigma: f64| if sigma > 0.0 { sigma * rng.normal() } else { 0.0 };
    let position = position.map(|p| p + g(n.position));
    let dq = normalized([g(n.orientation), g(n.orientation), g(n.orientation), 1.0]);
    let linear_body = linear_body.map(|v| v + g(n.linear_velocity));
    let angular_body = angular_velocity.map(|v| v + g(n.angular_velocity));
    Measurement {
        position,
        orientation: quat_mul(orientation, dq),
        linear_body,
        angular_body,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use edge_mpc_controller::control::{odometry_to_state, rotate};
    use edge_mpc_ros::msgs::Odometry;

    fn fly(plant: &mut RotorsPlant, seconds: f64, dt: f64) {
        for _ in 0..(seconds / dt).round() as usize {
            plant.step(dt, [0.0; 3]);
        }
    }

    fn hovering_at(z: f64) -> RotorsPlant {
        let params = RotorsParams::default();
        let state = RotorsState::hovering(&params, [0.0, 0.0, z]);
        let mut plant = RotorsPlant::hummingbird(state);
        plant.command = Some(Command {
            thrust_n: plant.hover_thrust(),
            ..Command::default()
        });
        plant
    }

    fn norm(v: Vec3) -> f64 {
        v.iter().map(|x| x * x).sum::<f64>().sqrt()
    }

    #[test]
    fn the_hummingbirds_figures() {
        let p = RotorsParams::default();
        assert!((p.mass_kg() - 0.716).abs() < 1e-12);
        // the rotor masses at 0.17 m add 2 m r^2 to Ixx and Iyy, 4 m r^2 to Izz
        let j = p.inertia();
        assert!((j[0] - (0.007 + 2.0 * 0.009 * (0.17f64.powi(2)) + 4.0 * 0.009 * 1e-4)).abs() < 1e-12);
        assert!((j[2] - (0.012 + 4.0 * 0.009 * 0.17f64.powi(2))).abs() < 1e-12);
        // 838 rad/s: 6.0 N a rotor
        assert!((p.max_rotor_thrust() - 6.0).abs() < 0.01, "{}", p.max_rotor_thrust());
        // A A^+ = I: the allocation produces exactly the moments and thrust asked for
        let (a, ai) = (p.allocation(), p.allocation_inverse().unwrap_or_default());
        for (r, row) in a.iter().enumerate() {
            for c in 0..4 {
                let v: f64 = row.iter().zip(&ai).map(|(x, inv)| x * inv[c]).sum();
                assert!((v - f64::from(u8::from(r == c))).abs() < 1e-9, "({r}, {c}): {v}");
            }
        }
    }

    #[test]
    fn hover_rotor_speed_holds_altitude() {
        // sqrt(m g / (4 k_f)) = sqrt(0.716 * 9.81 / (4 * 8.54858e-6)) = 453.2 rad/s
        let expect = (0.716f64 * 9.81 / (4.0 * 8.54858e-06)).sqrt();
        assert!((expect - 453.2).abs() < 0.05, "{expect}");
        let mut plant = hovering_at(1.5);
        assert_eq!(plant.rotor_references().map(|w| (w - expect).abs() < 1e-9), [true; 4]);
        fly(&mut plant, 10.0, 0.001);
        let s = plant.state;
        assert!(
            s.rotor_speeds.iter().all(|w| (w - expect).abs() < 1e-9),
            "{:?}",
            s.rotor_speeds
        );
        assert!((s.position[2] - 1.5).abs() < 1e-9, "z = {}", s.position[2]);
        assert!(norm(s.velocity) < 1e-9 && norm(s.angular_velocity) < 1e-9, "{s:?}");
        assert!((plant.total_thrust() - 0.716 * 9.81).abs() < 1e-9);
        // From rotors at rest the motors spin up, w = w_h (1 - e^(-t / tau_up)), so the
        // thrust m g (w / w_h)^2 falls short by m g (2 e^(-t/tau) - e^(-2t/tau)): the UAV
        // loses 1.5 g tau_up = 0.184 m/s on the way and, with no position loop, keeps
        // sinking at that speed.
        let mut plant = hovering_at(1.5);
        plant.state.rotor_speeds = [0.0; 4];
        fly(&mut plant, 1.0, 0.001);
        assert!(plant.state.rotor_speeds.iter().all(|w| (w - expect).abs() < 1e-6));
        let vz = plant.state.velocity[2];
        assert!((vz / (-1.5 * 9.81 * 0.0125) - 1.0).abs() < 0.01, "vz {vz}");
    }

    #[test]
    fn free_fall_without_thrust() {
        // no command: rotors still, no rotor drag, so z = z0 - g t^2 / 2 and the momentum
        // grows by m g t; a zero-thrust level command keeps the rotors still as well
        for command in [None, Some(Command::default())] {
            let mut plant = RotorsPlant::hummingbird(RotorsState {
                position: [0.0, 0.0, 100.0],
                ..RotorsState::default()
            });
            plant.command = command;
            let t = 3.0;
            fly(&mut plant, t, 0.001);
            let s = plant.state;
            assert!(
                (s.position[2] - (100.0 - 9.81 * t * t / 2.0)).abs() < 1e-9,
                "{command:?}: {s:?}"
            );
            assert!((0.716 * s.velocity[2] + 0.716 * 9.81 * t).abs() < 1e-9);
            assert_eq!(s.rotor_speeds, [0.0; 4]);
            assert!(norm(s.angular_velocity) < 1e-12);
            // and the ground stops it, level
            fly(&mut plant, 5.0, 0.001);
            assert_eq!(plant.state.position[2], 0.0);
            assert_eq!(plant.state.velocity, [0.0; 3]);
        }
    }

    #[test]
    fn rests_on_the_ground_until_the_thrust_lifts_it() {
        let mut plant = RotorsPlant::hummingbird(RotorsState::on_ground(1.0, 2.0));
        fly(&mut plant, 1.0, 0.001);
        assert_eq!(
            plant.state,
            RotorsState::on_ground(1.0, 2.0),
            "before the first command"
        );
        plant.command = Some(Command {
            thrust_n: 0.9 * plant.hover_thrust(),
            ..Command::default()
        });
        fly(&mut plant, 1.0, 0.001);
        assert_eq!(plant.state.position, [1.0, 2.0, 0.0], "below the weight");
        plant.command = Some(Command {
            thrust_n: 1.2 * plant.hover_thrust(),
            ..Command::default()
        });
        fly(&mut plant, 1.0, 0.001);
        // 0.2 g up after the motor lag: about 0.98 m in 1 s
        assert!(
            plant.state.position[2] > 0.8 && plant.state.position[2] < 1.0,
            "{:?}",
            plant.state
        );
    }

    #[test]
    fn the_total_thrust_is_limited_to_24_n() {
        let mut plant = hovering_at(5.0);
        plant.command = Some(Command {
            thrust_n: 100.0,
            ..Command::default()
        });
        assert_eq!(plant.rotor_references(), [838.0; 4]);
        fly(&mut plant, 0.3, 0.001);
        let limit = 4.0 * 8.54858e-06 * 838.0f64.powi(2);
        assert!((limit - 24.0).abs() < 0.02, "{limit}");
        assert!((plant.total_thrust() - limit).abs() < 1e-6, "{}", plant.total_thrust());
        // climbing at (24.01 N / m - g) = 23.7 m/s^2, no more
        let v0 = plant.state.velocity[2];
        fly(&mut plant, 0.1, 0.001);
        let a = (plant.state.velocity[2] - v0) / 0.1;
        assert!((a - (limit / 0.716 - 9.81)).abs() < 1e-6, "a = {a}");
    }

    /// Rise time (10 % to 90 %), 2 % settling time and overshoot of a step response.
    fn step_metrics(t: &[f64], y: &[f64], target: f64) -> (f64, f64, f64) {
        let cross = |level: f64| t[y.iter().position(|v| *v >= level * target).unwrap_or(y.len() - 1)];
        let rise = cross(0.9) - cross(0.1);
        let last_out = y.iter().rposition(|v| (v - target).abs() > 0.02 * target).unwrap_or(0);
        let settle = t[(last_out + 1).min(t.len() - 1)];
        let overshoot = y.iter().fold(f64::MIN, |m, v| m.max(*v)) / target - 1.0;
        (rise, settle, overshoot)
    }

    #[test]
    fn roll_and_pitch_step_responses_follow_the_gains() {
        // Small angles about one axis: the controller's moment is J_c (-e k_R / J_c - e_w
        // k_w / J_c) = -k_R (a - a_cmd) - k_w a' (its inertia cancels), and the body's is
        // J a'' = M, J its own inertia (0.00752 kg m^2 with the rotors). Without motor lag
        // that is second order, w_n = sqrt(k_R / J) = 9.65 rad/s, zeta = k_w / (2 sqrt(k_R
        // J)) = 0.689: a step rises (10 to 90 %) in 0.217 s, settles within 2 % in 0.622 s,
        // overshoots 5.0 %. The moment comes from two rotors speeding up (12.5 ms) and two
        // slowing down (25 ms): a first-order lag M' = (M_cmd - M) / tau_m on it, tau_m =
        // 18.75 ms, lowers the damping: 0.187 s, 0.555 s, 5.75 % (computed below). The
        // plant must be within 5 % of those times and 1 point of that overshoot. (Rotor
        // drag off: the sideways drift it causes would tilt the UAV a little.)
        let p = RotorsParams {
            rotor_drag_coefficient: 0.0,
            rolling_moment_coefficient: 0.0,
            ..RotorsParams::default()
        };
        let j = p.inertia()[0];
        let (kr, kw) = (p.attitude_gain[0], p.angular_rate_gain[0]);
        let (wn, zeta) = ((kr / j).sqrt(), kw / (2.0 * (kr * j).sqrt()));
        assert!((wn - 9.65).abs() < 0.01 && (zeta - 0.689).abs() < 0.001, "{wn} {zeta}");
        let times: Vec<f64> = (1..=3000).map(|k| f64::from(k) * 0.001).collect();
        let linear = |tau_m: f64| {
            let (mut a, mut rate, mut m) = (0.0, 0.0, 0.0);
            let h = 1e-5;
            let mut y = Vec::with_capacity(times.len());
            for k in 1..=300_000 {
                let wanted = -kr * (a - 1.0) - kw * rate;
                m = if tau_m > 0.0 {
                    m + h * (wanted - m) / tau_m
                } else {
                    wanted
                };
                rate += h * m / j;
                a += h * rate;
                if k % 100 == 0 {
                    y.push(a);
                }
            }
            step_metrics(&times, &y, 1.0)
        };
        let (rise0, settle0, over0) = linear(0.0);
        assert!(
            (rise0 - 0.217).abs() < 0.002 && (settle0 - 0.622).abs() < 0.002 && (over0 - 0.050).abs() < 0.001,
            "second order: {rise0} {settle0} {over0}"
        );
        let (rise1, settle1, over1) = linear((p.motor_tau_up + p.motor_tau_down) / 2.0);
        assert!(
            (rise1 - 0.187).abs() < 0.002 && (settle1 - 0.555).abs() < 0.003 && (over1 - 0.0575).abs() < 0.001,
            "with the motor lag: {rise1} {settle1} {over1}"
        );
        for axis in 0..2 {
            let step = 0.1;
            let state = RotorsState::hovering(&p, [0.0, 0.0, 20.0]);
            let mut plant = RotorsPlant::new(p.clone(), state).unwrap_or_else(|e| panic!("{e}"));
            let mut cmd = Command {
                thrust_n: plant.hover_thrust(),
                ..Command::default()
            };
            if axis == 0 {
                cmd.roll = step;
            } else {
                cmd.pitch = step;
            }
            plant.command = Some(cmd);
            let mut y = Vec::new();
            for _ in &times {
                plant.step(0.001, [0.0; 3]);
                y.push(plant.state.rpy()[axis]);
            }
            let (rise, settle, over) = step_metrics(&times, &y, step);
            let name = ["roll", "pitch"][axis];
            eprintln!("{name} step: rise {rise:.3} s, settling {settle:.3} s, overshoot {over:.4}");
            assert!(
                (rise / rise1 - 1.0).abs() < 0.05,
                "{name} rise {rise:.3} s, linear {rise1:.3} s"
            );
            assert!(
                (settle / settle1 - 1.0).abs() < 0.05,
                "{name} settling {settle:.3} s, linear {settle1:.3} s"
            );
            assert!(
                (over - over1).abs() < 0.01,
                "{name} overshoot {over:.3}, linear {over1:.3}"
            );
            assert!(
                (y[y.len() - 1] - step).abs() < 1e-4,
                "{name} ends at {}",
                y[y.len() - 1]
            );
            let other = plant.state.rpy()[1 - axis];
            assert!(other.abs() < 1e-6, "{name} step moved the other axis: {other}");
        }
    }

    #[test]
    fn roll_is_applied_before_pitch() {
        // R_des = Rz(yaw) Rx(roll) Ry(pitch), yaw read from R as atan2(R10, R00). Held, the
        // body's z axis in the heading frame is Rx(roll) Ry(pitch) e3 = (sp, -sr cp, cr cp),
        // not the ZYX (cr sp, -sr, cr cp). Rotor drag off (the drift would tilt it), and
        // first without the yaw attitude gain, which is what makes the heading turn below.
        let (roll, pitch) = (0.3f64, 0.3f64);
        let fly_tilted = |yaw_gain: f64| {
            let mut params = RotorsParams {
                rotor_drag_coefficient: 0.0,
                rolling_moment_coefficient: 0.0,
                ..RotorsParams::default()
            };
            params.attitude_gain[2] = yaw_gain;
            let state = RotorsState::hovering(&params, [0.0, 0.0, 50.0]);
            let mut plant = RotorsPlant::new(params, state).unwrap_or_else(|e| panic!("{e}"));
            plant.command = Some(Command {
                roll,
                pitch,
                thrust_n: plant.hover_thrust(),
                ..Command::default()
            });
            fly(&mut plant, 3.0, 0.001);
            plant.state
        };
        let s = fly_tilted(0.0);
        let r = s.rotation();
        let yaw = r[1][0].atan2(r[0][0]);
        let z_heading = mat_t_vec(&rot_z(yaw), [r[0][2], r[1][2], r[2][2]]);
        let (sr, cr) = roll.sin_cos();
        let (sp, cp) = pitch.sin_cos();
        let want = [sp, -sr * cp, cr * cp];
        let zyx = [cr * sp, -sr, cr * cp];
        assert!(
            norm([0, 1, 2].map(|i| z_heading[i] - want[i])) < 1e-6,
            "{z_heading:?} vs {want:?}"
        );
        assert!(norm([0, 1, 2].map(|i| zyx[i] - want[i])) > 0.01);
        // With the yaw gain the heading never settles: the yaw of Rx(roll) Ry(pitch) is
        // not 0, so R_des always lies ahead of R about the body's z axis, by
        // atan(sr sp / cr) = 0.091 rad held; the moment -k_R,z e_R,z - k_w,z w_z balances
        // at w_z = k_R,z sin(0.091) / k_w,z = 0.128 rad/s. (The MPC's yaw hold commands
        // it back; at the small angles of a flight the product sr sp is tiny.)
        let s = fly_tilted(RotorsParams::default().attitude_gain[2]);
        let ahead = (sr * sp / cr).atan();
        let rate = 0.035 * ahead.sin() / 0.025;
        assert!((rate - 0.128).abs() < 0.001, "{rate}");
        let wz = s.angular_velocity[2];
        eprintln!("roll and pitch 0.3 held: heading turns at {wz:.4} rad/s (derived {rate:.4})");
        assert!((wz / rate - 1.0).abs() < 0.05, "w_z {wz} vs {rate}");
    }

    #[test]
    fn yaw_rate_tracking() {
        // The yaw error of R_des is zero (it takes the current yaw), so only the rate term
        // acts, and the rotor drag: turning at r, each rotor moves at arm * r across its
        // axis, a drag of w_h c_d arm r at the arm's end, a moment of c = 4 w_h c_d arm^2
        // = 0.0042 N m s against the turn. J_zz r' = -k_w,z (r - r_cmd) - c r: first order
        // with tau = J_zz / (k_w,z + c) = 0.01304 / 0.0292 = 0.446 s (the rotors' masses
        // included), settling at r_cmd k_w,z / (k_w,z + c) = 0.855 r_cmd.
        let p = RotorsParams::default();
        let c = 4.0 * p.hover_rotor_speed() * p.rotor_drag_coefficient * p.arm_m * p.arm_m;
        let tau = p.inertia()[2] / (0.025 + c);
        let gain = 0.025 / (0.025 + c);
        assert!(
            (tau - 0.446).abs() < 1e-3 && (gain - 0.855).abs() < 1e-3,
            "{tau} {gain}"
        );
        let mut plant = hovering_at(10.0);
        let r_cmd = 0.5;
        plant.command = Some(Command {
            yaw_rate: r_cmd,
            thrust_n: plant.hover_thrust(),
            ..Command::default()
        });
        fly(&mut plant, tau, 0.001);
        let r = plant.state.angular_velocity[2];
        eprintln!("yaw rate after tau: {r:.4} rad/s");
        assert!(
            (r / (gain * r_cmd * (1.0 - (-1.0f64).exp())) - 1.0).abs() < 0.03,
            "after tau: {r}"
        );
        fly(&mut plant, 5.0 * tau, 0.001);
        let r = plant.state.angular_velocity[2];
        eprintln!("yaw rate after 6 tau: {r:.4} rad/s");
        assert!((r / (gain * r_cmd) - 1.0).abs() < 0.01, "after 6 tau: {r}");
        // level throughout: the yaw moment comes from the rotor speeds' difference. Their
        // thrust stays m g once settled, but the two speeding up settle faster (12.5 ms)
        // than the two slowing down (25 ms): a brief excess of thrust lifts it a little.
        let s = plant.state;
        assert!(s.rpy()[0].abs() < 1e-9 && s.rpy()[1].abs() < 1e-9, "{:?}", s.rpy());
        assert!(
            (s.position[2] - 10.0).abs() < 0.05 && s.velocity[2].abs() < 0.02,
            "{s:?}"
        );
    }

    #[test]
    fn rotor_drag_slows_a_drifting_uav() {
        // Level at hover speed w_h, drifting at v: each rotor's drag is -w_h c_d v, in all
        // -m k v with k = 4 w_h c_d / m = 0.204 1/s. It acts at the rotors, h = 0.01 m
        // above the centre: a pitch moment -h m k v, which the attitude loop holds with a
        // pitch error of -h m k v / k_R, tilting the thrust back by g times that. So
        // v' = -k (1 + g h m / k_R) v = -0.2247 v.
        let p = RotorsParams::default();
        let k = 4.0 * p.hover_rotor_speed() * p.rotor_drag_coefficient / p.mass_kg();
        assert!((k - 0.204).abs() < 0.001, "{k}");
        let k = k * (1.0 + p.gravity * p.rotor_height_m * p.mass_kg() / p.attitude_gain[1]);
        assert!((k - 0.2247).abs() < 0.001, "{k}");
        for (drag, expect) in [(p.rotor_drag_coefficient, (-k * 3.0).exp()), (0.0, 1.0)] {
            let params = RotorsParams {
                rotor_drag_coefficient: drag,
                ..RotorsParams::default()
            };
            let mut plant = RotorsPlant::new(
                params.clone(),
                RotorsState {
                    velocity: [2.0, 0.0, 0.0],
                    ..RotorsState::hovering(&params, [0.0, 0.0, 10.0])
                },
            )
            .unwrap_or_else(|e| panic!("{e}"));
            plant.command = Some(Command {
                thrust_n: plant.hover_thrust(),
                ..Command::default()
            });
            fly(&mut plant, 3.0, 0.001);
            let v = plant.state.velocity[0] / 2.0;
            eprintln!("drifting at 2 m/s, rotor drag {drag}: v/v0 after 3 s {v:.4}, expected {expect:.4}");
            assert!((v - expect).abs() < 0.01 * expect, "c_d {drag}: v/v0 {v} vs {expect}");
        }
    }

    #[test]
    fn a_torque_free_spin_keeps_its_angular_momentum_and_energy() {
        // Rotors still, falling: no moment, so the world-frame angular momentum R J w and
        // the rotational energy w' J w / 2 stay; with Ixx = Iyy the body rate about z
        // stays, and the x-y rate turns at (Izz - Ixx) / Ixx w_z.
        let mut plant = RotorsPlant::hummingbird(RotorsState {
            position: [0.0, 0.0, 1000.0],
            angular_velocity: [0.4, -0.3, 3.0],
            ..RotorsState::default()
        });
        let j = plant.params.inertia();
        let momentum = |s: &RotorsState| {
            let w = s.angular_velocity;
            mat_vec(&s.rotation(), [j[0] * w[0], j[1] * w[1], j[2] * w[2]])
        };
        let energy = |s: &RotorsState| 0.5 * (0..3).map(|i| j[i] * s.angular_velocity[i].powi(2)).sum::<f64>();
        let (l0, e0) = (momentum(&plant.state), energy(&plant.state));
        let t = 5.0;
        fly(&mut plant, t, 0.001);
        let (l1, e1) = (momentum(&plant.state), energy(&plant.state));
        let dl = norm([0, 1, 2].map(|i| l1[i] - l0[i]));
        assert!(dl < 1e-9 * norm(l0), "momentum {l0:?} -> {l1:?}");
        assert!((e1 - e0).abs() < 1e-9 * e0, "energy {e0} -> {e1}");
        let w = plant.state.angular_velocity;
        assert!((w[2] - 3.0).abs() < 1e-9);
        let turn = (j[2] - j[0]) / j[0] * 3.0 * t;
        let (s, c) = turn.sin_cos();
        // Euler's equations: w_x' = -W w_y, w_y' = W w_x, so w_xy(t) = Rot(W t) w_xy(0)
        let want = [0.4 * c + 0.3 * s, 0.4 * s - 0.3 * c];
        assert!(
            (w[0] - want[0]).abs() < 1e-6 && (w[1] - want[1]).abs() < 1e-6,
            "{w:?} vs {want:?}"
        );
    }

    /// A manoeuvre of every part: spin-up from rest, steps of roll, pitch, yaw rate and thrust.
    fn manoeuvre(dt: f64) -> RotorsState {
        let mut plant = RotorsPlant::hummingbird(RotorsState {
            position: [0.0, 0.0, 5.0],
            ..RotorsState::default()
        });
        let hover = plant.hover_thrust();
        let phases = [
            (0.5, 0.0, 0.0, 0.0, hover),
            (0.5, 0.2, 0.0, 0.0, hover * 1.1),
            (0.5, -0.1, 0.25, 1.0, hover),
            (0.5, 0.0, -0.3, -0.5, hover * 1.3),
            (1.0, 0.1, 0.1, 0.0, hover * 0.8),
        ];
        for (seconds, roll, pitch, yaw_rate, thrust_n) in phases {
            plant.command = Some(Command {
                roll,
                pitch,
                yaw_rate,
                thrust_n,
            });
            fly(&mut plant, seconds, dt);
        }
        plant.state
    }

    #[test]
    fn halving_the_step_changes_the_trajectory_by_little() {
        // After 3 s of manoeuvres, 1 ms and 0.5 ms steps agree within 2 mm and 1 mrad;
        // the rotor speeds held over a step make the error first order in the step, so
        // 2 ms is about twice as far.
        let (a, b, c) = (manoeuvre(0.002), manoeuvre(0.001), manoeuvre(0.0005));
        let gap = |x: &RotorsState, y: &RotorsState| {
            let dp = norm([0, 1, 2].map(|i| x.position[i] - y.position[i]));
            let r = mat_mul(&transpose(&x.rotation()), &y.rotation());
            let angle = ((r[0][0] + r[1][1] + r[2][2] - 1.0) / 2.0).clamp(-1.0, 1.0).acos();
            (dp, angle)
        };
        let moved = norm([0, 1, 2].map(|i| c.position[i] - [0.0, 0.0, 5.0][i]));
        assert!(moved > 0.5, "the manoeuvre moved {moved} m");
        let (dp, da) = gap(&b, &c);
        let (dp2, da2) = gap(&a, &c);
        eprintln!(
            "moved {moved:.3} m; 1 ms vs 0.5 ms: {dp:.2e} m {da:.2e} rad; 2 ms vs 0.5 ms: {dp2:.2e} m {da2:.2e} rad"
        );
        assert!(dp < 2e-3 && da < 1e-3, "1 ms vs 0.5 ms: {dp} m, {da} rad");
        assert!(dp2 > 2.0 * dp && dp2 < 4.0 * dp, "2 ms vs 0.5 ms: {dp2} m");
    }

    #[test]
    fn odometry_is_what_rotors_publishes() {
        // pose in the world frame, twist in the body frame: the controller's conversion
        // gives back the world velocity and the attitude
        let state = RotorsState {
            position: [1.0, 2.0, 3.0],
            velocity: [0.4, -0.5, 0.6],
            orientation: normalized([0.05, -0.1, 0.6, 0.8]),
            angular_velocity: [0.1, 0.2, 0.3],
            rotor_speeds: [450.0; 4],
        };
        let plant = RotorsPlant::hummingbird(state);
        let m = plant.odometry(None, &mut Rng::new(1));
        assert_eq!(
            (m.position, m.orientation, m.angular_body),
            (state.position, state.orientation, state.angular_velocity)
        );
        let back = rotate(m.orientation, m.linear_body);
        assert!(norm([0, 1, 2].map(|i| back[i] - state.velocity[i])) < 1e-12);
        let odom = Odometry {
            position: m.position,
            orientation: m.orientation,
            linear: m.linear_body,
            angular: m.angular_body,
            ..Odometry::default()
        };
        let x = odometry_to_state(&odom);
        assert!((x.yaw - state.rpy()[2]).abs() < 1e-12);
        assert!(norm([0, 1, 2].map(|i| x.x[3 + i] - state.velocity[i])) < 1e-12);

        // with RotorS' noise: the standard deviations it states
        let noise = RotorsNoise::default();
        let mut rng = Rng::new(7);
        let n = 20_000;
        let (mut sp, mut sq, mut sv, mut sw) = (0.0, 0.0, 0.0, 0.0);
        let inverse = |q: [f64; 4]| [-q[0], -q[1], -q[2], q[3]];
        for _ in 0..n {
            let m = plant.odometry(Some(&noise), &mut rng);
            let dq = quat_mul(inverse(state.orientation), m.orientation);
            let lin = mat_t_vec(&state.rotation(), state.velocity);
            for i in 0..3 {
                sp += (m.position[i] - state.position[i]).powi(2);
                sq += dq[i].powi(2);
                sv += (m.linear_body[i] - lin[i]).powi(2);
                sw += (m.angular_body[i] - state.angular_velocity[i]).powi(2);
            }
        }
        let sd = |s: f64| (s / (3.0 * f64::from(n))).sqrt();
        assert!((sd(sp) / 0.01 - 1.0).abs() < 0.03, "position {}", sd(sp));
        // the vector part of the normalised [n, n, n, 1]: n / sqrt(1 + |n|^2), 0.017 within 0.1 %
        assert!((sd(sq) / 0.017 - 1.0).abs() < 0.03, "orientation {}", sd(sq));
        assert!((sd(sv) / 0.01 - 1.0).abs() < 0.03, "linear velocity {}", sd(sv));
        assert_eq!(sw, 0.0, "no noise on the angular velocity");
    }
}
