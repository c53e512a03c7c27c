#!/usr/bin/env bash
# Builds the controller's static binary, stages the build context, builds the image
# with buildah and writes it as an OCI archive.
#
#   controller-image/build-image.sh OUT.tar [IMAGE]
#
# IMAGE defaults to localhost/edge-mpc/controller:0.1.0. Needs buildah (apt-get install
# -y buildah). CARGO_TARGET_DIR is honoured (default: target-ctl at the repo root).
set -euo pipefail

out=${1:?usage: build-image.sh OUT.tar [IMAGE]}
image=${2:-localhost/edge-mpc/controller:0.1.0}
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/.." && pwd)
target=x86_64-unknown-linux-gnu
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$root/target-ctl}

# No musl target here: glibc, statically linked. The binary makes no NSS lookups
# (it resolves host names itself), so static glibc is safe.
(cd "$root" && RUSTFLAGS='-C target-feature=+crt-static' \
    cargo build --release --locked --target "$target" -p edge-mpc-controller --bin edge-mpc-controller)
bin=$CARGO_TARGET_DIR/$target/release/edge-mpc-controller
# ldd says "not a dynamic executable" (static) or "statically linked" (static-pie).
if ! ldd "$bin" 2>&1 | grep -Eq 'not a dynamic executable|statically linked'; then
    echo "build-image.sh: $bin is dynamically linked:" >&2
    ldd "$bin" >&2 || true
    exit 1
fi

context=$(mktemp -d)
trap 'rm -rf "$context"' EXIT
cp "$here/Containerfile" "$context/Containerfile"
install -m 0755 "$bin" "$context/edge-mpc-controller"

command -v buildah >/dev/null || { echo "build-image.sh: buildah is missing (apt-get install -y buildah)" >&2; exit 1; }
storage=(--storage-driver vfs)
buildah "${storage[@]}" bud --isolation chroot -f "$context/Containerfile" -t "$image" "$context"
mkdir -p "$(dirname "$out")"
rm -f "$out"
buildah "${storage[@]}" push "$image" "oci-archive:$out:$image"
echo "build-image.sh: $image written to $out"
