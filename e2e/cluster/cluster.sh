#!/usr/bin/env bash
# A single-node Kubernetes for the e2e suite, built from upstream release sources
# (see build.sh) and run with its own containerd instance.
#
#   cluster.sh up                 start (idempotent); prints the kubeconfig path
#   cluster.sh down               stop everything it started, remove its state
#   cluster.sh status             component pids and node status (exit 0 if all up)
#   cluster.sh verify-clean       exit 0 only if nothing of the cluster is left
#   cluster.sh restart COMPONENT  stop one component (containerd, kubelet, coredns...) and start
#                                 it again as up does; the pods keep running
#   cluster.sh up --nodes 2       also a second node (add-node)
#   cluster.sh add-node           a second node: its own kubelet and containerd in their
#                                 own network namespace, 10.250.0.2 on the bridge edgempcn
#                                 (the host is 10.250.0.1), as kind does with containers
#   cluster.sh lose-node          the second node lost: its network cut off, its kubelet,
#                                 containerd and containers killed
#   cluster.sh remove-node        the second node gone: Node object, processes, state
#   cluster.sh kubeconfig         print the admin kubeconfig path
#   cluster.sh import-image FILE  import an OCI archive into the cluster's containerd
#   cluster.sh kubectl ARGS...    run the cluster's kubectl with its kubeconfig
#   cluster.sh bin COMPONENT      print the path of a component's binary (kubectl, etcd...)
#   cluster.sh crictl ARGS...     run crictl against the cluster's containerd
#
# Environment: EDGE_MPC_CACHE (default /var/cache/edge-mpc) for built binaries,
# EDGE_MPC_CLUSTER_STATE (default /var/lib/edge-mpc/cluster) for everything the
# running cluster owns, EDGE_MPC_UP_TIMEOUT (seconds, default 300),
# EDGE_MPC_NODE_MONITOR_GRACE (default 20s: how long a silent node stays Ready; upstream's
# 50s would make the lost-node test wait longer for nothing), EDGE_MPC_DNS_PORT (default
# 53: where CoreDNS listens on the node's address; the kube-dns Service stays on 53).
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
# shellcheck source=versions.sh
source "$HERE/versions.sh"

S="$EDGE_MPC_CLUSTER_STATE"
PKI="$S/pki"
LOGS="$S/logs"
RUN="$S/run"                       # pid files
CTRD="$S/containerd"
CTRD_SOCK="$CTRD/containerd.sock"
RUNC_ROOT="$CTRD/runc"
CNI_CONF_DIR="$S/cni/net.d"
CNI_BRIDGE="${EDGE_MPC_CNI_BRIDGE:-edgempc0}"
POD_CIDR="${EDGE_MPC_POD_CIDR:-10.244.77.0/24}"
SERVICE_CIDR="${EDGE_MPC_SERVICE_CIDR:-10.233.0.0/24}"
CGROUP_PARENT="edge-mpc"           # kubelet cgroupRoot: /edge-mpc in every hierarchy
# Pods a node may run: a fleet of K UAVs with a ROS master each is 2 K pods (make scale
# flies 60). Host-network pods take no pod address, so the /24 pod range does not bound it.
MAX_PODS="${EDGE_MPC_MAX_PODS:-250}"
KUBECONFIG_PATH="$S/kubeconfig"
API_PORT="${EDGE_MPC_API_PORT:-6443}"
ETCD_PORT="${EDGE_MPC_ETCD_PORT:-12379}"
ETCD_PEER_PORT="${EDGE_MPC_ETCD_PEER_PORT:-12380}"
KUBELET_PORT="${EDGE_MPC_KUBELET_PORT:-10250}"
KUBELET_HEALTHZ_PORT="${EDGE_MPC_KUBELET_HEALTHZ_PORT:-10248}"
KCM_PORT="${EDGE_MPC_KCM_PORT:-10257}"
SCHED_PORT="${EDGE_MPC_SCHEDULER_PORT:-10259}"
KUBE_PROXY_METRICS_PORT="${EDGE_MPC_KUBE_PROXY_METRICS_PORT:-10249}"
KUBE_PROXY_HEALTHZ_PORT="${EDGE_MPC_KUBE_PROXY_HEALTHZ_PORT:-10256}"
# Cluster DNS: CoreDNS as a host process behind the kube-dns Service at the conventional
# tenth address of the service range (10.96.0.10 in a kubeadm cluster's 10.96.0.0/12).
DNS_SERVICE_IP="${EDGE_MPC_DNS_SERVICE_IP:-${SERVICE_CIDR%.*}.10}"
DNS_DOMAIN="cluster.local"
DNS_PORT="${EDGE_MPC_DNS_PORT:-53}"
COREDNS_METRICS_PORT="${EDGE_MPC_COREDNS_METRICS_PORT:-9153}"
COREDNS_HEALTH_PORT="${EDGE_MPC_COREDNS_HEALTH_PORT:-18080}"
COREDNS_READY_PORT="${EDGE_MPC_COREDNS_READY_PORT:-18181}"
COREDNS_DIR="$S/coredns"
UP_TIMEOUT="${EDGE_MPC_UP_TIMEOUT:-300}"
PAUSE_IMAGE="localhost/edge-mpc/pause:$PAUSE_VERSION"
BUILDAH_ROOT="$EDGE_MPC_CACHE/buildah"
NODE_NAME="$(hostname | tr '[:upper:]' '[:lower:]')"
HUGETLB_MARK="/run/edge-mpc-cluster-mounted-hugetlb"
SYSCTL_SAVE="/run/edge-mpc-cluster-sysctls"
# Sysctls that the kubelet or the CNI bridge plugin change; restored by down.
SAVED_SYSCTLS=(vm.overcommit_memory vm.panic_on_oom kernel.panic kernel.panic_on_oops
               kernel.keys.root_maxkeys kernel.keys.root_maxbytes net.ipv4.ip_forward)

# The second node (add-node): a network namespace on a bridge of the host.
N2_NS="edgempc-n2"
N2_DIR="$S/n2"
N2_NAME="$NODE_NAME-n2"
NODES_BRIDGE="edgempcn"
NODES_NET="10.250.0"
N2_IP="$NODES_NET.2"
N2_VETH="emn2h"
N2_CTRD_SOCK="$N2_DIR/containerd/containerd.sock"
N2_POD_CIDR="${EDGE_MPC_N2_POD_CIDR:-10.244.78.0/24}"

# Order matters: started left to right, stopped right to left.
COMPONENTS=(containerd etcd kube-apiserver kube-controller-manager kube-scheduler kubelet kube-proxy coredns)

log() { printf '[cluster %s] %s\n' "$(date +%H:%M:%S)" "$*" >&2; }
die() { log "ERROR: $*"; exit 1; }

need_root() { [[ $EUID -eq 0 ]] || die "must run as root (it starts containerd and the kubelet)"; }

comp_bin() { # COMPONENT -> binary path
  case "$1" in
    n2-*) comp_bin "${1#n2-}" ;;
    containerd) command -v containerd || echo /usr/bin/containerd ;;
    etcd|etcdctl) bin_path "$1" "$ETCD_VERSION" ;;
    crictl) bin_path crictl "$CRICTL_VERSION" ;;
    pause) bin_path pause "$PAUSE_VERSION" ;;
    coredns) bin_path coredns "$COREDNS_VERSION" ;;
    *) bin_path "$1" "$K8S_VERSION" ;;
  esac
}

KUBECTL() { "$(comp_bin kubectl)" --kubeconfig "$KUBECONFIG_PATH" "$@"; }
CRICTL() {
  local cfg="$S/crictl.yaml"
  [[ -f "$cfg" ]] || cfg=/dev/null
  "$(comp_bin crictl)" --config "$cfg" --runtime-endpoint "unix://$CTRD_SOCK" --image-endpoint "unix://$CTRD_SOCK" --timeout 10s "$@"
}
CTR() { ctr -a "$CTRD_SOCK" -n k8s.io "$@"; }
CTR2() { ctr -a "$N2_CTRD_SOCK" -n k8s.io "$@"; }

