#!/usr/bin/env bash
# The compose smoke test: build every image, run the twin cell in containers, one episode, stop, report.
#
#   scripts/compose-smoke.sh            # as root; installs what is missing (Docker, Compose v2), starts dockerd
#
# 1. scripts/docker-host.sh: Docker Engine, the Compose v2 and Buildx plugins, a running daemon.
# 2. The bases. With a registry: python:3.12-slim-bookworm and eclipse/zenoh, as a user gets them. Without one
#    (`docker pull` fails): scripts/make-bases.sh's local/python:3.13-trixie and the router built from vlacell
#    (deploy/compose.router.yaml). VLACELL_PYTHON_IMAGE / VLACELL_ROUTER=vlacell|zenoh force a choice.
# 3. pip in the builds trusts VLACELL_BUILD_CA_BUNDLE (default: this host's CA bundle, which trusts whatever
#    proxy the host's own pip goes through).
# 4. Fresh credentials (`vlacell security init --group 10001`) in a temporary directory, images tagged
#    VLACELL_TAG (default `smoke`), compose project `vlacell-smoke`, the CPU override (no GPU needed).
# 5. scripts/compose_smoke.py: build, up, healthy, one episode over the recorder's HTTP port, the MCAP file
#    from the recorder's volume, stop (no SIGKILL allowed), down. Report: out/compose-smoke/ (JSON, Markdown).
#
# Exit status: 0 when every check passed, 1 otherwise. The host's published ports 7447 and 8000-8005 must be
# free. Images are kept (tag VLACELL_TAG), so a second run rebuilds only what changed.
set -euo pipefail
cd "$(dirname "$0")/.."
say() { echo "compose-smoke: $*" >&2; }
start=$(date +%s)

# The images, the build cache and pip's cache mount take about 12 GB (the policy image alone 6 GB).
need_gb=${VLACELL_SMOKE_DISK_GB:-20}
free_gb=$(df -Pk /var/lib | awk 'NR == 2 {printf "%d", $4 / 1048576}')
if [ "$free_gb" -lt "$need_gb" ]; then
  say "FAILED: $free_gb GB free under /var/lib, the smoke test needs $need_gb GB (VLACELL_SMOKE_DISK_GB)"
  exit 1
fi

step=$(date +%s)
scripts/docker-host.sh
say "docker host ready in $(( $(date +%s) - step )) s"
[ -x .venv/bin/python ] || scripts/setup.sh recorder

pullable() {  # pullable IMAGE: present or pulled within 60 s
  docker image inspect "$1" >/dev/null 2>&1 || timeout 60 docker pull -q "$1" >/dev/null 2>&1
}
files=(-f deploy/compose.yaml -f deploy/compose.cpu.yaml)
if [ -z "${VLACELL_PYTHON_IMAGE:-}" ]; then
  if pullable python:3.12-slim-bookworm; then
    export VLACELL_PYTHON_IMAGE=python:3.12-slim-bookworm
  else
    say "no registry: making the local base"
    step=$(date +%s)
    scripts/make-bases.sh local/python:3.13-trixie
    say "local base ready in $(( $(date +%s) - step )) s"
    export VLACELL_PYTHON_IMAGE=local/python:3.13-trixie
  fi
fi
router=${VLACELL_ROUTER:-}
if [ -z "$router" ]; then
  zenoh_image=$(sed -n 's/^ *image: \(eclipse\/zenoh:[^ ]*\).*/\1/p' deploy/compose.yaml | head -n1)
  if pullable "$zenoh_image"; then router=zenoh; else router=vlacell; fi
fi
[ "$router" = vlacell ] && files+=(-f deploy/compose.router.yaml)
if [ -z "${VLACELL_BUILD_CA_BUNDLE:-}" ] && [ -s /etc/ssl/certs/ca-certificates.crt ]; then
  export VLACELL_BUILD_CA_BUNDLE=/etc/ssl/certs/ca-certificates.crt
fi
export VLACELL_TAG=${VLACELL_TAG:-smoke}
say "base $VLACELL_PYTHON_IMAGE, router $router, CA bundle ${VLACELL_BUILD_CA_BUNDLE:-none}, tag $VLACELL_TAG"

secrets=$(mktemp -d)
trap 'rm -rf "$secrets"' EXIT
.venv/bin/vlacell security init "$secrets/cell" --group 10001 >/dev/null
out=${VLACELL_SMOKE_OUT:-out/compose-smoke}
mkdir -p "$out"
status=0
.venv/bin/python scripts/compose_smoke.py "${files[@]}" --secrets "$secrets/cell" --report "$out/report.json" \
  | tee "$out/report.md" || status=$?
say "finished in $(( $(date +%s) - start )) s (exit $status)"
exit "$status"
