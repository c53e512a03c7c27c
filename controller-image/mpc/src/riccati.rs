//! A structure-exploiting primal-dual interior-point solver for the MPC QP of [`crate::qp`].
//!
//! Mehrotra predictor-corrector on the inequalities `G_k [u_k; u_{k-1}] + t = h`,
//! `t, lambda >= 0`. Each Newton system is itself an equality-constrained LQ problem
//! (the QP's cost plus the barrier's diagonal weight on the constrained inputs), which a
//! Riccati recursion over the stages solves in O(N). The rate terms couple `u_k` with
//! `u_{k-1}`, so the value function of stage k is a quadratic in `(x_k, p_k = u_{k-1})`:
//!
//! ```text
//! V_k(x, p) = 1/2 [x; p]' [Pxx Pxp; Pxp' Ppp] [x; p] + [sx; sp]' [x; p]
//! ```
//!
//! Because `p_{k+1} = u_k` and A, B have a fixed sparsity ([`Jacobian`]), every product in
//! the recursion is an 8x8, 8x3 or 3x3 fixed-size one, and most are much cheaper than dense.
//! The costates (equality multipliers) never need to be stored: with the state part of the
//! dual residual zero they follow from the primal point by one backward sweep.
//!
//! The Newton step is computed in "full-step" form: the LQ solve returns the point
//! `w + dw` itself, which satisfies the dynamics, so an infeasible start (a warm start that
//! violates the dynamics or the bounds) needs no special treatment.
//!
//! Warm start: the real-time iteration passes the previous solution shifted by one step,
//! primal and dual. Slacks and multipliers are only pushed off zero to
//! [`RiccatiSettings::warm_floor`], so the start is already nearly complementary and,
//! along a flight, one predictor-corrector iteration usually meets the tolerance.
//!
//! The iteration stops when the primal residuals (dynamics and inequalities), the dual
//! residual and the mean complementarity `lambda' t / m` are all below the tolerance
//! (residuals relative to `1 + ` the size of the data). Primal infeasibility of this QP
//! class has one cause only, the first step's rate limit against the previous input, and
//! is detected exactly before iterating ([`MpcQp::is_feasible`]).

use std::time::{Duration, Instant};

use nalgebra::{Matrix3, SMatrix};

use crate::model::Jacobian;
use crate::qp::{CONSTRAINTS_PER_STAGE, MpcQp, QpSolution, QpSolver, SolveReport, StageConstraints, constraint_values};
use crate::{Input, SolveStatus, State};

type M8 = SMatrix<f64, 8, 8>;
type M83 = SMatrix<f64, 8, 3>;
type M38 = SMatrix<f64, 3, 8>;
type M3 = Matrix3<f64>;

const M: usize = CONSTRAINTS_PER_STAGE;

/// Settings of the interior-point method.
#[derive(Debug, Clone, PartialEq)]
pub struct RiccatiSettings {
    /// Tolerance on the residuals (relative) and on the mean complementarity.
    pub tolerance: f64,
    /// Largest number of iterations.
    pub max_iterations: u32,
    /// Fraction of the step to the boundary of the positive orthant that is taken.
    pub step_fraction: f64,
    /// Smallest slack and multiplier of a warm start: pairs closer to zero are pushed
    /// back, so that the method can move the active set when the problem has changed.
    pub warm_floor: f64,
    /// Complementarity of a start without duals (`lambda_j = mu / t_j`).
    pub cold_mu: f64,
}

impl Default for RiccatiSettings {
    fn default() -> Self {
        Self {
            tolerance: 1e-5,
            max_iterations: 30,
            step_fraction: 0.995,
            warm_floor: 1e-6,
            cold_mu: 1e-1,
        }
    }
}

/// Value function of a stage.
#[derive(Debug, Clone, Copy, Default)]
struct Value {
    pxx: M8,
    pxp: M83,
    ppp: M3,
    sx: [f64; 8],
    sp: [f64; 3],
}

/// Factorisation and feedback of a stage.
#[derive(Debug, Clone, Copy, Default)]
struct Gain {
    hxu: M83,
    /// Huu^-1.
    huu_inv: M3,
    kx: M38,
    kp: M3,
    kff: [f64; 3],
    /// Diagonal of S plus the barrier weight of the rate constraints.
    s_bar: [f64; 3],
    /// Linear cost of u - p.
    s_lin: [f64; 3],
    /// `Pxx' c` and `Pxp'' c` of the next stage, the same for predictor and corrector.
    pc: [f64; 8],
    ptc: [f64; 3],
}

