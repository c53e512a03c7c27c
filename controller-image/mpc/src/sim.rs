//! The closed-loop harness: the nonlinear plant, network delays and the MPC in the loop.
//!
//! Time advances in plant steps of `plant_step` (1 ms by default); the plant is the
//! model of equation 1 integrated by RK4 with the input it last received held, and a
//! ground at z = 0. Every control period the plant sends its state (odometry) over an
//! uplink with a random delay, and the controller runs one MPC step on the newest state
//! that has arrived; its command reaches the plant after the execution time and a
//! random downlink delay. Both links deliver in order, as TCP does (a late message holds
//! back the ones behind it). Until the first command arrives the plant holds the hover
//! input (armed on the ground).
//!
//! With delay compensation the controller predicts, from the state's time stamp, the
//! state at the time its next command will act (now + expected execution time + expected
//! downlink delay) with the commands already sent ([`Mpc::predict`]), and optimises from
//! there with the reference of that time. It learns the downlink delay from the
//! arrival reports of its own commands (the latency feedback topic of the real system;
//! here a report is known as soon as its command arrives), as a moving average, and uses
//! the reported arrival times of the commands that have arrived.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use crate::model::UavModel;
use crate::trajectory::{Trajectory, horizon_reference};
use crate::{Input, Mpc, MpcError, SolveStatus, State};

/// A small deterministic random number generator (xoshiro256**), seeded by splitmix64.
#[derive(Debug, Clone)]
pub struct Rng {
    s: [u64; 4],
}

impl Rng {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        let mut z = seed;
        let mut next = || {
            z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut x = z;
            x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            x ^ (x >> 31)
        };
        Self {
            s: [next(), next(), next(), next()],
        }
    }

    /// A uniform u64.
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let result = s[1].wrapping_mul(5).rotate_left(7).wrapping_mul(9);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// A uniform number in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// A standard normal number (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// A random delay of one message, in seconds.
#[derive(Debug, Clone, PartialEq)]
pub enum DelayModel {
    /// No delay.
    None,
    /// Always the same delay.
    Constant(f64),
    /// A lognormal body with a Pareto tail, capped: most messages take about
    /// `body_median`, a fraction `tail_probability` take `tail_scale * U^(-1/tail_shape)`
    /// (at least `tail_scale`), and none takes longer than `max`.
    HeavyTail {
        /// Median of the lognormal body, s.
        body_median: f64,
        /// Log-standard deviation of the body.
        body_sigma: f64,
        /// Probability of a tail sample.
        tail_probability: f64,
        /// Smallest tail delay, s.
        tail_scale: f64,
        /// Pareto shape of the tail (smaller is heavier).
        tail_shape: f64,
        /// Largest delay, s.
        max: f64,
    },
}

impl DelayModel {
    /// The uplink (UAV to edge) of the paper's Wi-Fi: mean about 8.9 ms, max 170 ms.
    pub fn paper_uplink() -> Self {
        DelayModel::HeavyTail {
            body_median: 0.0065,
            body_sigma: 0.45,
            tail_probability: 0.02,
            tail_scale: 0.03,
            tail_shape: 1.2,
            max: 0.170,
        }
    }

    /// The downlink (edge to UAV) of the paper's Wi-Fi: mean about 16.1 ms, max 260 ms.
    pub fn paper_downlink() -> Self {
        DelayModel::HeavyTail {
            body_median: 0.0125,
            body_sigma: 0.45,
            tail_probability: 0.02,
            tail_scale: 0.05,
            tail_shape: 1.2,
            max: 0.260,
        }
    }

    /// One delay.
    pub fn sample(&self, rng: &mut Rng) -> f64 {
        match *self {
            DelayModel::None => 0.0,
            DelayModel::Constant(d) => d,
            DelayModel::HeavyTail {
                body_median,
                body_sigma,
                tail_probability,
                tail_scale,
                tail_shape,
                max,
            } => {
                let d = if rng.uniform() < tail_probability {
                    tail_scale * (1.0 - rng.uniform()).powf(-1.0 / tail_shape)
                } else {
                    body_median * (body_sigma * rng.normal()).exp()
                };
                d.min(max)
            }
        }
    }

