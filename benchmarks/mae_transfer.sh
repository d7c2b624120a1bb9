#!/usr/bin/env bash
# What starting from a pretrained uniform ViT buys a foveated MAE, at equal CPU time (one thread).
#
#   RUNS=$HOME/fovit_runs/i16 benchmarks/mae_transfer.sh record   # frames: 100 train + 20 held-out episodes
#   RUNS=$HOME/fovit_runs/i16 benchmarks/mae_transfer.sh train    # the four runs, 3 lanes at once
#   RUNS=$HOME/fovit_runs/i16 python benchmarks/mae_transfer.py   # the held-out table
#
# Arms, each 20 CPU-minutes of optimisation in total, seed 0, the same settings:
#   fine20          uniform `fine` MAE (324 tokens), 20 min; then moved onto `foveated` (no training)
#   fov20           `foveated` MAE (20 tokens) from scratch, 20 min
#   fine10+fov10    `fine` 10 min, moved onto `foveated` (train --init), fine-tuned 10 min
# Steps per CPU-minute were measured on this machine (fine 1.25 s/step, foveated 0.22 s/step at
# batch 16); every run's real CPU seconds are written to RUN/cpu_seconds by /usr/bin/time.
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${RUNS:-$HOME/fovit_runs/mae_transfer}
export OMP_NUM_THREADS=1 MUJOCO_GL=${MUJOCO_GL:-egl}
FINE_20=${FINE_20:-950}
FINE_10=${FINE_10:-475}
FOV_20=${FOV_20:-5400}
FOV_10=${FOV_10:-2700}
COMMON=(--data "$RUNS/frames_train" --size vit_tiny --decoder-width 128 --decoder-depth 2
        --decoder-heads 4 --batch 16 --lr 5e-4 --workers 0 --threads 1 --device cpu --seed 0
        --save-every 0 --log-every 50)

timed() {  # timed RUN ARGS...: train, recording user+system CPU seconds in RUN/cpu_seconds
  local run=$1; shift
  mkdir -p "$run"
  /usr/bin/time -f "%U %S" -o "$run/time.txt" nice -n 5 python -m fovit.mae train --out "$run" "$@" \
    > "$run/train.out" 2>&1
  awk '{print $1 + $2}' "$run/time.txt" > "$run/cpu_seconds"
}

case "${1:-}" in
  record)
    python -m fovit_robot.record --task cube_transfer --episodes 120 --out "$RUNS/cube" --seed 0
    python - "$RUNS" <<'EOF'
import sys
from fovit_robot.data.export import export_frames
runs = sys.argv[1]
export_frames(f"{runs}/cube", f"{runs}/frames_train", episodes=range(100))
export_frames(f"{runs}/cube", f"{runs}/frames_heldout", episodes=range(100, 120))
EOF
    ;;
  train)
    # three lanes of 20 CPU-minutes each, side by side (CPU time, not wall time, is the budget)
    timed "$RUNS/fine20" --pattern fine --steps "$FINE_20" "${COMMON[@]}" &
    timed "$RUNS/fov20" --pattern foveated --steps "$FOV_20" "${COMMON[@]}" &
    (
      timed "$RUNS/fine10" --pattern fine --steps "$FINE_10" "${COMMON[@]}"
      timed "$RUNS/fine10+fov10" --pattern foveated --steps "$FOV_10" --init "$RUNS/fine10" \
        "${COMMON[@]}"
    ) &
    wait
    # the encoder for policies: fine20 moved onto foveated
    python -m fovit.mae export "$RUNS/fine20" --pattern foveated --out "$RUNS/fine20_foveated_encoder.safetensors"
    ;;
  *)
    echo "usage: $0 record|train" >&2
    exit 2
    ;;
esac