/// Per-stage inequality scratch of one iteration.
#[derive(Debug, Clone, Copy, Default)]
struct Pairs {
    /// 1 / t.
    inv_t: StageConstraints,
    /// Linear cost of the inequalities in the LQ problem.
    y: StageConstraints,
    /// Products of the affine direction, Mehrotra's second-order correction.
    corr: StageConstraints,
    /// Direction of the slacks.
    dt: StageConstraints,
    /// Direction of the multipliers.
    dl: StageConstraints,
}

/// The structure-exploiting solver, set up once for a horizon: solves allocate nothing.
#[derive(Debug, Clone)]
pub struct RiccatiSolver {
    settings: RiccatiSettings,
    value: Vec<Value>,
    gain: Vec<Gain>,
    pairs: Vec<Pairs>,
    x_new: Vec<State>,
    u_new: Vec<Input>,
    nu: Vec<State>,
}

struct Residuals {
    primal: f64,
    dual: f64,
    mu: f64,
}

impl RiccatiSolver {
    /// A solver for horizon `n`.
    pub fn new(n: usize, settings: RiccatiSettings) -> Self {
        Self {
            settings,
            value: vec![Value::default(); n + 1],
            gain: vec![Gain::default(); n],
            pairs: vec![Pairs::default(); n],
            x_new: vec![[0.0; 8]; n + 1],
            u_new: vec![[0.0; 3]; n],
            nu: vec![[0.0; 8]; n + 1],
        }
    }

    /// The settings.
    pub fn settings(&self) -> &RiccatiSettings {
        &self.settings
    }

    /// Changes the settings (tolerance, iteration limit) without reallocating.
    pub fn set_settings(&mut self, settings: RiccatiSettings) {
        self.settings = settings;
    }

    fn horizon(&self) -> usize {
        self.gain.len()
    }

    /// Residuals of the current point; fills the costates on the way.
    fn residuals(&mut self, qp: &MpcQp, sol: &QpSolution, h: &StageConstraints) -> Residuals {
        let n = self.horizon();
        let (x, u) = (&sol.x, &sol.u);
        // costates that zero the state part of the dual residual
        let q = qp.state_weight(n);
        self.nu[n] = std::array::from_fn(|i| q[i] * (x[n][i] - qp.reference[n][i]));
        for k in (1..n).rev() {
            let q = qp.state_weight(k);
            let atn = qp.stages[k].jac.at_mul(&self.nu[k + 1]);
            self.nu[k] = std::array::from_fn(|i| q[i] * (x[k][i] - qp.reference[k][i]) + atn[i]);
        }
        let w = &qp.weights;
        let mut dual: f64 = 0.0;
        let mut primal: f64 = 0.0;
        let mut comp = 0.0;
        for k in 0..n {
            let p = if k == 0 { qp.u_prev } else { u[k - 1] };
            let lam = &sol.multipliers[k];
            let btn = qp.stages[k].jac.bt_mul(&self.nu[k + 1]);
            let next = (k + 1 < n).then(|| (&u[k + 1], &sol.multipliers[k + 1]));
            for i in 0..3 {
                let mut r = w.input[i] * (u[k][i] - qp.u_hover[i]) + w.input_rate[i] * (u[k][i] - p[i]) + btn[i];
                r += lam[i] - lam[3 + i];
                if i > 0 {
                    r += lam[5 + i] - lam[7 + i];
                }
                if let Some((un, ln)) = next {
                    r -= w.input_rate[i] * (un[i] - u[k][i]);
                    if i > 0 {
                        r -= ln[5 + i] - ln[7 + i];
                    }
                }
                dual = dual.max(r.abs());
            }
            let g = constraint_values(&u[k], &p);
            let t = &sol.slacks[k];
            for j in 0..M {
                primal = primal.max((g[j] + t[j] - h[j]).abs());
                comp += lam[j] * t[j];
            }
            let st = &qp.stages[k];
            let ax = st.jac.a_mul(&x[k]);
            let bu = st.jac.b_mul(&u[k]);
            for i in 0..8 {
                primal = primal.max((x[k + 1][i] - ax[i] - bu[i] - st.c[i]).abs());
            }
        }
        Residuals {
            primal,
            dual,
            mu: comp / (n * M) as f64,
        }
    }

