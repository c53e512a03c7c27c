# shellcheck shell=bash
# Versions and paths shared by build.sh and cluster.sh. Sourced, not executed.

K8S_VERSION="${K8S_VERSION:-v1.34.4}"
ETCD_VERSION="${ETCD_VERSION:-v3.6.17}"
CRICTL_VERSION="${CRICTL_VERSION:-v1.34.0}"
PAUSE_VERSION="${PAUSE_VERSION:-0.1.0}"

EDGE_MPC_CACHE="${EDGE_MPC_CACHE:-/var/cache/edge-mpc}"
EDGE_MPC_CLUSTER_STATE="${EDGE_MPC_CLUSTER_STATE:-/var/lib/edge-mpc/cluster}"

# Kubernetes components built by build.sh. kube-proxy routes ClusterIP services,
# among them kubernetes.default, which in-cluster clients such as the operator's
# Deployment use to reach the API server.
K8S_COMPONENTS=(kube-apiserver kube-controller-manager kube-scheduler kubelet kube-proxy kubectl)

# bin_path COMPONENT VERSION -> path of the cached binary
bin_path() {
  printf '%s/bin/%s-%s/%s\n' "$EDGE_MPC_CACHE" "$1" "$2" "$1"
}
