#!/usr/bin/env bash
# Build the qnav container image from nothing (no registry is reachable):
# a minimal Debian root made with debootstrap, a virtual environment with the
# locked dependencies (uv.lock) and qnav itself, imported with `docker import`.
# One image for every service: they differ only in their command.
#
#   sudo deploy/build-image.sh [TAG]        (default qnav:latest)
#
# Needs root, debootstrap (installed if missing), docker and network access
# to Debian's archive and to PyPI.
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
TAG=${1:-qnav:latest}
SUITE=${QNAV_DEBIAN_SUITE:-bookworm}           # its python3 is 3.11
MIRROR=${QNAV_DEBIAN_MIRROR:-http://deb.debian.org/debian}

command -v debootstrap >/dev/null || { apt-get update -qq && apt-get install -y -qq debootstrap; }
command -v uv >/dev/null || pip install -q uv

work=$(mktemp -d /tmp/qnav-image.XXXXXX)
cleanup() {
  for m in proc sys dev; do umount "$work/root/$m" 2>/dev/null || true; done
  rm -rf "$work"
}
trap cleanup EXIT

echo "== debootstrap $SUITE into $work/root"
debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates,openssl "$SUITE" "$work/root" "$MIRROR" >"$work/debootstrap.log" 2>&1 \
  || { tail -20 "$work/debootstrap.log"; exit 1; }
cp /etc/resolv.conf "$work/root/etc/resolv.conf"

echo "== the locked dependencies and qnav"
(cd "$ROOT" && uv export --frozen --no-dev --no-emit-project --format requirements.txt -o "$work/requirements.txt" >/dev/null)
(cd "$ROOT" && uv build --wheel -o "$work/dist" >/dev/null)
cp "$work/requirements.txt" "$work/root/tmp/requirements.txt"
# the build host's CA bundle (a proxy's CA, if any), for pip inside the chroot only
HOST_CA=${SSL_CERT_FILE:-/etc/ssl/certs/ca-certificates.crt}
[ -f "$HOST_CA" ] && cp "$HOST_CA" "$work/root/tmp/host-ca.crt" || : > "$work/root/tmp/host-ca.crt"
cp "$work"/dist/*.whl "$work/root/tmp/"
mkdir -p "$work/root/opt/qnav"
cp -r "$ROOT/sim/scenarios" "$work/root/opt/qnav/scenarios"
# what docker-compose.yml runs besides qnav: the certificates made at start, the routers' configurations
mkdir -p "$work/root/opt/qnav/deploy/robot" "$work/root/opt/qnav/deploy/offboard"
cp "$ROOT/deploy/make-certs.sh" "$work/root/opt/qnav/deploy/"
cp "$ROOT/deploy/robot/router.json5" "$work/root/opt/qnav/deploy/robot/"
cp "$ROOT/deploy/offboard/router.json5" "$work/root/opt/qnav/deploy/offboard/"
for m in proc sys dev; do mount --bind "/$m" "$work/root/$m"; done
chroot "$work/root" /usr/bin/env REQUESTS_CA_BUNDLE=/tmp/host-ca.crt PIP_DISABLE_PIP_VERSION_CHECK=1 /bin/sh -ec '
  [ -s /tmp/host-ca.crt ] || unset REQUESTS_CA_BUNDLE  # Debian pip honours this, not PIP_CERT
  python3 -m venv /opt/qnav/venv
  /opt/qnav/venv/bin/pip install -q --no-cache-dir --require-hashes -r /tmp/requirements.txt
  /opt/qnav/venv/bin/pip install -q --no-cache-dir --no-deps /tmp/*.whl
  rm -f /tmp/*.whl /tmp/requirements.txt /tmp/host-ca.crt
  /opt/qnav/venv/bin/qnav --help >/dev/null
'
for m in proc sys dev; do umount "$work/root/$m"; done
# a smaller image: no apt caches, docs or locales
rm -rf "$work/root/var/cache/apt/archives/"*.deb "$work/root/var/lib/apt/lists/"* \
       "$work/root/usr/share/doc" "$work/root/usr/share/man" "$work/root/usr/share/locale"
: > "$work/root/etc/resolv.conf"

echo "== docker import $TAG"
tar -C "$work/root" -c . | docker import \
  --change 'ENV PATH=/opt/qnav/venv/bin:/usr/local/bin:/usr/bin:/bin' \
  --change 'ENV OPENBLAS_NUM_THREADS=1' \
  --change 'ENV PYTHONUNBUFFERED=1' \
  --change 'WORKDIR /opt/qnav' \
  --change 'ENTRYPOINT ["qnav"]' \
  - "$TAG" >/dev/null
docker image ls "$TAG"
