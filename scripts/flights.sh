#!/usr/bin/env bash
# The README's flight table, measured anew: every trajectory without and with the paper's
# delays, each without and with RotorS' odometry noise, on the RotorS hummingbird plant,
# through the cluster (the local one unless KUBECONFIG names one), one `scripts/demo.sh`
# flight each. Then the comparisons: delay compensation off (the paper's delays, and 50 ms
# each way), the MPC's own model as the plant, and the model that `edge-mpc-uav-sim
# identify` fits to the figure-eight's flight (without and with the paper's delays).
# Prints the Markdown table at the end (and into OUT/table.md).
#
#   scripts/flights.sh [OUT]     reports under OUT (default reports/flights), one dir a flight
#
# 29 flights of EDGE_MPC_FLIGHT_SECONDS (default 30) each and their set-up: about 20 minutes.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
OUT="${1:-$ROOT/reports/flights}"
TARGET="${CARGO_TARGET_DIR:-$ROOT/target}"
SIM="$TARGET/debug/edge-mpc-uav-sim"
mkdir -p "$OUT"
log() { printf '[flights %s] %s\n' "$(date +%H:%M:%S)" "$*"; }

if [[ -z "${KUBECONFIG:-}" ]]; then
  kubectl() { "$ROOT/e2e/cluster/cluster.sh" kubectl "$@"; }
  "$ROOT/e2e/cluster/cluster.sh" up >/dev/null
  log "building and importing the images once"
  "$ROOT/scripts/images.sh" >/dev/null
  export EDGE_MPC_SKIP_IMAGES=1
fi
cargo build -q --manifest-path "$ROOT/Cargo.toml" -p edge-mpc-uav-sim --bin edge-mpc-uav-sim

rows=()
# fly NAME LABEL TRAJECTORY DELAYS [SIM ARGS...]: one flight, its report in OUT/NAME.
fly() {
  local name="$1" label="$2" trajectory="$3" delays="$4"
  shift 4
  log "$label"
  EDGE_MPC_REPORT_DIR="$OUT/$name" EDGE_MPC_DELAYS="$delays" EDGE_MPC_SIM_ARGS="$*" \
    "$ROOT/scripts/demo.sh" "$trajectory" >"$OUT/$name.log" 2>&1 || {
    tail -30 "$OUT/$name.log" >&2
    echo "flight $name failed: its log is $OUT/$name.log" >&2
    exit 1
  }
  # The next flight starts from an empty namespace: no controller of this one left stepping.
  kubectl delete mpc --all --wait=true >/dev/null
  rows+=("$label=$OUT/$name")
}

for trajectory in circle spiral helix figure8; do
  fly "$trajectory" "$trajectory" "$trajectory" none
  fly "$trajectory-noise" "$trajectory, RotorS noise" "$trajectory" none --rotors-noise
  fly "$trajectory-paper" "$trajectory, paper's delays" "$trajectory" paper
  fly "$trajectory-paper-noise" "$trajectory, paper's delays, RotorS noise" "$trajectory" paper --rotors-noise
done

no_compensation="$(mktemp /tmp/edge-mpc-flights.XXXXXX.yaml)"
printf 'spec:\n  mpc:\n    delayCompensation: false\n' >"$no_compensation"
for trajectory in circle figure8; do
  EDGE_MPC_SPEC_PATCH="$no_compensation" fly "$trajectory-paper-nocomp" \
    "$trajectory, paper's delays, no delay compensation" "$trajectory" paper
done
fly circle-50ms "circle, 50 ms each way" circle fixed:50ms
EDGE_MPC_SPEC_PATCH="$no_compensation" fly circle-50ms-nocomp "circle, 50 ms each way, no delay compensation" \
  circle fixed:50ms
fly circle-paper-model "circle, the paper's model as the plant" circle none --plant paper-model

fitted="$OUT/fitted-model.yaml"
"$SIM" identify "$OUT/figure8" >"$fitted"
log "the model fitted to the figure-eight: $fitted"
fitted_no_compensation="$(mktemp /tmp/edge-mpc-flights.XXXXXX.yaml)"
sed 's/^    model:/    delayCompensation: false\n    model:/' "$fitted" >"$fitted_no_compensation"
for trajectory in circle figure8; do
  EDGE_MPC_SPEC_PATCH="$fitted" fly "$trajectory-fitted" "$trajectory, fitted model" "$trajectory" none
  EDGE_MPC_SPEC_PATCH="$fitted" fly "$trajectory-fitted-paper" "$trajectory, fitted model, paper's delays" \
    "$trajectory" paper
  EDGE_MPC_SPEC_PATCH="$fitted_no_compensation" fly "$trajectory-fitted-paper-nocomp" \
    "$trajectory, fitted model, paper's delays, no delay compensation" "$trajectory" paper
done

"$SIM" table "${rows[@]}" | tee "$OUT/table.md"
