//! Model identification: the MPC's model parameters (paper, equation 1) fitted to a
//! flight log by least squares, printed as the `spec.mpc.model` block of an
//! `MpcController`.
//!
//! The log holds, every odometry tick (period `h`), the true position, velocity and
//! attitude and the command held. Roll and pitch and their commands are rotated into the
//! yaw-free frame as the controller does; the thrust is the command's over the mass, as
//! the MPC's input is.
//!
//! - **Roll and pitch**, `a' = (K a_cmd - a) / tau`: with the command held over a tick
//!   this is exactly `a[k+1] = e^(-h/tau) a[k] + K (1 - e^(-h/tau)) a_cmd`. The fit is
//!   on the simulated response (output error, as the MPC predicts over its horizon):
//!   the model run from the first measured angle of each stretch of the flight with the
//!   commands flown, least squares over the whole flight; K in closed form for each tau
//!   (the response is linear in it), tau by a 1-D search. A flight whose commands vary
//!   slowly against tau (a steady circle) does not determine it: the paper's is kept. Which sample's command was
//!   held over the interval (the recorder writes the command held over the plant step
//!   before each tick, so the next sample's, or this one's when a command arrived late
//!   in the tick) is the one of the two that fits best. The MPC's model has no delay, so
//!   the fit has none either: a plant slower to respond shows as a longer tau. For
//!   information the output also gives the best fit with a delay of up to 5 ticks.
//! - **Drag**, per axis `v' = (R e3) T - g e3 - A v`: over a tick, the velocity's change
//!   less `h` times the thrust and gravity's acceleration (trapezoidal means) against
//!   `-h v` (its mean), one coefficient per axis. An axis whose velocity hardly varies
//!   (RMS below 0.05 m/s) does not determine its drag: it keeps the paper's value and
//!   the output says so.

use std::fmt::Write as _;

use crate::plant::rotation;
use crate::recorder::{FlightLog, Sample};

/// The paper's model (the MPC's defaults): drag, tau, gain.
const PAPER_DRAG: [f64; 3] = [0.1, 0.1, 0.2];
const PAPER_TAU: f64 = 0.2;
/// Below this RMS velocity an axis's drag is not determined, m/s.
const MIN_EXCITATION: f64 = 0.05;
/// The lags tried between a command's sample and the interval it is held over, ticks:
/// 0 or 1 for the fit, up to 5 for the delayed fit given for information.
const MAX_LAG: usize = 5;

/// Which part of the log to fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitOptions {
    /// The mass that normalises the thrust (the controller's `massKg`), kg.
    pub mass_kg: f64,
    /// Gravitational acceleration, m/s^2.
    pub gravity: f64,
    /// Fit from this flight time on, s.
    pub from: f64,
    /// Up to this flight time, s.
    pub to: f64,
}

/// One first-order attitude axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeFit {
    /// Time constant, s.
    pub tau: f64,
    /// Gain.
    pub gain: f64,
    /// Ticks between a command's sample and the interval it is held over.
    pub lag: usize,
    /// RMS of the simulated response's error, rad.
    pub residual_rms: f64,
    /// Share of the angle's variance the simulated response explains.
    pub r_squared: f64,
    /// Whether the flight determines tau: doubling it must raise the error by 10 % (a
    /// flight whose commands vary slowly against tau, as a steady circle, does not).
    pub tau_determined: bool,
}

/// One axis of the linear drag.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DragFit {
    /// The least-squares coefficient, 1/s (may be negative or out of range).
    pub fitted: f64,
    /// RMS velocity on this axis, m/s.
    pub velocity_rms: f64,
    /// RMS of the one-tick velocity residual, m/s.
    pub residual_rms: f64,
    /// Whether the axis moved enough to determine its drag.
    pub determined: bool,
}

