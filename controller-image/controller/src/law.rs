//! The control law the loop runs, behind a small trait: the MPC (`edge-mpc`'s
//! [`mpc::Mpc`], feature `mpc`) or a simple position PD law used when the MPC is not
//! built in and in tests.

use std::time::{Duration, Instant};

use edge_mpc_config::MpcParams;

/// `[px, py, pz, vx, vy, vz, roll, pitch]`, world frame (roll and pitch in the yaw-free frame).
pub type State = [f64; 8];
/// `[mass-normalised thrust (m/s^2), roll reference, pitch reference]`.
pub type Input = [f64; 3];

/// What one step of a control law produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawOutput {
    /// The input to send now.
    pub input: Input,
    /// How the solve ended: `solved`, `max_iterations`, `time_limit`, `infeasible`, `numerical_error`.
    pub status: &'static str,
    /// Whether the solve failed (the input is then a fallback).
    pub failed: bool,
    /// Solver iterations.
    pub iterations: u32,
    /// Time of the solve itself.
    pub solve_time: Duration,
    /// The input came from the previous plan because this solve failed.
    pub plan_used: bool,
}

/// A control law with a plan, as the loop needs it.
pub trait ControlLaw: Send {
    /// A short name for logs.
    fn name(&self) -> &'static str;
    /// Number of prediction steps N; a step takes N + 1 reference states.
    fn horizon(&self) -> usize;
    /// Seconds between reference states.
    fn step_seconds(&self) -> f64;
    /// Computes the input for the state `x0`.
    fn step(&mut self, x0: &State, reference: &[State]) -> Result<LawOutput, String>;
    /// The plan's input `k` periods after the last returned one (1: the next fallback).
    fn planned_input(&self, k: usize) -> Option<Input>;
    /// The hover input.
    fn hover_input(&self) -> Input;
    /// Tells the law that a different input was sent (a hover or fallback).
    fn set_last_input(&mut self, input: Input);
    /// Predicts `x` forward by `delay` seconds under `inputs` ((time relative to x, input), sorted).
    fn predict(&self, x: &State, delay: f64, inputs: &[(f64, Input)]) -> State;
    /// Forgets the plan.
    fn reset(&mut self);
}

/// A position PD law with the MPC's input limits: small, predictable, no solver.
#[derive(Debug, Clone)]
pub struct PdLaw {
    params: MpcParams,
    last: Input,
    kp: [f64; 3],
    kd: [f64; 3],
}

impl PdLaw {
    pub fn new(params: &MpcParams) -> Self {
        let hover = [params.model.gravity, 0.0, 0.0];
        Self {
            params: params.clone(),
            last: hover,
            kp: [2.0, 2.0, 4.0],
            kd: [2.5, 2.5, 3.0],
        }
    }

    fn clamp(&self, u: Input) -> Input {
        let c = &self.params.constraints;
        [
            u[0].clamp(c.thrust.min, c.thrust.max),
            u[1].clamp(-c.roll.max, c.roll.max),
            u[2].clamp(-c.pitch.max, c.pitch.max),
        ]
    }

    /// Time derivative of the paper's model (equation 1).
    fn derivative(&self, x: &State, u: &Input) -> State {
        let m = &self.params.model;
        let (sr, cr) = x[6].sin_cos();
        let (sp, cp) = x[7].sin_cos();
        let a = [cr * sp * u[0], -sr * u[0], cr * cp * u[0] - m.gravity];
        [
            x[3],
            x[4],
            x[5],
            a[0] - m.drag[0] * x[3],
            a[1] - m.drag[1] * x[4],
            a[2] - m.drag[2] * x[5],
            (m.gain[0] * u[1] - x[6]) / m.tau[0],
            (m.gain[1] * u[2] - x[7]) / m.tau[1],
        ]
    }
}

/// Predicts on a model given by its derivative: explicit Euler steps of at most 1 ms.
pub fn predict_with(
    f: impl Fn(&State, &Input) -> State,
    x: &State,
    delay: f64,
    inputs: &[(f64, Input)],
    hover: Input,
) -> State {
    let mut x = *x;
    if delay.is_nan() || delay <= 0.0 {
        return x;
    }
    let input_at = |t: f64| {
        inputs
            .iter()
            .rev()
            .find(|(ti, _)| *ti <= t)
            .or(inputs.first())
            .map(|(_, u)| *u)
            .unwrap_or(hover)
    };
    let steps = (delay / 1e-3).ceil().max(1.0) as usize;
    let h = delay / steps as f64;
    for i in 0..steps {
        let u = input_at(i as f64 * h);
        let d = f(&x, &u);
        for (xi, di) in x.iter_mut().zip(d) {
            *xi += h * di;
        }
    }
    x
}

