#!/usr/bin/env bash
# README command (b): set up (a full run also makes this machine a Docker host: scripts/docker-host.sh), then
# run the whole test suite (lint, types, unit and integration tests), then the compose smoke test
# (scripts/compose-smoke.sh: every image built, the cell run in containers).
# Tests marked `hardware` or `gpu` need a real robot / a CUDA device and are left out here. Arguments go to
# pytest, and then only pytest runs (a chosen subset is not the whole suite); VLACELL_SKIP_COMPOSE_SMOKE=1
# leaves the smoke test out of a full run.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh dev robot camera policy recorder eval console browser
full=0
if [ $# -eq 0 ] && [ "${VLACELL_SKIP_COMPOSE_SMOKE:-0}" != 1 ]; then
  full=1
  scripts/docker-host.sh  # before the suite too: tests/deploy checks the files with `docker compose config`
fi
.venv/bin/python -m pytest -m "not hardware and not gpu" "$@"
if [ "$full" = 1 ]; then
  exec scripts/compose-smoke.sh
fi
