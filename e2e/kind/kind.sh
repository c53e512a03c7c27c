#!/usr/bin/env bash
# A kind cluster for the e2e suite, made on this machine from local parts: kind's podman
# provider (podman from Debian), the kind CLI built from its Go module, and a node image
# built here from Debian packages, the Kubernetes binaries e2e/cluster/build.sh builds and
# kind's own node files (no registry is reached; nothing is pulled).
#
#   kind.sh up                   build what is missing (cached), create the cluster, wait
#                                until its node is Ready; prints the kubeconfig's path
#   kind.sh down                 delete the cluster
#   kind.sh build                build the kind CLI, kubeadm and the node image (cached)
#   kind.sh kubeconfig           print the kubeconfig's path (fails if the cluster is down)
#   kind.sh load FILE...         kind load image-archive FILE (the project's OCI archives)
#   kind.sh restart COMPONENT    restart the node's kubelet or containerd (systemd units)
#   kind.sh add-node             add a second node to the running cluster (what kind itself
#                                does only at creation: a node container from the same
#                                image on the same network, kubeadm join with kind's token)
#   kind.sh lose-node            kill the second node's container (its kubelet, containerd
#                                and pods die at once, as in a power cut)
#   kind.sh remove-node          delete the second node and its container
#   kind.sh node                 print the node container's name
#   kind.sh node-pids            print each node container's pid (nsenter -t PID -n enters
#                                the network namespace its host-network pods listen in)
#   kind.sh node-pid             print the first node's (the control plane's) pid
#   kind.sh kind ARGS...         run the kind CLI with this cluster's provider settings
#
# The node image holds the control plane's images (kube-apiserver, kube-controller-manager,
# kube-scheduler, etcd, kube-proxy, CoreDNS, pause) as archives in /kind/images, imported
# into the node's containerd before its kubelet starts; kubeadm is told their names.
# The cluster runs without kind's default CNI (kindnetd would need an image from a
# registry): a bridge CNI config in the node image serves the single node's pod CIDR.
#
# Environment: EDGE_MPC_CACHE (default /var/cache/edge-mpc) for built parts,
# EDGE_MPC_KIND_STATE (default /var/lib/edge-mpc/kind) for the kubeconfig and podman's
# containers.conf, EDGE_MPC_KIND_NAME (default edge-mpc), EDGE_MPC_UP_TIMEOUT (s, 300).
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
# shellcheck source=e2e/cluster/versions.sh
source "$ROOT/e2e/cluster/versions.sh"

NAME="${EDGE_MPC_KIND_NAME:-edge-mpc}"
STATE="${EDGE_MPC_KIND_STATE:-/var/lib/edge-mpc/kind}"
KCFG="$STATE/kubeconfig"
UP_TIMEOUT="${EDGE_MPC_UP_TIMEOUT:-300}"
NODE_MONITOR_GRACE="${EDGE_MPC_NODE_MONITOR_GRACE:-20s}"
MAX_PODS="${EDGE_MPC_MAX_PODS:-250}"
SUITE="${EDGE_MPC_DEBIAN_SUITE:-bookworm}"
MIRROR="${EDGE_MPC_DEBIAN_MIRROR:-http://deb.debian.org/debian}"
SECURITY_MIRROR="${EDGE_MPC_DEBIAN_SECURITY_MIRROR:-http://deb.debian.org/debian-security}"
# Where the control plane's images are named from (kubeadm's imageRepository).
IMAGE_REPO=localhost/edge-mpc-kind
PAUSE_IMAGE="localhost/edge-mpc/pause:$PAUSE_VERSION"
POD_CIDR=10.244.0.0/24      # the node's share of kind's default pod subnet 10.244.0.0/16
NODE_RECIPE=1               # bump when the node image's recipe below changes
# What kind's base image installs (images/base/Dockerfile), from Debian: its systemd and
# tools, and Debian's containerd, runc and CNI plugins in place of the ones kind builds.
NODE_PACKAGES=(systemd conntrack iptables nftables iproute2 ethtool util-linux mount kmod
               libseccomp2 bash ca-certificates procps jq socat
               containerd runc containernetworking-plugins)
