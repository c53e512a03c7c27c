#!/usr/bin/env bash
# End-to-end check of the single-node cluster: up, node Ready, rosmaster image
# imported and run in a locked-down hostNetwork pod answering XML-RPC on
# 127.0.0.1:11311, garbage collection of an owned object, the default
# ServiceAccount in a new namespace, cluster DNS (the kube-dns Service answers from the
# host, the pod's resolv.conf names it, CoreDNS has only its ClusterRole's rights and
# comes back after a restart), then down and a leak check.
#
#   e2e/cluster/smoke-test.sh            (set KEEP_CLUSTER=1 to leave it up)
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
CLUSTER="$HERE/cluster.sh"

log() { printf '[smoke %s] %s\n' "$(date +%H:%M:%S)" "$*" >&2; }
die() { log "FAIL: $*"; exit 1; }
k() { "$CLUSTER" kubectl "$@"; }

# The IPv4 addresses SERVER answers for NAME: one A query over UDP (no search list, no
# /etc/hosts). Fails with the response code if it is not NOERROR.
dns_a() { # SERVER NAME
  /usr/bin/python3 - "$1" "$2" <<'PY'
import random, socket, struct, sys
server, name = sys.argv[1], sys.argv[2]
qid = random.randrange(65536)
query = struct.pack(">HHHHHH", qid, 0x0100, 1, 0, 0, 0)
query += b"".join(bytes([len(l)]) + l.encode() for l in name.rstrip(".").split(".")) + b"\0"
query += struct.pack(">HH", 1, 1)
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.settimeout(3)
s.sendto(query, (server, 53))
data = s.recv(4096)
rid, flags, qdcount, ancount = struct.unpack(">HHHH", data[:8])
if rid != qid or flags & 0xF:
    sys.exit(f"{server}: {name}: response code {flags & 0xF}")
def skip(at):
    while data[at]:
        if data[at] & 0xC0 == 0xC0:
            return at + 2
        at += data[at] + 1
    return at + 1
at = 12
for _ in range(qdcount):
    at = skip(at) + 4
for _ in range(ancount):
    at = skip(at)
    kind, _, _, length = struct.unpack(">HHIH", data[at:at + 10])
    at += 10
    if kind == 1:
        print(socket.inet_ntoa(data[at:at + 4]))
    at += length
PY
}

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
# ClusterFirstWithHostNet: the kubelet gives the hostNetwork pod the cluster's nameserver.
dns_ip="$(k -n kube-system get service kube-dns -o jsonpath='{.spec.clusterIP}')"
conf="$(k exec rosmaster-smoke -- cat /etc/resolv.conf)"
log "rosmaster pod's resolv.conf: $(grep -v '^#' <<<"$conf" | tr '\n' ';')"
grep -qx "nameserver $dns_ip" <<<"$conf" || die "the hostNetwork pod's resolv.conf does not name kube-dns ($dns_ip)"
grep -q '^search default.svc.cluster.local svc.cluster.local cluster.local\( \|$\)' <<<"$conf" \
  || die "the hostNetwork pod's resolv.conf lacks the cluster's search list"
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

# Cluster DNS: the kube-dns Service, through kube-proxy, from the host's network.
api_ip="$(k get service kubernetes -o jsonpath='{.spec.clusterIP}')"
answer="$(dns_a "$dns_ip" kubernetes.default.svc.cluster.local)" || die "kube-dns ($dns_ip) did not answer"
log "DNS: kubernetes.default.svc.cluster.local -> $answer (from $dns_ip)"
[[ "$answer" == "$api_ip" ]] || die "kubernetes.default.svc.cluster.local is $answer, not $api_ip"
dns_a "$dns_ip" "no-such-service.default.svc.cluster.local" >/dev/null 2>&1 \
  && die "kube-dns answered for a Service that does not exist"
log "ok: no-such-service.default.svc.cluster.local is NXDOMAIN"
if k get events -A --field-selector reason=MissingClusterDNS --no-headers 2>/dev/null | grep -q .; then
  die "the kubelet still warns MissingClusterDNS"
fi
log "ok: no MissingClusterDNS event"
# CoreDNS's user may read what the kubernetes plugin watches, and nothing else.
for what in "list endpointslices.discovery.k8s.io" "watch services" "list pods" "watch namespaces"; do
  # shellcheck disable=SC2086 # verb and resource
  [[ "$(k auth can-i $what --as system:coredns)" == yes ]] || die "system:coredns cannot $what"
done
for what in "get secrets" "list secrets" "get services" "create services" "list nodes" "list endpoints"; do
  # shellcheck disable=SC2086 # verb and resource
  [[ "$(k auth can-i $what --as system:coredns 2>/dev/null || true)" == no ]] || die "system:coredns may $what"
done
log "ok: system:coredns may list/watch endpointslices, services, pods, namespaces and nothing else tried"
if grep -qi forbidden "$(dirname "$kubeconfig")/logs/coredns.log"; then
  grep -i forbidden "$(dirname "$kubeconfig")/logs/coredns.log" | tail -n 5 >&2
  die "CoreDNS was refused something it reads"
fi
"$CLUSTER" restart coredns
answer="$(dns_a "$dns_ip" kubernetes.default.svc.cluster.local)" || die "kube-dns did not answer after restart coredns"
[[ "$answer" == "$api_ip" ]] || die "after restart coredns: kubernetes.default.svc.cluster.local is $answer"
log "ok: cluster.sh restart coredns; kube-dns answers again"

if [[ "${KEEP_CLUSTER:-0}" == 1 ]]; then
  log "all checks passed in $(( SECONDS - t0 ))s; cluster left up (KEEP_CLUSTER=1)"
  exit 0
fi
"$CLUSTER" down
"$CLUSTER" verify-clean
if (exec 3<>/dev/tcp/127.0.0.1/11311) 2>/dev/null; then die "port 11311 still open after down"; fi
if ss -ltunpH 'sport = :53' | grep -q '"coredns"'; then die "CoreDNS still listens on port 53 after down"; fi
log "all checks passed in $(( SECONDS - t0 ))s"