/// What the fit found.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelFit {
    pub roll: AttitudeFit,
    pub pitch: AttitudeFit,
    /// The best fits with a delay of up to [`MAX_LAG`] ticks (not the MPC's model: it has no delay).
    pub roll_delayed: AttitudeFit,
    pub pitch_delayed: AttitudeFit,
    pub drag: [DragFit; 3],
    /// Tick intervals used.
    pub intervals: usize,
    /// The tick, s.
    pub tick: f64,
    /// Flight time fitted, s.
    pub from: f64,
    pub to: f64,
    pub gravity: f64,
}

/// Roll and pitch in the yaw-free frame (as the controller's state), and the command's.
fn yaw_free(s: &Sample) -> ([f64; 2], [f64; 2]) {
    let (sy, cy) = s.rpy[2].sin_cos();
    let [roll, pitch, _] = s.rpy;
    let (cmd_roll, cmd_pitch) = (s.command[1], s.command[2]);
    (
        [roll * cy - pitch * sy, pitch * cy + roll * sy],
        [cmd_roll * cy - cmd_pitch * sy, cmd_roll * sy + cmd_pitch * cy],
    )
}

/// Fits the model to the samples of `log` in the window of `opts`.
pub fn fit(log: &FlightLog, opts: &FitOptions) -> anyhow::Result<ModelFit> {
    anyhow::ensure!(opts.mass_kg > 0.0, "the mass must be positive");
    let s = &log.samples;
    let usable = |x: &Sample| x.t >= opts.from && x.t <= opts.to && !x.failsafe && x.position[2] > 0.05;
    let mut gaps: Vec<f64> = s.windows(2).map(|w| w[1].t - w[0].t).filter(|g| *g > 0.0).collect();
    anyhow::ensure!(!gaps.is_empty(), "the log has fewer than two samples");
    gaps.sort_by(f64::total_cmp);
    let h = gaps[gaps.len() / 2];
    // an interval k..k+1 of one tick with both ends usable, and its held command at k + lag
    let interval = |k: usize, lag: usize| {
        k + 1 + MAX_LAG < s.len()
            && usable(&s[k])
            && usable(&s[k + 1])
            && usable(&s[k + lag])
            && ((s[k + 1].t - s[k].t) - h).abs() < 0.1 * h
    };
    let ks: Vec<usize> = (0..s.len())
        .filter(|&k| (0..=MAX_LAG).all(|l| interval(k, l)))
        .collect();
    anyhow::ensure!(
        ks.len() >= 100,
        "only {} usable tick intervals between {} s and {} s (airborne, no failsafe): too few to fit",
        ks.len(),
        opts.from,
        opts.to
    );
    let angles: Vec<([f64; 2], [f64; 2])> = s.iter().map(yaw_free).collect();

    // runs of consecutive usable intervals: each simulated from its first measured angle
    let mut runs: Vec<(usize, usize)> = Vec::new();
    for &k in &ks {
        match runs.last_mut() {
            Some((_, end)) if *end == k => *end = k + 1,
            _ => runs.push((k, k + 1)),
        }
    }
    let attitude = |axis: usize, lags: std::ops::RangeInclusive<usize>| -> anyhow::Result<AttitudeFit> {
        let x = |k: usize| angles[k].0[axis];
        let u = |k: usize| angles[k].1[axis];
        let n = ks.len() as f64;
        let mean = ks.iter().map(|&k| x(k + 1)).sum::<f64>() / n;
        let sst: f64 = ks.iter().map(|&k| (x(k + 1) - mean).powi(2)).sum();
        // for one tau the response is linear in K: (K, SSE) in closed form
        let sse_of = |tau: f64, lag: usize| {
            let a = (-h / tau).exp();
            let (mut sfs, mut sss, mut sff) = (0.0, 0.0, 0.0);
            for &(start, end) in &runs {
                let (mut sim, mut free) = (0.0, x(start));
                for k in start..end {
                    sim = a * sim + (1.0 - a) * u(k + lag);
                    free *= a;
                    let r = x(k + 1) - free;
                    sfs += r * sim;
                    sss += sim * sim;
                    sff += r * r;
                }
            }
            if sss <= 0.0 {
                return (0.0, f64::INFINITY);
            }
            let gain = sfs / sss;
            (gain, sff - 2.0 * gain * sfs + gain * gain * sss)
        };
        let mut best: Option<AttitudeFit> = None;
        for lag in lags {
            // a grid of tau from 5 ms to 2 s, then a golden-section search around its best
            let grid: Vec<f64> = (0..=120).map(|i| 0.005 * 400f64.powf(f64::from(i) / 120.0)).collect();
            let i = (0..grid.len())
                .min_by(|&i, &j| sse_of(grid[i], lag).1.total_cmp(&sse_of(grid[j], lag).1))
                .unwrap_or(0);
            let (mut lo, mut hi) = (grid[i.saturating_sub(1)], grid[(i + 1).min(grid.len() - 1)]);
            let phi = (5f64.sqrt() - 1.0) / 2.0;
            for _ in 0..60 {
                let (m1, m2) = (hi - phi * (hi - lo), lo + phi * (hi - lo));
                if sse_of(m1, lag).1 < sse_of(m2, lag).1 {
                    hi = m2;
                } else {
                    lo = m1;
                }
            }
            let tau = (lo + hi) / 2.0;
            let (gain, sse) = sse_of(tau, lag);
            if !sse.is_finite() {
                continue;
            }
            let doubled = sse_of(2.0 * tau, lag).1;
            let fit = AttitudeFit {
                tau,
                gain,
                lag,
                residual_rms: (sse.max(0.0) / n).sqrt(),
                r_squared: if sst > 0.0 { 1.0 - sse / sst } else { 0.0 },
                tau_determined: tau > 0.01 && tau < 1.0 && doubled > 1.1 * sse + 1e-12 * sst,
            };
            if best.is_none_or(|b| fit.residual_rms < b.residual_rms) {
                best = Some(fit);
            }
        }
        best.ok_or_else(|| anyhow::anyhow!("the {} commands did not move", ["roll", "pitch"][axis]))
    };
    let roll = attitude(0, 0..=1)?;
    let pitch = attitude(1, 0..=1)?;
    let roll_delayed = attitude(0, 0..=MAX_LAG)?;
    let pitch_delayed = attitude(1, 0..=MAX_LAG)?;

    // the thrust held over an interval: the command at the attitude's lag (the motors'
    // lag, 12.5 ms in RotorS, shows on a climbing and sinking flight as a little less
    // vertical drag)
    let lag = roll.lag.min(pitch.lag);
    let accel = |x: &Sample, thrust: f64| -> [f64; 3] {
        let r = rotation(x.rpy);
        let t = thrust / opts.mass_kg;
        [r[0][2] * t, r[1][2] * t, r[2][2] * t - opts.gravity]
    };
    let drag = std::array::from_fn(|i| {
        let (mut sxy, mut sxx, mut vv) = (0.0, 0.0, 0.0);
        let rows: Vec<(f64, f64)> = ks
            .iter()
            .map(|&k| {
                let thrust = s[k + lag].command[0];
                let a = 0.5 * (accel(&s[k], thrust)[i] + accel(&s[k + 1], thrust)[i]);
                let v = 0.5 * (s[k].velocity[i] + s[k + 1].velocity[i]);
                (-h * v, s[k + 1].velocity[i] - s[k].velocity[i] - h * a)
            })
            .collect();
        for &(x, y) in &rows {
            sxy += x * y;
            sxx += x * x;
        }
        for &k in &ks {
            vv += s[k].velocity[i].powi(2);
        }
        let fitted = if sxx > 0.0 { sxy / sxx } else { 0.0 };
        let residual = rows.iter().map(|(x, y)| (y - fitted * x).powi(2)).sum::<f64>() / rows.len() as f64;
        let velocity_rms = (vv / ks.len() as f64).sqrt();
        DragFit {
            fitted,
            velocity_rms,
            residual_rms: residual.sqrt(),
            determined: velocity_rms >= MIN_EXCITATION,
        }
    });
    Ok(ModelFit {
        roll,
        pitch,
        roll_delayed,
        pitch_delayed,
        drag,
        intervals: ks.len(),
        tick: h,
        from: ks.first().map(|&k| s[k].t).unwrap_or(opts.from),
        to: ks.last().map(|&k| s[k + 1].t).unwrap_or(opts.to),
        gravity: opts.gravity,
    })
}