    /// Backward sweep. With `factor`, recomputes the factorisation from the barrier
    /// weights; the linear part (affine terms of the value functions and feed-forward)
    /// is always recomputed from `pairs.y`, the linear cost of the inequalities.
    fn backward(&mut self, qp: &MpcQp, sol: &QpSolution, factor: bool) -> bool {
        let n = self.horizon();
        let wts = &qp.weights;
        let q_n = &wts.terminal;
        if factor {
            self.value[n] = Value {
                pxx: M8::from_diagonal(&(*q_n).into()),
                ..Value::default()
            };
        }
        let r_n = &qp.reference[n];
        self.value[n].sx = std::array::from_fn(|i| -q_n[i] * r_n[i]);
        self.value[n].sp = [0.0; 3];
        for k in (0..n).rev() {
            let st = &qp.stages[k];
            let (head, tail) = self.value.split_at_mut(k + 1);
            let next = &tail[0];
            let g = &mut self.gain[k];
            let pr = &self.pairs[k];
            let yk = &pr.y;
            let r_lin: [f64; 3] = std::array::from_fn(|i| -wts.input[i] * qp.u_hover[i] + yk[i] - yk[3 + i]);
            g.s_lin = [0.0, yk[6] - yk[8], yk[7] - yk[9]];
            if factor {
                let lam = &sol.multipliers[k];
                let wj: StageConstraints = std::array::from_fn(|j| lam[j] * pr.inv_t[j]);
                let r_bar: [f64; 3] = std::array::from_fn(|i| wts.input[i] + wj[i] + wj[3 + i]);
                g.s_bar = [
                    wts.input_rate[0],
                    wts.input_rate[1] + wj[6] + wj[8],
                    wts.input_rate[2] + wj[7] + wj[9],
                ];
                let cur = if k == 0 {
                    None
                } else {
                    Some((qp.state_weight(k), &mut head[k]))
                };
                if !factor_stage(&st.jac, next, g, &r_bar, cur) {
                    return false;
                }
            }
            // linear part
            if factor {
                g.pc = mul_m8_v(&next.pxx, &st.c);
                g.ptc = mul_m83t_v(&next.pxp, &st.c);
            }
            let e: [f64; 8] = std::array::from_fn(|i| g.pc[i] + next.sx[i]);
            let bte = st.jac.bt_mul(&e);
            let hu: [f64; 3] = std::array::from_fn(|i| r_lin[i] + g.s_lin[i] + bte[i] + g.ptc[i] + next.sp[i]);
            let z = g.huu_inv * nalgebra::Vector3::from(hu);
            g.kff = [-z[0], -z[1], -z[2]];
            if k > 0 {
                let q = qp.state_weight(k);
                let r = &qp.reference[k];
                let ate = st.jac.at_mul(&e);
                let hk = mul_m83_v(&g.hxu, &g.kff);
                let cur = &mut head[k];
                cur.sx = std::array::from_fn(|i| -q[i] * r[i] + ate[i] + hk[i]);
                cur.sp = std::array::from_fn(|i| -g.s_lin[i] - g.s_bar[i] * g.kff[i]);
            }
        }
        true
    }

    /// Forward sweep: the full-step point of the LQ problem into `x_new`, `u_new`.
    fn forward(&mut self, qp: &MpcQp) {
        let n = self.horizon();
        self.x_new[0] = qp.x0;
        let mut p = qp.u_prev;
        for k in 0..n {
            let g = &self.gain[k];
            let x = &self.x_new[k];
            let kxx = mul_m38_v(&g.kx, x);
            let kp = &g.kp.data.0;
            let u: Input =
                std::array::from_fn(|i| kxx[i] + kp[0][i] * p[0] + kp[1][i] * p[1] + kp[2][i] * p[2] + g.kff[i]);
            let st = &qp.stages[k];
            let ax = st.jac.a_mul(x);
            let bu = st.jac.b_mul(&u);
            self.x_new[k + 1] = std::array::from_fn(|i| ax[i] + bu[i] + st.c[i]);
            self.u_new[k] = u;
            p = u;
        }
    }

    /// The slack and multiplier directions towards the new point for the
    /// complementarity target `lambda t = target - corr` (corr only with `corrected`),
    /// and the largest step in (0, 1] that keeps both non-negative.
    fn directions(&mut self, qp: &MpcQp, sol: &QpSolution, h: &StageConstraints, target: f64, corrected: bool) -> f64 {
        let n = self.horizon();
        let mut alpha: f64 = 1.0;
        for k in 0..n {
            let p = if k == 0 { qp.u_prev } else { self.u_new[k - 1] };
            let g = constraint_values(&self.u_new[k], &p);
            let (lam, t) = (&sol.multipliers[k], &sol.slacks[k]);
            let pr = &mut self.pairs[k];
            for j in 0..M {
                let dt = h[j] - g[j] - t[j];
                let corr = if corrected { pr.corr[j] } else { 0.0 };
                let dl = (target - corr - lam[j] * (t[j] + dt)) * pr.inv_t[j];
                pr.dt[j] = dt;
                pr.dl[j] = dl;
                if dt < 0.0 {
                    alpha = alpha.min(-t[j] / dt);
                }
                if dl < 0.0 {
                    alpha = alpha.min(-lam[j] / dl);
                }
            }
        }
        alpha
    }

