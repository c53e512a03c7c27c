#!/usr/bin/env bash
# The main job: a cluster, the images, the CRD and the operator, and an MpcController
# for the paper's circular flight, waited on until Ready.
#
#   scripts/demo.sh [EXAMPLE]     EXAMPLE is circle (default), spiral or helix
#
# Uses the cluster KUBECONFIG names, or brings up the local one (e2e/cluster).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
EXAMPLE="${1:-${EDGE_MPC_DEMO_EXAMPLE:-circle}}"
log() { printf '[demo %s] %s\n' "$(date +%H:%M:%S)" "$*"; }

if [[ -z "${KUBECONFIG:-}" ]]; then
  log "no KUBECONFIG: bringing up the local single-node cluster"
  "$ROOT/e2e/cluster/cluster.sh" up
  KUBECONFIG="$("$ROOT/e2e/cluster/cluster.sh" kubeconfig)"
  export KUBECONFIG
  kubectl() { "$ROOT/e2e/cluster/cluster.sh" kubectl "$@"; }
  log "building and importing the images"
  "$ROOT/scripts/images.sh" >/dev/null
else
  log "using the cluster of KUBECONFIG=$KUBECONFIG; building the images"
  "$ROOT/scripts/images.sh" --no-import
  log "load the archives above into your cluster (kind load image-archive FILE, or microk8s ctr image import FILE)"
fi

log "installing the CRD and the operator (kubectl apply -k deploy/)"
kubectl apply -k "$ROOT/deploy" >/dev/null
kubectl -n edge-mpc-system rollout status deployment/edge-mpc-operator --timeout=180s

log "applying examples/$EXAMPLE.yaml"
kubectl apply -f "$ROOT/examples/$EXAMPLE.yaml"
name="$(kubectl create --dry-run=client -o jsonpath='{.metadata.name}' -f "$ROOT/examples/$EXAMPLE.yaml")"
kubectl wait --for=condition=Ready "mpc/$name" --timeout=180s
kubectl get mpc -o wide
kubectl get pods -o wide -l "edgempc.io/mpccontroller=$name"
