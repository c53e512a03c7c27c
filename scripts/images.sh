#!/usr/bin/env bash
# Builds the project's images without a Docker engine or a registry and, unless told
# not to, imports them into the local e2e cluster's containerd.
#
#   scripts/images.sh              build all images, load them into the cluster KUBECONFIG
#                                  names (scripts/load-images.sh: kind loads them; microk8s
#                                  and others are told how), or without KUBECONFIG import
#                                  them into the local cluster (e2e/cluster)
#   scripts/images.sh --no-import  build only
# Prints the OCI archive paths.
#
# Images (never tagged latest; pods use imagePullPolicy IfNotPresent):
#   localhost/edge-mpc/operator:$VERSION     operator/Containerfile
#   localhost/edge-mpc/controller:$VERSION   controller-image/Containerfile
#   localhost/edge-mpc/rosmaster:$VERSION    images/rosmaster/Containerfile
# On kind:      kind load image-archive FILE    (scripts/load-images.sh does it)
# On microk8s:  microk8s ctr image import FILE  (on the node)
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck source=scripts/lib-image.sh
source "$ROOT/scripts/lib-image.sh"
VERSION="${EDGE_MPC_IMAGE_VERSION:-0.1.0}"
OUT="${EDGE_MPC_IMAGE_DIR:-$EDGE_MPC_CACHE/images}"
import=1
[[ "${1:-}" == "--no-import" ]] && import=0

archives=()
build_image "localhost/edge-mpc/operator:$VERSION" "$ROOT/operator/Containerfile" \
  "$(static_binary edge-mpc-operator edge-mpc-operator)" "$OUT/operator-$VERSION.oci.tar"
archives+=("$OUT/operator-$VERSION.oci.tar")
build_image "localhost/edge-mpc/controller:$VERSION" "$ROOT/controller-image/Containerfile" \
  "$(static_binary edge-mpc-controller edge-mpc-controller)" "$OUT/controller-$VERSION.oci.tar"
archives+=("$OUT/controller-$VERSION.oci.tar")
archives+=("$("$ROOT/images/rosmaster/build.sh")")

if (( import )); then
  "$ROOT/scripts/load-images.sh" "${archives[@]}" >&2
fi
printf '%s\n' "${archives[@]}"