    /// Mean complementarity after a step of `alpha` along the stored directions; stores
    /// the direction products for the corrector.
    fn complementarity_after(&mut self, sol: &QpSolution, alpha: f64) -> f64 {
        let mut comp = 0.0;
        for (k, pr) in self.pairs.iter_mut().enumerate() {
            let (lam, t) = (&sol.multipliers[k], &sol.slacks[k]);
            for j in 0..M {
                comp += (lam[j] + alpha * pr.dl[j]) * (t[j] + alpha * pr.dt[j]);
                pr.corr[j] = pr.dl[j] * pr.dt[j];
            }
        }
        comp / (self.horizon() * M) as f64
    }

    /// Moves `sol` by `alpha` towards the new point.
    fn take_step(&self, sol: &mut QpSolution, alpha: f64) {
        let n = self.horizon();
        for k in 0..n {
            let pr = &self.pairs[k];
            for j in 0..M {
                sol.slacks[k][j] += alpha * pr.dt[j];
                sol.multipliers[k][j] += alpha * pr.dl[j];
            }
            for i in 0..3 {
                sol.u[k][i] += alpha * (self.u_new[k][i] - sol.u[k][i]);
            }
            for i in 0..8 {
                sol.x[k + 1][i] += alpha * (self.x_new[k + 1][i] - sol.x[k + 1][i]);
            }
        }
    }

    /// Slacks and multipliers of the starting point.
    fn initialise(&self, qp: &MpcQp, sol: &mut QpSolution, h: &StageConstraints) {
        let n = self.horizon();
        let s = &self.settings;
        sol.x[0] = qp.x0;
        for k in 0..n {
            let p = if k == 0 { qp.u_prev } else { sol.u[k - 1] };
            let g = constraint_values(&sol.u[k], &p);
            for j in 0..M {
                let gap = h[j] - g[j];
                if sol.duals_valid {
                    sol.slacks[k][j] = gap.max(s.warm_floor);
                    sol.multipliers[k][j] = sol.multipliers[k][j].max(s.warm_floor);
                } else {
                    let t = gap.max(1e-2);
                    sol.slacks[k][j] = t;
                    sol.multipliers[k][j] = s.cold_mu / t;
                }
            }
        }
    }
}

impl QpSolver for RiccatiSolver {
    fn solve(&mut self, qp: &MpcQp, sol: &mut QpSolution, budget: Duration) -> SolveReport {
        let start = Instant::now();
        let n = self.horizon();
        assert_eq!(qp.horizon(), n, "the QP's horizon differs from the solver's");
        if !qp.is_feasible() {
            sol.duals_valid = false;
            return SolveReport {
                status: SolveStatus::Infeasible,
                iterations: 0,
            };
        }
        let h = qp.bounds.rhs();
        self.initialise(qp, sol, &h);
        let tol = self.settings.tolerance;
        let data_scale = h.iter().chain(qp.x0.iter()).fold(0.0f64, |m, v| m.max(v.abs()));
        let tol_p = tol * (1.0 + data_scale);
        let mut cost_scale: f64 = 0.0;
        for k in 1..=n {
            let q = qp.state_weight(k);
            for i in 0..8 {
                cost_scale = cost_scale.max((q[i] * qp.reference[k][i]).abs());
            }
        }
        for i in 0..3 {
            cost_scale = cost_scale.max((qp.weights.input[i] * qp.u_hover[i]).abs());
        }
        let tol_d = tol * (1.0 + cost_scale);
        let mut iterations = 0;
        let status = loop {
            let r = self.residuals(qp, sol, &h);
            if !(r.primal.is_finite() && r.dual.is_finite() && r.mu.is_finite()) {
                break SolveStatus::NumericalError;
            }
            if r.primal <= tol_p && r.dual <= tol_d && r.mu <= tol {
                break SolveStatus::Solved;
            }
            if r.mu < 1e-4 * tol && r.primal <= tol_p {
                // complementarity is exhausted but the dual residual is stuck above the
                // tolerance: rounding, not progress, would drive the iterations from here
                break SolveStatus::NumericalError;
            }
            if iterations >= self.settings.max_iterations {
                break SolveStatus::MaxIterations;
            }
            if start.elapsed() >= budget {
                break SolveStatus::TimeLimit;
            }
            // predictor (sigma = 0): y = lambda - w h with w = lambda / t
            for (k, pr) in self.pairs.iter_mut().enumerate() {
                let (lam, t) = (&sol.multipliers[k], &sol.slacks[k]);
                for j in 0..M {
                    pr.inv_t[j] = 1.0 / t[j];
                    pr.y[j] = lam[j] * (1.0 - pr.inv_t[j] * h[j]);
                }
            }
            if !self.backward(qp, sol, true) {
                break SolveStatus::NumericalError;
            }
            self.forward(qp);
            let alpha_aff = self.directions(qp, sol, &h, 0.0, false);
            let mu_aff = self.complementarity_after(sol, alpha_aff);
            let sigma = (mu_aff / r.mu).clamp(0.0, 1.0).powi(3);
            let target = sigma * r.mu;
            // corrector on the same factorisation: y = lambda + (target - corr) / t - w h
            for (k, pr) in self.pairs.iter_mut().enumerate() {
                let lam = &sol.multipliers[k];
                for j in 0..M {
                    pr.y[j] = lam[j] + ((target - pr.corr[j]) - lam[j] * h[j]) * pr.inv_t[j];
                }
            }
            self.backward(qp, sol, false);
            self.forward(qp);
            let alpha_max = self.directions(qp, sol, &h, target, true);
            let alpha = (self.settings.step_fraction * alpha_max).min(1.0);
            self.take_step(sol, alpha);
            iterations += 1;
        };
        sol.duals_valid = status == SolveStatus::Solved;
        SolveReport { status, iterations }
    }
}