impl ControlLaw for PdLaw {
    fn name(&self) -> &'static str {
        "pd"
    }
    fn horizon(&self) -> usize {
        self.params.horizon as usize
    }
    fn step_seconds(&self) -> f64 {
        self.params.step()
    }
    fn step(&mut self, x0: &State, reference: &[State]) -> Result<LawOutput, String> {
        let start = Instant::now();
        let r = reference.get(1).or(reference.first()).ok_or("empty reference")?;
        let g = self.params.model.gravity;
        let a: Vec<f64> = (0..3)
            .map(|i| self.kp[i] * (r[i] - x0[i]) + self.kd[i] * (r[3 + i] - x0[3 + i]))
            .collect();
        let az = a[2] + g;
        let thrust = (a[0] * a[0] + a[1] * a[1] + az * az).sqrt();
        let roll = (-a[1] / thrust.max(1e-6)).clamp(-1.0, 1.0).asin();
        let pitch = a[0].atan2(az.max(1e-6));
        let input = self.clamp([thrust, roll, pitch]);
        if input.iter().any(|v| !v.is_finite()) {
            return Err("non-finite input".into());
        }
        self.last = input;
        Ok(LawOutput {
            input,
            status: "solved",
            failed: false,
            iterations: 1,
            solve_time: start.elapsed(),
            plan_used: false,
        })
    }
    fn planned_input(&self, _k: usize) -> Option<Input> {
        Some(self.last)
    }
    fn hover_input(&self) -> Input {
        [self.params.model.gravity, 0.0, 0.0]
    }
    fn set_last_input(&mut self, input: Input) {
        self.last = input;
    }
    fn predict(&self, x: &State, delay: f64, inputs: &[(f64, Input)]) -> State {
        predict_with(|x, u| self.derivative(x, u), x, delay, inputs, self.hover_input())
    }
    fn reset(&mut self) {
        self.last = self.hover_input();
    }
}

#[cfg(feature = "mpc")]
mod mpc_law {
    use super::*;

    /// The real-time-iteration NMPC of `edge-mpc`.
    impl ControlLaw for mpc::Mpc {
        fn name(&self) -> &'static str {
            "mpc"
        }
        fn horizon(&self) -> usize {
            mpc::Mpc::horizon(self)
        }
        fn step_seconds(&self) -> f64 {
            mpc::Mpc::step_seconds(self)
        }
        fn step(&mut self, x0: &State, reference: &[State]) -> Result<LawOutput, String> {
            let out = mpc::Mpc::step(self, x0, reference).map_err(|e| e.to_string())?;
            Ok(LawOutput {
                input: out.input,
                status: out.status.label(),
                failed: out.status != mpc::SolveStatus::Solved,
                iterations: out.iterations,
                solve_time: out.solve_time,
                plan_used: out.plan_used,
            })
        }
        fn planned_input(&self, k: usize) -> Option<Input> {
            mpc::Mpc::planned_input(self, k)
        }
        fn hover_input(&self) -> Input {
            mpc::Mpc::hover_input(self)
        }
        fn set_last_input(&mut self, input: Input) {
            mpc::Mpc::set_last_input(self, input)
        }
        fn predict(&self, x: &State, delay: f64, inputs: &[(f64, Input)]) -> State {
            mpc::Mpc::predict(self, x, delay, inputs)
        }
        fn reset(&mut self) {
            mpc::Mpc::reset(self)
        }
    }
}

/// Which law to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum LawKind {
    /// The NMPC (when built with the `mpc` feature, else the PD law).
    #[default]
    Mpc,
    /// The position PD law.
    Pd,
}

/// Builds the law for the parameters.
pub fn build(kind: LawKind, params: &MpcParams) -> Result<Box<dyn ControlLaw>, String> {
    match kind {
        #[cfg(feature = "mpc")]
        LawKind::Mpc => Ok(Box::new(mpc::Mpc::new(params).map_err(|e| e.to_string())?)),
        #[cfg(not(feature = "mpc"))]
        LawKind::Mpc => {
            tracing::warn!("built without the MPC (feature `mpc`): running the PD law");
            Ok(Box::new(PdLaw::new(params)))
        }
        LawKind::Pd => Ok(Box::new(PdLaw::new(params))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pd_hovers_at_the_reference_and_respects_limits() {
        let params = MpcParams::default();
        let mut law = PdLaw::new(&params);
        let x = [0.0; 8];
        let r = vec![x; params.horizon as usize + 1];
        let out = law.step(&x, &r).unwrap_or_else(|e| panic!("{e}"));
        assert!((out.input[0] - 9.81).abs() < 1e-9 && out.input[1] == 0.0 && out.input[2] == 0.0);
        let far = vec![[100.0, -100.0, 100.0, 0.0, 0.0, 0.0, 0.0, 0.0]; params.horizon as usize + 1];
        let out = law.step(&x, &far).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(out.input, [15.5, 0.4, 0.4]);
    }

    #[test]
    fn prediction_moves_with_velocity_and_falls_without_thrust() {
        let law = PdLaw::new(&MpcParams::default());
        let x = [0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0];
        let p = law.predict(&x, 0.1, &[(-0.5, law.hover_input())]);
        assert!((p[0] - 0.1).abs() < 0.01, "{p:?}");
        assert!((p[2] - 1.0).abs() < 1e-3, "hover keeps altitude: {p:?}");
        let p = law.predict(&x, 0.1, &[(0.0, [0.0, 0.0, 0.0])]);
        assert!(p[5] < -0.9, "no thrust falls: {p:?}");
        assert_eq!(law.predict(&x, 0.0, &[]), x);
    }
}