    /// A typical value, the controller's prior before it has measured anything.
    pub fn typical(&self) -> f64 {
        match *self {
            DelayModel::None => 0.0,
            DelayModel::Constant(d) => d,
            DelayModel::HeavyTail { body_median, .. } => body_median,
        }
    }
}

/// A closed-loop flight.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// Flight time, s.
    pub duration: f64,
    /// Integration step of the plant, s.
    pub plant_step: f64,
    /// The plant's model (the MPC's own by default: set it to study model mismatch).
    pub plant: Option<UavModel>,
    /// Initial state; by default on the ground below the trajectory's first point.
    pub initial_state: Option<State>,
    /// Uplink delay of each odometry message.
    pub uplink: DelayModel,
    /// Downlink delay of each command.
    pub downlink: DelayModel,
    /// Time from receiving a state to sending the command (the MPC's execution time).
    pub execution: DelayModel,
    /// Predict over the delays before optimising.
    pub compensate_delay: bool,
    /// Seed of the delay samples.
    pub seed: u64,
    /// Errors are measured from this time on (after take-off), s.
    pub settle_time: f64,
    /// Stop after this many control steps (benchmarks).
    pub max_steps: Option<usize>,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            duration: 30.0,
            plant_step: 0.001,
            plant: None,
            initial_state: None,
            uplink: DelayModel::None,
            downlink: DelayModel::None,
            execution: DelayModel::Constant(0.001),
            compensate_delay: false,
            seed: 1,
            settle_time: 5.0,
            max_steps: None,
        }
    }
}

impl SimConfig {
    /// The paper's network delays on both links.
    pub fn with_paper_delays(self) -> Self {
        Self {
            uplink: DelayModel::paper_uplink(),
            downlink: DelayModel::paper_downlink(),
            ..self
        }
    }
}

/// What happened in a closed-loop flight, one entry per control step.
#[derive(Debug, Clone, Default)]
pub struct FlightLog {
    /// Time of each control step, s.
    pub times: Vec<f64>,
    /// The plant's true state at that time.
    pub states: Vec<State>,
    /// The reference at that time.
    pub references: Vec<State>,
    /// The command the controller sent (hover while it had no state yet).
    pub inputs: Vec<Input>,
    /// Status of each solve.
    pub statuses: Vec<SolveStatus>,
    /// Iterations of each solve.
    pub iterations: Vec<u32>,
    /// Wall-clock time of each QP solve.
    pub solve_times: Vec<Duration>,
    /// Wall-clock time of each whole [`Mpc::step`] (linearisation, QP set-up, solve, extraction).
    pub step_times: Vec<Duration>,
    /// Steps whose input came from the previous plan.
    pub plan_used: usize,
    /// Uplink delays of the states used, s.
    pub uplink_delays: Vec<f64>,
    /// Downlink delays of the commands sent, s.
    pub downlink_delays: Vec<f64>,
    /// The settle time the errors are measured from.
    pub settle_time: f64,
    /// Why the flight ended early, if the MPC refused a state or reference.
    pub error: Option<MpcError>,
}

