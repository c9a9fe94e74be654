#!/usr/bin/env bash
# Build the qnav container image from nothing (no registry is reachable).
# One image for every service: they differ only in their command.
#
#   sudo deploy/build-image.sh [TAG]                 (default qnav:latest: the robot's services, no extras)
#   sudo QNAV_EXTRAS=viz,lab deploy/build-image.sh qnav:full   (with rerun, matplotlib and cma)
#
# Three stages, each cached:
#   1. qnav-base:SUITE, a minimal Debian root (debootstrap: python3, venv,
#      openssl) imported with `docker import`; made once, kept until removed;
#   2. the locked dependencies from uv.lock (pip install --require-hashes):
#      a docker layer rebuilt only when uv.lock or QNAV_EXTRAS change;
#   3. qnav itself (a wheel), the scenarios and the deploy files: the layer a
#      code change rebuilds (deploy/Dockerfile).
#
# Needs root, debootstrap (installed if missing), docker and network access
# to Debian's archive and to PyPI (the build's network is the host's).
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
TAG=${1:-qnav:latest}
SUITE=${QNAV_DEBIAN_SUITE:-bookworm}           # its python3 is 3.11
MIRROR=${QNAV_DEBIAN_MIRROR:-http://deb.debian.org/debian}
BASE=qnav-base:$SUITE
EXTRAS=${QNAV_EXTRAS:-}

command -v uv >/dev/null || pip install -q uv

work=$(mktemp -d /tmp/qnav-image.XXXXXX)
cleanup() {
  for m in proc sys dev; do umount "$work/root/$m" 2>/dev/null || true; done
  rm -rf "$work"
}
trap cleanup EXIT

if docker image inspect "$BASE" >/dev/null 2>&1; then
  echo "== $BASE: cached (docker rmi $BASE to make it again)"
else
  command -v debootstrap >/dev/null || { apt-get update -qq && apt-get install -y -qq debootstrap; }
  echo "== debootstrap $SUITE into $work/root"
  debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates,openssl "$SUITE" "$work/root" "$MIRROR" \
    >"$work/debootstrap.log" 2>&1 || { tail -20 "$work/debootstrap.log"; exit 1; }
  # a smaller image: no apt caches, docs or locales
  rm -rf "$work/root/var/cache/apt/archives/"*.deb "$work/root/var/lib/apt/lists/"* \
         "$work/root/usr/share/doc" "$work/root/usr/share/man" "$work/root/usr/share/locale"
  : > "$work/root/etc/resolv.conf"
  echo "== docker import $BASE"
  tar -C "$work/root" -c . | docker import - "$BASE" >/dev/null
  rm -rf "$work/root"
fi

echo "== the build context: the locked dependencies${EXTRAS:+ (extras $EXTRAS)}, the qnav wheel, scenarios, deploy files"
ctx="$work/ctx"
mkdir -p "$ctx/wheel" "$ctx/opt/deploy/robot" "$ctx/opt/deploy/offboard"
extra_args=()
IFS=, read -ra xs <<< "$EXTRAS"
for x in "${xs[@]}"; do [ -n "$x" ] && extra_args+=(--extra "$x"); done
(cd "$ROOT" && uv export --frozen --no-header --no-dev --no-emit-project "${extra_args[@]}" --format requirements.txt \
   -o "$ctx/requirements.txt" >/dev/null)
(cd "$ROOT" && uv build --wheel -o "$ctx/wheel" >/dev/null)
HOST_CA=${SSL_CERT_FILE:-/etc/ssl/certs/ca-certificates.crt}
[ -f "$HOST_CA" ] && cp "$HOST_CA" "$ctx/host-ca.crt" || : > "$ctx/host-ca.crt"
cp -r "$ROOT/sim/scenarios" "$ctx/opt/scenarios"
# what docker-compose.yml runs besides qnav: the certificates made at start, the routers' configurations
cp "$ROOT/deploy/make-certs.sh" "$ctx/opt/deploy/"
cp "$ROOT/deploy/robot/router.json5" "$ctx/opt/deploy/robot/"
cp "$ROOT/deploy/offboard/router.json5" "$ctx/opt/deploy/offboard/"
# the same bytes give the same layer: fixed times, so only a changed file rebuilds its stage
find "$ctx" -exec touch -h -d @0 {} +

echo "== docker build $TAG"
docker build --network host -q -f "$ROOT/deploy/Dockerfile" --build-arg "BASE=$BASE" -t "$TAG" "$ctx" >/dev/null
docker image ls "$TAG"
