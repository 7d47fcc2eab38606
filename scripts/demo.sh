#!/usr/bin/env bash
# README command (a): set up, then run the main job. Until the full cell lands this is the bus check: an echo
# service in a second process, typed messages of command and observation size through real Zenoh sessions,
# checked byte for byte, with round-trip times printed.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh dev robot camera
exec .venv/bin/vlacell bus-check "$@"