impl FlightLog {
    fn errors(&self) -> impl Iterator<Item = [f64; 3]> + '_ {
        self.times
            .iter()
            .zip(self.states.iter().zip(&self.references))
            .filter(|(t, _)| **t >= self.settle_time)
            .map(|(_, (x, r))| [x[0] - r[0], x[1] - r[1], x[2] - r[2]])
    }

    /// Root-mean-square position error per axis after the settle time, m.
    pub fn rms_error(&self) -> [f64; 3] {
        let mut sum = [0.0; 3];
        let mut n = 0usize;
        for e in self.errors() {
            for i in 0..3 {
                sum[i] += e[i] * e[i];
            }
            n += 1;
        }
        sum.map(|s| (s / n.max(1) as f64).sqrt())
    }

    /// Largest absolute position error per axis after the settle time, m.
    pub fn max_error(&self) -> [f64; 3] {
        self.errors()
            .fold([0.0f64; 3], |m, e| std::array::from_fn(|i| m[i].max(e[i].abs())))
    }

    /// Root-mean-square Euclidean position error after the settle time, m.
    pub fn rms_distance(&self) -> f64 {
        let r = self.rms_error();
        (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt()
    }

    /// Solves that did not end [`SolveStatus::Solved`].
    pub fn failed_solves(&self) -> usize {
        self.statuses.iter().filter(|s| **s != SolveStatus::Solved).count()
    }
}

struct Sent {
    send: f64,
    arrival: f64,
    input: Input,
    /// Whether its arrival report has been counted in the downlink estimate.
    learned: bool,
}

