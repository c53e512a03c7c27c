//! Per-QP and per-control-step times of the three solver set-ups along a closed-loop
//! circular flight (take-off, then the default circle), at several horizons, printed as
//! one table. Run: `cargo bench -p edge-mpc --bench solvers` (add `-- --quick` for fewer
//! steps, `-- --riccati-only` to skip clarabel, `-- --realtime` to run under SCHED_FIFO, which needs root, so that other
//! processes on the machine do not preempt the measured one). The binary re-runs itself
//! under `taskset` on one core when it can.

use std::time::Duration;

use edge_mpc_config::{MpcParams, QpSolverKind};
use mpc::clarabel_qp::ClarabelTuning;
use mpc::sim::{FlightLog, SimConfig, run_closed_loop};
use mpc::trajectory::Circle;
use mpc::{Mpc, SolverChoice};

const PIN_MARK: &str = "EDGE_MPC_BENCH_PINNED";

/// Re-runs the benchmark pinned to the last CPU (and under SCHED_FIFO with
/// `realtime`); returns how it is running, or None if it could not re-run itself.
fn pin_to_one_core(realtime: bool) -> Option<String> {
    if let Ok(how) = std::env::var(PIN_MARK) {
        return Some(how);
    }
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let cpu = (cpus - 1).to_string();
    let exe = std::env::current_exe().ok()?;
    let mut cmd = std::process::Command::new("taskset");
    cmd.arg("-c").arg(&cpu);
    let how = if realtime {
        cmd.args(["chrt", "-f", "10"]);
        format!("pinned to CPU {cpu}, SCHED_FIFO")
    } else {
        format!("pinned to CPU {cpu}")
    };
    let status = cmd
        .arg(exe)
        .args(std::env::args().skip(1))
        .env(PIN_MARK, &how)
        .status()
        .ok()?;
    if !status.success() && realtime {
        eprintln!("could not run under SCHED_FIFO; run without --realtime");
    }
    std::process::exit(status.code().unwrap_or(1));
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i]
}

struct Row {
    qp: [f64; 3],
    step: [f64; 3],
    iters: [f64; 3],
    steps: usize,
    failed: usize,
    rms: f64,
}

