#!/usr/bin/env bash
# README command (b): set up, then run the whole test suite (lint, types, unit and integration tests).
# Tests marked `hardware` or `gpu` need a real robot / a CUDA device and are left out here.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh dev robot camera policy recorder eval console browser
exec .venv/bin/python -m pytest -m "not hardware and not gpu" "$@"
