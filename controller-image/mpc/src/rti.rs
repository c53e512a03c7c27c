//! The real-time-iteration NMPC.

use std::time::{Duration, Instant};

use edge_mpc_config::{MpcParams, QpSolverKind};

use crate::clarabel_qp::{ClarabelQp, ClarabelTuning};
use crate::model::UavModel;
use crate::qp::{MpcQp, QpSolution, QpSolver};
use crate::riccati::{RiccatiSettings, RiccatiSolver};
use crate::{Input, MpcError, SolveStatus, State};

/// Which QP solver an [`Mpc`] runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SolverChoice {
    /// The structure-exploiting Riccati interior-point solver.
    Riccati,
    /// Clarabel with the given settings.
    Clarabel(ClarabelTuning),
}

impl SolverChoice {
    /// The choice `params.solver.kind` names (clarabel with the tuned settings).
    pub fn from_params(params: &MpcParams) -> Self {
        match params.solver.kind {
            QpSolverKind::Riccati => SolverChoice::Riccati,
            QpSolverKind::Clarabel => SolverChoice::Clarabel(ClarabelTuning::Tuned {
                tolerance: params.solver.tolerance,
            }),
        }
    }
}

#[derive(Debug)]
enum Backend {
    Riccati(RiccatiSolver),
    Clarabel(Box<ClarabelQp>),
}

/// What one control step produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutput {
    /// The input to send now.
    pub input: Input,
    /// How this step's QP solve ended.
    pub status: SolveStatus,
    /// Interior-point iterations of this step's solve.
    pub iterations: u32,
    /// Wall-clock time of the QP solve alone (the whole step adds the linearisation).
    pub solve_time: Duration,
    /// True if `input` came from the previous plan because this solve failed.
    pub plan_used: bool,
}

/// The real-time-iteration MPC: set up once for its parameters, then [`Mpc::step`] every
/// control period. Steps allocate nothing, with either solver (`examples/alloc_probe.rs`
/// shows it under valgrind's dhat).
#[derive(Debug)]
pub struct Mpc {
    params: MpcParams,
    model: UavModel,
    dt: f64,
    /// Control period over prediction step: how far the plan moves per control period.
    steps_per_period: f64,
    budget: Duration,
    qp: MpcQp,
    /// The last successful plan.
    plan: QpSolution,
    /// Warm start and result of the solve in progress.
    work: QpSolution,
    has_plan: bool,
    /// Control steps since `plan` was made.
    plan_age: usize,
    last_input: Input,
    backend: Backend,
}

impl Mpc {
    /// Validates `params` and sets up the solver that `params.solver.kind` names.
    pub fn new(params: &MpcParams) -> Result<Mpc, MpcError> {
        Self::with_solver(params, SolverChoice::from_params(params))
    }