# ------------------------------------------------------------------ processes
pid_of() { # COMPONENT -> pid if its recorded process is alive and is that binary
  local f="$RUN/$1.pid" pid exe
  [[ -f "$f" ]] || return 1
  pid="$(<"$f")"
  [[ "$pid" =~ ^[0-9]+$ ]] || return 1
  exe="$(readlink "/proc/$pid/exe" 2>/dev/null)" || return 1
  [[ "$exe" == "$(readlink -m "$(comp_bin "$1")")" ]] || return 1
  printf '%s\n' "$pid"
}

start_comp() { # COMPONENT ARGS...
  local c="$1"; shift
  if pid_of "$c" >/dev/null; then
    log "$c already running (pid $(pid_of "$c"))"; return 0
  fi
  local bin; bin="$(comp_bin "$c")"
  [[ -x "$bin" ]] || die "$c binary missing: $bin (run e2e/cluster/build.sh)"
  log "starting $c (log: $LOGS/$c.log)"
  {
    printf '\n===== %s start %s\n' "$c" "$(date -u +%FT%TZ)"
  } >>"$LOGS/$c.log"
  # setsid: own session, so the caller's terminal or job control never signals it.
  # 9>&-: the component must not inherit the up/down lock, or it would hold it for its lifetime.
  if [[ -n "${IN_NETNS:-}" ]]; then
    # nsenter changes the network namespace only: the mounts (cgroups) stay the host's.
    setsid nsenter --net="/run/netns/$IN_NETNS" -- "$bin" "$@" >>"$LOGS/$c.log" 2>&1 </dev/null 9>&- &
  else
    setsid "$bin" "$@" >>"$LOGS/$c.log" 2>&1 </dev/null 9>&- &
  fi
  echo $! >"$RUN/$c.pid"
  sleep 0.3
  pid_of "$c" >/dev/null || fail_with "$c" "exited right after start"
}

stop_pid() { # NAME PID
  local name="$1" pid="$2" i
  kill -TERM "$pid" 2>/dev/null || return 0
  for ((i = 0; i < 150; i++)); do
    kill -0 "$pid" 2>/dev/null || { log "stopped $name (pid $pid)"; return 0; }
    sleep 0.1
  done
  log "$name (pid $pid) ignored SIGTERM for 15s; sending SIGKILL"
  kill -KILL "$pid" 2>/dev/null || true
  for ((i = 0; i < 50; i++)); do kill -0 "$pid" 2>/dev/null || return 0; sleep 0.1; done
  log "WARNING: $name (pid $pid) still alive"
}

stop_comp() {
  local pid
  if pid="$(pid_of "$1")"; then stop_pid "$1" "$pid"; fi
  rm -f "$RUN/$1.pid"
}

fail_with() { # COMPONENT MESSAGE
  log "ERROR: $1: $2"
  if [[ -f "$LOGS/$1.log" ]]; then
    log "---- last 40 lines of $LOGS/$1.log ----"
    tail -n 40 "$LOGS/$1.log" >&2
    log "---- end of $1 log ----"
  fi
  log "the cluster is left as it is for inspection; run '$0 down' to clean up"
  exit 1
}

wait_for() { # COMPONENT DESCRIPTION TIMEOUT COMMAND...
  local c="$1" what="$2" timeout="$3"; shift 3
  local t0=$SECONDS next=$((SECONDS + 10))
  until "$@" >/dev/null 2>&1; do
    if [[ "$c" != - ]] && ! pid_of "$c" >/dev/null; then fail_with "$c" "process died while waiting for $what"; fi
    if (( SECONDS - t0 >= timeout )); then fail_with "$c" "timed out after ${timeout}s waiting for $what"; fi
    if (( SECONDS >= next )); then log "  waiting for $what ($(( SECONDS - t0 ))s)"; next=$((SECONDS + 10)); fi
    sleep 1
  done
  log "$what: ok ($(( SECONDS - t0 ))s)"
}

# ---------------------------------------------------------------- host setup
ensure_packages() {
  local missing=() p
  local -A need=([containerd]=containerd [ctr]=containerd [runc]=runc [openssl]=openssl
                 [buildah]=buildah [curl]=curl [ip]=iproute2 [findmnt]=util-linux [nsenter]=util-linux [iptables]=iptables
                 [conntrack]=conntrack)
  for p in "${!need[@]}"; do command -v "$p" >/dev/null || missing+=("${need[$p]}"); done
  [[ -x /usr/lib/cni/bridge && -x /usr/lib/cni/host-local && -x /usr/lib/cni/loopback ]] \
    || missing+=(containernetworking-plugins)
  if (( ${#missing[@]} )); then
    mapfile -t missing < <(printf '%s\n' "${missing[@]}" | sort -u)
    log "installing Debian packages: ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get install -y -q --no-install-recommends "${missing[@]}" >&2 \
      || { apt-get update -q >&2 && apt-get install -y -q --no-install-recommends "${missing[@]}" >&2; } \
      || die "cannot install ${missing[*]}"
  fi
}

ensure_binaries() {
  local c absent=0
  for c in "${K8S_COMPONENTS[@]}" etcd crictl coredns pause; do
    [[ -x "$(comp_bin "$c")" ]] || absent=1
  done
  if (( absent )); then
    log "building missing binaries (e2e/cluster/build.sh; a cold build takes 15-30 min)"
    "$HERE/build.sh" all
  fi
}

save_sysctls() {
  [[ -f "$SYSCTL_SAVE" ]] && return 0
  local k v
  for k in "${SAVED_SYSCTLS[@]}"; do
    if v="$(sysctl -n "$k" 2>/dev/null)"; then printf '%s=%s\n' "$k" "$v"; fi
  done >"$SYSCTL_SAVE.tmp"
  mv "$SYSCTL_SAVE.tmp" "$SYSCTL_SAVE"
}

restore_sysctls() {
  [[ -f "$SYSCTL_SAVE" ]] || return 0
  local line
  while IFS= read -r line; do
    [[ "$(sysctl -n "${line%%=*}" 2>/dev/null)" == "${line#*=}" ]] && continue
    if sysctl -q -w "$line" >/dev/null 2>&1; then log "restored sysctl $line"; else log "WARNING: cannot restore sysctl $line"; fi
  done <"$SYSCTL_SAVE"
  rm -f "$SYSCTL_SAVE"
}

cgroup_v1_dirs() { # every mounted cgroup hierarchy directory
  findmnt -rn -t cgroup,cgroup2 -o TARGET | grep '^/sys/fs/cgroup/' || true
}

ensure_cgroups() {
  [[ "$(stat -fc %T /sys/fs/cgroup)" == cgroup2fs ]] && die "this script targets cgroup v1 hosts (see cluster-notes.md); /sys/fs/cgroup is cgroup2"
  if ! findmnt -rn /sys/fs/cgroup/hugetlb >/dev/null && grep -qw hugetlb /proc/cgroups; then
    log "mounting the hugetlb cgroup controller (it is compiled in but not mounted)"
    mkdir -p /sys/fs/cgroup/hugetlb
    mount -t cgroup -o hugetlb cgroup /sys/fs/cgroup/hugetlb
    touch "$HUGETLB_MARK"
  fi
  local d
  while IFS= read -r d; do mkdir -p "$d/$CGROUP_PARENT"; done < <(cgroup_v1_dirs)
}

remove_cgroups() {
  local d
  while IFS= read -r d; do
    [[ -d "$d/$CGROUP_PARENT" ]] || continue
    # Depth first; a cgroup dir is removed with rmdir only (never rm -r).
    find "$d/$CGROUP_PARENT" -depth -type d -exec rmdir {} + 2>/dev/null || true
    [[ -d "$d/$CGROUP_PARENT" ]] && log "WARNING: cannot remove cgroup $d/$CGROUP_PARENT (tasks left?)"
  done < <(cgroup_v1_dirs)
  if [[ -f "$HUGETLB_MARK" ]]; then
    if umount /sys/fs/cgroup/hugetlb 2>/dev/null; then log "unmounted /sys/fs/cgroup/hugetlb"; else log "WARNING: cannot unmount /sys/fs/cgroup/hugetlb"; fi
    rmdir /sys/fs/cgroup/hugetlb 2>/dev/null || true
    rm -f "$HUGETLB_MARK"
  fi
}

# ----------------------------------------------------------------------- PKI
host_ips() { ip -o -4 addr show scope global | awk '{split($4,a,"/"); print a[1]}'; }

gen_cert() { # NAME CN ORG SANS(comma list or -) USAGE(server|client|both)
  local name="$1" cn="$2" org="$3" sans="$4" usage="$5"
  [[ -f "$PKI/$name.crt" && -f "$PKI/$name.key" ]] && return 0
  local subj="/CN=$cn"; [[ "$org" != - ]] && subj="/O=$org$subj"
  local ext="$PKI/$name.ext" eku
  case "$usage" in server) eku=serverAuth ;; client) eku=clientAuth ;; *) eku=serverAuth,clientAuth ;; esac
  {
    echo "basicConstraints=critical,CA:FALSE"
    echo "keyUsage=critical,digitalSignature,keyEncipherment"
    echo "extendedKeyUsage=$eku"
    [[ "$sans" != - ]] && echo "subjectAltName=$sans"
  } >"$ext"
  openssl genrsa -out "$PKI/$name.key" 2048 2>/dev/null
  openssl req -new -key "$PKI/$name.key" -subj "$subj" -out "$PKI/$name.csr" 2>/dev/null
  openssl x509 -req -in "$PKI/$name.csr" -CA "$PKI/ca.crt" -CAkey "$PKI/ca.key" -CAcreateserial \
    -days 365 -sha256 -extfile "$ext" -out "$PKI/$name.crt" 2>/dev/null
  rm -f "$PKI/$name.csr" "$ext"
}

