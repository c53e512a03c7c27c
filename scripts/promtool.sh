#!/usr/bin/env bash
# Prints the path of a working promtool (Prometheus' rule checker and rule unit tester,
# run by operator/tests/monitoring.rs on deploy/monitoring/):
#   1. $EDGE_MPC_PROMTOOL, if set;
#   2. else `promtool` on PATH;
#   3. else the one of Debian's package `prometheus`, unpacked (not installed: installing
#      it would start a Prometheus service) and cached by version:
#        ${EDGE_MPC_CACHE:-/var/cache/edge-mpc}/promtool-<version>/usr/bin/promtool
#      On a miss it is fetched with `apt-get download` and unpacked with `dpkg-deb -x` in
#      a temporary directory, then moved into place at once. Safe to rerun.
#
#   scripts/promtool.sh      the path on stdout, what it does on stderr
set -euo pipefail

# The package's Debian version (bookworm); the cache is keyed by its upstream part.
PROMTOOL_DEB_VERSION="2.42.0+ds-5+deb12u1"
PROMTOOL_VERSION="${PROMTOOL_DEB_VERSION%%+*}"

: "${EDGE_MPC_CACHE:=/var/cache/edge-mpc}"
DEST="$EDGE_MPC_CACHE/promtool-$PROMTOOL_VERSION"
BIN="$DEST/usr/bin/promtool"

log() { printf '[promtool %s] %s\n' "$(date +%H:%M:%S)" "$*" >&2; }
die() { log "ERROR: $*"; exit 1; }

# works PATH: PATH is a promtool that runs.
works() { [[ -x "$1" ]] && "$1" --version >/dev/null 2>&1; }

if [[ -n "${EDGE_MPC_PROMTOOL:-}" ]]; then
  if ! given="$(command -v "$EDGE_MPC_PROMTOOL")" || ! works "$given"; then
    die "EDGE_MPC_PROMTOOL=$EDGE_MPC_PROMTOOL does not run"
  fi
  printf '%s\n' "$given"
  exit 0
fi
if on_path="$(command -v promtool)" && works "$on_path"; then
  printf '%s\n' "$on_path"
  exit 0
fi
if works "$BIN"; then
  printf '%s\n' "$BIN"
  exit 0
fi

command -v apt-get >/dev/null || die "no promtool on PATH and no apt-get to fetch Debian's prometheus $PROMTOOL_DEB_VERSION"
command -v dpkg-deb >/dev/null || die "no dpkg-deb to unpack Debian's prometheus package"
mkdir -p "$EDGE_MPC_CACHE"
# On the cache's file system, so that the final mv is a rename.
tmp="$(mktemp -d "$EDGE_MPC_CACHE/.promtool-$PROMTOOL_VERSION.XXXXXX")"
trap 'rm -rf "$tmp"' EXIT
mkdir "$tmp/deb"
# apt downloads as its sandbox user when it can write there.
if [[ $EUID -eq 0 ]] && id _apt >/dev/null 2>&1; then chmod 0755 "$tmp" && chown _apt "$tmp/deb"; fi
log "fetching prometheus $PROMTOOL_DEB_VERSION (apt-get download) for its promtool"
(cd "$tmp/deb" && apt-get download -qq "prometheus=$PROMTOOL_DEB_VERSION" >&2) ||
  die "apt-get download prometheus=$PROMTOOL_DEB_VERSION failed (run apt-get update; is Debian bookworm in the sources?)"
dpkg-deb -x "$tmp"/deb/prometheus_*.deb "$tmp/unpacked"
mkdir -p "$tmp/stage/usr/bin"
mv "$tmp/unpacked/usr/bin/promtool" "$tmp/stage/usr/bin/promtool"
version="$("$tmp/stage/usr/bin/promtool" --version 2>&1)" || die "the unpacked promtool does not run: $version"
[[ "$version" == *"version $PROMTOOL_VERSION"* ]] || die "the unpacked promtool is not version $PROMTOOL_VERSION: $version"
date -u +%FT%TZ >"$tmp/stage/.complete"
# A broken copy goes; another run may have put a good one in place meanwhile: it stays.
if [[ -e "$DEST" ]] && ! works "$BIN"; then rm -rf "$DEST"; fi
if ! mv -T "$tmp/stage" "$DEST" 2>/dev/null; then
  works "$BIN" || die "cannot move promtool into $DEST"
fi
log "cached promtool $PROMTOOL_VERSION -> $BIN"
printf '%s\n' "$BIN"
