//! Closed-loop flights of the MPC against the nonlinear plant: the paper's trajectories,
//! N = 100 at 100 Hz, both solvers, with and without the paper's network delays.

use edge_mpc_config::{Duration, MpcParams, QpSolverKind};
use mpc::sim::{FlightLog, SimConfig, run_closed_loop};
use mpc::trajectory::{Circle, Helix, Spiral, Trajectory, horizon_reference};
use mpc::{Mpc, SolveStatus};

/// The paper's tolerance, per axis.
const TOLERANCE: f64 = 0.4;

fn params(kind: QpSolverKind) -> MpcParams {
    let mut p = MpcParams::default();
    p.solver.kind = kind;
    // the budget is wall-clock time: on a loaded machine (and in debug builds) a solve can
    // be preempted for longer than a control period, which is not what these tests test
    p.solver.time_budget = Some(Duration::from_secs(2));
    p
}

fn fly(kind: QpSolverKind, traj: &dyn Trajectory, cfg: &SimConfig) -> FlightLog {
    let mut mpc = Mpc::new(&params(kind)).unwrap_or_else(|e| panic!("{e}"));
    run_closed_loop(&mut mpc, traj, cfg)
}

fn assert_tracks(log: &FlightLog, what: &str) {
    let (rms, max) = (log.rms_error(), log.max_error());
    let failed: Vec<_> = log
        .statuses
        .iter()
        .enumerate()
        .filter(|(_, s)| **s != SolveStatus::Solved)
        .map(|(k, s)| (k, *s, log.iterations[k]))
        .take(5)
        .collect();
    let mut hist = [0usize; 8];
    for i in &log.iterations {
        hist[(*i as usize).min(7)] += 1;
    }
    eprintln!(
        "{what}: rms {rms:.3?} max {max:.3?} failed solves {} plan used {} {failed:?} iterations {hist:?}",
        log.failed_solves(),
        log.plan_used
    );
    assert!(
        max.iter().all(|e| *e < TOLERANCE),
        "{what}: max error {max:?} (rms {rms:?})"
    );
    assert!(
        log.times.last().is_some_and(|t| *t > log.settle_time + 10.0),
        "{what}: flight too short"
    );
    assert!(
        log.failed_solves() * 100 <= log.statuses.len(),
        "{what}: {} failed solves",
        log.failed_solves()
    );
}