write_kubeconfig() { # FILE USER CERTNAME
  local f="$1" user="$2" cert="$3"
  cat >"$f" <<EOF
apiVersion: v1
kind: Config
clusters:
- name: edge-mpc
  cluster:
    server: https://127.0.0.1:$API_PORT
    certificate-authority-data: $(base64 -w0 "$PKI/ca.crt")
users:
- name: $user
  user:
    client-certificate-data: $(base64 -w0 "$PKI/$cert.crt")
    client-key-data: $(base64 -w0 "$PKI/$cert.key")
contexts:
- name: edge-mpc
  context:
    cluster: edge-mpc
    user: $user
current-context: edge-mpc
EOF
  chmod 0600 "$f"
}

ensure_pki() {
  mkdir -p "$PKI"; chmod 0700 "$PKI"
  if [[ ! -f "$PKI/ca.crt" ]]; then
    log "generating CA, component certificates and the service-account key pair"
    openssl genrsa -out "$PKI/ca.key" 2048 2>/dev/null
    openssl req -x509 -new -key "$PKI/ca.key" -subj "/CN=edge-mpc-e2e-ca" -days 365 -sha256 \
      -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign,digitalSignature" \
      -out "$PKI/ca.crt" 2>/dev/null
  fi
  local sans="DNS:localhost,DNS:kubernetes,DNS:kubernetes.default,DNS:kubernetes.default.svc,DNS:kubernetes.default.svc.cluster.local,DNS:$NODE_NAME,IP:127.0.0.1,IP:${SERVICE_CIDR%.*}.1" ip
  for ip in $(host_ips); do sans+=",IP:$ip"; done
  gen_cert apiserver kube-apiserver - "$sans" server
  gen_cert apiserver-kubelet-client kube-apiserver-kubelet-client system:masters - client
  gen_cert admin edge-mpc-admin system:masters - client
  gen_cert controller-manager system:kube-controller-manager - - client
  gen_cert scheduler system:kube-scheduler - - client
  gen_cert kube-proxy system:kube-proxy - - client
  gen_cert coredns system:coredns - - client
  gen_cert kubelet "system:node:$NODE_NAME" system:nodes - client
  local ksans="DNS:$NODE_NAME,DNS:localhost,IP:127.0.0.1"
  for ip in $(host_ips); do ksans+=",IP:$ip"; done
  gen_cert kubelet-serving "$NODE_NAME" - "$ksans" server
  if [[ ! -f "$PKI/sa.key" ]]; then
    openssl genrsa -out "$PKI/sa.key" 2048 2>/dev/null
    openssl rsa -in "$PKI/sa.key" -pubout -out "$PKI/sa.pub" 2>/dev/null
  fi
  write_kubeconfig "$S/controller-manager.kubeconfig" system:kube-controller-manager controller-manager
  write_kubeconfig "$S/scheduler.kubeconfig" system:kube-scheduler scheduler
  write_kubeconfig "$S/kube-proxy.kubeconfig" system:kube-proxy kube-proxy
  write_kubeconfig "$S/coredns.kubeconfig" system:coredns coredns
  write_kubeconfig "$S/kubelet.kubeconfig" "system:node:$NODE_NAME" kubelet
  write_kubeconfig "$KUBECONFIG_PATH.tmp" edge-mpc-admin admin
}

# ---------------------------------------------------------------- containerd
write_containerd_config() {
  mkdir -p "$CTRD/root" "$CTRD/state" "$RUNC_ROOT" "$CTRD/opt" "$CNI_CONF_DIR" "$S/cni/ipam"
  cat >"$CTRD/config.toml" <<EOF
# containerd for the edge-mpc e2e cluster only: every path is its own, so a
# containerd running with the default paths is never touched.
version = 2
root = "$CTRD/root"
state = "$CTRD/state"
oom_score = 0
disabled_plugins = ["io.containerd.snapshotter.v1.aufs", "io.containerd.snapshotter.v1.btrfs",
                    "io.containerd.snapshotter.v1.zfs", "io.containerd.snapshotter.v1.devmapper"]

[grpc]
  address = "$CTRD_SOCK"

[ttrpc]
  address = "$CTRD_SOCK.ttrpc"

[debug]
  address = "$CTRD/debug.sock"

[metrics]
  address = ""

[plugins."io.containerd.internal.v1.opt"]
  path = "$CTRD/opt"

[plugins."io.containerd.runtime.v1.linux"]
  runtime_root = "$CTRD/runc-v1"

[plugins."io.containerd.grpc.v1.cri"]
  sandbox_image = "$PAUSE_IMAGE"
  # Root here lacks CAP_SYS_RESOURCE: without this every sandbox fails in runc.
  restrict_oom_score_adj = true
  netns_mounts_under_state_dir = true
  stream_server_address = "127.0.0.1"
  stream_server_port = "0"
  enable_selinux = false
  [plugins."io.containerd.grpc.v1.cri".containerd]
    snapshotter = "overlayfs"
    default_runtime_name = "runc"
    [plugins."io.containerd.grpc.v1.cri".containerd.runtimes.runc]
      runtime_type = "io.containerd.runc.v2"
      [plugins."io.containerd.grpc.v1.cri".containerd.runtimes.runc.options]
        BinaryName = "$(command -v runc)"
        Root = "$RUNC_ROOT"
        SystemdCgroup = false
  [plugins."io.containerd.grpc.v1.cri".cni]
    bin_dir = "/usr/lib/cni"
    conf_dir = "$CNI_CONF_DIR"
    max_conf_num = 1
EOF
  cat >"$CNI_CONF_DIR/10-edge-mpc.conflist" <<EOF
{
  "cniVersion": "1.0.0",
  "name": "edge-mpc",
  "plugins": [
    {
      "type": "bridge",
      "bridge": "$CNI_BRIDGE",
      "isGateway": true,
      "ipMasq": false,
      "hairpinMode": true,
      "ipam": {
        "type": "host-local",
        "dataDir": "$S/cni/ipam",
        "ranges": [[{"subnet": "$POD_CIDR"}]],
        "routes": [{"dst": "0.0.0.0/0"}]
      }
    },
    {"type": "loopback"}
  ]
}
EOF
}