/// Flies `traj` with `mpc` in the loop (see the module docs).
pub fn run_closed_loop(mpc: &mut Mpc, traj: &dyn Trajectory, cfg: &SimConfig) -> FlightLog {
    let plant = cfg.plant.clone().unwrap_or_else(|| mpc.model().clone());
    let dt = cfg.plant_step;
    let period_ticks = ((1.0 / mpc.params().rate_hz) / dt).round().max(1.0) as u64;
    let total_ticks = (cfg.duration / dt).round() as u64;
    let n = mpc.horizon();
    let step = mpc.step_seconds();
    let mut rng = Rng::new(cfg.seed);
    let mut x = cfg.initial_state.unwrap_or_else(|| {
        let r = traj.state_at(0.0);
        [r[0], r[1], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    });
    let mut applied = mpc.hover_input();
    mpc.reset();
    // odometry in flight: (stamp, arrival, state); commands in flight and sent
    let mut uplink: VecDeque<(f64, f64, State)> = VecDeque::with_capacity(64);
    let mut downlink: VecDeque<(f64, Input)> = VecDeque::with_capacity(64);
    let mut history: VecDeque<Sent> = VecDeque::with_capacity(256);
    let mut last_up = f64::NEG_INFINITY;
    let mut last_down = f64::NEG_INFINITY;
    let mut latest: Option<(f64, f64, State)> = None;
    let mut d3_est = cfg.downlink.typical();
    let mut d2_est = cfg.execution.typical();
    let mut reference = Vec::with_capacity(n + 1);
    let mut predict_inputs: Vec<(f64, Input)> = Vec::with_capacity(256);
    let mut log = FlightLog {
        settle_time: cfg.settle_time,
        ..FlightLog::default()
    };
    let mut steps = 0usize;
    for tick in 0..total_ticks {
        let t = tick as f64 * dt;
        let control_tick = tick % period_ticks == 0;
        if control_tick {
            let arrival = (t + cfg.uplink.sample(&mut rng)).max(last_up);
            last_up = arrival;
            uplink.push_back((t, arrival, x));
        }
        while uplink.front().is_some_and(|m| m.1 <= t + 1e-12) {
            latest = uplink.pop_front();
        }
        if control_tick {
            if cfg.max_steps.is_some_and(|m| steps >= m) {
                break;
            }
            let mut sent = None;
            if let Some((stamp, arrival, xs)) = latest {
                let d2 = cfg.execution.sample(&mut rng);
                // what the controller has learnt of its commands' delivery
                for s in history.iter_mut().filter(|s| !s.learned && s.arrival <= t) {
                    s.learned = true;
                    d3_est += 0.05 * ((s.arrival - s.send) - d3_est);
                }
                let (x0, t0) = if cfg.compensate_delay {
                    let act = t + d2_est + d3_est;
                    predict_inputs.clear();
                    let mut prev = f64::NEG_INFINITY;
                    for s in history.iter() {
                        let known = s.arrival <= t;
                        let when = if known { s.arrival } else { (s.send + d3_est).max(t) }.max(prev);
                        prev = when;
                        if when < act {
                            predict_inputs.push((when - stamp, s.input));
                        }
                    }
                    if predict_inputs.is_empty() || predict_inputs[0].0 > 0.0 {
                        predict_inputs.insert(0, (0.0, mpc.hover_input()));
                    }
                    (mpc.predict(&xs, act - stamp, &predict_inputs), act)
                } else {
                    (xs, t)
                };
                horizon_reference(traj, t0, step, n, &mut reference);
                let started = Instant::now();
                let out = mpc.step(&x0, &reference);
                let elapsed = started.elapsed();
                d2_est += 0.05 * (d2 - d2_est);
                match out {
                    Ok(out) => {
                        log.statuses.push(out.status);
                        log.iterations.push(out.iterations);
                        log.solve_times.push(out.solve_time);
                        log.step_times.push(elapsed);
                        log.plan_used += usize::from(out.plan_used);
                        let d3 = cfg.downlink.sample(&mut rng);
                        let arrival_cmd = (t + d2 + d3).max(last_down);
                        last_down = arrival_cmd;
                        downlink.push_back((arrival_cmd, out.input));
                        log.downlink_delays.push(arrival_cmd - t - d2);
                        log.uplink_delays.push(arrival - stamp);
                        if history.len() == history.capacity() {
                            history.pop_front();
                        }
                        history.push_back(Sent {
                            send: t + d2,
                            arrival: arrival_cmd,
                            input: out.input,
                            learned: false,
                        });
                        sent = Some(out.input);
                    }
                    Err(e) => {
                        // the plant or the reference left the numbers: the flight ends here
                        log.error = Some(e);
                        break;
                    }
                }
                steps += 1;
            }
            // forget commands that no longer matter for prediction
            while history.len() > 1 && history[1].arrival < t - 1.0 {
                history.pop_front();
            }
            log.times.push(t);
            log.states.push(x);
            log.references.push(traj.state_at(t));
            log.inputs.push(sent.unwrap_or(applied));
        }
        while downlink.front().is_some_and(|c| c.0 <= t + 1e-12) {
            if let Some((_, u)) = downlink.pop_front() {
                applied = u;
            }
        }
        x = plant.rk4_step(&x, &applied, dt);
        if x[2] < 0.0 {
            // on the ground: no sinking, no sliding
            x[2] = 0.0;
            for v in &mut x[3..6] {
                *v = 0.0;
            }
        }
    }
    log
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_delays_match_the_measured_means_and_reach_the_maxima() {
        for (model, mean, max) in [
            (DelayModel::paper_uplink(), 0.0089, 0.170),
            (DelayModel::paper_downlink(), 0.0161, 0.260),
        ] {
            let mut rng = Rng::new(7);
            let samples: Vec<f64> = (0..200_000).map(|_| model.sample(&mut rng)).collect();
            let m = samples.iter().sum::<f64>() / samples.len() as f64;
            let top = samples.iter().cloned().fold(0.0, f64::max);
            assert!((m - mean).abs() < 0.1 * mean, "mean {m} vs {mean}");
            assert!(top <= max && top > 0.9 * max, "max {top} vs {max}");
            // a heavy tail: some samples above ten times the mean
            assert!(samples.iter().filter(|d| **d > 10.0 * mean).count() > 50);
        }
    }

    #[test]
    fn rng_is_deterministic_and_uniform() {
        let (mut a, mut b) = (Rng::new(3), Rng::new(3));
        assert_eq!(a.next_u64(), b.next_u64());
        let mean = (0..100_000).map(|_| a.uniform()).sum::<f64>() / 100_000.0;
        assert!((mean - 0.5).abs() < 0.01);
    }
}