/// Factorises stage k given the value function of stage k+1, and (for k > 0) writes the
/// quadratic part of the value function of stage k. `r_bar` is the diagonal of R plus
/// the barrier weight of the box.
fn factor_stage(a: &Jacobian, next: &Value, g: &mut Gain, r_bar: &[f64; 3], cur: Option<(&State, &mut Value)>) -> bool {
    let p = &next.pxx.data.0;
    let pxp = &next.pxp.data.0;
    // Y = Pxx B + Pxp
    let mut ycols = [[0.0; 8]; 3];
    for i in 0..8 {
        ycols[0][i] = a.bt[0] * p[3][i] + a.bt[1] * p[4][i] + a.bt[2] * p[5][i] + pxp[0][i];
        ycols[1][i] = a.ba[0] * p[6][i] + pxp[1][i];
        ycols[2][i] = a.ba[1] * p[7][i] + pxp[2][i];
    }
    // Hxu = A' Y, Huu = diag + B'Y + (B'Pxp)' + Ppp
    let mut huu = next.ppp.data.0;
    for c in 0..3 {
        g.hxu.data.0[c] = a.at_mul(&ycols[c]);
        let by = a.bt_mul(&ycols[c]);
        let bp = a.bt_mul(&pxp[c]);
        for r in 0..3 {
            huu[c][r] += by[r];
            huu[r][c] += bp[r];
        }
    }
    for i in 0..3 {
        huu[i][i] += r_bar[i] + g.s_bar[i];
    }
    let Some(li) = inverse_cholesky3(&huu) else {
        return false;
    };
    // Huu^-1 = Li' Li
    let hi = &mut g.huu_inv.data.0;
    for c in 0..3 {
        for r in c..3 {
            // (Li' Li)[r][c] = sum_k Li[k][r] Li[k][c]; Li is lower triangular
            let v = (r.max(c)..3).map(|k| li[r][k] * li[c][k]).sum::<f64>();
            hi[c][r] = v;
            hi[r][c] = v;
        }
    }
    // V = Hxu Li' (so V V' = Hxu Huu^-1 Hxu'), Kx = -Huu^-1 Hxu' = -Li' V'
    let hxu = &g.hxu.data.0;
    let mut v = [[0.0; 3]; 8];
    for (i, vi) in v.iter_mut().enumerate() {
        let row = [hxu[0][i], hxu[1][i], hxu[2][i]];
        // li is column-major: Li[a][b] = li[b][a]
        *vi = [
            li[0][0] * row[0],
            li[0][1] * row[0] + li[1][1] * row[1],
            li[0][2] * row[0] + li[1][2] * row[1] + li[2][2] * row[2],
        ];
        let kcol = &mut g.kx.data.0[i];
        kcol[0] = -(li[0][0] * vi[0] + li[0][1] * vi[1] + li[0][2] * vi[2]);
        kcol[1] = -(li[1][1] * vi[1] + li[1][2] * vi[2]);
        kcol[2] = -(li[2][2] * vi[2]);
    }
    for c in 0..3 {
        for r in 0..3 {
            g.kp.data.0[c][r] = hi[c][r] * g.s_bar[c];
        }
    }
    let Some((q, cur)) = cur else { return true };
    // Pxx = Q + A' Pxx' A - V V'
    let mut w = [[0.0; 8]; 8];
    for j in 0..3 {
        w[j] = p[j];
        for i in 0..8 {
            w[3 + j][i] = a.dt * p[j][i] + a.dv[j] * p[3 + j][i];
        }
    }
    for j in 0..2 {
        for i in 0..8 {
            w[6 + j][i] = a.av[0][j] * p[3][i] + a.av[1][j] * p[4][i] + a.av[2][j] * p[5][i] + a.da[j] * p[6 + j][i];
        }
    }
    let out = &mut cur.pxx.data.0;
    for c in 0..8 {
        out[c] = a.at_mul(&w[c]);
    }
    for c in 0..8 {
        for r in c..8 {
            let vv = v[r][0] * v[c][0] + v[r][1] * v[c][1] + v[r][2] * v[c][2];
            let val = 0.5 * (out[c][r] + out[r][c]) - vv + if r == c { q[r] } else { 0.0 };
            out[c][r] = val;
            out[r][c] = val;
        }
    }
    // Pxp = Hxu Kp, Ppp = S - S Huu^-1 S
    let kp = &g.kp.data.0;
    let pxp_out = &mut cur.pxp.data.0;
    for c in 0..3 {
        for i in 0..8 {
            pxp_out[c][i] = hxu[0][i] * kp[c][0] + hxu[1][i] * kp[c][1] + hxu[2][i] * kp[c][2];
        }
    }
    let ppp = &mut cur.ppp.data.0;
    for c in 0..3 {
        for r in 0..3 {
            let d = if r == c { g.s_bar[r] } else { 0.0 };
            ppp[c][r] = d - g.s_bar[r] * hi[c][r] * g.s_bar[c];
        }
    }
    true
}