fn trajectories() -> [(&'static str, Box<dyn Trajectory>); 3] {
    [
        ("circle", Box::new(Circle::default())),
        ("spiral", Box::new(Spiral::default())),
        ("helix", Box::new(Helix::default())),
    ]
}

#[test]
fn riccati_tracks_the_papers_trajectories() {
    let cfg = SimConfig {
        duration: 25.0,
        ..SimConfig::default()
    };
    for (name, traj) in trajectories() {
        let log = fly(QpSolverKind::Riccati, traj.as_ref(), &cfg);
        assert_tracks(&log, &format!("riccati {name}"));
        // take-off from the ground really happened
        assert!(log.states[0][2] == 0.0 && log.states.last().is_some_and(|x| x[2] > 1.0));
    }
}

#[test]
fn riccati_tracks_the_papers_trajectories_with_the_papers_delays() {
    let cfg = SimConfig {
        duration: 25.0,
        compensate_delay: true,
        seed: 3,
        ..SimConfig::default()
    }
    .with_paper_delays();
    for (name, traj) in trajectories() {
        let log = fly(QpSolverKind::Riccati, traj.as_ref(), &cfg);
        let longest = log.downlink_delays.iter().cloned().fold(0.0, f64::max);
        assert!(
            longest > 0.1,
            "the heavy tail showed up: longest downlink delay {longest}"
        );
        assert_tracks(&log, &format!("riccati {name}, delays"));
    }
}

#[test]
fn clarabel_tracks_the_circle_with_and_without_delays() {
    let circle = Circle::default();
    let cfg = SimConfig {
        duration: 15.5,
        ..SimConfig::default()
    };
    assert_tracks(&fly(QpSolverKind::Clarabel, &circle, &cfg), "clarabel circle");
    let cfg = SimConfig {
        compensate_delay: true,
        seed: 4,
        ..cfg
    }
    .with_paper_delays();
    assert_tracks(&fly(QpSolverKind::Clarabel, &circle, &cfg), "clarabel circle, delays");
}

#[test]
fn delay_compensation_reduces_the_tracking_error() {
    // a faster circle makes the delay matter: 2 m radius in 8 s, 1.6 m/s
    let circle = Circle::new(2.0, 1.5, 8.0);
    let base = SimConfig {
        duration: 25.0,
        seed: 5,
        ..SimConfig::default()
    }
    .with_paper_delays();
    let plain = fly(
        QpSolverKind::Riccati,
        &circle,
        &SimConfig {
            compensate_delay: false,
            ..base.clone()
        },
    );
    let compensated = fly(
        QpSolverKind::Riccati,
        &circle,
        &SimConfig {
            compensate_delay: true,
            ..base
        },
    );
    let (e0, e1) = (plain.rms_distance(), compensated.rms_distance());
    eprintln!("rms distance without compensation {e0:.4}, with {e1:.4}");
    eprintln!(
        "max without {:?}, with {:?}",
        plain.max_error(),
        compensated.max_error()
    );
    assert!(e1 < 0.8 * e0, "compensation should cut the error: {e1} vs {e0}");
}

#[test]
fn both_solvers_choose_nearly_the_same_inputs_along_a_flight() {
    // replay the states of a riccati flight through both solvers
    let circle = Circle::default();
    let cfg = SimConfig {
        duration: 12.0,
        ..SimConfig::default()
    };
    let log = fly(QpSolverKind::Riccati, &circle, &cfg);
    let mut ric = Mpc::new(&params(QpSolverKind::Riccati)).unwrap_or_else(|e| panic!("{e}"));
    let mut cla = Mpc::new(&params(QpSolverKind::Clarabel)).unwrap_or_else(|e| panic!("{e}"));
    let mut reference = Vec::new();
    let mut worst: f64 = 0.0;
    for (k, (t, x)) in log.times.iter().zip(&log.states).enumerate().step_by(3) {
        horizon_reference(&circle, *t, ric.step_seconds(), ric.horizon(), &mut reference);
        let (a, b) = (ric.step(x, &reference), cla.step(x, &reference));
        let (a, b) = (a.unwrap_or_else(|e| panic!("{e}")), b.unwrap_or_else(|e| panic!("{e}")));
        assert_eq!(
            (a.status, b.status),
            (SolveStatus::Solved, SolveStatus::Solved),
            "step {k}"
        );
        for i in 0..3 {
            worst = worst.max((a.input[i] - b.input[i]).abs());
        }
    }
    eprintln!("largest first-input difference riccati vs clarabel (tuned) along the flight: {worst:.2e}");
    assert!(worst < 1e-2, "largest first-input difference {worst}");
}

#[test]
fn tracks_a_plant_that_differs_from_the_model() {
    // twice the drag, slower and weaker attitude response, the paper's delays, no compensation
    let mut plant = mpc::model::UavModel::default();
    plant.drag = plant.drag.map(|d| 2.0 * d);
    plant.tau = plant.tau.map(|t| 1.25 * t);
    plant.gain = plant.gain.map(|g| 0.9 * g);
    let cfg = SimConfig {
        duration: 25.0,
        plant: Some(plant),
        seed: 6,
        ..SimConfig::default()
    }
    .with_paper_delays();
    for (name, traj) in trajectories() {
        let log = fly(QpSolverKind::Riccati, traj.as_ref(), &cfg);
        assert_tracks(&log, &format!("riccati {name}, model mismatch"));
    }
}

/// Hover points that jump every few seconds: saturated inputs, rate limits and an active
/// set that changes under the warm start.
struct Jumps;

impl Trajectory for Jumps {
    fn state_at(&self, t: f64) -> mpc::State {
        let points = [[0.0, 0.0, 1.5], [3.0, -2.0, 3.0], [-2.0, 2.0, 1.0], [0.0, 0.0, 2.0]];
        let p = points[((t / 5.0) as usize).min(points.len() - 1)];
        [p[0], p[1], p[2], 0.0, 0.0, 0.0, 0.0, 0.0]
    }
}

#[test]
fn reference_jumps_saturate_without_failed_solves() {
    // clarabel (slow in debug builds) flies the first two jumps only
    for (kind, duration) in [(QpSolverKind::Riccati, 26.0), (QpSolverKind::Clarabel, 11.0)] {
        let cfg = SimConfig {
            duration,
            settle_time: duration - 1.0,
            ..SimConfig::default()
        };
        let log = fly(kind, &Jumps, &cfg);
        assert_eq!(log.failed_solves(), 0, "{kind:?}");
        let most = log.iterations.iter().max().copied().unwrap_or(0);
        assert!(most < 15, "{kind:?}: {most} iterations");
        let p = params(kind).constraints;
        let saturated = log
            .inputs
            .iter()
            .filter(|u| u[0] >= p.thrust.max - 1e-3 || u[1].abs() >= p.roll.max - 1e-3)
            .count();
        assert!(
            saturated > 10,
            "{kind:?}: the jumps saturate the inputs ({saturated} steps)"
        );
        if kind == QpSolverKind::Riccati {
            // settled on the last point
            let last = log.states.last().copied().unwrap_or_default();
            assert!(
                (last[0].abs() + last[1].abs() + (last[2] - 2.0).abs()) < 0.05,
                "{kind:?}: {last:?}"
            );
        }
    }
}
