#!/usr/bin/env bash
# i25 measurement, stage 1: record + gaze UNet (resumable; re-run to continue).
set -euo pipefail
HERE=$(cd "$(dirname "$0")" && pwd)
export PYTHONPATH="$HERE/../.." OMP_NUM_THREADS=1 MUJOCO_GL=egl
. ~/venv/bin/activate
mkdir -p "${RUNS:-$HOME/i25_runs}" && cd "${RUNS:-$HOME/i25_runs}"
resume_if_exists() { if [ -e "$1" ]; then echo "--resume"; fi; }
python -m fovit_robot.record --task CubeTransfer --episodes 200 --out ./cube --seed 0 --workers 1 \
  $(resume_if_exists ./cube/meta.json)
if [ ! -e ./gaze/gaze.safetensors ]; then
  python -m fovit_robot.gaze train --data ./cube --steps 500 --batch 16 --lr 6e-4 \
    --decoder-channels 64,32,16,16,8 --heatmap-loss 1e-3 --checkpoint-every 50 --out ./gaze \
    $(resume_if_exists ./gaze/run.json)
fi
python -m fovit_robot.gaze eval ./gaze
echo STAGE1 DONE
