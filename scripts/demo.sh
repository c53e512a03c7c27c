#!/usr/bin/env bash
# The main job: fly the simulated hummingbird through the paper's trajectories with the MPC
# on an edge Kubernetes cluster, and write a flight report with pictures.
#
#   scripts/demo.sh [--local] [TRAJECTORY]
#
#   TRAJECTORY    circle (default), spiral, helix or figure8
#   --local       no Kubernetes: rosmaster, the controller and the simulator as local processes
#
# Environment (all optional):
#   EDGE_MPC_TRAJECTORY       as the argument
#   EDGE_MPC_FLIGHT_SECONDS   flight time (default 30)
#   EDGE_MPC_DELAYS           injected network delay on both links: none (default), paper,
#                             fixed:20ms, uniform:5ms..30ms, heavy:MEDIAN,SIGMA,P,SCALE,SHAPE,MAX
#   EDGE_MPC_UPLINK_DELAY     the same for the uplink (odometry) only
#   EDGE_MPC_DOWNLINK_DELAY   the same for the downlink (commands) only
#   EDGE_MPC_REPORT_DIR       where the report goes (default reports/TRAJECTORY[-DELAYS])
#   EDGE_MPC_SIM_ARGS         more arguments for edge-mpc-uav-sim fly (e.g. "--wind 1,0,0 --gust 0.3",
#                             "--plant paper-model", "--rotors-noise")
#   EDGE_MPC_SPEC_PATCH       a file with a merge patch (YAML or JSON) on the example's MpcController,
#                             e.g. the spec.mpc.model that edge-mpc-uav-sim identify prints (cluster only)
#   EDGE_MPC_SKIP_IMAGES      1: the local cluster has the images already (scripts/images.sh ran)
#   KUBECONFIG                use that cluster instead of bringing up the local one (e2e/cluster)
#
# On the cluster: brings up the local single-node cluster (unless KUBECONFIG is set), builds
# and imports the images, installs the CRD and the operator (kubectl apply -k deploy/), applies
# examples/TRAJECTORY.yaml (figure8 flies the circle's controller), waits until it is Ready,
# then runs the simulator on this machine: with host networking the ROS master pod listens on
# the node's address and the example's port, so the simulator registers there like the UAV would.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
LOCAL=0
TRAJECTORY="${EDGE_MPC_TRAJECTORY:-circle}"
for arg in "$@"; do
  case "$arg" in
    --local) LOCAL=1 ;;
    -h|--help) sed -n '2,/^set /{/^set /d;s/^# \{0,1\}//;p}' "${BASH_SOURCE[0]}"; exit 0 ;;
    circle|spiral|helix|figure8) TRAJECTORY="$arg" ;;
    *) echo "unknown argument: $arg (see --help)" >&2; exit 2 ;;
  esac
done
SECONDS_FLIGHT="${EDGE_MPC_FLIGHT_SECONDS:-30}"
DELAYS="${EDGE_MPC_DELAYS:-none}"
suffix=""
[[ "$DELAYS" != none || -n "${EDGE_MPC_UPLINK_DELAY:-}${EDGE_MPC_DOWNLINK_DELAY:-}" ]] && suffix="-delays"
REPORT="${EDGE_MPC_REPORT_DIR:-$ROOT/reports/$TRAJECTORY$suffix}"
log() { printf '[demo %s] %s\n' "$(date +%H:%M:%S)" "$*"; }

sim_args=(fly --trajectory "$TRAJECTORY" --duration "$SECONDS_FLIGHT" --delays "$DELAYS" --report "$REPORT")
[[ -n "${EDGE_MPC_UPLINK_DELAY:-}" ]] && sim_args+=(--uplink-delay "$EDGE_MPC_UPLINK_DELAY")
[[ -n "${EDGE_MPC_DOWNLINK_DELAY:-}" ]] && sim_args+=(--downlink-delay "$EDGE_MPC_DOWNLINK_DELAY")
# shellcheck disable=SC2206
[[ -n "${EDGE_MPC_SIM_ARGS:-}" ]] && sim_args+=($EDGE_MPC_SIM_ARGS)

TARGET="${CARGO_TARGET_DIR:-$ROOT/target}"
build() {
  log "building $*"
  cargo build -q --manifest-path "$ROOT/Cargo.toml" "$@"
}

report_done() {
  echo
  cat "$REPORT/summary.md"
  echo
  log "pictures: $REPORT/{path3d,axes,error,delays,cpu}.png"
}

pids=()
cleanup() {
  for pid in "${pids[@]}"; do kill "$pid" 2>/dev/null || true; done
  for pid in "${pids[@]}"; do wait "$pid" 2>/dev/null || true; done
}
trap cleanup EXIT

free_port() { /usr/bin/python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }

if [[ "$LOCAL" == 1 ]]; then
  # Quick experiments: the same loop without Kubernetes.
  rosmaster="$(command -v rosmaster || true)"
  [[ -n "$rosmaster" ]] || { echo "rosmaster is not installed: apt-get install python3-rosmaster (see .ci/run)" >&2; exit 1; }
  build -p edge-mpc-controller --bin edge-mpc-controller -p edge-mpc-uav-sim --bin edge-mpc-uav-sim
  work="$(mktemp -d /tmp/edge-mpc-demo.XXXXXX)"
  master_port="$(free_port)"; metrics_port="$(free_port)"
  master="http://127.0.0.1:$master_port/"
  log "rosmaster --core -p $master_port"
  /usr/bin/python3 "$rosmaster" --core -p "$master_port" >"$work/rosmaster.log" 2>&1 &
  pids+=($!)
  config="${EDGE_MPC_CONTROLLER_CONFIG:-$work/controller.yaml}"
  if [[ -z "${EDGE_MPC_CONTROLLER_CONFIG:-}" ]]; then
    # examples/circle.yaml's controller: the RotorS hummingbird at N = 100, 100 Hz
    cat >"$config" <<EOF
