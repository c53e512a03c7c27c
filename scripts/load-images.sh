#!/usr/bin/env bash
# Loads the project's image archives into the cluster KUBECONFIG names, the way that
# cluster takes images (no registry is involved anywhere):
#
#   the local cluster (e2e/cluster)  cluster.sh import-image FILE (its containerd)
#   kind                             kind load image-archive --name CLUSTER FILE
#                                    (the cluster and its provider read off the node's
#                                    providerID, kind://PROVIDER/CLUSTER/NODE)
#   microk8s                         cannot be loaded from here: prints, per archive,
#                                    microk8s ctr image import FILE (run on each node)
#   any other cluster                prints the archives and what its nodes need
#
#   scripts/load-images.sh FILE...
# Exits non-zero when it could not load them (so `make e2e` stops before tests that
# would wait on pods whose image is missing).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
log() { printf '[load-images %s] %s\n' "$(date +%H:%M:%S)" "$*" >&2; }
die() { log "ERROR: $*"; exit 1; }

(( $# )) || die "usage: $0 FILE..."
for f in "$@"; do [[ -f "$f" ]] || die "no such image archive: $f"; done

# The local cluster: no KUBECONFIG, or the one its script wrote (make demo names it).
local_kubeconfig="$("$ROOT/e2e/cluster/cluster.sh" kubeconfig 2>/dev/null || true)"
if [[ -z "${KUBECONFIG:-}" ]] \
  || [[ -n "$local_kubeconfig" && "$(realpath -m "$KUBECONFIG")" == "$(realpath -m "$local_kubeconfig")" ]]; then
  for f in "$@"; do "$ROOT/e2e/cluster/cluster.sh" import-image "$f"; done
  exit 0
fi

if command -v kubectl >/dev/null; then
  KUBECTL=(kubectl)
else
  KUBECTL=("$("$ROOT/e2e/cluster/cluster.sh" bin kubectl)")
fi
provider_ids="$("${KUBECTL[@]}" get nodes -o jsonpath='{range .items[*]}{.spec.providerID}{"\n"}{end}')" \
  || die "cannot list the nodes of the cluster KUBECONFIG=$KUBECONFIG names"
microk8s="$("${KUBECTL[@]}" get nodes -o jsonpath='{.items[*].metadata.labels.microk8s\.io/cluster}')"

first="$(head -n1 <<<"$provider_ids")"
if [[ "$first" == kind://* ]]; then
  rest="${first#kind://}"
  provider="${rest%%/*}"; rest="${rest#*/}"
  cluster="${rest%%/*}"
  if command -v kind >/dev/null; then
    KIND=(kind)
  else
    # shellcheck source=e2e/cluster/versions.sh
    source "$ROOT/e2e/cluster/versions.sh"
    KIND=("$(bin_path kind "$KIND_VERSION")")
    [[ -x "${KIND[0]}" ]] || "$ROOT/e2e/cluster/build.sh" kind
  fi
  # kind's podman provider needs the same podman settings the cluster was made with.
  conf="${EDGE_MPC_KIND_STATE:-/var/lib/edge-mpc/kind}/containers.conf"
  if [[ "$provider" == podman && -z "${CONTAINERS_CONF:-}" && -f "$conf" ]]; then
    export CONTAINERS_CONF="$conf"
  fi
  for f in "$@"; do
    log "kind load image-archive --name $cluster $f (provider $provider)"
    KIND_EXPERIMENTAL_PROVIDER="$provider" "${KIND[@]}" load image-archive --name "$cluster" "$f" >&2
  done
  exit 0
fi

if [[ "$microk8s" == *true* ]]; then
  log "a microk8s cluster: on each of its nodes, run"
  for f in "$@"; do printf '  microk8s ctr image import %s\n' "$f" >&2; done
else
  log "a cluster that is neither the local one, kind nor microk8s: on each node, load"
  for f in "$@"; do printf '  ctr -n k8s.io images import %s\n' "$f" >&2; done
fi
if [[ "${EDGE_MPC_IMAGES_LOADED:-0}" == 1 ]]; then
  log "EDGE_MPC_IMAGES_LOADED=1: taking them as loaded"
  exit 0
fi
die "the images are not loaded from here; run the commands above, then again with EDGE_MPC_IMAGES_LOADED=1"