/// The inverse of the lower Cholesky factor of a symmetric 3x3 matrix (column-major
/// arrays), or None if it is not positive definite.
fn inverse_cholesky3(a: &[[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let d0 = a[0][0];
    if d0 <= 0.0 || d0.is_nan() {
        return None;
    }
    let l00 = d0.sqrt();
    let i00 = 1.0 / l00;
    let l10 = a[0][1] * i00;
    let l20 = a[0][2] * i00;
    let d1 = a[1][1] - l10 * l10;
    if d1 <= 0.0 || d1.is_nan() {
        return None;
    }
    let i11 = 1.0 / d1.sqrt();
    let l21 = (a[1][2] - l20 * l10) * i11;
    let d2 = a[2][2] - l20 * l20 - l21 * l21;
    if d2 <= 0.0 || !d2.is_finite() {
        return None;
    }
    let i22 = 1.0 / d2.sqrt();
    // inverse of [[l00, 0, 0], [l10, l11, 0], [l20, l21, l22]]
    let i10 = -l10 * i00 * i11;
    let i21 = -l21 * i11 * i22;
    let i20 = -(l20 * i00 + l21 * i10) * i22;
    // column-major: [col][row]
    Some([[i00, i10, i20], [0.0, i11, i21], [0.0, 0.0, i22]])
}

#[inline]
fn mul_m8_v(m: &M8, v: &[f64; 8]) -> [f64; 8] {
    let c = &m.data.0;
    let mut out = [0.0; 8];
    for j in 0..8 {
        for i in 0..8 {
            out[i] += c[j][i] * v[j];
        }
    }
    out
}

#[inline]
fn mul_m83_v(m: &M83, v: &[f64; 3]) -> [f64; 8] {
    let c = &m.data.0;
    std::array::from_fn(|i| c[0][i] * v[0] + c[1][i] * v[1] + c[2][i] * v[2])
}

#[inline]
fn mul_m83t_v(m: &M83, v: &[f64; 8]) -> [f64; 3] {
    let c = &m.data.0;
    std::array::from_fn(|j| (0..8).map(|i| c[j][i] * v[i]).sum())
}

#[inline]
fn mul_m38_v(m: &M38, v: &[f64; 8]) -> [f64; 3] {
    let c = &m.data.0;
    let mut out = [0.0; 3];
    for j in 0..8 {
        for i in 0..3 {
            out[i] += c[j][i] * v[j];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use edge_mpc_config::MpcParams;

    use super::*;
    use crate::clarabel_qp::{ClarabelQp, ClarabelTuning};
    use crate::model::UavModel;
    use crate::sim::Rng;

    const BUDGET: Duration = Duration::from_secs(10);

    fn params(n: u32) -> MpcParams {
        MpcParams {
            horizon: n,
            ..MpcParams::default()
        }
    }

    /// A QP linearised along a random trajectory, with a random reference offset.
    fn random_qp(rng: &mut Rng, n: u32, reference_offset: f64) -> (MpcQp, QpSolution) {
        let p = params(n);
        let model = UavModel::from(&p.model);
        let mut qp = MpcQp::new(&p);
        let mut sym = |a: f64| a * (2.0 * rng.uniform() - 1.0);
        let x0: State = [
            sym(1.0),
            sym(1.0),
            1.0 + sym(0.5),
            sym(1.0),
            sym(1.0),
            sym(0.5),
            sym(0.3),
            sym(0.3),
        ];
        let u_prev = [9.81 + sym(3.0), sym(0.3), sym(0.3)];
        let mut warm = QpSolution::new(n as usize, model.hover_input());
        let mut x = x0;
        warm.x[0] = x0;
        for k in 0..n as usize {
            let u = [9.81 + sym(2.0), sym(0.3), sym(0.3)];
            let (jac, c) = model.linearize(&x, &u, p.step());
            qp.stages[k].jac = jac;
            qp.stages[k].c = c;
            x = model.euler_step(&x, &u, p.step());
            warm.u[k] = u;
            warm.x[k + 1] = x;
        }
        let target = [
            sym(reference_offset),
            sym(reference_offset),
            1.0 + sym(reference_offset),
        ];
        for r in qp.reference.iter_mut() {
            *r = [target[0], target[1], target[2], 0.0, 0.0, 0.0, 0.0, 0.0];
        }
        qp.x0 = x0;
        qp.u_prev = u_prev;
        (qp, warm)
    }

    fn solve_both(qp: &MpcQp, warm: &QpSolution, tol: f64) -> ((SolveReport, QpSolution), (SolveReport, QpSolution)) {
        let n = qp.horizon();
        let mut ric = RiccatiSolver::new(
            n,
            RiccatiSettings {
                tolerance: tol,
                max_iterations: 100,
                ..RiccatiSettings::default()
            },
        );
        let mut rs = warm.clone();
        let rr = ric.solve(qp, &mut rs, BUDGET);
        let mut cl = ClarabelQp::new(qp, ClarabelTuning::Defaults, 200, BUDGET).unwrap_or_else(|e| panic!("{e}"));
        let mut cs = QpSolution::new(n, qp.u_hover);
        let cr = cl.solve(qp, &mut cs, BUDGET);
        ((rr, rs), (cr, cs))
    }

    fn max_diff<const D: usize>(a: &[[f64; D]], b: &[[f64; D]]) -> f64 {
        a.iter()
            .flatten()
            .zip(b.iter().flatten())
            .fold(0.0, |m, (x, y)| m.max((x - y).abs()))
    }

    fn assert_agree(qp: &MpcQp, warm: &QpSolution, what: &str) {
        let ((rr, rs), (cr, cs)) = solve_both(qp, warm, 1e-7);
        assert_eq!(rr.status, SolveStatus::Solved, "{what}: riccati {rr:?}");
        assert_eq!(cr.status, SolveStatus::Solved, "{what}: clarabel {cr:?}");
        let du0 = max_diff(&rs.u[..1], &cs.u[..1]);
        let du = max_diff(&rs.u, &cs.u);
        let dx = max_diff(&rs.x, &cs.x);
        assert!(
            du0 < 1e-4 && du < 1e-3 && dx < 1e-4,
            "{what}: first input {du0:e}, inputs {du:e}, states {dx:e}"
        );
        assert!(
            qp.max_violation(&rs.x, &rs.u) < 1e-6,
            "{what}: riccati violates {}",
            qp.max_violation(&rs.x, &rs.u)
        );
        let (jr, jc) = (qp.objective(&rs.x, &rs.u), qp.objective(&cs.x, &cs.u));
        assert!(
            (jr - jc).abs() < 1e-7 * (1.0 + jc.abs()),
            "{what}: objectives {jr} vs {jc}"
        );
    }

    #[test]
    fn agrees_with_clarabel_on_random_problems() {
        let mut rng = Rng::new(11);
        for case in 0..12 {
            let n = [5, 20, 50][case % 3];
            let (qp, warm) = random_qp(&mut rng, n, 0.5);
            assert_agree(&qp, &warm, &format!("random case {case}, N = {n}"));
        }
    }

    #[test]
    fn agrees_with_clarabel_when_saturated() {
        let mut rng = Rng::new(12);
        for case in 0..6 {
            let (mut qp, warm) = random_qp(&mut rng, 40, 1.0);
            let far = [[8.0, -8.0, 9.0], [-6.0, 7.0, -4.0]][case % 2];
            for r in qp.reference.iter_mut() {
                *r = [far[0], far[1], far[2], 0.0, 0.0, 0.0, 0.0, 0.0];
            }
            // the solution rides on its bounds
            let ((rr, rs), _) = solve_both(&qp, &warm, 1e-7);
            assert_eq!(rr.status, SolveStatus::Solved);
            let active = rs.slacks.iter().flatten().filter(|t| **t < 1e-4).count();
            assert!(active >= 5, "case {case}: only {active} active constraints");
            assert_agree(&qp, &warm, &format!("saturated case {case}"));
        }
    }

    #[test]
    fn agrees_with_clarabel_from_an_infeasible_start() {
        let mut rng = Rng::new(13);
        for case in 0..6 {
            let (qp, mut warm) = random_qp(&mut rng, 30, 2.0);
            // a warm start that breaks the bounds, the rate limits and the dynamics, with odd duals
            for (k, u) in warm.u.iter_mut().enumerate() {
                *u = if k % 2 == 0 {
                    [40.0, 1.0, -1.0]
                } else {
                    [-5.0, -1.0, 1.0]
                };
            }
            for x in warm.x.iter_mut() {
                x[2] += 3.0;
            }
            warm.multipliers.iter_mut().flatten().for_each(|l| *l = 1e-9);
            warm.slacks.iter_mut().flatten().for_each(|t| *t = 1e3);
            warm.duals_valid = case % 2 == 0;
            assert_agree(&qp, &warm, &format!("infeasible start {case}"));
        }
    }

    #[test]
    fn both_report_an_infeasible_problem() {
        let mut rng = Rng::new(14);
        let (mut qp, warm) = random_qp(&mut rng, 20, 0.5);
        // the previous roll reference is so far outside its box that one step cannot return
        qp.u_prev[1] = qp.bounds.max[1] + 3.0 * qp.bounds.angle_rate;
        assert!(!qp.is_feasible());
        let ((rr, _), (cr, _)) = solve_both(&qp, &warm, 1e-8);
        assert_eq!(rr.status, SolveStatus::Infeasible);
        assert_eq!(cr.status, SolveStatus::Infeasible);
        // just inside reach it is feasible for both again
        qp.u_prev[1] = qp.bounds.max[1] + 0.5 * qp.bounds.angle_rate;
        assert!(qp.is_feasible());
        let ((rr, _), (cr, _)) = solve_both(&qp, &warm, 1e-8);
        assert_eq!((rr.status, cr.status), (SolveStatus::Solved, SolveStatus::Solved));
    }

    #[test]
    fn budgets_end_as_a_status() {
        let mut rng = Rng::new(15);
        let (qp, warm) = random_qp(&mut rng, 50, 5.0);
        let mut ric = RiccatiSolver::new(
            50,
            RiccatiSettings {
                max_iterations: 1,
                ..RiccatiSettings::default()
            },
        );
        let mut s = warm.clone();
        assert_eq!(ric.solve(&qp, &mut s, BUDGET).status, SolveStatus::MaxIterations);
        let mut ric = RiccatiSolver::new(50, RiccatiSettings::default());
        let mut s = warm.clone();
        let r = ric.solve(&qp, &mut s, Duration::ZERO);
        assert_eq!((r.status, r.iterations), (SolveStatus::TimeLimit, 0));
        let mut cl = ClarabelQp::new(&qp, ClarabelTuning::Defaults, 2, BUDGET).unwrap_or_else(|e| panic!("{e}"));
        let mut s = warm.clone();
        assert_eq!(cl.solve(&qp, &mut s, BUDGET).status, SolveStatus::MaxIterations);
    }

    #[test]
    fn non_finite_data_is_a_numerical_error_not_a_panic() {
        let mut rng = Rng::new(16);
        let (mut qp, warm) = random_qp(&mut rng, 10, 0.5);
        qp.stages[3].c[4] = f64::NAN;
        let mut ric = RiccatiSolver::new(10, RiccatiSettings::default());
        let mut s = warm.clone();
        assert_eq!(ric.solve(&qp, &mut s, BUDGET).status, SolveStatus::NumericalError);
    }
}