ensure_pause_image() {
  CTR images ls -q 2>/dev/null | grep -qx "$PAUSE_IMAGE" && return 0
  local archive="$EDGE_MPC_CACHE/images/pause-$PAUSE_VERSION.oci.tar"
  if [[ ! -f "$archive" ]]; then
    log "building the pause image $PAUSE_IMAGE"
    local ctx; ctx="$(mktemp -d)"
    cp "$(comp_bin pause)" "$ctx/pause"
    printf 'FROM scratch\nCOPY pause /pause\nUSER 65535:65535\nENTRYPOINT ["/pause"]\n' >"$ctx/Containerfile"
    mkdir -p "$(dirname "$archive")"
    buildah --root "$BUILDAH_ROOT/root" --runroot "$BUILDAH_ROOT/run" --storage-driver vfs \
      bud -q --isolation chroot -t "$PAUSE_IMAGE" -f "$ctx/Containerfile" "$ctx" >/dev/null
    buildah --root "$BUILDAH_ROOT/root" --runroot "$BUILDAH_ROOT/run" --storage-driver vfs \
      push -q "$PAUSE_IMAGE" "oci-archive:$archive.tmp:$PAUSE_IMAGE"
    mv "$archive.tmp" "$archive"
    rm -rf "$ctx"
  fi
  import_image "$archive"
}

import_image() { # FILE
  local f="$1"
  [[ -f "$f" ]] || die "no such image archive: $f"
  [[ -S "$CTRD_SOCK" ]] || die "the cluster's containerd is not running (run '$0 up' first)"
  log "importing $f into the cluster's containerd"
  CTR images import "$f" | sed 's/^/  /' >&2
  if [[ -S "$N2_CTRD_SOCK" ]] && pid_of n2-containerd >/dev/null; then
    log "importing $f into the second node's containerd"
    CTR2 images import "$f" | sed 's/^/  /' >&2
  fi
}

# ------------------------------------------------------------------- coredns
# Cluster DNS as a host process, as the control plane here is: CoreDNS listens on the
# node's address only (a resolver of the host on 127.0.0.53:53 or elsewhere is left
# alone), in the host's network namespace (so it forwards to the host's own resolvers,
# which the pod network, without masquerading, could not reach), and the kube-dns Service
# (selectorless) has an EndpointSlice naming that address. kube-proxy routes the Service
# IP to it from the host, from hostNetwork pods and from pods on the bridge.

node_internal_ip() { # the first node's InternalIP, as the kubelet registered it
  local ip
  ip="$(KUBECTL get node "$NODE_NAME" -o 'jsonpath={.status.addresses[?(@.type=="InternalIP")].address}' 2>/dev/null)" || return 1
  [[ "$ip" =~ ^[0-9]+\.[0-9]+\.[0-9]+\.[0-9]+$ ]] || return 1
  printf '%s\n' "$ip"
}

# Node names for pods, as k3s's NodeHosts does: the host's own /etc/hosts names the node
# 127.0.0.1, which would mean the pod itself. The second node's line while it exists.
write_node_hosts() { # NODE_IP
  mkdir -p "$COREDNS_DIR"
  {
    printf '# Written by cluster.sh: the nodes of the e2e cluster.\n'
    printf '%s %s\n' "$1" "$NODE_NAME"
    if [[ -d "$N2_DIR" ]]; then printf '%s %s\n' "$N2_IP" "$N2_NAME"; fi
  } >"$COREDNS_DIR/node-hosts.tmp"
  mv -f "$COREDNS_DIR/node-hosts.tmp" "$COREDNS_DIR/node-hosts"
}

# The Corefile of kubeadm's CoreDNS (its plugins, in its order), with the node names
# served from node-hosts before the rest is forwarded to the host's resolvers.
write_corefile() { # NODE_IP
  local ip="$1"
  mkdir -p "$COREDNS_DIR"
  cat >"$COREDNS_DIR/Corefile.new" <<EOF
# CoreDNS of the edge-mpc e2e cluster (written by cluster.sh up).
.:$DNS_PORT {
    bind $ip
    errors
    health 127.0.0.1:$COREDNS_HEALTH_PORT
    ready 127.0.0.1:$COREDNS_READY_PORT
    kubernetes $DNS_DOMAIN in-addr.arpa ip6.arpa {
        kubeconfig $S/coredns.kubeconfig edge-mpc
        pods insecure
        fallthrough in-addr.arpa ip6.arpa
        ttl 30
    }
    hosts $COREDNS_DIR/node-hosts {
        ttl 30
        reload 5s
        fallthrough
    }
    prometheus $ip:$COREDNS_METRICS_PORT
    forward . /etc/resolv.conf {
        max_concurrent 1000
    }
    cache 30
    loop
    reload
    loadbalance
}
EOF
  # CoreDNS's reload plugin rereads a changed Corefile: rewrite it only when it changes.
  if cmp -s "$COREDNS_DIR/Corefile.new" "$COREDNS_DIR/Corefile"; then
    rm -f "$COREDNS_DIR/Corefile.new"
  else
    mv -f "$COREDNS_DIR/Corefile.new" "$COREDNS_DIR/Corefile"
  fi
}

# Upstream's system:coredns ClusterRole (what the kubernetes plugin reads), bound to the
# user of CoreDNS's client certificate; kubeadm's kube-dns Service, without a selector,
# and its EndpointSlice: the node's address.
apply_dns_objects() { # NODE_IP
  local ip="$1"
  KUBECTL apply -f - >/dev/null <<EOF
apiVersion: rbac.authorization.k8s.io/v1
kind: ClusterRole
metadata:
  name: system:coredns
  labels:
    kubernetes.io/bootstrapping: rbac-defaults
rules:
- apiGroups: [""]
  resources: [services, pods, namespaces]
  verbs: [list, watch]
- apiGroups: [discovery.k8s.io]
  resources: [endpointslices]
  verbs: [list, watch]
---
apiVersion: rbac.authorization.k8s.io/v1
kind: ClusterRoleBinding
metadata:
  name: system:coredns
  labels:
    kubernetes.io/bootstrapping: rbac-defaults
roleRef:
  apiGroup: rbac.authorization.k8s.io
  kind: ClusterRole
  name: system:coredns
subjects:
- apiGroup: rbac.authorization.k8s.io
  kind: User
  name: system:coredns
---
apiVersion: v1
kind: Service
metadata:
  name: kube-dns
  namespace: kube-system
  labels:
    k8s-app: kube-dns
    kubernetes.io/cluster-service: "true"
    kubernetes.io/name: CoreDNS
  annotations:
    prometheus.io/port: "9153"
    prometheus.io/scrape: "true"
spec:
  clusterIP: $DNS_SERVICE_IP
  ports:
  - {name: dns, port: 53, protocol: UDP, targetPort: $DNS_PORT}
  - {name: dns-tcp, port: 53, protocol: TCP, targetPort: $DNS_PORT}
  - {name: metrics, port: 9153, protocol: TCP, targetPort: $COREDNS_METRICS_PORT}
---
apiVersion: discovery.k8s.io/v1
kind: EndpointSlice
metadata:
  name: kube-dns-$NODE_NAME
  namespace: kube-system
  labels:
    k8s-app: kube-dns
    kubernetes.io/service-name: kube-dns
    endpointslice.kubernetes.io/managed-by: cluster.sh.edgempc.io
addressType: IPv4
endpoints:
- addresses: [$ip]
  nodeName: $NODE_NAME
  conditions: {ready: true}
ports:
- {name: dns, port: $DNS_PORT, protocol: UDP}
- {name: dns-tcp, port: $DNS_PORT, protocol: TCP}
- {name: metrics, port: $COREDNS_METRICS_PORT, protocol: TCP}
EOF
}

