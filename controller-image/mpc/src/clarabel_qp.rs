//! Clarabel on the MPC QP: the reference solver.
//!
//! The QP of [`crate::qp`] in clarabel's standard form `min 1/2 z'Pz + q'z, Az + s = b,
//! s in K` with `z = [u_0, x_1, u_1, x_2, ..., u_{N-1}, x_N]`, the dynamics as a zero
//! cone and the inequalities as a non-negative cone. The sparsity pattern is fixed by
//! the model's structure (explicit zeros are kept), so the solver is set up once and
//! every step only overwrites `A`, `q` and `b` through clarabel's data-update path.

use std::time::Duration;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus as ClStatus,
    SupportedConeT, ZeroConeT,
};

use crate::qp::{CONSTRAINTS_PER_STAGE, MpcQp, QpSolution, QpSolver, SolveReport};
use crate::{MpcError, SolveStatus};

const NX: usize = 8;
const NU: usize = 3;
const NZ: usize = NX + NU;
const M: usize = CONSTRAINTS_PER_STAGE;

/// Which clarabel settings to use.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ClarabelTuning {
    /// Clarabel's defaults (tolerance 1e-8, iterative refinement on).
    Defaults,
    /// Measured to be fast without losing accuracy for this QP: iterative refinement
    /// off and gap and feasibility tolerances at `tolerance` (about 1e-5).
    Tuned {
        /// Gap and feasibility tolerance.
        tolerance: f64,
    },
}

impl ClarabelTuning {
    /// The clarabel settings; presolve and zero dropping stay off so data updates are allowed.
    pub fn settings(&self, max_iterations: u32, budget: Duration) -> DefaultSettings<f64> {
        let mut s = DefaultSettingsBuilder::default()
            .verbose(false)
            .presolve_enable(false)
            .input_sparse_dropzeros(false)
            .max_iter(max_iterations)
            .time_limit(budget.as_secs_f64())
            .build()
            .unwrap_or_default();
        if let ClarabelTuning::Tuned { tolerance } = *self {
            s.iterative_refinement_enable = false;
            s.tol_gap_abs = tolerance;
            s.tol_gap_rel = tolerance;
            s.tol_feas = tolerance;
        }
        s
    }
}

/// Clarabel set up for one horizon.
pub struct ClarabelQp {
    solver: DefaultSolver<f64>,
    tuning: ClarabelTuning,
    max_iterations: u32,
    budget: Duration,
    n: usize,
    a_values: Vec<f64>,
    q: Vec<f64>,
    b: Vec<f64>,
}

impl std::fmt::Debug for ClarabelQp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ClarabelQp")
            .field("tuning", &self.tuning)
            .field("horizon", &self.n)
            .finish_non_exhaustive()
    }
}

/// Calls `emit(column, row, value)` for every structural entry of the constraint matrix,
/// column by column and with rows ascending within a column.
fn constraint_entries(qp: &MpcQp, mut emit: impl FnMut(usize, usize, f64)) {
    let n = qp.horizon();
    let ineq = NX * n;
    for k in 0..n {
        let jac = &qp.stages[k].jac;
        for i in 0..NU {
            let col = NZ * k + i;
            for (r, c, v) in jac.b_entries() {
                if c == i {
                    emit(col, NX * k + r, -v);
                }
            }
            let base = ineq + M * k;
            emit(col, base + i, 1.0);
            emit(col, base + 3 + i, -1.0);
            if i > 0 {
                emit(col, base + 5 + i, 1.0);
                emit(col, base + 7 + i, -1.0);
                if k + 1 < n {
                    let next = base + M;
                    emit(col, next + 5 + i, -1.0);
                    emit(col, next + 7 + i, 1.0);
                }
            }
        }
        for r in 0..NX {
            let col = NZ * k + NU + r;
            emit(col, NX * k + r, 1.0);
            if k + 1 < n {
                for (row, c, v) in qp.stages[k + 1].jac.a_entries() {
                    if c == r {
                        emit(col, NX * (k + 1) + row, -v);
                    }
                }
            }
        }
    }
}

fn csc_from_columns(m: usize, ncols: usize, entries: &[(usize, usize, f64)]) -> CscMatrix<f64> {
    let mut colptr = vec![0; ncols + 1];
    for &(c, _, _) in entries {
        colptr[c + 1] += 1;
    }
    for c in 0..ncols {
        colptr[c + 1] += colptr[c];
    }
    let rowval = entries.iter().map(|e| e.1).collect();
    let nzval = entries.iter().map(|e| e.2).collect();
    CscMatrix::new(m, ncols, colptr, rowval, nzval)
}

