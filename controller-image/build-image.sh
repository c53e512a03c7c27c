#!/usr/bin/env bash
# Builds the controller image from a static binary, offline, and writes it as an OCI archive.
#
#   controller-image/build-image.sh OUT.tar [IMAGE]    (default image localhost/edge-mpc/controller:0.1.0)
#
# The Containerfile takes the prebuilt binary from its build context, so the same file
# builds with `docker build` for users with a registry. scripts/images.sh builds all images.
set -euo pipefail
out=${1:?usage: build-image.sh OUT.tar [IMAGE]}
image=${2:-localhost/edge-mpc/controller:0.1.0}
here=$(cd "$(dirname "$0")" && pwd)
# shellcheck source=scripts/lib-image.sh
source "$here/../scripts/lib-image.sh"
build_image "$image" "$here/Containerfile" "$(static_binary edge-mpc-controller edge-mpc-controller)" "$out"