coredns_ready() { curl -fsS "http://127.0.0.1:$COREDNS_READY_PORT/ready" >/dev/null; }

start_coredns() {
  local ip
  wait_for kubelet "node $NODE_NAME registered with an InternalIP" 120 node_internal_ip
  ip="$(node_internal_ip)"
  write_node_hosts "$ip"
  write_corefile "$ip"
  apply_dns_objects "$ip"
  start_comp coredns -conf "$COREDNS_DIR/Corefile"
}

# ------------------------------------------------------------------------ up
etcd_healthy() { curl -fsS "http://127.0.0.1:$ETCD_PORT/health" | grep -q '"health":"true"'; }
api_ready() { curl -fsS --cacert "$PKI/ca.crt" --cert "$PKI/admin.crt" --key "$PKI/admin.key" "https://127.0.0.1:$API_PORT/readyz" | grep -qx ok; }
node_ready() {
  [[ "$(KUBECTL get node "$NODE_NAME" -o 'jsonpath={.status.conditions[?(@.type=="Ready")].status}' 2>/dev/null)" == True ]]
}
kube_proxy_healthy() { curl -fsS "http://127.0.0.1:$KUBE_PROXY_HEALTHZ_PORT/healthz" >/dev/null; }
default_sa() { KUBECTL -n default get serviceaccount default >/dev/null 2>&1; }

wait_node_ready() {
  local t0=$SECONDS next=$((SECONDS + 10)) c
  until node_ready; do
    for c in "${COMPONENTS[@]}"; do pid_of "$c" >/dev/null || fail_with "$c" "process died while waiting for node $NODE_NAME to be Ready"; done
    if (( SECONDS - t0 >= UP_TIMEOUT )); then
      KUBECTL describe node "$NODE_NAME" 2>&1 | sed -n '/Conditions:/,/Addresses:/p' >&2 || true
      fail_with kubelet "timed out after ${UP_TIMEOUT}s waiting for node $NODE_NAME to be Ready"
    fi
    if (( SECONDS >= next )); then
      log "  waiting for node $NODE_NAME to be Ready ($(( SECONDS - t0 ))s): $(KUBECTL get node "$NODE_NAME" --no-headers 2>&1 | head -n1)"
      next=$((SECONDS + 10))
    fi
    sleep 1
  done
  log "node $NODE_NAME is Ready ($(( SECONDS - t0 ))s)"
}

cmd_up() {
  need_root
  local t0=$SECONDS
  ensure_packages
  ensure_binaries
  mkdir -p "$S" "$LOGS" "$RUN"
  printf 'runtime-endpoint: unix://%s\nimage-endpoint: unix://%s\ntimeout: 10\n' "$CTRD_SOCK" "$CTRD_SOCK" >"$S/crictl.yaml"
  save_sysctls
  ensure_cgroups
  ensure_pki

  # containerd
  write_containerd_config
  start_comp containerd --config "$CTRD/config.toml"
  wait_for containerd "containerd socket" 60 CTR version
  ensure_pause_image

  # etcd
  start_comp etcd --name edge-mpc --data-dir "$S/etcd" \
    --listen-client-urls "http://127.0.0.1:$ETCD_PORT" --advertise-client-urls "http://127.0.0.1:$ETCD_PORT" \
    --listen-peer-urls "http://127.0.0.1:$ETCD_PEER_PORT" --initial-advertise-peer-urls "http://127.0.0.1:$ETCD_PEER_PORT" \
    --initial-cluster "edge-mpc=http://127.0.0.1:$ETCD_PEER_PORT" --listen-metrics-urls "" \
    --unsafe-no-fsync --quota-backend-bytes 2147483648 --log-level warn
  wait_for etcd "etcd health" 60 etcd_healthy

  # kube-apiserver
  start_comp kube-apiserver \
    --etcd-servers "http://127.0.0.1:$ETCD_PORT" \
    --secure-port "$API_PORT" \
    --service-cluster-ip-range "$SERVICE_CIDR" \
    --authorization-mode Node,RBAC \
    --enable-admission-plugins NodeRestriction \
    --allow-privileged=true \
    --client-ca-file "$PKI/ca.crt" \
    --tls-cert-file "$PKI/apiserver.crt" --tls-private-key-file "$PKI/apiserver.key" \
    --kubelet-client-certificate "$PKI/apiserver-kubelet-client.crt" \
    --kubelet-client-key "$PKI/apiserver-kubelet-client.key" \
    --kubelet-preferred-address-types InternalIP,Hostname \
    --service-account-issuer https://kubernetes.default.svc.cluster.local \
    --service-account-key-file "$PKI/sa.pub" \
    --service-account-signing-key-file "$PKI/sa.key" \
    --cert-dir "$PKI/apiserver-generated" \
    --profiling=false \
    --v 1
  wait_for kube-apiserver "kube-apiserver /readyz" 120 api_ready
  mv -f "$KUBECONFIG_PATH.tmp" "$KUBECONFIG_PATH" 2>/dev/null || true

  start_comp kube-controller-manager \
    --kubeconfig "$S/controller-manager.kubeconfig" \
    --authentication-kubeconfig "$S/controller-manager.kubeconfig" \
    --authorization-kubeconfig "$S/controller-manager.kubeconfig" \
    --bind-address 127.0.0.1 --secure-port "$KCM_PORT" \
    --leader-elect=false \
    --use-service-account-credentials=true \
    --service-account-private-key-file "$PKI/sa.key" \
    --root-ca-file "$PKI/ca.crt" \
    --cluster-signing-cert-file "$PKI/ca.crt" --cluster-signing-key-file "$PKI/ca.key" \
    --service-cluster-ip-range "$SERVICE_CIDR" \
    --cert-dir "$S/controller-manager-certs" \
    --controllers '*' \
    --node-monitor-grace-period "${EDGE_MPC_NODE_MONITOR_GRACE:-20s}" \
    --v 1

  start_comp kube-scheduler \
    --kubeconfig "$S/scheduler.kubeconfig" \
    --authentication-kubeconfig "$S/scheduler.kubeconfig" \
    --authorization-kubeconfig "$S/scheduler.kubeconfig" \
    --bind-address 127.0.0.1 --secure-port "$SCHED_PORT" \
    --leader-elect=false \
    --v 1

  # kubelet
  mkdir -p "$S/kubelet" "$S/pod-logs"
  cat >"$S/kubelet-config.yaml" <<EOF
apiVersion: kubelet.config.k8s.io/v1beta1
kind: KubeletConfiguration
containerRuntimeEndpoint: unix://$CTRD_SOCK
imageServiceEndpoint: unix://$CTRD_SOCK
cgroupDriver: cgroupfs
cgroupRoot: /$CGROUP_PARENT
oomScoreAdj: 0
failSwapOn: false
address: 0.0.0.0
port: $KUBELET_PORT
readOnlyPort: 0
healthzBindAddress: 127.0.0.1
healthzPort: $KUBELET_HEALTHZ_PORT
tlsCertFile: $PKI/kubelet-serving.crt
tlsPrivateKeyFile: $PKI/kubelet-serving.key
authentication:
  anonymous:
    enabled: false
  webhook:
    enabled: true
  x509:
    clientCAFile: $PKI/ca.crt
authorization:
  mode: Webhook
# Pods get the kube-dns Service as their nameserver (ClusterFirst, ClusterFirstWithHostNet)
# and the node's resolv.conf otherwise (Default); CoreDNS forwards to the same resolvers.
clusterDNS:
- $DNS_SERVICE_IP
clusterDomain: $DNS_DOMAIN
resolvConf: /etc/resolv.conf
podLogsDir: $S/pod-logs
# Imported images can never be pulled again: never garbage-collect them.
imageGCHighThresholdPercent: 100
imageGCLowThresholdPercent: 99
imageMinimumGCAge: 87600h
evictionHard:
  memory.available: "100Mi"
  nodefs.available: "1%"
  nodefs.inodesFree: "1%"
  imagefs.available: "1%"
serializeImagePulls: false
maxPods: $MAX_PODS
# No KUBE-FIREWALL / canary chains in the host's iptables (nothing here needs them).
makeIPTablesUtilChains: false
EOF
  start_comp kubelet \
    --config "$S/kubelet-config.yaml" \
    --kubeconfig "$S/kubelet.kubeconfig" \
    --root-dir "$S/kubelet" \
    --hostname-override "$NODE_NAME" \
    --v 1

  # kube-proxy: ClusterIP services (kubernetes.default for in-cluster clients).
  # kube-proxy exits when its config file changes: rewrite it only when its content does.
  cat >"$S/kube-proxy-config.yaml.new" <<EOF
apiVersion: kubeproxy.config.k8s.io/v1alpha1
kind: KubeProxyConfiguration
clientConnection:
  kubeconfig: $S/kube-proxy.kubeconfig
mode: iptables
clusterCIDR: $POD_CIDR
hostnameOverride: $NODE_NAME
oomScoreAdj: 0
# Leave the host's conntrack table size alone (root here may not change it).
conntrack:
  maxPerCore: 0
metricsBindAddress: 127.0.0.1:$KUBE_PROXY_METRICS_PORT
healthzBindAddress: 127.0.0.1:$KUBE_PROXY_HEALTHZ_PORT
EOF
  if cmp -s "$S/kube-proxy-config.yaml.new" "$S/kube-proxy-config.yaml"; then
    rm -f "$S/kube-proxy-config.yaml.new"
  else
    mv -f "$S/kube-proxy-config.yaml.new" "$S/kube-proxy-config.yaml"
  fi
  start_comp kube-proxy --config "$S/kube-proxy-config.yaml" --v 1

  start_coredns
  wait_node_ready
  wait_for kube-proxy "kube-proxy /healthz" 60 kube_proxy_healthy
  wait_for coredns "CoreDNS /ready (its kubernetes plugin has synced)" 60 coredns_ready
  wait_for kube-controller-manager "default ServiceAccount in namespace default" 120 default_sa
  log "cluster up in $(( SECONDS - t0 ))s: Kubernetes $K8S_VERSION, etcd $ETCD_VERSION, node $NODE_NAME"
  log "kubeconfig: $KUBECONFIG_PATH"
  printf '%s\n' "$KUBECONFIG_PATH"
}

