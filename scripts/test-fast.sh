#!/usr/bin/env bash
# The fast test lane (under a minute here): the bottom layers, the tools and the light services in-process on
# the in-memory bus, without the policy extra (no torch, no LeRobot) and without the tests that start child
# processes or sockets (`integration`), take long (`slow`) or need the policy extra (`lerobot`). Lint and format
# run; the type check needs every extra and runs in the full lane (scripts/test.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh dev robot camera recorder eval console browser
exec .venv/bin/python -m pytest -m "not integration and not slow and not lerobot and not hardware and not gpu" "$@"
