#!/usr/bin/env bash
# README command (a): set up, then run the main job: the whole cell on the MuJoCo twin (four services as
# processes on an embedded Zenoh network, no router, no docker), three pick-and-place episodes through the
# recorder's HTTP API with the scripted expert, a table of outcomes, the MCAP recordings and an exported LeRobot
# dataset in ./vlacell-demo. Arguments go to `vlacell demo` (e.g. --episodes 5, --policy-path DIR).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh dev robot camera policy recorder eval console
exec .venv/bin/vlacell demo "$@"