# kube-proxy's image: its iptables mode runs iptables-restore and conntrack.
PROXY_PACKAGES=(iptables conntrack)

export KIND_EXPERIMENTAL_PROVIDER=podman
export CONTAINERS_CONF="$STATE/containers.conf"

log() { printf '[kind %s] %s\n' "$(date +%H:%M:%S)" "$*" >&2; }
die() { log "ERROR: $*"; exit 1; }

KIND() { "$(bin_path kind "$KIND_VERSION")" "$@"; }
node_name() { printf '%s-control-plane\n' "$NAME"; }
kind_src() { printf '%s/go/mod/sigs.k8s.io/kind@%s\n' "$EDGE_MPC_CACHE" "$KIND_VERSION"; }

# ------------------------------------------------------------------ prerequisites
ensure_tools() {
  [[ $EUID -eq 0 ]] || die "run as root (kind's podman provider runs rootful here)"
  local need=()
  command -v podman >/dev/null || need+=(podman crun netavark aardvark-dns)
  command -v mmdebstrap >/dev/null || need+=(mmdebstrap)
  if (( ${#need[@]} )); then
    log "installing ${need[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get install -y -q --no-install-recommends "${need[@]}" >&2 \
      || { apt-get update -q >&2 && apt-get install -y -q --no-install-recommends "${need[@]}" >&2; } \
      || die "cannot install ${need[*]}"
  fi
  "$ROOT/e2e/cluster/build.sh" kubernetes
  "$ROOT/e2e/cluster/build.sh" etcd
  "$ROOT/e2e/cluster/build.sh" coredns
  "$ROOT/e2e/cluster/build.sh" pause
  "$ROOT/e2e/cluster/build.sh" crictl
  "$ROOT/e2e/cluster/build.sh" kind
  [[ -d "$(kind_src)/images/base/files" ]] || die "kind's node files are missing from $(kind_src)"
  write_containers_conf
}

# podman raises every container's RLIMIT_NOFILE and RLIMIT_NPROC, and raising a limit
# needs CAP_SYS_RESOURCE, which root lacks on this VM (crun: "setrlimit RLIMIT_NPROC:
# Operation not permitted"). Containers get the limits podman itself runs with instead:
# the hard open-files limit and at most 32768 processes (podman's own RLIMIT_NPROC, seen).
write_containers_conf() {
  mkdir -p "$STATE"
  local nofile nproc
  nofile="$(ulimit -Hn)"; nproc="$(ulimit -Hu)"
  [[ "$nofile" == unlimited ]] && nofile=1048576
  if [[ "$nproc" == unlimited ]] || (( nproc > 32768 )); then nproc=32768; fi
  cat >"$CONTAINERS_CONF.new" <<EOF
# podman's configuration for the edge-mpc kind cluster (written by e2e/kind/kind.sh).
[containers]
default_ulimits = ["nofile=$nofile:$nofile", "nproc=$nproc:$nproc"]
EOF
  mv -f "$CONTAINERS_CONF.new" "$CONTAINERS_CONF"
}

# ------------------------------------------------------------------ node image
rootfs() { # NAME PACKAGE... -> path of a cached mmdebstrap tarball
  local name="$1"; shift
  local sources=("deb $MIRROR $SUITE main" "deb $MIRROR $SUITE-updates main" "deb $SECURITY_MIRROR $SUITE-security main")
  # shellcheck disable=SC2016 # the hook's $1 is expanded by mmdebstrap
  local opts=(--variant=essential --format=tar --include="$(IFS=,; echo "$*")"
              --dpkgopt='path-exclude=/usr/share/doc/*' --dpkgopt='path-exclude=/usr/share/man/*'
              --dpkgopt='path-exclude=/usr/share/locale/*' --dpkgopt='path-exclude=/usr/share/info/*'
              --customize-hook='rm -rf "$1"/var/cache/apt/* "$1"/var/lib/apt/lists/* "$1"/var/log/*.log')
  local key; key="$(printf '%s\n' "$SUITE" "${sources[@]}" "${opts[@]}" | sha256sum | cut -c1-16)"
  local out="$EDGE_MPC_CACHE/rootfs/$name-$SUITE-$key.tar"
  if [[ ! -f "$out" ]]; then
    log "building the $name root filesystem with mmdebstrap ($*)"
    mkdir -p "$(dirname "$out")"
    mmdebstrap "${opts[@]}" "$SUITE" "$out.tmp" "${sources[@]}" >"$out.log" 2>&1 \
      || { tail -n 30 "$out.log" >&2; rm -f "$out.tmp"; die "mmdebstrap failed (log: $out.log)"; }
    mv -f "$out.tmp" "$out"
  fi
  printf '%s\n' "$out"
}

# The node image's tag: a hash of everything that goes into it.
node_image() {
  local key
  key="$(
    printf '%s\n' "$NODE_RECIPE" "$KIND_VERSION" "$K8S_VERSION" "$ETCD_VERSION" "$COREDNS_VERSION" \
      "$PAUSE_VERSION" "$CRICTL_VERSION" "$SUITE" "${NODE_PACKAGES[@]}" "${PROXY_PACKAGES[@]}" "$POD_CIDR"
    cat "$HERE"/node/*
  )"
  key="$(printf '%s' "$key" | sha256sum | cut -c1-12)"
  printf 'localhost/edge-mpc/kind-node:%s-%s\n' "$K8S_VERSION" "$key"
}

# image_from_dir DIR REF ENTRYPOINT-JSON -> REF in podman's storage
image_from_dir() {
  local dir="$1" ref="$2" entrypoint="$3"
  tar --numeric-owner -C "$dir" -c . | podman import -q \
    --change "ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin" \
    --change "ENTRYPOINT $entrypoint" - "$ref" >/dev/null
}

# component_image COMPONENT VERSION BASE-ROOTFS|"" -> an archive of IMAGE_REPO/COMPONENT:VERSION
component_image() {
  local comp="$1" ver="$2" base="$3" out="$4" dir bin
  dir="$(mktemp -d "$STATE/img.XXXXXX")"
  [[ -n "$base" ]] && tar -C "$dir" -xf "$base"
  mkdir -p "$dir/usr/local/bin" "$dir/tmp"
  chmod 1777 "$dir/tmp"
  if [[ "$comp" == coredns ]]; then
    bin="$dir/coredns"
  else
    bin="$dir/usr/local/bin/$comp"
  fi
  install -m 0755 "$(bin_path "$comp" "$ver")" "$bin"
  local ep="[\"/usr/local/bin/$comp\"]"
  [[ "$comp" == coredns ]] && ep='["/coredns"]'
  image_from_dir "$dir" "$IMAGE_REPO/$comp:$ver" "$ep"
  rm -rf "$dir"
  podman save -q --format docker-archive -o "$out" "$IMAGE_REPO/$comp:$ver"
}

build_node_image() {
  local ref; ref="$(node_image)"
  if podman image exists "$ref"; then log "node image $ref: cached"; return 0; fi
  log "building the node image $ref"
  local node_rootfs proxy_rootfs files dir t0=$SECONDS
  node_rootfs="$(rootfs kind-node "${NODE_PACKAGES[@]}")"
  proxy_rootfs="$(rootfs kube-proxy "${PROXY_PACKAGES[@]}")"
  files="$(kind_src)/images/base/files"
  mkdir -p "$STATE"
  dir="$(mktemp -d "$STATE/node.XXXXXX")"
  tar -C "$dir" -xf "$node_rootfs"

  # kind's base image files, laid out as its Dockerfile copies them.
  install -d -m 0755 "$dir/kind/bin" "$dir/usr/local/bin" "$dir/etc/containerd" "$dir/etc/default" \
    "$dir/etc/sysctl.d" "$dir/etc/systemd/system/kubelet.service.d" "$dir/LICENSES" "$dir/kind/manifests"
  install -m 0755 "$files"/usr/local/bin/* "$dir/usr/local/bin/"
  install -m 0644 "$files"/kind/README.txt "$dir/kind/"
  install -m 0755 "$files"/kind/bin/* "$dir/kind/bin/"
  install -m 0644 "$files"/LICENSES/* "$dir/LICENSES/"
  install -m 0644 "$files"/etc/crictl.yaml "$dir/etc/"
  install -m 0644 "$files"/etc/default/* "$dir/etc/default/"
  install -m 0644 "$files"/etc/sysctl.d/* "$dir/etc/sysctl.d/"
  install -m 0644 "$files"/etc/systemd/system/*.service "$files"/etc/systemd/system/*.slice "$dir/etc/systemd/system/"
  install -m 0644 "$files"/etc/systemd/system/kubelet.service.d/* "$dir/etc/systemd/system/kubelet.service.d/"
  # What differs from kind's: Debian's containerd, limits root cannot raise, images
  # imported at boot, a bridge CNI.
  install -m 0644 "$HERE/node/containerd.service" "$dir/etc/systemd/system/containerd.service"
  install -m 0644 "$HERE/node/edge-mpc-images.service" "$dir/etc/systemd/system/"
  install -m 0644 "$HERE/node/kubelet-images.conf" "$dir/etc/systemd/system/kubelet.service.d/20-edge-mpc-images.conf"
  sed "s|@PAUSE_IMAGE@|$PAUSE_IMAGE|" "$HERE/node/containerd-config.toml" >"$dir/etc/containerd/config.toml"
  install -d "$dir/etc/cni/net.d"
  sed "s|@POD_CIDR@|$POD_CIDR|" "$HERE/node/10-edge-mpc.conflist" >"$dir/etc/cni/net.d/10-edge-mpc.conflist"
  install -m 0644 "$HERE/node/default-storage.yaml" "$dir/kind/manifests/default-storage.yaml"
  chroot "$dir" /usr/bin/ctr oci spec \
    | jq '.hooks.createContainer[.hooks.createContainer | length] |= . + {"path": "/kind/bin/mount-product-files.sh"}' \
    | jq 'del(.process.rlimits)' >"$dir/etc/containerd/cri-base.json"

  # systemd as kind's Dockerfile sets it up: only the units kind enables start.
  rm -f "$dir"/lib/systemd/system/sysinit.target.wants/systemd-tmpfiles-setup.service \
    "$dir"/lib/systemd/system/multi-user.target.wants/* "$dir"/etc/systemd/system/*.wants/* \
    "$dir"/lib/systemd/system/local-fs.target.wants/* "$dir"/lib/systemd/system/sockets.target.wants/*udev* \
    "$dir"/lib/systemd/system/sockets.target.wants/*initctl* "$dir"/lib/systemd/system/basic.target.wants/*
  echo "ReadKMsg=no" >>"$dir/etc/systemd/journald.conf"
  ln -sf /lib/systemd/systemd "$dir/sbin/init"
  local u
  install -d "$dir/etc/systemd/system/multi-user.target.wants"
  for u in kubelet containerd undo-mount-hacks edge-mpc-images; do
    ln -sf "/etc/systemd/system/$u.service" "$dir/etc/systemd/system/multi-user.target.wants/$u.service"
  done
  ln -sf /dev/null "$dir/etc/systemd/system/systemd-binfmt.service"
  install -d "$dir/etc/kubernetes/manifests"

  # Kubernetes: the node's binaries and the control plane's images.
  for u in kubelet kubeadm kubectl; do install -m 0755 "$(bin_path "$u" "$K8S_VERSION")" "$dir/usr/bin/$u"; done
  install -m 0755 "$(bin_path crictl "$CRICTL_VERSION")" "$dir/usr/local/bin/crictl"
  printf '%s\n' "$K8S_VERSION" >"$dir/kind/version"
  install -d "$dir/kind/images"
  for u in kube-apiserver kube-controller-manager kube-scheduler; do
    component_image "$u" "$K8S_VERSION" "" "$dir/kind/images/$u.tar"
  done
  component_image kube-proxy "$K8S_VERSION" "$proxy_rootfs" "$dir/kind/images/kube-proxy.tar"
  component_image etcd "$ETCD_VERSION" "" "$dir/kind/images/etcd.tar"
  component_image coredns "$COREDNS_VERSION" "" "$dir/kind/images/coredns.tar"
  local pdir; pdir="$(mktemp -d "$STATE/img.XXXXXX")"
  install -m 0755 "$(bin_path pause "$PAUSE_VERSION")" "$pdir/pause"
  image_from_dir "$pdir" "$PAUSE_IMAGE" '["/pause"]'
  rm -rf "$pdir"
  podman save -q --format docker-archive -o "$dir/kind/images/pause.tar" "$PAUSE_IMAGE"

  tar --numeric-owner -C "$dir" -c . | podman import -q \
    --change 'ENV container=docker' --change 'STOPSIGNAL SIGRTMIN+3' \
    --change 'ENTRYPOINT ["/usr/local/bin/entrypoint", "/sbin/init"]' - "$ref" >/dev/null
  rm -rf "$dir"
  log "node image $ref built in $(( SECONDS - t0 ))s"
}

# ------------------------------------------------------------------ cluster
cluster_config() { # NODE-IMAGE
  cat <<EOF
# The edge-mpc e2e kind cluster (written by e2e/kind/kind.sh).
kind: Cluster
apiVersion: kind.x-k8s.io/v1alpha4
name: $NAME
networking:
  # kindnetd's image would come from a registry; the node image has a bridge CNI config.
  disableDefaultCNI: true
nodes:
- role: control-plane
  image: $1
kubeadmConfigPatches:
- |
  kind: ClusterConfiguration
  imageRepository: $IMAGE_REPO
  etcd:
    local:
      imageTag: $ETCD_VERSION
  dns:
    imageTag: $COREDNS_VERSION
  controllerManager:
    extraArgs:
      # how long a silent node stays Ready (upstream's 50s would make the lost-node test
      # wait longer for nothing), as on the local cluster (kubeadm v1beta3: a map)
      node-monitor-grace-period: "$NODE_MONITOR_GRACE"
- |
  kind: KubeletConfiguration
  # root cannot lower oom_score_adj here (no CAP_SYS_RESOURCE)
  oomScoreAdj: 0
  # a fleet of K UAVs with a master each is 2 K pods (make scale flies 60), as on the
  # local cluster; host-network pods take no pod address
  maxPods: $MAX_PODS
- |
  kind: KubeProxyConfiguration
  oomScoreAdj: 0
EOF
}

running() { KIND get clusters 2>/dev/null | grep -qx "$NAME"; }

write_kubeconfig() {
  mkdir -p "$STATE"
  KIND get kubeconfig --name "$NAME" >"$KCFG.new"
  mv -f "$KCFG.new" "$KCFG"
}

kubectl_() { "$(bin_path kubectl "$K8S_VERSION")" --kubeconfig "$KCFG" "$@"; }

up() {
  ensure_tools
  build_node_image
  # kind's podman provider mounts /lib/modules into the node; this VM's kernel has none.
  [[ -d /lib/modules ]] || mkdir -p /lib/modules
  if running && podman container exists "$(node_name)"; then
    log "kind cluster $NAME: running"
    local has; has="$(podman inspect -f '{{.ImageName}}' "$(node_name)")"
    [[ "$has" == "$(node_image)" ]] \
      || log "its node runs $has; the node image is now $(node_image): '$0 down' and '$0 up' to use it"
    [[ "$(podman inspect -f '{{.State.Running}}' "$(node_name)")" == true ]] \
      || { log "starting its stopped node"; podman start "$(node_name)" >/dev/null; }
  else
    local cfg="$STATE/cluster.yaml" t0=$SECONDS
    cluster_config "$(node_image)" >"$cfg"
    log "creating kind cluster $NAME"
    KIND create cluster --config "$cfg" --kubeconfig "$STATE/kind-kubeconfig" \
      --wait "${UP_TIMEOUT}s" >&2 || die "kind create cluster failed (see above; 'podman logs $(node_name)')"
    log "created in $(( SECONDS - t0 ))s"
  fi
  write_kubeconfig
  local i
  for (( i = 0; i < UP_TIMEOUT; i++ )); do
    kubectl_ wait --for=condition=Ready node --all --timeout=1s >/dev/null 2>&1 \
      && kubectl_ -n kube-system get serviceaccount default >/dev/null 2>&1 && break
    sleep 1
  done
  (( i < UP_TIMEOUT )) || die "the node did not become Ready in ${UP_TIMEOUT}s"
  kubectl_ -n kube-system rollout status deployment/coredns --timeout="${UP_TIMEOUT}s" >&2
  log "kind cluster $NAME is up; node $(node_name) at $(node_address)"
  printf '%s\n' "$KCFG"
}

node_address() { podman inspect -f '{{range .NetworkSettings.Networks}}{{.IPAddress}}{{end}}' "$(node_name)"; }

down() {
  if [[ -x "$(bin_path kind "$KIND_VERSION")" ]] && running; then
    log "deleting kind cluster $NAME"
    KIND delete cluster --name "$NAME" >&2
  else
    log "kind cluster $NAME: not running"
  fi
  rm -f "$KCFG"
}

load() {
  running || die "kind cluster $NAME is not running (run '$0 up' first)"
  local f
  for f in "$@"; do
    [[ -f "$f" ]] || die "no such image archive: $f"
    log "loading $f into kind cluster $NAME"
    KIND load image-archive --name "$NAME" "$f" >&2
  done
}

restart() { # kubelet|containerd
  case "$1" in
    kubelet|containerd) ;;
    *) die "restart: $1 is not a node unit this script restarts (kubelet, containerd)" ;;
  esac
  log "restarting $1 in node $(node_name)"
  podman exec "$(node_name)" systemctl restart "$1.service"
}

# ------------------------------------------------------------------ a second node
# The tests that lose a node and migrate between nodes add one and take it away, as they
# do on the local cluster (cluster.sh add-node). Named like the local cluster's second
# node (<first node>-n2), with the second share of the pod subnet and a route to each
# node's share through the other node's address (what kindnetd would do).
N2_POD_CIDR=10.244.1.0/24

n2_name() { printf '%s-n2\n' "$(node_name)"; }
addr_of() { podman inspect -f '{{range .NetworkSettings.Networks}}{{.IPAddress}}{{end}}' "$1"; }

add_node() {
  running || die "kind cluster $NAME is not running (run '$0 up' first)"
  local n2 first ip1 ip2 vol i
  n2="$(n2_name)"; first="$(node_name)"
  podman container exists "$n2" && die "the second node $n2 exists (run '$0 remove-node' first)"
  [[ -f "$KCFG" ]] || write_kubeconfig
  log "adding node $n2"
  # Labelled as kind labels its nodes, so kind load and kind delete cluster include it.
  vol="$(podman volume create --label "$n2=true")"
  podman run --name "$n2" --hostname "$n2" --label io.x-k8s.kind.role=worker \
    --label "io.x-k8s.kind.cluster=$NAME" --privileged --tmpfs /tmp --tmpfs /run \
    --volume "$vol:/var:suid,exec,dev" --volume /lib/modules:/lib/modules:ro \
    --detach --tty --net kind -e container=podman --cgroupns=private \
    "$(podman inspect -f '{{.ImageName}}' "$first")" >/dev/null
  for (( i = 0; i < 120; i++ )); do
    podman exec "$n2" systemctl is-active -q edge-mpc-images.service 2>/dev/null && break
    sleep 1
  done
  (( i < 120 )) || die "the second node's containerd and images did not come up in 120s"
  ip1="$(addr_of "$first")"; ip2="$(addr_of "$n2")"
  podman exec "$n2" sed -i "s|$POD_CIDR|$N2_POD_CIDR|" /etc/cni/net.d/10-edge-mpc.conflist
  podman exec "$first" ip route replace "$N2_POD_CIDR" via "$ip2"
  podman exec "$n2" ip route replace "$POD_CIDR" via "$ip1"
  podman exec -i "$n2" sh -c 'cat >/kind/kubeadm.conf' <<EOF
apiVersion: kubeadm.k8s.io/v1beta4
kind: JoinConfiguration
nodeRegistration:
  criSocket: unix:///run/containerd/containerd.sock
  kubeletExtraArgs:
  - name: node-ip
    value: "$ip2"
  - name: provider-id
    value: "kind://podman/$NAME/$n2"
discovery:
  bootstrapToken:
    apiServerEndpoint: "$ip1:6443"
    token: abcdef.0123456789abcdef
    unsafeSkipCAVerification: true
skipPhases:
- preflight
EOF
  # The project's images, as the first node has them (loaded before, from the same cache).
  local f
  for f in "$EDGE_MPC_CACHE"/images/*.oci.tar; do
    [[ -f "$f" ]] || continue
    KIND load image-archive --name "$NAME" --nodes "$n2" "$f" >/dev/null 2>&1 \
      || die "kind load image-archive --nodes $n2 $f failed"
  done
  podman exec "$n2" kubeadm join --config /kind/kubeadm.conf >"$STATE/n2-join.log" 2>&1 \
    || { tail -n 20 "$STATE/n2-join.log" >&2; die "kubeadm join of $n2 failed (log: $STATE/n2-join.log)"; }
  # kubectl wait fails at once on a node its kubelet has not registered yet.
  for (( i = 0; i < UP_TIMEOUT; i++ )); do
    kubectl_ wait --for=condition=Ready "node/$n2" --timeout=1s >/dev/null 2>&1 && break
    sleep 1
  done
  (( i < UP_TIMEOUT )) || die "the second node $n2 did not become Ready in ${UP_TIMEOUT}s"
  log "second node $n2 Ready at $ip2"
}

lose_node() {
  local n2; n2="$(n2_name)"
  podman container exists "$n2" || die "there is no second node (run '$0 add-node')"
  podman kill "$n2" >/dev/null
  log "second node $n2 lost: its container killed (kubelet, containerd and pods with it)"
}

remove_node() {
  local n2; n2="$(n2_name)"
  if [[ -f "$KCFG" ]] && running; then
    kubectl_ delete node "$n2" --ignore-not-found --wait=false >/dev/null 2>&1 || true
  fi
  if podman container exists "$n2"; then
    podman rm -f -v "$n2" >/dev/null
    podman volume ls -q --filter "label=$n2" | xargs -r podman volume rm -f >/dev/null
    log "second node $n2 removed"
  fi
  if podman container exists "$(node_name)"; then
    podman exec "$(node_name)" ip route del "$N2_POD_CIDR" 2>/dev/null || true
  fi
}

main() {
  local cmd="${1:-}"; shift || true
  case "$cmd" in
    up) up ;;
    down) down ;;
    build) ensure_tools; build_node_image ;;
    kubeconfig)
      if ! running || [[ ! -f "$KCFG" ]]; then die "kind cluster $NAME is not running"; fi
      printf '%s\n' "$KCFG" ;;
    load) [[ $# -ge 1 ]] || die "usage: $0 load FILE..."; load "$@" ;;
    restart) [[ $# -eq 1 ]] || die "usage: $0 restart kubelet|containerd"; restart "$1" ;;
    node) node_name ;;
    add-node) add_node ;;
    lose-node) lose_node ;;
    remove-node) remove_node ;;
    node-pid) podman inspect -f '{{.State.Pid}}' "$(node_name)" ;;
    node-pids)
      podman ps -q --filter "label=io.x-k8s.kind.cluster=$NAME" \
        | xargs -r podman inspect -f '{{.State.Pid}}' ;;
    kind) KIND "$@" ;;
    -h|--help|help) sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//' ;;
    *) sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//' >&2; exit 2 ;;
  esac
}

main "$@"
