#!/usr/bin/env bash
# Make the images' Python base locally, from Debian packages, for a Docker host that cannot pull from a
# registry (no Docker Hub). Needs root, debootstrap and a running Docker daemon (scripts/docker-host.sh).
#
#   scripts/make-bases.sh [TAG]        # default TAG: local/python:3.13-trixie
#
# Debian 13 (trixie) minbase with python3 (3.13), python3-venv and ca-certificates, imported with
# `docker import`. No Debian release packages Python 3.12, so the local base is 3.13; vlacell supports both
# (the official image, python:3.12-slim-bookworm, stays the default). Build the cell on it with
#
#   VLACELL_PYTHON_IMAGE=local/python:3.13-trixie docker compose -f deploy/compose.yaml build
#
# An existing TAG is kept (delete it with `docker rmi TAG` to remake it).
set -euo pipefail

TAG=${1:-local/python:3.13-trixie}
MIRROR=${DEBIAN_MIRROR:-http://deb.debian.org/debian}
say() { echo "make-bases: $*" >&2; }

if docker image inspect "$TAG" >/dev/null 2>&1; then
  say "$TAG exists"
  exit 0
fi
command -v debootstrap >/dev/null || {
  apt-get update -q >/dev/null
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends debootstrap >/dev/null
}
root=$(mktemp -d)
trap 'rm -rf "$root"' EXIT
say "debootstrap trixie into $root"
debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates trixie "$root" "$MIRROR" \
  >"$root.log" 2>&1 || { tail -n 20 "$root.log" >&2; exit 1; }
rm -f "$root.log"
chroot "$root" apt-get clean
rm -rf "$root"/var/lib/apt/lists/* "$root"/var/cache/apt/*.bin "$root"/var/log/*.log "$root"/tmp/*
# the Dockerfile calls `python`, as in the official images
ln -sf python3 "$root/usr/bin/python"
tar --numeric-owner -C "$root" -c . | docker import \
  -c 'ENV LANG=C.UTF-8' \
  -c 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
  -c 'CMD ["python3"]' \
  -m "vlacell: Debian 13 minbase + python3 (scripts/make-bases.sh)" - "$TAG" >/dev/null
say "made $TAG ($(docker image inspect -f '{{.Size}}' "$TAG" | awk '{printf "%.0f MB", $1/1e6}'), $(docker run --rm "$TAG" python3 --version))"