/// The schema's ranges (`controller-image/config`): drag 0..10, tau 0.001..10, gain 0.01..10.
fn in_range(v: f64, lo: f64, hi: f64) -> f64 {
    v.clamp(lo, hi)
}

impl ModelFit {
    /// The model parameters as the MPC takes them: within the schema's ranges, an
    /// undetermined drag at the paper's value.
    pub fn drag(&self) -> [f64; 3] {
        std::array::from_fn(|i| {
            let d = &self.drag[i];
            if d.determined {
                in_range(d.fitted, 0.0, 10.0)
            } else {
                PAPER_DRAG[i]
            }
        })
    }

    pub fn tau(&self) -> [f64; 2] {
        [self.roll, self.pitch].map(|a| {
            if a.tau_determined {
                in_range(a.tau, 0.001, 10.0)
            } else {
                PAPER_TAU
            }
        })
    }

    pub fn gain(&self) -> [f64; 2] {
        [self.roll.gain, self.pitch.gain].map(|g| in_range(g, 0.01, 10.0))
    }

    /// The `spec.mpc.model` block, with comments on the fit.
    pub fn yaml(&self, source: &str) -> String {
        let mut out = String::new();
        let r3 = |v: f64| format!("{:.4}", v);
        let _ = writeln!(
            out,
            "# fitted to {source}: {} intervals of {:.0} ms from {:.1} s to {:.1} s",
            self.intervals,
            self.tick * 1e3,
            self.from,
            self.to
        );
        for (name, a) in [("roll", &self.roll), ("pitch", &self.pitch)] {
            let _ = writeln!(
                out,
                "# {name}: tau {:.4} s, gain {:.4}, command lag {} ticks, residual RMS {:.2e} rad, R^2 {:.4}{}",
                a.tau,
                a.gain,
                a.lag,
                a.residual_rms,
                a.r_squared,
                if a.tau_determined {
                    String::new()
                } else {
                    format!(
                        ": tau not determined (the commands vary too slowly; fly the figure-eight), the paper's {PAPER_TAU} kept"
                    )
                }
            );
        }
        for (name, a) in [("roll", &self.roll_delayed), ("pitch", &self.pitch_delayed)] {
            let _ = writeln!(
                out,
                "#   (with a delay, not in the MPC's model: {name} best with lag {} ticks, tau {:.4} s, gain {:.4}, residual RMS {:.2e} rad)",
                a.lag, a.tau, a.gain, a.residual_rms
            );
        }
        for (i, axis) in ["Ax", "Ay", "Az"].iter().enumerate() {
            let d = &self.drag[i];
            let note = if d.determined {
                String::new()
            } else {
                format!(
                    ": not determined (velocity RMS below {MIN_EXCITATION} m/s), the paper's {} kept",
                    PAPER_DRAG[i]
                )
            };
            let _ = writeln!(
                out,
                "# drag {axis}: fitted {:.4} 1/s over velocity RMS {:.3} m/s, residual RMS {:.2e} m/s{note}",
                d.fitted, d.velocity_rms, d.residual_rms
            );
        }
        let list = |v: &[f64]| v.iter().map(|x| r3(*x)).collect::<Vec<_>>().join(", ");
        let _ = writeln!(out, "spec:");
        let _ = writeln!(out, "  mpc:");
        let _ = writeln!(out, "    model:");
        let _ = writeln!(out, "      gravity: {}", self.gravity);
        let _ = writeln!(out, "      drag: [{}]", list(&self.drag()));
        let _ = writeln!(out, "      tau: [{}]", list(&self.tau()));
        let _ = writeln!(out, "      gain: [{}]", list(&self.gain()));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::offline::{OfflineFlight, fly_offline};
    use crate::plant::PlantParams;
    use crate::reference::{Kind, TrajectoryParams};
    use crate::uav::{PlantConfig, PlantKind};
    use mpc::State;
    use mpc::trajectory::Trajectory;

    /// A figure-eight that also climbs and sinks (0.4 m, 6 s period): every axis moves.
    struct Excitation(Box<dyn Trajectory + Send + Sync>);

    impl Trajectory for Excitation {
        fn state_at(&self, t: f64) -> State {
            let mut x = self.0.state_at(t);
            let w = std::f64::consts::TAU / 6.0;
            let s = (t - 3.0).max(0.0);
            x[2] += 0.4 * (w * s).sin();
            x[5] += if t > 3.0 { 0.4 * w * (w * s).cos() } else { 0.0 };
            x
        }
    }

    fn flown(plant: PlantConfig) -> FlightLog {
        let eight = TrajectoryParams {
            kind: Kind::Figure8,
            radius: 2.0,
            speed: 1.0,
            ..TrajectoryParams::default()
        };
        let cfg = OfflineFlight {
            plant,
            duration: 40.0,
            ..OfflineFlight::default()
        };
        let mut law = mpc::Mpc::new(&mpc::MpcParams::default()).unwrap_or_else(|e| panic!("{e}"));
        let log =
            fly_offline(&cfg, &Excitation(eight.build()), "excitation", &mut law).unwrap_or_else(|e| panic!("{e:#}"));
        // through the files, as `identify DIR` reads them
        let dir = std::env::temp_dir().join(format!(
            "edge-mpc-identify-{}-{}",
            cfg.plant.kind.name(),
            std::process::id()
        ));
        log.save(&dir).unwrap_or_else(|e| panic!("{e:#}"));
        let back = FlightLog::load(&dir).unwrap_or_else(|e| panic!("{e:#}"));
        let _ = std::fs::remove_dir_all(&dir);
        back
    }

    fn fit_all(log: &FlightLog) -> ModelFit {
        let opts = FitOptions {
            mass_kg: 0.716,
            gravity: 9.81,
            from: log.extras.meta.takeoff_s,
            to: f64::INFINITY,
        };
        fit(log, &opts).unwrap_or_else(|e| panic!("{e:#}"))
    }

    #[derive(serde::Deserialize)]
    struct Doc {
        spec: Spec,
    }

    #[derive(serde::Deserialize)]
    struct Spec {
        mpc: mpc::MpcParams,
    }

    #[test]
    fn recovers_the_paper_models_parameters() {
        // The paper model with parameters unlike the MPC's defaults (the MPC flies it with
        // its defaults), motor lag as usual. Recovered: tau and gain within 0.1 % (the
        // model is exactly the fitted one), drag within 5 % (the thrust the fit uses is
        // the command's: the motors lag it 12.5 ms).
        let truth = PlantParams {
            tau: [0.15, 0.25],
            gain: [0.9, 1.1],
            drag: [0.3, 0.15, 0.4],
            ..PlantParams::default()
        };
        let log = flown(PlantConfig {
            kind: PlantKind::PaperModel,
            paper: truth.clone(),
            ..PlantConfig::default()
        });
        let f = fit_all(&log);
        let yaml = f.yaml("the paper model with known parameters");
        eprintln!("{yaml}");
        for (name, got, want, tol) in [
            ("tau roll", f.roll.tau, truth.tau[0], 0.001),
            ("tau pitch", f.pitch.tau, truth.tau[1], 0.001),
            ("gain roll", f.roll.gain, truth.gain[0], 0.001),
            ("gain pitch", f.pitch.gain, truth.gain[1], 0.001),
            ("Ax", f.drag[0].fitted, truth.drag[0], 0.05),
            ("Ay", f.drag[1].fitted, truth.drag[1], 0.05),
            ("Az", f.drag[2].fitted, truth.drag[2], 0.05),
        ] {
            assert!((got / want - 1.0).abs() < tol, "{name}: fitted {got}, true {want}");
        }
        assert!(f.drag.iter().all(|d| d.determined), "{:?}", f.drag);
        assert!(f.roll.tau_determined && f.pitch.tau_determined);
        // the block pastes into an MpcController
        let doc: Doc = serde_yaml_ng::from_str(&yaml).unwrap_or_else(|e| panic!("{e}\n{yaml}"));
        let m = doc.spec.mpc.model;
        let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 5e-5);
        assert!(
            close(&m.tau, &f.tau()) && close(&m.gain, &f.gain()) && close(&m.drag, &f.drag()),
            "{m:?}"
        );
        assert_eq!(m.gravity, 9.81);
    }

