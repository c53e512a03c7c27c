# shellcheck shell=bash
# Versions and paths shared by build.sh and cluster.sh. Sourced, not executed.

K8S_VERSION="${K8S_VERSION:-v1.34.4}"
ETCD_VERSION="${ETCD_VERSION:-v3.6.17}"
CRICTL_VERSION="${CRICTL_VERSION:-v1.34.0}"
PAUSE_VERSION="${PAUSE_VERSION:-0.1.0}"
# Cluster DNS (the kube-dns Service); needs Go >= 1.26 (CoreDNS supports the last two Go releases).
COREDNS_VERSION="${COREDNS_VERSION:-v1.15.0}"
# The plugins build.sh compiles in (directive names of CoreDNS's plugin.cfg): those of the
# cluster's Corefile (cluster.sh) and the usual ones for changing or debugging it.
COREDNS_PLUGINS=(root metadata cancel timeouts reload nsid bufsize bind debug ready health
                 prometheus errors log local any chaos loadbalance rewrite autopath acl cache
                 header minimal template hosts k8s_external kubernetes file loop forward whoami
                 dnstap transfer)

# The kind CLI (e2e/kind): v0.33 still boots nodes on cgroup v1, as this machine has.
KIND_VERSION="${KIND_VERSION:-v0.33.0}"
# What the kind node image needs besides K8S_COMPONENTS: kubeadm brings the node up.
KIND_K8S_COMPONENTS=(kubeadm)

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
