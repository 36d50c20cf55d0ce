#!/usr/bin/env bash
# One rendered example episode per task, from the repo alone:
#   bash scripts/render_examples.sh [OUT_DIR]   (default results/sim)
# Collects one seeded episode of each task with the lockstep runner and draws it.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-results/sim}
mkdir -p "$out"
for task in group follow approach; do
  .venv/bin/telesocial collect --task "$task" --steps 400 --seed 1 --out "$out/$task.mcap" --quiet
  .venv/bin/telesocial render "$out/$task.mcap" --out "$out/$task.gif" --size 360 --fps 10
  rm "$out/$task.mcap"
done
ls -l "$out"