    #[test]
    fn fits_the_rotors_plant() {
        // What the MPC's model should be to predict the RotorS hummingbird. Expected from
        // its figures: horizontal drag the rotor drag 4 w_h c_d / m = 0.204 1/s (within
        // 0.02), no vertical drag (the motor lag shows as a little negative, printed as 0);
        // roll and pitch gain 1 within 5 % (no steady-state error in the attitude loop);
        // tau is that of a damped second order (w_n 9.6 rad/s, zeta 0.69, plus the motor
        // lag: 2 zeta / w_n = 0.14 s) seen through a first order, and the rotor drag's
        // moment tilts the UAV against its speed by 2 mrad per m/s, which reads as a
        // quicker response: between 0.05 and 0.2 s. Then the point of it: the MPC flies
        // the circle on the rotors plant at least twice as closely with the fitted model
        // as with the paper's.
        let log = flown(PlantConfig {
            kind: PlantKind::Rotors,
            ..PlantConfig::default()
        });
        let f = fit_all(&log);
        eprintln!("{}", f.yaml("the rotors plant"));
        for a in [f.roll, f.pitch] {
            assert!(a.tau_determined, "{a:?}");
            assert!(a.tau > 0.05 && a.tau < 0.2 && (a.gain - 1.0).abs() < 0.05, "{a:?}");
        }
        for i in 0..2 {
            assert!((f.drag[i].fitted - 0.204).abs() < 0.02, "{:?}", f.drag[i]);
        }
        assert!(f.drag[2].fitted.abs() < 0.05, "{:?}", f.drag[2]);
        assert!(f.drag()[2] >= 0.0);

        let circle = |model: Option<&ModelFit>| {
            let mut params = mpc::MpcParams::default();
            if let Some(m) = model {
                (params.model.tau, params.model.gain, params.model.drag) = (m.tau(), m.gain(), m.drag());
            }
            let mut law = mpc::Mpc::new(&params).unwrap_or_else(|e| panic!("{e}"));
            let cfg = OfflineFlight {
                plant: PlantConfig {
                    kind: PlantKind::Rotors,
                    ..PlantConfig::default()
                },
                ..OfflineFlight::default()
            };
            let traj = TrajectoryParams::default().build();
            let log = fly_offline(&cfg, traj.as_ref(), "circle", &mut law).unwrap_or_else(|e| panic!("{e:#}"));
            crate::recorder::summarize(&log).rms_error_m
        };
        let (paper, fitted) = (circle(None), circle(Some(&f)));
        eprintln!("circle on the rotors plant: RMS error {paper:.4} m with the paper's model, {fitted:.4} m fitted");
        assert!(fitted < 0.5 * paper, "paper's model {paper} m, fitted {fitted} m");
    }
}