# A component stopped (SIGTERM, as systemd would) and started again with the
# arguments of up. Containers outlive both containerd (their shims keep them) and the
# kubelet, so the pods run on throughout.
cmd_restart() {
  local c="${1:-}"
  [[ " ${COMPONENTS[*]} " == *" $c "* ]] || die "usage: $0 restart {${COMPONENTS[*]}}"
  pid_of "$c" >/dev/null || die "$c is not running (run '$0 up')"
  local t0=$SECONDS
  stop_comp "$c"
  cmd_up >/dev/null
  log "$c restarted in $(( SECONDS - t0 ))s"
}

# ------------------------------------------------------------- second node
n2_net_up() {
  if ! ip link show "$NODES_BRIDGE" >/dev/null 2>&1; then
    ip link add "$NODES_BRIDGE" type bridge
    ip addr add "$NODES_NET.1/24" dev "$NODES_BRIDGE"
    ip link set "$NODES_BRIDGE" up
  fi
  [[ -e "/run/netns/$N2_NS" ]] || ip netns add "$N2_NS"
  if ! ip link show "$N2_VETH" >/dev/null 2>&1; then
    ip link add "$N2_VETH" type veth peer name eth0 netns "$N2_NS"
    ip link set "$N2_VETH" master "$NODES_BRIDGE"
    ip -n "$N2_NS" addr add "$N2_IP/24" dev eth0
    ip -n "$N2_NS" link set lo up
    ip -n "$N2_NS" link set eth0 up
    ip -n "$N2_NS" route add default via "$NODES_NET.1"
  fi
  ip link set "$N2_VETH" up
  # Its pods' replies from the host (kube-dns, kubernetes.default, the first node's pods)
  # go back through it, as kind's kindnet routes each node's pod range; the route goes
  # with the bridge.
  ip route replace "$N2_POD_CIDR" via "$N2_IP" dev "$NODES_BRIDGE"
}

n2_net_down() {
  ip link show "$N2_VETH" >/dev/null 2>&1 && ip link delete "$N2_VETH"
  [[ -e "/run/netns/$N2_NS" ]] && ip netns delete "$N2_NS"
  ip link show "$NODES_BRIDGE" >/dev/null 2>&1 && ip link delete "$NODES_BRIDGE"
  return 0
}

n2_ready() { KUBECTL get node "$N2_NAME" -o jsonpath='{.status.conditions[?(@.type=="Ready")].status}' 2>/dev/null | grep -qx True; }

