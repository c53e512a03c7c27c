//! The QP of one real-time iteration: the optimal control problem of the paper's
//! equation 2 with the dynamics linearised along a trajectory.
//!
//! ```text
//! minimise    1/2 sum_{k=1..N}   (x_k - r_k)' Q_k (x_k - r_k)          Q_N = terminal_scale * Q
//!           + 1/2 sum_{k=0..N-1} (u_k - u_h)' R   (u_k - u_h)          u_h = [g, 0, 0], hover
//!           + 1/2 sum_{k=0..N-1} (u_k - u_{k-1})' S (u_k - u_{k-1})    u_{-1} = last input sent
//! subject to  x_0 = measured (or predicted) state
//!             x_{k+1} = A_k x_k + B_k u_k + c_k                        k = 0..N-1
//!             u_min <= u_k <= u_max
//!             |roll_d,k - roll_d,k-1| <= d,  |pitch_d,k - pitch_d,k-1| <= d
//! ```
//!
//! Q, R and S are diagonal (the weights of [`edge_mpc_config::Weights`]). Each stage has
//! [`CONSTRAINTS_PER_STAGE`] inequalities `G_k [u_k; u_{k-1}] <= h`, in this order:
//! `u <= u_max` (3), `-u <= -u_min` (3), `du_angles <= d` (2), `-du_angles <= d` (2).

use edge_mpc_config::MpcParams;

use crate::model::Jacobian;
use crate::{Input, SolveStatus, State};

/// Inequalities per stage: input box (6) and angle-reference rate (4).
pub const CONSTRAINTS_PER_STAGE: usize = 10;

/// Per-stage inequality values (multipliers, slacks, ...), in the order of the module docs.
pub type StageConstraints = [f64; CONSTRAINTS_PER_STAGE];

/// Diagonal cost weights, in the QP's 1/2-scaled form.
#[derive(Debug, Clone, PartialEq)]
pub struct CostWeights {
    /// State tracking weight Q for steps 1..N-1.
    pub state: State,
    /// State weight at step N.
    pub terminal: State,
    /// Weight R of the deviation from the hover input.
    pub input: Input,
    /// Weight S of the change of the input per step.
    pub input_rate: Input,
}

/// Input box and angle-reference rate limit.
#[derive(Debug, Clone, PartialEq)]
pub struct InputBounds {
    /// Lower bounds: thrust, roll reference, pitch reference.
    pub min: Input,
    /// Upper bounds.
    pub max: Input,
    /// Largest change of the roll and pitch references per step, rad.
    pub angle_rate: f64,
}

impl InputBounds {
    /// The right-hand side `h` of a stage's inequalities.
    pub fn rhs(&self) -> StageConstraints {
        let d = self.angle_rate;
        [
            self.max[0],
            self.max[1],
            self.max[2],
            -self.min[0],
            -self.min[1],
            -self.min[2],
            d,
            d,
            d,
            d,
        ]
    }

    /// The input nearest to `u` inside the box.
    pub fn clamp(&self, u: &Input) -> Input {
        std::array::from_fn(|i| u[i].clamp(self.min[i], self.max[i]))
    }
}

/// `G [u; p]` for one stage (`p` the previous input).
#[inline]
pub fn constraint_values(u: &Input, p: &Input) -> StageConstraints {
    let (d1, d2) = (u[1] - p[1], u[2] - p[2]);
    [u[0], u[1], u[2], -u[0], -u[1], -u[2], d1, d2, -d1, -d2]
}

/// One stage of the linearised dynamics, `x_{k+1} = A x_k + B u_k + c`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Stage {
    /// A and B.
    pub jac: Jacobian,
    /// The affine term.
    pub c: State,
}

/// The data of one QP, allocated once for a horizon and overwritten every step.
#[derive(Debug, Clone, PartialEq)]
pub struct MpcQp {
    /// The initial state x_0.
    pub x0: State,
    /// The input applied before u_0 (the last one sent), for the rate cost and constraints.
    pub u_prev: Input,
    /// The hover input that R pulls towards.
    pub u_hover: Input,
    /// N stages of dynamics.
    pub stages: Vec<Stage>,
    /// N + 1 reference states; index 0 is not used by the cost.
    pub reference: Vec<State>,
    /// Cost weights.
    pub weights: CostWeights,
    /// Inequality bounds.
    pub bounds: InputBounds,
}

impl MpcQp {
    /// A QP of horizon `params.horizon` with zero dynamics, to be filled in.
    pub fn new(params: &MpcParams) -> Self {
        let n = params.horizon as usize;
        let w = &params.weights;
        let c = &params.constraints;
        let hover = [params.model.gravity, 0.0, 0.0];
        Self {
            x0: [0.0; 8],
            u_prev: hover,
            u_hover: hover,
            stages: vec![Stage::default(); n],
            reference: vec![[0.0; 8]; n + 1],
            weights: CostWeights {
                state: w.state,
                terminal: std::array::from_fn(|i| w.state[i] * w.terminal_scale),
                input: w.input,
                input_rate: w.input_rate,
            },
            bounds: InputBounds {
                min: [c.thrust.min, -c.roll.max, -c.pitch.max],
                max: [c.thrust.max, c.roll.max, c.pitch.max],
                angle_rate: c.angle_change_per_step,
            },
        }
    }

