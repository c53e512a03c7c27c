# shellcheck shell=bash
# Builds images from a static binary and a Containerfile, without a Docker engine or a
# registry. Sourced by scripts/images.sh and controller-image/build-image.sh.

: "${EDGE_MPC_CACHE:=/var/cache/edge-mpc}"
IMAGE_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
BUILDAH=(buildah --root "$EDGE_MPC_CACHE/buildah/root" --runroot "$EDGE_MPC_CACHE/buildah/run" --storage-driver vfs)

image_log() { printf '[images %s] %s\n' "$(date +%H:%M:%S)" "$*" >&2; }
image_die() { image_log "ERROR: $*"; exit 1; }

# static_binary PACKAGE BIN: builds a statically linked binary (the `image` profile:
# release without LTO), prints its path.
static_binary() {
  local target_dir="${CARGO_TARGET_DIR:-$IMAGE_ROOT/target}/static"
  image_log "building static $2"
  RUSTFLAGS="-C target-feature=+crt-static" cargo build --profile image --locked -q \
    --manifest-path "$IMAGE_ROOT/Cargo.toml" -p "$1" --bin "$2" --target x86_64-unknown-linux-gnu \
    --target-dir "$target_dir" >&2
  local bin="$target_dir/x86_64-unknown-linux-gnu/image/$2"
  if ! ldd "$bin" 2>&1 | grep -Eq 'not a dynamic executable|statically linked'; then
    image_die "$bin is dynamically linked: $(ldd "$bin" 2>&1 | tr '\n' ' ')"
  fi
  printf '%s\n' "$bin"
}

# build_image REF CONTAINERFILE BINARY ARCHIVE: stages BINARY next to CONTAINERFILE,
# builds REF and writes it to ARCHIVE as an OCI archive.
build_image() {
  local ref="$1" containerfile="$2" bin="$3" archive="$4" ctx
  command -v buildah >/dev/null || { image_log "installing buildah"; apt-get install -y -qq buildah >/dev/null; }
  ctx="$(mktemp -d)"
  cp "$containerfile" "$ctx/Containerfile"
  install -m 0755 "$bin" "$ctx/"
  "${BUILDAH[@]}" bud --isolation chroot -q -f "$ctx/Containerfile" -t "$ref" "$ctx" >/dev/null
  mkdir -p "$(dirname "$archive")"
  rm -f "$archive"
  "${BUILDAH[@]}" push -q "$ref" "oci-archive:$archive:$ref" >/dev/null
  rm -rf "$ctx"
  image_log "built $ref -> $archive"
}