fn summarise(log: &FlightLog) -> Row {
    let us = |d: &[Duration]| {
        let mut v: Vec<f64> = d.iter().map(|d| d.as_secs_f64() * 1e6).collect();
        v.sort_by(f64::total_cmp);
        [
            quantile(&v, 0.5),
            quantile(&v, 0.99),
            v.last().copied().unwrap_or(f64::NAN),
        ]
    };
    let mut it: Vec<f64> = log.iterations.iter().map(|i| f64::from(*i)).collect();
    it.sort_by(f64::total_cmp);
    Row {
        qp: us(&log.solve_times),
        step: us(&log.step_times),
        iters: [
            quantile(&it, 0.5),
            quantile(&it, 0.99),
            it.last().copied().unwrap_or(f64::NAN),
        ],
        steps: log.solve_times.len(),
        failed: log.failed_solves(),
        rms: log.rms_distance(),
    }
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let riccati_only = std::env::args().any(|a| a == "--riccati-only");
    let pinned = pin_to_one_core(std::env::args().any(|a| a == "--realtime"));
    let full_steps = if quick { 300 } else { 1500 };
    let horizons = [20u32, 50, 100, 200, 500];
    let circle = Circle::default();
    println!("edge-mpc solver benchmark: closed-loop take-off and circle (2 m, 20 s per lap) at 100 Hz, step 10 ms");
    println!(
        "one thread{}; times in microseconds; QP = the solve alone, step = the whole Mpc::step (linearise, fill the QP, solve, extract)",
        pinned.map_or(" (not pinned: taskset unavailable)".to_string(), |how| format!(
            ", {how}"
        ))
    );
    println!("budget per solve 1 s (no solve is cut short); errors: RMS distance to the reference after 5 s");
    println!();
    println!(
        "{:>4} {:<18} {:>5} | {:>8} {:>8} {:>8} | {:>8} {:>8} {:>8} | {:>4} {:>4} {:>4} | {:>6} {:>8}",
        "N",
        "solver",
        "steps",
        "QP med",
        "QP p99",
        "QP max",
        "step med",
        "step p99",
        "step max",
        "it50",
        "it99",
        "itmx",
        "failed",
        "rms [m]"
    );
    let mut riccati_medians = Vec::new();
    let mut limited = Vec::new();
    for &n in &horizons {
        let mut params = MpcParams {
            horizon: n,
            ..MpcParams::default()
        };
        params.solver.time_budget = Some(edge_mpc_config::Duration::from_secs(1));
        let choices: [(&str, SolverChoice, usize); 3] = [
            (
                "clarabel defaults",
                SolverChoice::Clarabel(ClarabelTuning::Defaults),
                if n >= 500 { full_steps / 10 } else { full_steps },
            ),
            (
                "clarabel tuned",
                SolverChoice::Clarabel(ClarabelTuning::Tuned {
                    tolerance: params.solver.tolerance,
                }),
                if n >= 500 { full_steps / 5 } else { full_steps },
            ),
            ("riccati ipm", SolverChoice::Riccati, full_steps),
        ];
        for (name, choice, steps) in choices {
            if riccati_only && choice != SolverChoice::Riccati {
                continue;
            }
            let mut p = params.clone();
            p.solver.kind = if choice == SolverChoice::Riccati {
                QpSolverKind::Riccati
            } else {
                QpSolverKind::Clarabel
            };
            let mut mpc = Mpc::with_solver(&p, choice).unwrap_or_else(|e| panic!("{e}"));
            if steps < full_steps {
                limited.push(format!("{name} at N = {n}: {steps} steps"));
            }
            let cfg = SimConfig {
                duration: steps as f64 / p.rate_hz + 0.5,
                max_steps: Some(steps),
                ..SimConfig::default()
            };
            let log = run_closed_loop(&mut mpc, &circle, &cfg);
            let r = summarise(&log);
            if choice == SolverChoice::Riccati {
                riccati_medians.push((n, r.qp[0], r.qp[1], r.step[1]));
            }
            println!(
                "{:>4} {:<18} {:>5} | {:>8.1} {:>8.1} {:>8.1} | {:>8.1} {:>8.1} {:>8.1} | {:>4} {:>4} {:>4} | {:>6} {:>8.4}",
                n,
                name,
                r.steps,
                r.qp[0],
                r.qp[1],
                r.qp[2],
                r.step[0],
                r.step[1],
                r.step[2],
                r.iters[0],
                r.iters[1],
                r.iters[2],
                r.failed,
                r.rms
            );
        }
    }
    println!();
    if !limited.is_empty() {
        println!(
            "fewer steps (the flight is cut short, so it covers take-off and the first part of the circle): {}",
            limited.join("; ")
        );
    }
    println!("growth of the riccati solver with N (QP median per stage):");
    for (n, med, p99, step_p99) in &riccati_medians {
        println!(
            "  N = {n:>4}: QP median {med:>8.1} us = {:.3} us per stage; QP p99 {p99:>8.1} us; step p99 {step_p99:>8.1} us",
            med / f64::from(*n)
        );
    }
    let verdict = |ok: bool| if ok { "met" } else { "missed" };
    if let Some((_, med, p99, step_p99)) = riccati_medians.iter().find(|r| r.0 == 100) {
        println!(
            "targets at N = 100 (riccati): QP median <= 200 us: {}; QP p99 <= 500 us: {}; step p99 <= 1000 us: {}",
            verdict(*med <= 200.0),
            verdict(*p99 <= 500.0),
            verdict(*step_p99 <= 1000.0)
        );
    }
}