    /// Like [`Mpc::new`] with an explicit solver (benchmarks compare them).
    pub fn with_solver(params: &MpcParams, choice: SolverChoice) -> Result<Mpc, MpcError> {
        params.validate("mpc")?;
        let n = params.horizon as usize;
        let model = UavModel::from(&params.model);
        let dt = params.step();
        let budget = params.solve_budget();
        let mut qp = MpcQp::new(params);
        // a structurally complete linearisation for clarabel's symbolic setup
        let hover = model.hover_input();
        let (jac, c) = model.linearize(&[0.0; 8], &hover, dt);
        for st in &mut qp.stages {
            st.jac = jac;
            st.c = c;
        }
        let backend = match choice {
            SolverChoice::Riccati => Backend::Riccati(RiccatiSolver::new(
                n,
                RiccatiSettings {
                    tolerance: params.solver.tolerance,
                    max_iterations: params.solver.max_iterations,
                    ..RiccatiSettings::default()
                },
            )),
            SolverChoice::Clarabel(tuning) => Backend::Clarabel(Box::new(ClarabelQp::new(
                &qp,
                tuning,
                params.solver.max_iterations,
                budget,
            )?)),
        };
        Ok(Mpc {
            params: params.clone(),
            model,
            dt,
            steps_per_period: 1.0 / (params.rate_hz * dt),
            budget,
            qp,
            plan: QpSolution::new(n, hover),
            work: QpSolution::new(n, hover),
            has_plan: false,
            plan_age: 0,
            last_input: hover,
            backend,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &MpcParams {
        &self.params
    }

    /// The prediction model.
    pub fn model(&self) -> &UavModel {
        &self.model
    }

    /// The horizon N.
    pub fn horizon(&self) -> usize {
        self.qp.horizon()
    }

    /// The prediction step, s.
    pub fn step_seconds(&self) -> f64 {
        self.dt
    }

    /// The time budget of one solve.
    pub fn solve_budget(&self) -> Duration {
        self.budget
    }

    /// Changes the time budget of the following solves.
    pub fn set_solve_budget(&mut self, budget: Duration) {
        self.budget = budget;
    }

    /// The hover input `[g, 0, 0]`.
    pub fn hover_input(&self) -> Input {
        self.model.hover_input()
    }

    /// The input the next step's rate cost and limits start from: the last one returned
    /// by [`Mpc::step`], or hover after [`Mpc::new`] and [`Mpc::reset`].
    pub fn last_input(&self) -> Input {
        self.last_input
    }

    /// Tells the MPC that a different input was sent (for example a safe hover command),
    /// so the next step's rate limits start from it.
    pub fn set_last_input(&mut self, input: Input) {
        self.last_input = input;
    }

    /// Forgets the plan (for example after a stale state); the next step starts cold
    /// from hover, and its rate limits from hover.
    pub fn reset(&mut self) {
        self.has_plan = false;
        self.plan_age = 0;
        self.plan.duals_valid = false;
        self.last_input = self.hover_input();
    }

    /// The input the current plan holds `k` control periods after the input the last
    /// [`Mpc::step`] returned: `planned_input(0)` is that input itself (when it came from
    /// the plan), `planned_input(1)` the fallback for the next period. `None` when there
    /// is no plan or it does not reach that far. (With a prediction step other than the
    /// control period, the plan's input nearest that time.)
    pub fn planned_input(&self, k: usize) -> Option<Input> {
        let i = self.plan_index(self.plan_age + k);
        (self.has_plan && i < self.horizon()).then(|| self.plan.u[i])
    }

    /// Index into the plan of the input `periods` control periods after its first.
    fn plan_index(&self, periods: usize) -> usize {
        (periods as f64 * self.steps_per_period).round() as usize
    }

    /// The current plan from the last returned input on: predicted states (starting at
    /// the state it was computed from, shifted like the inputs) and inputs. Empty when
    /// there is no plan.
    pub fn plan(&self) -> (&[State], &[Input]) {
        if !self.has_plan {
            return (&[], &[]);
        }
        let a = self.plan_index(self.plan_age).min(self.horizon());
        (&self.plan.x[a..], &self.plan.u[a..])
    }

    /// Predicts the state `delay` seconds after `x` on the nonlinear model (RK4 steps of
    /// at most 1 ms), applying `inputs`: pairs of (time relative to `x`'s time, input),
    /// sorted by time, each held until the next one's time. The input in effect at time 0
    /// should be the last one with time <= 0; if every time is positive the first input
    /// is held from 0 too, and with no inputs the hover input is held.
    pub fn predict(&self, x: &State, delay: f64, inputs: &[(f64, Input)]) -> State {
        predict_on(&self.model, x, delay, inputs, self.hover_input())
    }

    /// One real-time iteration from the state `x0` towards `reference` (N + 1 states,
    /// `reference[k]` the state wanted `k * step` seconds after `x0`'s time; index 0 is
    /// not weighted). Returns the input to send. Errors only for bad arguments
    /// (non-finite numbers, wrong length); a failed solve returns the previous plan's next
    /// input (`plan_used`) or, without a plan, hover.
    pub fn step(&mut self, x0: &State, reference: &[State]) -> Result<StepOutput, MpcError> {
        let n = self.horizon();
        if let Some(index) = x0.iter().position(|v| !v.is_finite()) {
            return Err(MpcError::NonFinite { what: "state", index });
        }
        if reference.len() != n + 1 {
            return Err(MpcError::WrongReferenceLength {
                expected: n + 1,
                got: reference.len(),
            });
        }
        if let Some(index) = reference.iter().flatten().position(|v| !v.is_finite()) {
            return Err(MpcError::NonFinite {
                what: "reference",
                index,
            });
        }
        if let Some(index) = self.last_input.iter().position(|v| !v.is_finite()) {
            return Err(MpcError::NonFinite { what: "input", index });
        }
        self.prepare(x0, reference);
        let start = Instant::now();
        let report = match &mut self.backend {
            Backend::Riccati(s) => s.solve(&self.qp, &mut self.work, self.budget),
            Backend::Clarabel(s) => s.solve(&self.qp, &mut self.work, self.budget),
        };
        let solve_time = start.elapsed();
        let mut status = report.status;
        if status == SolveStatus::Solved && !self.solution_sane() {
            status = SolveStatus::NumericalError;
        }
        let (input, plan_used) = if status == SolveStatus::Solved {
            std::mem::swap(&mut self.plan, &mut self.work);
            self.has_plan = true;
            self.plan_age = 0;
            (self.plan.u[0], false)
        } else if let Some(u) = self.planned_input(1) {
            self.plan_age += 1;
            (u, true)
        } else {
            self.has_plan = false;
            (self.hover_input(), false)
        };
        self.last_input = input;
        Ok(StepOutput {
            input,
            status,
            iterations: report.iterations,
            solve_time,
            plan_used,
        })
    }

    /// Fills the QP: linearisation along the shifted plan (or a hover roll-out without one).
    fn prepare(&mut self, x0: &State, reference: &[State]) {
        let n = self.horizon();
        let hover = self.hover_input();
        let s = self.plan_index(self.plan_age + 1);
        let w = &mut self.work;
        if self.has_plan {
            for k in 0..n {
                let j = (k + s).min(n - 1);
                w.u[k] = self.plan.u[j];
                w.multipliers[k] = self.plan.multipliers[j];
                w.slacks[k] = self.plan.slacks[j];
            }
            for k in 0..=n {
                w.x[k] = self.plan.x[(k + s).min(n)];
            }
            w.duals_valid = self.plan.duals_valid;
        } else {
            w.u.fill(hover);
            w.duals_valid = false;
            w.x[0] = *x0;
            for k in 0..n {
                w.x[k + 1] = self.model.euler_step(&w.x[k], &hover, self.dt);
            }
        }
        w.x[0] = *x0;
        for k in 0..n {
            let (jac, c) = self.model.linearize(&w.x[k], &w.u[k], self.dt);
            self.qp.stages[k].jac = jac;
            self.qp.stages[k].c = c;
        }
        self.qp.x0 = *x0;
        // inside the box the first step's rate limit can always be met
        self.qp.u_prev = self.qp.bounds.clamp(&self.last_input);
        self.qp.reference.copy_from_slice(reference);
    }

    fn solution_sane(&self) -> bool {
        let b = &self.qp.bounds;
        let slack = 1e-3;
        self.work
            .u
            .iter()
            .all(|u| (0..3).all(|i| u[i].is_finite() && u[i] >= b.min[i] - slack && u[i] <= b.max[i] + slack))
            && self.work.x.iter().flatten().all(|v| v.is_finite())
    }
}

/// [`Mpc::predict`] on a given model.
pub(crate) fn predict_on(model: &UavModel, x: &State, delay: f64, inputs: &[(f64, Input)], hover: Input) -> State {
    let max_step = 1e-3;
    let mut state = *x;
    if delay <= 0.0 || delay.is_nan() {
        return state;
    }
    let mut t = 0.0;
    let mut current = inputs.first().map_or(hover, |p| p.1);
    let mut next = 0;
    while next < inputs.len() && inputs[next].0 <= 0.0 {
        current = inputs[next].1;
        next += 1;
    }
    while t < delay {
        let until = if next < inputs.len() {
            inputs[next].0.min(delay)
        } else {
            delay
        };
        if until > t {
            state = model.integrate(&state, &current, until - t, max_step);
            t = until;
        }
        if next < inputs.len() && inputs[next].0 <= t {
            current = inputs[next].1;
            next += 1;
        }
    }
    state
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(n: u32) -> MpcParams {
        let mut p = MpcParams {
            horizon: n,
            ..MpcParams::default()
        };
        p.solver.time_budget = Some(edge_mpc_config::Duration::from_secs(2));
        p
    }

    fn hold(x: [f64; 3], n: usize) -> Vec<State> {
        vec![[x[0], x[1], x[2], 0.0, 0.0, 0.0, 0.0, 0.0]; n + 1]
    }

    fn ok(r: Result<StepOutput, MpcError>) -> StepOutput {
        r.unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn invalid_parameters_are_refused() {
        let err = Mpc::new(&MpcParams {
            horizon: 0,
            ..MpcParams::default()
        })
        .expect_err("horizon 0");
        assert!(
            matches!(err, MpcError::InvalidParams(ref f) if f.field == "mpc.horizon"),
            "{err}"
        );
    }

    #[test]
    fn bad_arguments_are_errors_and_leave_the_mpc_usable() {
        for kind in [QpSolverKind::Riccati, QpSolverKind::Clarabel] {
            let mut p = params(20);
            p.solver.kind = kind;
            let mut mpc = Mpc::new(&p).unwrap_or_else(|e| panic!("{e}"));
            let r = hold([0.0, 0.0, 1.0], 20);
            let mut x = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
            x[4] = f64::NAN;
            assert_eq!(
                mpc.step(&x, &r),
                Err(MpcError::NonFinite {
                    what: "state",
                    index: 4
                })
            );
            x[4] = 0.0;
            let mut bad = r.clone();
            bad[3][7] = f64::INFINITY;
            assert_eq!(
                mpc.step(&x, &bad),
                Err(MpcError::NonFinite {
                    what: "reference",
                    index: 3 * 8 + 7
                })
            );
            assert_eq!(
                mpc.step(&x, &r[..20]),
                Err(MpcError::WrongReferenceLength { expected: 21, got: 20 })
            );
            let out = ok(mpc.step(&x, &r));
            assert_eq!(out.status, SolveStatus::Solved);
        }
    }

    #[test]
    fn hovering_on_the_reference_commands_hover() {
        let mut mpc = Mpc::new(&params(50)).unwrap_or_else(|e| panic!("{e}"));
        let x = [1.0, -2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        for _ in 0..3 {
            let out = ok(mpc.step(&x, &hold([1.0, -2.0, 3.0], 50)));
            assert_eq!((out.status, out.plan_used), (SolveStatus::Solved, false));
            let h = mpc.hover_input();
            assert!((0..3).all(|i| (out.input[i] - h[i]).abs() < 1e-4), "{:?}", out.input);
        }
    }

    #[test]
    fn a_reference_above_climbs_and_one_aside_tilts_the_right_way() {
        let mut mpc = Mpc::new(&params(50)).unwrap_or_else(|e| panic!("{e}"));
        let x = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let out = ok(mpc.step(&x, &hold([0.0, 0.0, 2.0], 50)));
        assert!(out.input[0] > mpc.hover_input()[0] + 0.5, "{:?}", out.input);
        mpc.reset();
        // +x needs a positive pitch, +y a negative roll
        let out = ok(mpc.step(&x, &hold([1.0, 1.0, 1.0], 50)));
        assert!(out.input[2] > 0.01 && out.input[1] < -0.01, "{:?}", out.input);
    }

    #[test]
    fn the_first_angle_change_is_limited_from_the_last_input_sent() {
        let p = params(30);
        let d = p.constraints.angle_change_per_step;
        let mut mpc = Mpc::new(&p).unwrap_or_else(|e| panic!("{e}"));
        mpc.set_last_input([9.81, 0.3, -0.3]);
        let x = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        // far off in +x and +y: wants a positive pitch and a negative roll, the other way round
        let out = ok(mpc.step(&x, &hold([5.0, 5.0, 1.0], 30)));
        assert_eq!(out.status, SolveStatus::Solved);
        assert!((out.input[1] - (0.3 - d)).abs() < 1e-4, "roll {}", out.input[1]);
        assert!((out.input[2] - (-0.3 + d)).abs() < 1e-4, "pitch {}", out.input[2]);
        assert_eq!(mpc.last_input(), out.input);
        let (_, plan) = mpc.plan();
        for w in plan.windows(2) {
            assert!((w[1][1] - w[0][1]).abs() <= d + 1e-6 && (w[1][2] - w[0][2]).abs() <= d + 1e-6);
        }
        for u in plan {
            assert!(u[0] >= p.constraints.thrust.min - 1e-6 && u[0] <= p.constraints.thrust.max + 1e-6);
            assert!(u[1].abs() <= p.constraints.roll.max + 1e-6 && u[2].abs() <= p.constraints.pitch.max + 1e-6);
        }
    }

    #[test]
    fn a_failed_solve_sends_the_plans_next_input_until_the_plan_runs_out() {
        let n = 5;
        let mut mpc = Mpc::new(&params(n)).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(mpc.planned_input(0), None);
        let x = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let r = hold([0.5, 0.0, 1.5], n as usize);
        let first = ok(mpc.step(&x, &r));
        assert_eq!(first.status, SolveStatus::Solved);
        assert_eq!(mpc.planned_input(0), Some(first.input));
        let planned: Vec<Input> = (0..n as usize)
            .map(|k| mpc.planned_input(k).unwrap_or_default())
            .collect();
        assert_eq!(mpc.planned_input(n as usize), None);
        mpc.set_solve_budget(Duration::ZERO);
        for (k, want) in planned.iter().enumerate().skip(1) {
            let out = ok(mpc.step(&x, &r));
            assert_eq!(
                (out.status, out.plan_used, out.input),
                (SolveStatus::TimeLimit, true, *want),
                "step {k}"
            );
            assert_eq!(mpc.planned_input(0), Some(*want));
        }
        let out = ok(mpc.step(&x, &r));
        assert_eq!(
            (out.plan_used, out.input),
            (false, mpc.hover_input()),
            "the plan has run out"
        );
        mpc.set_solve_budget(Duration::from_secs(2));
        assert_eq!(ok(mpc.step(&x, &r)).status, SolveStatus::Solved);
        mpc.reset();
        assert_eq!((mpc.planned_input(0), mpc.last_input()), (None, mpc.hover_input()));
        assert!(mpc.plan().0.is_empty());
    }

    #[test]
    fn a_longer_prediction_step_moves_the_plan_by_the_period() {
        // 20 ms prediction steps at 100 Hz: two control periods per plan step
        let mut p = params(10);
        p.step_seconds = Some(0.02);
        let mut mpc = Mpc::new(&p).unwrap_or_else(|e| panic!("{e}"));
        let x = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        ok(mpc.step(&x, &hold([0.5, 0.0, 1.5], 10)));
        let (_, u) = mpc.plan();
        let (u2, u4, u19) = (u[2], u[4], u[9]);
        assert_eq!((mpc.planned_input(4), mpc.planned_input(8)), (Some(u2), Some(u4)));
        assert_eq!((mpc.planned_input(18), mpc.planned_input(19)), (Some(u19), None));
    }

    #[test]
    fn prediction_applies_the_sent_inputs_at_their_times() {
        let mpc = Mpc::new(&params(10)).unwrap_or_else(|e| panic!("{e}"));
        let m = mpc.model().clone();
        let x = [0.0, 0.0, 1.0, 0.3, -0.2, 0.1, 0.05, -0.02];
        assert_eq!(mpc.predict(&x, 0.0, &[]), x);
        let h = mpc.hover_input();
        let a = [10.5, 0.1, 0.0];
        let b = [9.0, -0.1, 0.2];
        let got = mpc.predict(&x, 0.05, &[(-0.01, h), (0.012, a), (0.03, b), (0.2, h)]);
        let mut want = m.integrate(&x, &h, 0.012, 1e-3);
        want = m.integrate(&want, &a, 0.018, 1e-3);
        want = m.integrate(&want, &b, 0.02, 1e-3);
        for i in 0..8 {
            assert!((got[i] - want[i]).abs() < 1e-12, "{got:?} vs {want:?}");
        }
        // no inputs: hover is held; all inputs later than 0: the first is held from 0
        let still = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert!(
            mpc.predict(&still, 0.3, &[])
                .iter()
                .zip(still)
                .all(|(p, q)| (p - q).abs() < 1e-12)
        );
        let early = mpc.predict(&x, 0.05, &[(0.02, a)]);
        let want = m.integrate(&x, &a, 0.05, 1e-3);
        assert!((0..8).all(|i| (early[i] - want[i]).abs() < 1e-12));
    }
}
