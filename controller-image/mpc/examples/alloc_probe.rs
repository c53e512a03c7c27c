//! Flies `STEPS` control steps of the default MPC (N = 100) on a circle, for checking
//! that a step allocates nothing: the allocation count must not grow with the steps.
//!
//! ```sh
//! cargo build --release -p edge-mpc --example alloc_probe
//! for n in 10 510; do valgrind --tool=dhat target/release/examples/alloc_probe $n 2>&1 | grep Total; done
//! # add `clarabel` after the step count for the clarabel backend
//! ```

use edge_mpc_config::QpSolverKind;
use mpc::trajectory::{Circle, horizon_reference};
use mpc::{Mpc, MpcParams};

fn main() {
    let steps: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(10);
    let mut params = MpcParams::default();
    if std::env::args().nth(2).as_deref() == Some("clarabel") {
        params.solver.kind = QpSolverKind::Clarabel;
    }
    let mut mpc = Mpc::new(&params).expect("default parameters are valid");
    let circle = Circle::default();
    let mut reference = Vec::with_capacity(mpc.horizon() + 1);
    let mut x = [2.0, 0.0, 1.5, 0.0, 0.0, 0.0, 0.0, 0.0];
    for k in 0..steps {
        let t = k as f64 * mpc.step_seconds();
        horizon_reference(&circle, t, mpc.step_seconds(), mpc.horizon(), &mut reference);
        let out = mpc.step(&x, &reference).expect("finite state and reference");
        x = mpc.model().integrate(&x, &out.input, 1.0 / params.rate_hz, 0.001);
    }
    println!("after {steps} steps: {x:?}");
}
