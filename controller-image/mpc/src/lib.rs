//! The model predictive controller of edge-mpc: the UAV model, a real-time-iteration
//! nonlinear MPC and two QP solvers for it. Pure numerics: no I/O, no async.
//!
//! # The problem
//!
//! State `x = [px, py, pz, vx, vy, vz, roll, pitch]` (world frame), input
//! `u = [T, roll_d, pitch_d]` (mass-normalised thrust in m/s^2, angle references in rad),
//! model of the paper's equation 1 ([`model`]), discretised by forward Euler with step
//! `dt = MpcParams::step()`. Every control period, [`Mpc::step`] solves
//!
//! ```text
//! minimise    1/2 sum_{k=1..N}   |x_k - r_k|^2_Q          (Q_N = terminal_scale * Q)
//!           + 1/2 sum_{k=0..N-1} |u_k - [g, 0, 0]|^2_R
//!           + 1/2 sum_{k=0..N-1} |u_k - u_{k-1}|^2_S      (u_{-1}: the last input sent)
//! subject to  x_0 = the measured (or delay-compensated) state,
//!             x_{k+1} = f_dt(x_k, u_k),
//!             u_min <= u_k <= u_max,  |angle refs of u_k - u_{k-1}| <= angle_change_per_step
//! ```
//!
//! by one real-time iteration (RTI): the dynamics are linearised along the previous plan
//! shifted by one step, and the resulting QP ([`qp`]) is solved once, either by the
//! structure-exploiting Riccati interior-point solver ([`riccati`], the default) or by
//! clarabel ([`clarabel_qp`], the reference). The first input is returned; the whole
//! plan is kept as the next warm start and as the fallback when a solve fails.
//!
//! All weights, bounds, the horizon, step and solver budget come from
//! [`edge_mpc_config::MpcParams`].
//!
//! [`trajectory`] has the paper's reference trajectories and [`sim`] the closed-loop
//! harness (nonlinear plant, network delays) that the tests, the benchmark and the UAV
//! simulator use.
//!
//! # Use
//!
//! ```
//! use mpc::trajectory::{Circle, Trajectory, horizon_reference};
//! use mpc::{Mpc, MpcParams, SolveStatus};
//!
//! let params = MpcParams { horizon: 50, ..MpcParams::default() };
//! let mut mpc = Mpc::new(&params)?;
//! let circle = Circle::default();
//! let mut reference = Vec::with_capacity(mpc.horizon() + 1);
//! // every control period: the newest state, predicted over the delays ...
//! let measured = [2.0, 0.0, 1.4, 0.0, 0.0, 0.0, 0.0, 0.0];
//! let (stamp, acts_at) = (0.0, 0.027); // state time stamp, when the next input will act
//! let sent = [(stamp - 0.01, mpc.hover_input())];
//! let x0 = mpc.predict(&measured, acts_at - stamp, &sent);
//! // ... the reference from the time the input will act, and one real-time iteration
//! horizon_reference(&circle, acts_at, mpc.step_seconds(), mpc.horizon(), &mut reference);
//! let out = mpc.step(&x0, &reference)?;
//! assert_eq!(out.status, SolveStatus::Solved);
//! let fallback = mpc.planned_input(1); // what to send next period if that solve fails
//! assert!(fallback.is_some());
//! # Ok::<(), mpc::MpcError>(())
//! ```

// Numerical kernels index several fixed-size arrays in lockstep; iterators would hide that.
#![allow(clippy::needless_range_loop)]

pub mod clarabel_qp;
pub mod model;
pub mod qp;
pub mod riccati;
mod rti;
pub mod sim;
pub mod trajectory;

pub use edge_mpc_config::{INPUT_DIM, MpcParams, STATE_DIM};
pub use rti::{Mpc, SolverChoice, StepOutput};

/// `[px, py, pz, vx, vy, vz, roll, pitch]`: position and velocity in the world frame
/// (m, m/s), roll and pitch (rad).
pub type State = [f64; STATE_DIM];

/// `[thrust, roll reference, pitch reference]`: mass-normalised thrust in m/s^2 (newtons
/// divided by the mass), angle references in rad.
pub type Input = [f64; INPUT_DIM];

/// How a QP solve ended. Running out of iterations or time is a status, not an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SolveStatus {
    /// Converged to the tolerance.
    Solved,
    /// Stopped at the iteration limit.
    MaxIterations,
    /// Stopped at the time budget.
    TimeLimit,
    /// No input sequence satisfies the constraints.
    Infeasible,
    /// The factorisation broke down or produced non-finite numbers.
    NumericalError,
}

impl SolveStatus {
    /// A stable lower-case name, for metrics labels and logs.
    pub fn label(&self) -> &'static str {
        match self {
            SolveStatus::Solved => "solved",
            SolveStatus::MaxIterations => "max_iterations",
            SolveStatus::TimeLimit => "time_limit",
            SolveStatus::Infeasible => "infeasible",
            SolveStatus::NumericalError => "numerical_error",
        }
    }
}

/// Why the MPC refused a request. Solver trouble is never an error: it is a [`SolveStatus`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MpcError {
    /// The parameters failed validation.
    #[error("invalid MPC parameters: {0}")]
    InvalidParams(#[from] edge_mpc_config::InvalidField),
    /// A state or reference value is NaN or infinite.
    #[error("{what} is not finite (element {index})")]
    NonFinite {
        /// "state", "reference" or "input".
        what: &'static str,
        /// Index of the offending number (for the reference: step * 8 + state index).
        index: usize,
    },
    /// The reference does not have N + 1 states.
    #[error("the reference has {got} states, the horizon needs {expected}")]
    WrongReferenceLength {
        /// N + 1.
        expected: usize,
        /// What was given.
        got: usize,
    },
    /// The solver could not be set up.
    #[error("solver setup failed: {0}")]
    Setup(String),
}

impl MpcError {
    /// A stable label per variant, for metrics.
    pub fn metric_label(&self) -> &'static str {
        match self {
            MpcError::InvalidParams(_) => "invalid_params",
            MpcError::NonFinite { .. } => "non_finite",
            MpcError::WrongReferenceLength { .. } => "wrong_reference_length",
            MpcError::Setup(_) => "setup",
        }
    }
}
