#!/usr/bin/env bash
# Builds the ROS master image localhost/edge-mpc/rosmaster:<version> without a
# Docker engine or a registry and writes it as an OCI archive.
#
#   images/rosmaster/build.sh          build (cached) and print the archive path
#
# 1. mmdebstrap makes a minimal Debian root filesystem tarball with
#    python3-rosmaster and python3-rosgraph, cached by a hash of the package set,
#    suite, mirrors and hooks under ${EDGE_MPC_CACHE:-/var/cache/edge-mpc}/rootfs/.
# 2. buildah builds Containerfile (FROM scratch + ADD rootfs.tar /) and pushes it
#    to ${EDGE_MPC_CACHE}/images/rosmaster-<version>.oci.tar.
# Import into the e2e cluster with: e2e/cluster/cluster.sh import-image FILE
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
VERSION="${ROSMASTER_IMAGE_VERSION:-0.1.0}"
IMAGE="localhost/edge-mpc/rosmaster:$VERSION"
CACHE="${EDGE_MPC_CACHE:-/var/cache/edge-mpc}"
SUITE="${EDGE_MPC_DEBIAN_SUITE:-bookworm}"
MIRROR="${EDGE_MPC_DEBIAN_MIRROR:-http://deb.debian.org/debian}"
SECURITY_MIRROR="${EDGE_MPC_DEBIAN_SECURITY_MIRROR:-http://deb.debian.org/debian-security}"
PACKAGES=(python3-rosmaster python3-rosgraph)
ROOTFS_RECIPE=2   # bump when the mmdebstrap options below change
BUILDAH=(buildah --root "$CACHE/buildah/root" --runroot "$CACHE/buildah/run" --storage-driver vfs)

log() { printf '[rosmaster-image %s] %s\n' "$(date +%H:%M:%S)" "$*" >&2; }
die() { log "ERROR: $*"; exit 1; }

[[ $EUID -eq 0 ]] || die "run as root (mmdebstrap and buildah need it here)"

need=()
command -v mmdebstrap >/dev/null || need+=(mmdebstrap)
command -v buildah >/dev/null || need+=(buildah)
if (( ${#need[@]} )); then
  log "installing ${need[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get install -y -q --no-install-recommends "${need[@]}" >&2 \
    || { apt-get update -q >&2 && apt-get install -y -q --no-install-recommends "${need[@]}" >&2; } \
    || die "cannot install ${need[*]}"
fi

SOURCES=("deb $MIRROR $SUITE main" "deb $MIRROR $SUITE-updates main" "deb $SECURITY_MIRROR $SUITE-security main")
# Keep the image small and the root filesystem usable read-only.
# shellcheck disable=SC2016 # the hooks' $1 is expanded by mmdebstrap, not here
MMDEBSTRAP_OPTS=(
  --variant=essential
  --include="$(IFS=,; echo "${PACKAGES[*]}")"
  --dpkgopt='path-exclude=/usr/share/doc/*'
  --dpkgopt='path-exclude=/usr/share/man/*'
  --dpkgopt='path-exclude=/usr/share/locale/*'
  --dpkgopt='path-exclude=/usr/share/info/*'
  --customize-hook='mkdir -p "$1/ros-home" && chmod 1777 "$1/ros-home"'
  --customize-hook='rm -rf "$1"/var/cache/apt/* "$1"/var/lib/apt/lists/* "$1"/var/log/*.log'
)
key="$(printf '%s\n' "$ROOTFS_RECIPE" "$SUITE" "${SOURCES[@]}" "${MMDEBSTRAP_OPTS[@]}" | sha256sum | cut -c1-16)"
ROOTFS="$CACHE/rootfs/rosmaster-$SUITE-$key.tar"

if [[ -f "$ROOTFS" ]]; then
  log "root filesystem cached: $ROOTFS"
else
  log "building the root filesystem with mmdebstrap ($SUITE: ${PACKAGES[*]})"
  mkdir -p "$(dirname "$ROOTFS")"
  tmp="${ROOTFS%.tar}.tmp.tar"   # mmdebstrap picks the output format from the name
  rm -rf "$tmp"
  mmdebstrap --format=tar "${MMDEBSTRAP_OPTS[@]}" "$SUITE" "$tmp" "${SOURCES[@]}" >&2 \
    || { rm -rf "$tmp"; die "mmdebstrap failed"; }
  mv "$tmp" "$ROOTFS"
  log "root filesystem: $ROOTFS ($(du -h "$ROOTFS" | cut -f1))"
fi

ikey="$(sha256sum <"$HERE/Containerfile" | cut -c1-8)-$key"
OUT="$CACHE/images/rosmaster-$VERSION.oci.tar"
STAMP="$OUT.key"
if [[ -f "$OUT" && -f "$STAMP" && "$(<"$STAMP")" == "$ikey" ]]; then
  log "image archive cached: $OUT"
  printf '%s\n' "$OUT"; exit 0
fi

CTX="$CACHE/images/rosmaster-context"
rm -rf "$CTX"; mkdir -p "$CTX"
cp "$HERE/Containerfile" "$CTX/Containerfile"
ln "$ROOTFS" "$CTX/rootfs.tar" 2>/dev/null || cp "$ROOTFS" "$CTX/rootfs.tar"
log "building $IMAGE with buildah (context: $CTX)"
"${BUILDAH[@]}" bud -q --isolation chroot -t "$IMAGE" "$CTX" >&2
rm -f "$OUT.tmp"
"${BUILDAH[@]}" push -q "$IMAGE" "oci-archive:$OUT.tmp:$IMAGE" >&2
mv "$OUT.tmp" "$OUT"
printf '%s\n' "$ikey" >"$STAMP"
log "image archive: $OUT ($(du -h "$OUT" | cut -f1))"
printf '%s\n' "$OUT"
