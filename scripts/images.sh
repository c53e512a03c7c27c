#!/usr/bin/env bash
# Builds the project's images without a Docker engine or a registry and, unless told
# not to, imports them into the local e2e cluster's containerd.
#
#   scripts/images.sh              build all images, import them into e2e/cluster
#   scripts/images.sh --no-import  build only; print the OCI archive paths
#
# Images (never tagged latest; pods use imagePullPolicy IfNotPresent):
#   localhost/edge-mpc/operator:$VERSION     operator/Containerfile
#   localhost/edge-mpc/controller:$VERSION   controller-image/Containerfile
#   localhost/edge-mpc/rosmaster:$VERSION    images/rosmaster/Containerfile
# On kind:      kind load image-archive FILE
# On microk8s:  microk8s ctr image import FILE
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VERSION="${EDGE_MPC_IMAGE_VERSION:-0.1.0}"
CACHE="${EDGE_MPC_CACHE:-/var/cache/edge-mpc}"
OUT="${EDGE_MPC_IMAGE_DIR:-$CACHE/images}"
BUILDAH=(buildah --root "$CACHE/buildah/root" --runroot "$CACHE/buildah/run" --storage-driver vfs)
import=1
[[ "${1:-}" == "--no-import" ]] && import=0

log() { printf '[images %s] %s\n' "$(date +%H:%M:%S)" "$*" >&2; }
die() { log "ERROR: $*"; exit 1; }

command -v buildah >/dev/null || { log "installing buildah"; apt-get install -y -qq buildah >/dev/null; }
mkdir -p "$OUT"

# static_binary PACKAGE BIN: builds a statically linked release binary, prints its path.
static_binary() {
  local target_dir="${CARGO_TARGET_DIR:-$ROOT/target}"
  log "building static $2"
  RUSTFLAGS="-C target-feature=+crt-static" cargo build --release --locked -q \
    --manifest-path "$ROOT/Cargo.toml" -p "$1" --bin "$2" --target x86_64-unknown-linux-gnu \
    --target-dir "$target_dir/static" >&2
  local bin="$target_dir/static/x86_64-unknown-linux-gnu/release/$2"
  if ldd "$bin" >/dev/null 2>&1; then die "$bin is dynamically linked"; fi
  printf '%s\n' "$bin"
}

# image NAME CONTAINERFILE BINARY: stages BINARY, builds, writes $OUT/NAME-$VERSION.oci.tar.
image() {
  local name="$1" containerfile="$2" bin="$3" ctx archive ref
  ctx="$(mktemp -d)"
  trap 'rm -rf "$ctx"' RETURN
  cp "$bin" "$ctx/"
  ref="localhost/edge-mpc/$name:$VERSION"
  archive="$OUT/$name-$VERSION.oci.tar"
  "${BUILDAH[@]}" bud --isolation chroot -q -f "$containerfile" -t "$ref" "$ctx" >/dev/null
  rm -f "$archive"
  "${BUILDAH[@]}" push -q "$ref" "oci-archive:$archive:$ref" >/dev/null
  log "built $ref -> $archive"
  printf '%s\n' "$archive"
}

archives=()
archives+=("$(image operator "$ROOT/operator/Containerfile" "$(static_binary edge-mpc-operator edge-mpc-operator)")")
if [[ -f "$ROOT/controller-image/Containerfile" ]]; then
  archives+=("$(image controller "$ROOT/controller-image/Containerfile" "$(static_binary edge-mpc-controller edge-mpc-controller)")")
fi
archives+=("$("$ROOT/images/rosmaster/build.sh")")

if (( import )); then
  for a in "${archives[@]}"; do
    "$ROOT/e2e/cluster/cluster.sh" import-image "$a" >&2
  done
fi
printf '%s\n' "${archives[@]}"
