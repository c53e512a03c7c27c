#!/usr/bin/env bash
# End-to-end check of the single-node cluster: up, node Ready, rosmaster image
# imported and run in a locked-down hostNetwork pod answering XML-RPC on
# 127.0.0.1:11311, garbage collection of an owned object, the default
# ServiceAccount in a new namespace, then down and a leak check.
#
#   e2e/cluster/smoke-test.sh            (set KEEP_CLUSTER=1 to leave it up)
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
CLUSTER="$HERE/cluster.sh"

log() { printf '[smoke %s] %s\n' "$(date +%H:%M:%S)" "$*" >&2; }
die() { log "FAIL: $*"; exit 1; }
k() { "$CLUSTER" kubectl "$@"; }

wait_until() { # TIMEOUT DESCRIPTION COMMAND...
  local timeout="$1" what="$2" t0=$SECONDS; shift 2
  until "$@" >/dev/null 2>&1; do
    (( SECONDS - t0 < timeout )) || die "timed out after ${timeout}s: $what"
    sleep 1
  done
  log "ok: $what ($(( SECONDS - t0 ))s)"
}

t0=$SECONDS
"$CLUSTER" up >/dev/null
kubeconfig="$("$CLUSTER" kubeconfig)"
log "kubeconfig: $kubeconfig"
k get nodes -o wide
k version
k get nodes --no-headers | grep -qw Ready || die "node is not Ready"

archive="$("$ROOT/images/rosmaster/build.sh")"
"$CLUSTER" import-image "$archive"

if (exec 3<>/dev/tcp/127.0.0.1/11311) 2>/dev/null; then
  die "something already listens on 127.0.0.1:11311; the hostNetwork rosmaster cannot bind it"
fi
k delete pod rosmaster-smoke --ignore-not-found --wait=true >/dev/null
k apply -f "$HERE/testdata/rosmaster-pod.yaml"
if ! k wait --for=condition=Ready pod/rosmaster-smoke --timeout=120s; then
  k describe pod rosmaster-smoke >&2 || true
  k logs rosmaster-smoke >&2 || true
  die "rosmaster pod did not become Ready"
fi
k get pod rosmaster-smoke -o wide
state="$(/usr/bin/python3 -c 'import xmlrpc.client as x; print(x.ServerProxy("http://127.0.0.1:11311").getSystemState("/smoke"))')"
log "getSystemState: $state"
[[ "$state" == "[1, "* ]] || die "unexpected getSystemState answer: $state"
k delete pod rosmaster-smoke --wait=true --timeout=60s
log "ok: rosmaster pod deleted"

# Garbage collector: a dependent with an ownerReference goes when its owner goes.
ns="smoke-$RANDOM"
k create namespace "$ns"
wait_until 60 "default ServiceAccount in new namespace $ns" k -n "$ns" get serviceaccount default
k -n "$ns" create configmap owner --from-literal=a=b
uid="$(k -n "$ns" get configmap owner -o jsonpath='{.metadata.uid}')"
k -n "$ns" apply -f - <<YAML
apiVersion: v1
kind: ConfigMap
metadata:
  name: dependent
  ownerReferences:
  - apiVersion: v1
    kind: ConfigMap
    name: owner
    uid: $uid
data:
  c: d
YAML
k -n "$ns" delete configmap owner --cascade=background
gone() { ! k -n "$ns" get configmap dependent >/dev/null 2>&1; }
wait_until 60 "garbage collector removed the dependent ConfigMap" gone
k delete namespace "$ns" --wait=true --timeout=120s >/dev/null
log "ok: namespace $ns deleted"

if [[ "${KEEP_CLUSTER:-0}" == 1 ]]; then
  log "all checks passed in $(( SECONDS - t0 ))s; cluster left up (KEEP_CLUSTER=1)"
  exit 0
fi
"$CLUSTER" down
"$CLUSTER" verify-clean
if (exec 3<>/dev/tcp/127.0.0.1/11311) 2>/dev/null; then die "port 11311 still open after down"; fi
log "all checks passed in $(( SECONDS - t0 ))s"