uav: {name: hummingbird, rosNamespace: /hummingbird, massKg: 0.716}
mpc: {horizon: 100, rateHz: 100}
runtime: {metricsPort: $metrics_port, statusWindow: 10s}
EOF
  fi
  log "edge-mpc-controller --config $config (log: $work/controller.log)"
  ROS_MASTER_URI="$master" ROS_IP=127.0.0.1 "$TARGET/debug/edge-mpc-controller" --config "$config" \
    --listen "127.0.0.1:$metrics_port" >"$work/controller.log" 2>&1 &
  pids+=($!)
  for _ in $(seq 1 100); do
    curl -fsS "http://127.0.0.1:$metrics_port/readyz" >/dev/null 2>&1 && break
    sleep 0.2
  done
  curl -fsS "http://127.0.0.1:$metrics_port/readyz" >/dev/null || { cat "$work/controller.log" >&2; exit 1; }
  log "flying $TRAJECTORY for $SECONDS_FLIGHT s (injected delays: $DELAYS)"
  ROS_IP=127.0.0.1 "$TARGET/debug/edge-mpc-uav-sim" "${sim_args[@]}" --master-uri "$master" \
    --controller-http "127.0.0.1:$metrics_port"
  report_done
  exit 0
fi

if [[ -z "${KUBECONFIG:-}" ]]; then
  log "no KUBECONFIG: bringing up the local single-node cluster"
  "$ROOT/e2e/cluster/cluster.sh" up
  KUBECONFIG="$("$ROOT/e2e/cluster/cluster.sh" kubeconfig)"
  export KUBECONFIG
  kubectl() { "$ROOT/e2e/cluster/cluster.sh" kubectl "$@"; }
  if [[ "${EDGE_MPC_SKIP_IMAGES:-0}" == 1 ]]; then
    log "EDGE_MPC_SKIP_IMAGES=1: using the images imported before"
  else
    log "building and importing the images"
    "$ROOT/scripts/images.sh" >/dev/null
  fi
else
  command -v kubectl >/dev/null || kubectl() { "$("$ROOT/e2e/cluster/cluster.sh" bin kubectl)" "$@"; }
  if [[ "${EDGE_MPC_SKIP_IMAGES:-0}" == 1 ]]; then
    log "EDGE_MPC_SKIP_IMAGES=1: using the images loaded before"
  else
    log "using the cluster of KUBECONFIG=$KUBECONFIG; building and loading the images"
    "$ROOT/scripts/images.sh" >/dev/null
  fi
fi
build -p edge-mpc-uav-sim --bin edge-mpc-uav-sim

log "installing the CRD and the operator (kubectl apply -k deploy/)"
kubectl apply -k "$ROOT/deploy" >/dev/null
kubectl -n edge-mpc-system rollout status deployment/edge-mpc-operator --timeout=180s
# The operator makes host-network pods only in namespaces that opted in.
namespace="$(kubectl config view --minify -o jsonpath='{..namespace}')"
namespace="${namespace:-default}"
log "opting namespace $namespace in (edgempc.io/controllers=enabled)"
kubectl label namespace "$namespace" edgempc.io/controllers=enabled --overwrite >/dev/null

EXAMPLE="$TRAJECTORY"
[[ "$TRAJECTORY" == figure8 ]] && EXAMPLE=circle
manifest="$ROOT/examples/$EXAMPLE.yaml"
if [[ -n "${EDGE_MPC_SPEC_PATCH:-}" ]]; then
  patched="$(mktemp /tmp/edge-mpc-demo.XXXXXX.yaml)"
  kubectl patch --local -f "$manifest" --type merge --patch-file "$EDGE_MPC_SPEC_PATCH" -o yaml >"$patched"
  log "applying examples/$EXAMPLE.yaml with the patch $EDGE_MPC_SPEC_PATCH"
  manifest="$patched"
else
  log "applying examples/$EXAMPLE.yaml"
fi
kubectl apply -f "$manifest"
name="$(kubectl create --dry-run=client -o jsonpath='{.metadata.name}' -f "$manifest")"
kubectl wait --for=condition=Ready "mpc/$name" --timeout=180s

master="$(kubectl get "mpc/$name" -o jsonpath='{.status.rosMasterUri}')"
metrics_port="$(kubectl get "mpc/$name" -o jsonpath='{.spec.controller.metricsPort}')"
node_ip="$(kubectl get nodes -o jsonpath='{.items[0].status.addresses[?(@.type=="InternalIP")].address}')"
[[ -n "$master" ]] || master="http://$node_ip:$(kubectl get "mpc/$name" -o jsonpath='{.spec.rosMaster.port}')/"
metrics_port="${metrics_port:-9100}"
# The commanding MPC pod listens on its slot's port (metricsPort + slot).
pod="$(kubectl get "mpc/$name" -o jsonpath='{.status.commanding.pod}')"
slot="$([[ -n "$pod" ]] && kubectl get pod "$pod" -o jsonpath='{.metadata.labels.edgempc\.io/slot}' || true)"
metrics_port=$((metrics_port + ${slot:-0}))
log "flying $TRAJECTORY for $SECONDS_FLIGHT s through the ROS master at $master (injected delays: $DELAYS)"
"$TARGET/debug/edge-mpc-uav-sim" "${sim_args[@]}" --master-uri "$master" --controller-http "$node_ip:$metrics_port"

echo
kubectl get mpc -o wide
log "SLOs of $name: $(kubectl get "mpc/$name" -o jsonpath='{range .status.conditions[?(@.type=="SLOsMet")]}{.status} ({.reason}): {.message}{end}')"
report_done
