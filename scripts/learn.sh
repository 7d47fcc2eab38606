#!/usr/bin/env bash
# The learned-policy recipe in one command: demonstrations on the twin -> a LeRobot dataset -> lerobot-train
# (ACT from scratch) -> a learning curve -> the paper suite (T1 first). Every step is resumable: re-running the script
# goes on where it stopped (collect, train and eval resume; export is skipped when its output exists; a larger
# STEPS trains the last run on).
#   scripts/learn.sh                 # the full-scale run of BENCHMARKS.md (about 4.5 h on a 2-core CPU)
#   EPISODES=20 STEPS=200 FULL_SUITE=0 scripts/learn.sh /tmp/learn-small   # T1 only at the end
# Outputs under $1 (default runs/learn): demos/, dataset/, act/, curve/, eval-paper-<step>/. Nothing here is
# committed.
set -euo pipefail
cd "$(dirname "$0")/.."
out="$(realpath -m "${1:-runs/learn}")"
episodes="${EPISODES:-150}"
steps="${STEPS:-7000}"
save_every="${SAVE_EVERY:-1000}"
batch="${BATCH:-8}"
# the robot asks for the next chunk when this fraction of the last one is left: 0.9 re-plans every ~0.25 s
threshold="${CHUNK_REQUEST_THRESHOLD:-0.9}"
# 1: the whole paper suite at the end (T1 first); 0: T1 only
full_suite="${FULL_SUITE:-1}"
# exact: every chunk request holds the twin's time until its answer (a scene gives one outcome); overlap: the
# policy computes while the twin runs on (what runs before 2026-12-24 used: set it to resume one of those)
lockstep="${LOCKSTEP_MODE:-exact}"
scripts/setup.sh dev robot camera policy recorder eval
vlacell=".venv/bin/vlacell"
mkdir -p "$out"

resume=(); [ -f "$out/demos/trials.jsonl" ] && resume=(--resume)
"$vlacell" collect --episodes "$episodes" --seed 1 --out "$out/demos" "${resume[@]}"

if [ ! -f "$out/dataset/meta/info.json" ]; then
  "$vlacell" export "$out"/demos/recordings/*.mcap --to "$out/dataset" --fps 10 --image-size 96x96 --no-video \
    --camera top=observation.images.camera1 --camera wrist=observation.images.camera3
fi

state="$out/act/checkpoints/last/training_state/training_step.json"
reached() { python3 -c 'import json, sys; print(json.load(open(sys.argv[1]))["step"])' "$state"; }
if [ ! -f "$state" ]; then
  OMP_NUM_THREADS="${OMP_NUM_THREADS:-$(nproc)}" "$vlacell" train --dataset "$out/dataset" --out "$out/act" \
    --policy act --size cpu --steps "$steps" --save-every "$save_every" --batch-size "$batch" --workers 1 --chunk 20
elif [ "$(reached)" -lt "$steps" ]; then
  # stopped before STEPS, or a larger STEPS than the run had: train on from the last checkpoint
  OMP_NUM_THREADS="${OMP_NUM_THREADS:-$(nproc)}" "$vlacell" train --out "$out/act" --resume --steps "$steps"
fi

"$vlacell" learning-curve --run "$out/act" --suite docs/eval/t1-sample.yaml --out "$out/curve" --resize-images \
  --time-limit-s 30 --every 2 --chunk-request-threshold "$threshold" --lockstep-mode "$lockstep"
# the paper suite on the last checkpoint, T1 first (its figure comes in ~10 min), then T2-T9 into the same
# report (~80 min more); one directory per checkpoint, so training on later starts a new report
step="$(printf %06d "$(reached)")"
runs=(T1); [ "$full_suite" = 1 ] && runs+=("")
for only in "${runs[@]}"; do
  resume=(); [ -f "$out/eval-paper-$step/trials.jsonl" ] && resume=(--resume)
  "$vlacell" eval --suite paper ${only:+--only "$only"} --policy-path "$out/act/checkpoints/$step/pretrained_model" \
    --resize-images --time-limit-s 30 --chunk-request-threshold "$threshold" --lockstep-mode "$lockstep" \
    --out "$out/eval-paper-$step" \
    "${resume[@]}"
done