cmd_add_node() {
  pid_of kube-apiserver >/dev/null || die "the cluster is not up (run '$0 up')"
  local t0=$SECONDS d
  mkdir -p "$N2_DIR/containerd/root" "$N2_DIR/containerd/state" "$N2_DIR/containerd/runc" \
    "$N2_DIR/containerd/opt" "$N2_DIR/cni/net.d" "$N2_DIR/cni/ipam" "$N2_DIR/kubelet" "$N2_DIR/pod-logs"
  n2_net_up
  # Its name for pods, before anything asks: CoreDNS rereads node-hosts every 5 s, and a
  # name asked before would be NXDOMAIN from upstream, cached for 30 s.
  write_node_hosts "$(node_internal_ip)"
  while IFS= read -r d; do mkdir -p "$d/$CGROUP_PARENT/n2"; done < <(cgroup_v1_dirs)
  # Its containerd: the first one's config with every path its own.
  sed -e "s|$CTRD/|$N2_DIR/containerd/|g" -e "s|\"$CTRD\"|\"$N2_DIR/containerd\"|g" \
    -e "s|$CTRD_SOCK|$N2_CTRD_SOCK|g" -e "s|$CNI_CONF_DIR|$N2_DIR/cni/net.d|g" \
    -e "s|$RUNC_ROOT|$N2_DIR/containerd/runc|g" "$CTRD/config.toml" >"$N2_DIR/containerd/config.toml"
  sed -e "s|$S/cni/ipam|$N2_DIR/cni/ipam|g" -e "s|$POD_CIDR|$N2_POD_CIDR|g" \
    "$CNI_CONF_DIR/10-edge-mpc.conflist" >"$N2_DIR/cni/net.d/10-edge-mpc.conflist"
  IN_NETNS="$N2_NS" start_comp n2-containerd --config "$N2_DIR/containerd/config.toml"
  wait_for n2-containerd "the second node's containerd socket" 60 CTR2 version
  local f
  for f in "$EDGE_MPC_CACHE"/images/*.oci.tar; do
    [[ -f "$f" ]] || continue
    log "importing $f into the second node's containerd"
    CTR2 images import "$f" >/dev/null
  done
  # Its identity and its kubelet: the API server at the host's bridge address.
  gen_cert kubelet-n2 "system:node:$N2_NAME" system:nodes - client
  gen_cert kubelet-n2-serving "$N2_NAME" - "DNS:$N2_NAME,IP:$N2_IP,IP:127.0.0.1" server
  write_kubeconfig "$N2_DIR/kubelet.kubeconfig" "system:node:$N2_NAME" kubelet-n2
  # The API server's certificate names localhost, not the bridge address.
  sed -i -e "s|server: https://127.0.0.1:$API_PORT|server: https://$NODES_NET.1:$API_PORT\n    tls-server-name: localhost|" \
    "$N2_DIR/kubelet.kubeconfig"
  # The first kubelet's config, clusterDNS and clusterDomain included.
  sed -e "s|$CTRD_SOCK|$N2_CTRD_SOCK|g" -e "s|cgroupRoot: /$CGROUP_PARENT|cgroupRoot: /$CGROUP_PARENT/n2|" \
    -e "s|$PKI/kubelet-serving|$PKI/kubelet-n2-serving|g" -e "s|podLogsDir: $S/pod-logs|podLogsDir: $N2_DIR/pod-logs|" \
    "$S/kubelet-config.yaml" >"$N2_DIR/kubelet-config.yaml"
  IN_NETNS="$N2_NS" start_comp n2-kubelet \
    --config "$N2_DIR/kubelet-config.yaml" \
    --kubeconfig "$N2_DIR/kubelet.kubeconfig" \
    --root-dir "$N2_DIR/kubelet" \
    --hostname-override "$N2_NAME" \
    --node-ip "$N2_IP" \
    --v 1
  wait_for n2-kubelet "node $N2_NAME Ready" "$UP_TIMEOUT" n2_ready
  log "second node $N2_NAME up in $(( SECONDS - t0 ))s at $N2_IP (network namespace $N2_NS)"
}

# Processes of the second node: its recorded components, its containers' shims (their
# command line names its state dir) and everything in its pods' cgroups.
n2_pids() {
  local p pid cmd
  for p in /proc/[0-9]*; do
    pid="${p#/proc/}"
    [[ "$pid" == "$$" || "$pid" == "$BASHPID" ]] && continue
    if grep -qE "^[0-9]+:[^:]*:/$CGROUP_PARENT/n2(/|\$)" "$p/cgroup" 2>/dev/null; then echo "$pid"; continue; fi
    cmd="$(tr '\0' ' ' <"$p/cmdline" 2>/dev/null)" || continue
    [[ "$cmd" == *"$N2_DIR/"* ]] && echo "$pid"
  done
}

cmd_lose_node() {
  [[ -e "/run/netns/$N2_NS" ]] || die "there is no second node (run '$0 add-node')"
  ip link set "$N2_VETH" down
  local pid
  for pid in $(n2_pids); do kill -KILL "$pid" 2>/dev/null || true; done
  rm -f "$RUN/n2-kubelet.pid" "$RUN/n2-containerd.pid"
  log "second node $N2_NAME lost: cut off the bridge, its kubelet, containerd and containers killed"
}

cmd_remove_node() {
  local pid root id m
  if [[ -d "$N2_DIR" ]] && pid_of kube-apiserver >/dev/null; then
    KUBECTL delete node "$N2_NAME" --ignore-not-found --wait=false >/dev/null 2>&1 || true
  fi
  stop_comp n2-kubelet
  for pid in $(n2_pids); do kill -KILL "$pid" 2>/dev/null || true; done
  stop_comp n2-containerd
  if [[ -d "$N2_DIR/containerd/runc" ]]; then
    for root in "$N2_DIR"/containerd/runc/*/; do
      [[ -d "$root" ]] || continue
      for id in $(runc --root "$root" list -q 2>/dev/null); do
        runc --root "$root" kill "$id" KILL >/dev/null 2>&1 || true
        runc --root "$root" delete --force "$id" >/dev/null 2>&1 || true
      done
    done
  fi
  while IFS= read -r m; do
    [[ -n "$m" ]] || continue
    umount "$m" 2>/dev/null || umount -l "$m" 2>/dev/null || log "WARNING: cannot unmount $m"
  done < <(findmnt -rn -o TARGET | grep -F "$N2_DIR/" | sort -r || true)
  local d
  while IFS= read -r d; do
    [[ -d "$d/$CGROUP_PARENT/n2" ]] && find "$d/$CGROUP_PARENT/n2" -depth -type d -exec rmdir {} + 2>/dev/null
  done < <(cgroup_v1_dirs)
  n2_net_down
  rm -rf "$N2_DIR"
  rm -f "$PKI"/kubelet-n2*
  if [[ -f "$COREDNS_DIR/node-hosts" ]]; then
    local ip; if ip="$(node_internal_ip)"; then write_node_hosts "$ip"; fi
  fi
  log "second node removed"
}

# ---------------------------------------------------------------------- down
# Processes that belong to this cluster although they were not recorded (for
# example after a crash): our binaries, containerd and its shims whose command
# line names this cluster's state dir or socket, and any process inside the
# cluster's pod cgroups. Never matched by a bare program name.
stray_pids() {
  local p pid cmd exe bins=() c
  for c in etcd kube-apiserver kube-controller-manager kube-scheduler kubelet kube-proxy coredns containerd; do
    bins+=("$(readlink -m "$(comp_bin "$c")")")
  done
  for p in /proc/[0-9]*; do
    pid="${p#/proc/}"
    [[ "$pid" == "$$" || "$pid" == "$BASHPID" ]] && continue
    exe="$(readlink "$p/exe" 2>/dev/null)" || continue
    if grep -qE "^[0-9]+:[^:]*:/$CGROUP_PARENT(/|\$)" "$p/cgroup" 2>/dev/null; then
      printf '%s %s\n' "$pid" "${exe##*/}"; continue
    fi
    cmd="$(tr '\0' ' ' <"$p/cmdline" 2>/dev/null)" || continue
    [[ "$cmd" == *"$S/"* ]] || continue
    if [[ "${exe##*/}" == containerd-shim* ]] || printf '%s\n' "${bins[@]}" | grep -qxF "$exe"; then
      printf '%s %s\n' "$pid" "${exe##*/}"
    fi
  done
}

our_mounts() { # mount points under the state dir, deepest first
  findmnt -rn -o TARGET | grep -F "$S/" | sort -r || true
}

# KUBE-* chains in the host's iptables and ip6tables (kube-proxy runs dual-stack when the
# host has IPv6), one "family: chain" a line. Read whole: with pipefail, "| grep -q" would
# let iptables-save die of SIGPIPE once the rules outgrow one write, and count as none.
kube_chains() {
  local save out
  for save in iptables-save ip6tables-save; do
    command -v "$save" >/dev/null || continue
    out="$("$save" 2>/dev/null)" || continue
    grep '^:KUBE-' <<<"$out" | sed "s/^:\([^ ]*\).*/${save%-save}: \1/" || true
  done
}

# kube-proxy leaves its KUBE-* rules in the host's iptables; --cleanup removes them.
remove_kube_proxy_rules() {
  [[ -n "$(kube_chains)" ]] || return 0
  local kp t ipt; kp="$(comp_bin kube-proxy)"
  if [[ -x "$kp" ]]; then
    "$kp" --cleanup >/dev/null 2>&1 || true
  fi
  # --cleanup leaves KUBE-FIREWALL (it counts it as the kubelet's, which here does not make it).
  for ipt in iptables ip6tables; do
    command -v "$ipt" >/dev/null || continue
    for t in filter nat; do
      "$ipt" -t "$t" -S KUBE-FIREWALL >/dev/null 2>&1 || continue
      while "$ipt" -t "$t" -D INPUT -j KUBE-FIREWALL 2>/dev/null; do :; done
      while "$ipt" -t "$t" -D OUTPUT -j KUBE-FIREWALL 2>/dev/null; do :; done
      "$ipt" -t "$t" -F KUBE-FIREWALL 2>/dev/null || true
      "$ipt" -t "$t" -X KUBE-FIREWALL 2>/dev/null || true
    done
  done
  log "removed kube-proxy's iptables rules"
}

