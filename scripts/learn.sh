#!/usr/bin/env bash
# The learned-policy recipe in one command: demonstrations on the twin -> a LeRobot dataset -> lerobot-train
# (ACT from scratch) -> a learning curve -> the paper suite's T1. Every step is resumable: re-running the script
# goes on where it stopped (collect and eval resume; export and train are skipped when their output exists).
#   scripts/learn.sh                 # the full-scale run of BENCHMARKS.md (about 2 h on a 2-core CPU)
#   EPISODES=20 STEPS=200 scripts/learn.sh /tmp/learn-small
# Outputs under $1 (default runs/learn): demos/, dataset/, act/, curve/, eval-t1/. Nothing here is committed.
set -euo pipefail
cd "$(dirname "$0")/.."
out="$(realpath -m "${1:-runs/learn}")"
episodes="${EPISODES:-150}"
steps="${STEPS:-7000}"
save_every="${SAVE_EVERY:-1000}"
batch="${BATCH:-8}"
# the robot asks for the next chunk when this fraction of the last one is left: 0.9 re-plans every ~0.25 s
threshold="${CHUNK_REQUEST_THRESHOLD:-0.9}"
scripts/setup.sh dev robot camera policy recorder eval
vlacell=".venv/bin/vlacell"
mkdir -p "$out"

resume=(); [ -f "$out/demos/trials.jsonl" ] && resume=(--resume)
"$vlacell" collect --episodes "$episodes" --seed 1 --out "$out/demos" "${resume[@]}"

if [ ! -f "$out/dataset/meta/info.json" ]; then
  "$vlacell" export "$out"/demos/recordings/*.mcap --to "$out/dataset" --fps 10 --image-size 96x96 --no-video \
    --camera top=observation.images.camera1 --camera wrist=observation.images.camera3
fi

if [ ! -d "$out/act/checkpoints/last" ]; then
  OMP_NUM_THREADS="${OMP_NUM_THREADS:-$(nproc)}" "$vlacell" train --dataset "$out/dataset" --out "$out/act" \
    --policy act --size cpu --steps "$steps" --save-every "$save_every" --batch-size "$batch" --workers 1 --chunk 20
fi

"$vlacell" learning-curve --run "$out/act" --suite docs/eval/t1-sample.yaml --out "$out/curve" --resize-images \
  --time-limit-s 30 --every 2 --chunk-request-threshold "$threshold"
resume=(); [ -f "$out/eval-t1/trials.jsonl" ] && resume=(--resume)
"$vlacell" eval --suite paper --only T1 --policy-path "$out/act/checkpoints/last/pretrained_model" \
  --resize-images --time-limit-s 30 --chunk-request-threshold "$threshold" --out "$out/eval-t1" "${resume[@]}"