    /// The horizon N.
    pub fn horizon(&self) -> usize {
        self.stages.len()
    }

    /// The state weight of step `k` (1..=N).
    #[inline]
    pub fn state_weight(&self, k: usize) -> &State {
        if k == self.horizon() {
            &self.weights.terminal
        } else {
            &self.weights.state
        }
    }

    /// Whether any input sequence satisfies the constraints. The only way to fail is a
    /// previous input so far outside the box that the first step's rate limit cannot
    /// bring it back; later steps can always stay where the first one is.
    pub fn is_feasible(&self) -> bool {
        let b = &self.bounds;
        (0..3).all(|i| b.min[i] <= b.max[i])
            && (1..3).all(|i| {
                let lo = b.min[i].max(self.u_prev[i] - b.angle_rate);
                let hi = b.max[i].min(self.u_prev[i] + b.angle_rate);
                lo <= hi
            })
    }

    /// The objective of a trajectory.
    pub fn objective(&self, x: &[State], u: &[Input]) -> f64 {
        let w = &self.weights;
        let mut j = 0.0;
        for k in 1..=self.horizon() {
            let q = self.state_weight(k);
            j += (0..8)
                .map(|i| 0.5 * q[i] * (x[k][i] - self.reference[k][i]).powi(2))
                .sum::<f64>();
        }
        let mut prev = self.u_prev;
        for uk in u {
            j += (0..3)
                .map(|i| {
                    0.5 * w.input[i] * (uk[i] - self.u_hover[i]).powi(2)
                        + 0.5 * w.input_rate[i] * (uk[i] - prev[i]).powi(2)
                })
                .sum::<f64>();
            prev = *uk;
        }
        j
    }

    /// Largest violation of the dynamics and of the inequalities by a trajectory.
    pub fn max_violation(&self, x: &[State], u: &[Input]) -> f64 {
        let mut v: f64 = 0.0;
        for i in 0..8 {
            v = v.max((x[0][i] - self.x0[i]).abs());
        }
        let h = self.bounds.rhs();
        let mut prev = self.u_prev;
        for (k, st) in self.stages.iter().enumerate() {
            let ax = st.jac.a_mul(&x[k]);
            let bu = st.jac.b_mul(&u[k]);
            for i in 0..8 {
                v = v.max((x[k + 1][i] - ax[i] - bu[i] - st.c[i]).abs());
            }
            let g = constraint_values(&u[k], &prev);
            for j in 0..CONSTRAINTS_PER_STAGE {
                v = v.max(g[j] - h[j]);
            }
            prev = u[k];
        }
        v
    }
}

/// A primal-dual point of the QP: the planned trajectory and the inequality multipliers.
/// On entry to a solve it is the warm start; on exit the solution.
#[derive(Debug, Clone, PartialEq)]
pub struct QpSolution {
    /// N + 1 states, `x[0] = x0`.
    pub x: Vec<State>,
    /// N inputs.
    pub u: Vec<Input>,
    /// N stages of inequality multipliers (non-negative).
    pub multipliers: Vec<StageConstraints>,
    /// N stages of inequality slacks `h - G [u; p]` (non-negative at a solution).
    pub slacks: Vec<StageConstraints>,
    /// Whether `multipliers` and `slacks` hold a usable warm start.
    pub duals_valid: bool,
}

impl QpSolution {
    /// A solution holding the hover input at `x0` for `horizon` steps, without duals.
    pub fn new(horizon: usize, hover: Input) -> Self {
        Self {
            x: vec![[0.0; 8]; horizon + 1],
            u: vec![hover; horizon],
            multipliers: vec![[0.0; CONSTRAINTS_PER_STAGE]; horizon],
            slacks: vec![[0.0; CONSTRAINTS_PER_STAGE]; horizon],
            duals_valid: false,
        }
    }
}

/// What a QP solve reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SolveReport {
    /// How it ended.
    pub status: SolveStatus,
    /// Interior-point iterations.
    pub iterations: u32,
}

/// A QP solver that can be set up once for a horizon and called every step.
pub trait QpSolver {
    /// Solves `qp`, starting from the point in `sol` (which solvers without warm start
    /// ignore) and leaving the result there, within `budget` of wall-clock time. The
    /// budget is checked between iterations, so the last iteration may run past it.
    fn solve(&mut self, qp: &MpcQp, sol: &mut QpSolution, budget: std::time::Duration) -> SolveReport;
}