cmd_down() {
  need_root
  local c pid name
  if [[ ! -d "$S" ]] && [[ -z "$(stray_pids)" ]]; then
    n2_net_down
    restore_sysctls; remove_cgroups
    ip link show "$CNI_BRIDGE" >/dev/null 2>&1 && ip link delete "$CNI_BRIDGE"
    remove_kube_proxy_rules
    log "nothing to stop (no state at $S)"
    return 0
  fi
  log "stopping the cluster (state: $S)"
  if [[ -d "$N2_DIR" || -e "/run/netns/$N2_NS" ]]; then cmd_remove_node; fi
  stop_comp coredns
  stop_comp kube-proxy
  stop_comp kubelet
  # Remove pods while containerd still runs, so containers stop cleanly.
  if pid_of containerd >/dev/null && [[ -x "$(comp_bin crictl)" ]]; then
    local pods
    pods="$(CRICTL pods -q 2>/dev/null || true)"
    # shellcheck disable=SC2086 # one argument per pod id
    [[ -n "$pods" ]] && { CRICTL stopp $pods >/dev/null 2>&1 || true; }
    CRICTL rmp --force --all >/dev/null 2>&1 || true
  fi
  for c in kube-scheduler kube-controller-manager kube-apiserver etcd containerd; do stop_comp "$c"; done

  # After a crash: containers still known to our runc root, then stray processes.
  if [[ -d "$RUNC_ROOT" ]]; then
    local root id
    for root in "$RUNC_ROOT"/*/; do
      [[ -d "$root" ]] || continue
      for id in $(runc --root "$root" list -q 2>/dev/null); do
        log "removing leftover container $id"
        runc --root "$root" kill "$id" KILL >/dev/null 2>&1 || true
        runc --root "$root" delete --force "$id" >/dev/null 2>&1 || true
      done
    done
  fi
  while read -r pid name; do
    [[ -n "$pid" ]] || continue
    stop_pid "$name" "$pid"
  done < <(stray_pids)

  # Mounts (netns, shm, overlay rootfs, projected volumes) under the state dir.
  local m
  while IFS= read -r m; do
    [[ -n "$m" ]] || continue
    umount "$m" 2>/dev/null || umount -l "$m" 2>/dev/null || log "WARNING: cannot unmount $m"
  done < <(our_mounts)

  if ip link show "$CNI_BRIDGE" >/dev/null 2>&1; then
    ip link delete "$CNI_BRIDGE" && log "removed CNI bridge $CNI_BRIDGE"
  fi
  remove_kube_proxy_rules
  remove_cgroups
  restore_sysctls
  # libcni's result cache and the shim socket dir have fixed paths in containerd 1.6.
  rm -f /var/lib/cni/results/edge-mpc-*
  rmdir /var/lib/cni/results /var/lib/cni /run/containerd/s /run/containerd 2>/dev/null || true

  # Keep the logs of the last run next to the state dir for debugging.
  if [[ -d "$LOGS" ]]; then
    rm -rf "$S.last-logs"; cp -a "$LOGS" "$S.last-logs" 2>/dev/null || true
  fi
  if [[ -n "$(our_mounts)" ]]; then
    log "WARNING: mounts remain under $S; not removing it"
  else
    rm -rf "$S"
    log "removed $S (logs of this run kept in $S.last-logs)"
  fi
  cmd_verify_clean
}

# -------------------------------------------------------------------- checks
cmd_verify_clean() {
  local problems=0 d
  local strays; strays="$(stray_pids)"
  if [[ -n "$strays" ]]; then log "LEFT: processes: $(tr '\n' ';' <<<"$strays")"; problems=1; fi
  if [[ -n "$(our_mounts)" ]]; then log "LEFT: mounts: $(our_mounts | tr '\n' ' ')"; problems=1; fi
  if ip link show "$CNI_BRIDGE" >/dev/null 2>&1; then log "LEFT: network link $CNI_BRIDGE"; problems=1; fi
  if ip link show "$NODES_BRIDGE" >/dev/null 2>&1; then log "LEFT: network link $NODES_BRIDGE"; problems=1; fi
  if [[ -e "/run/netns/$N2_NS" ]]; then log "LEFT: network namespace $N2_NS"; problems=1; fi
  if [[ -e "$S" ]]; then log "LEFT: state dir $S"; problems=1; fi
  while IFS= read -r d; do
    if [[ -d "$d/$CGROUP_PARENT" ]]; then log "LEFT: cgroup $d/$CGROUP_PARENT"; problems=1; fi
  done < <(cgroup_v1_dirs)
  if [[ -f "$HUGETLB_MARK" ]]; then log "LEFT: hugetlb cgroup mounted by the cluster"; problems=1; fi
  if [[ -f "$SYSCTL_SAVE" ]]; then log "LEFT: sysctls not restored ($SYSCTL_SAVE)"; problems=1; fi
  if compgen -G '/var/lib/cni/results/edge-mpc-*' >/dev/null; then log "LEFT: CNI results in /var/lib/cni/results"; problems=1; fi
  local chains; chains="$(kube_chains)"
  if [[ -n "$chains" ]]; then
    log "LEFT: KUBE-* iptables chains: $(tr '\n' ' ' <<<"$chains")"; problems=1
  fi
  if (( problems )); then log "verify-clean: FAILED"; return 1; fi
  log "verify-clean: ok (no process, mount, bridge, cgroup or state of the cluster left)"
}

cmd_status() {
  local c pid ok=1
  for c in "${COMPONENTS[@]}"; do
    if pid="$(pid_of "$c")"; then printf '%-24s running (pid %s)\n' "$c" "$pid"
    else printf '%-24s not running\n' "$c"; ok=0; fi
  done
  if (( ok )); then
    KUBECTL get nodes -o wide 2>&1 || ok=0
    printf 'kubeconfig: %s\n' "$KUBECONFIG_PATH"
  fi
  (( ok ))
}

usage() { sed -n '2,22p' "$0" | sed 's/^# \{0,1\}//'; }

# up and down of the same cluster never interleave (two callers on one machine).
lock() {
  exec 9>"/run/edge-mpc-cluster-$(printf '%s' "$S" | sha256sum | cut -c1-12).lock"
  flock -n 9 || { log "another up/down of $S is running; waiting for it"; flock -w 900 9 || die "lock timeout"; }
}

main() {
  local cmd="${1:-}"; shift || true
  case "$cmd" in up|down|restart|add-node|lose-node|remove-node) need_root; lock ;; esac
  case "$cmd" in
    up) cmd_up; if [[ "${1:-}" == --nodes && "${2:-1}" -ge 2 ]]; then cmd_add_node; fi ;;
    down) cmd_down ;;
    restart) cmd_restart "$@" ;;
    add-node) cmd_add_node ;;
    lose-node) cmd_lose_node ;;
    remove-node) cmd_remove_node ;;
    status) cmd_status ;;
    verify-clean) cmd_verify_clean ;;
    kubeconfig) [[ -f "$KUBECONFIG_PATH" ]] || die "no kubeconfig at $KUBECONFIG_PATH (run '$0 up')"; printf '%s\n' "$KUBECONFIG_PATH" ;;
    import-image) [[ $# -ge 1 ]] || die "usage: $0 import-image FILE..."; local f; for f in "$@"; do import_image "$f"; done ;;
    kubectl) KUBECTL "$@" ;;
    bin) comp_bin "${1:?bin COMPONENT}" ;;
    crictl) CRICTL "$@" ;;
    -h|--help|help) usage ;;
    *) usage >&2; exit 2 ;;
  esac
}

main "$@"