impl ClarabelQp {
    /// Sets clarabel up for the structure of `qp` (its values may be anything finite).
    pub fn new(qp: &MpcQp, tuning: ClarabelTuning, max_iterations: u32, budget: Duration) -> Result<Self, MpcError> {
        let n = qp.horizon();
        let nvar = NZ * n;
        let mrows = (NX + M) * n;
        let mut entries = Vec::new();
        constraint_entries(qp, |c, r, v| entries.push((c, r, v)));
        let a = csc_from_columns(mrows, nvar, &entries);
        let w = &qp.weights;
        let mut p_entries = Vec::new();
        for k in 0..n {
            for i in 0..NU {
                let col = NZ * k + i;
                if k > 0 {
                    p_entries.push((col, NZ * (k - 1) + i, -w.input_rate[i]));
                }
                let twice = if k + 1 < n { 2.0 } else { 1.0 };
                p_entries.push((col, col, w.input[i] + twice * w.input_rate[i]));
            }
            let q = qp.state_weight(k + 1);
            for r in 0..NX {
                let col = NZ * k + NU + r;
                p_entries.push((col, col, q[r]));
            }
        }
        let p = csc_from_columns(nvar, nvar, &p_entries);
        let mut this_q = vec![0.0; nvar];
        let mut this_b = vec![0.0; mrows];
        fill_q(qp, &mut this_q);
        fill_b(qp, &mut this_b);
        let cones: [SupportedConeT<f64>; 2] = [ZeroConeT(NX * n), NonnegativeConeT(M * n)];
        let solver = DefaultSolver::new(
            &p,
            &this_q,
            &a,
            &this_b,
            &cones,
            tuning.settings(max_iterations, budget),
        )
        .map_err(|e| MpcError::Setup(format!("clarabel: {e}")))?;
        if !solver.is_data_update_allowed() {
            return Err(MpcError::Setup(
                "clarabel refuses data updates with these settings".into(),
            ));
        }
        Ok(Self {
            solver,
            tuning,
            max_iterations,
            budget,
            n,
            a_values: a.nzval,
            q: this_q,
            b: this_b,
        })
    }

    /// The settings in use.
    pub fn tuning(&self) -> ClarabelTuning {
        self.tuning
    }

    fn update(&mut self, qp: &MpcQp) -> Result<(), String> {
        self.a_values.clear();
        constraint_entries(qp, |_, _, v| self.a_values.push(v));
        fill_q(qp, &mut self.q);
        fill_b(qp, &mut self.b);
        self.solver.update_A(&self.a_values).map_err(|e| e.to_string())?;
        self.solver.update_q(&self.q).map_err(|e| e.to_string())?;
        self.solver.update_b(&self.b).map_err(|e| e.to_string())?;
        Ok(())
    }
}

fn fill_q(qp: &MpcQp, q: &mut [f64]) {
    let n = qp.horizon();
    let w = &qp.weights;
    for k in 0..n {
        for i in 0..NU {
            let mut v = -w.input[i] * qp.u_hover[i];
            if k == 0 {
                v -= w.input_rate[i] * qp.u_prev[i];
            }
            q[NZ * k + i] = v;
        }
        let qk = qp.state_weight(k + 1);
        for r in 0..NX {
            q[NZ * k + NU + r] = -qk[r] * qp.reference[k + 1][r];
        }
    }
}

fn fill_b(qp: &MpcQp, b: &mut [f64]) {
    let n = qp.horizon();
    for k in 0..n {
        let c = &qp.stages[k].c;
        let extra = if k == 0 {
            qp.stages[0].jac.a_mul(&qp.x0)
        } else {
            [0.0; NX]
        };
        for r in 0..NX {
            b[NX * k + r] = c[r] + extra[r];
        }
    }
    let h = qp.bounds.rhs();
    for k in 0..n {
        let row = NX * n + M * k;
        b[row..row + M].copy_from_slice(&h);
    }
    let row = NX * n;
    for i in 1..NU {
        b[row + 5 + i] += qp.u_prev[i];
        b[row + 7 + i] -= qp.u_prev[i];
    }
}

impl QpSolver for ClarabelQp {
    fn solve(&mut self, qp: &MpcQp, sol: &mut QpSolution, budget: Duration) -> SolveReport {
        assert_eq!(qp.horizon(), self.n, "the QP's horizon differs from the solver's");
        if budget != self.budget {
            self.budget = budget;
            let settings = self.tuning.settings(self.max_iterations, budget);
            if self.solver.update_settings(settings).is_err() {
                return SolveReport {
                    status: SolveStatus::NumericalError,
                    iterations: 0,
                };
            }
        }
        if self.update(qp).is_err() {
            return SolveReport {
                status: SolveStatus::NumericalError,
                iterations: 0,
            };
        }
        self.solver.solve();
        let s = &self.solver.solution;
        let status = match s.status {
            ClStatus::Solved | ClStatus::AlmostSolved => SolveStatus::Solved,
            ClStatus::PrimalInfeasible
            | ClStatus::DualInfeasible
            | ClStatus::AlmostPrimalInfeasible
            | ClStatus::AlmostDualInfeasible => SolveStatus::Infeasible,
            ClStatus::MaxIterations => SolveStatus::MaxIterations,
            ClStatus::MaxTime => SolveStatus::TimeLimit,
            _ => SolveStatus::NumericalError,
        };
        if matches!(
            status,
            SolveStatus::Solved | SolveStatus::MaxIterations | SolveStatus::TimeLimit
        ) {
            let n = self.n;
            sol.x[0] = qp.x0;
            for k in 0..n {
                let z = &s.x[NZ * k..NZ * (k + 1)];
                sol.u[k].copy_from_slice(&z[..NU]);
                sol.x[k + 1].copy_from_slice(&z[NU..]);
                let row = NX * n + M * k;
                sol.multipliers[k].copy_from_slice(&s.z[row..row + M]);
                sol.slacks[k].copy_from_slice(&s.s[row..row + M]);
            }
            sol.duals_valid = status == SolveStatus::Solved;
        } else {
            sol.duals_valid = false;
        }
        SolveReport {
            status,
            iterations: s.iterations,
        }
    }
}
