#!/usr/bin/env bash
# What starting from a pretrained uniform ViT buys a foveated MAE, at equal CPU time (one thread,
# one run at a time; every stage resumes where it stopped).
#
#   RUNS=$HOME/fovit_runs/i16 benchmarks/mae_transfer.sh record      # 120 CubeTransfer episodes
#   RUNS=... DATA=DATASET benchmarks/mae_transfer.sh frames          # frames: train / held-out
#   RUNS=... MINUTES=8 benchmarks/mae_transfer.sh calibrate          # CPU seconds per step
#   RUNS=... MINUTES=8 benchmarks/mae_transfer.sh train              # the four runs + export
#   RUNS=... python benchmarks/mae_transfer.py                       # the held-out table
#
# `frames` reads DATA (default: the dataset `record` wrote) and never writes there: the last 20
# episodes are held out (every 3rd frame), the others are the training frames.
# Arms, MINUTES (M) CPU-minutes of optimisation each, seed 0, the same settings:
#   fineM                 uniform `fine` MAE (324 tokens); also moved onto `foveated` untrained
#   fovM                  `foveated` MAE (20 tokens) from scratch
#   fine(M/2)+fov(M/2)    `fine` for M/2, moved onto `foveated` (train --init), trained M/2 more
# Steps come from `calibrate` (CPU of 20 steps minus that of 5, per step, for each pattern; the
# start-up of a run then comes on top of its budget); each run's real user+system CPU seconds,
# start-up included, are in RUN/cpu_seconds (/usr/bin/time, summed over resumed attempts).
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${RUNS:-$HOME/fovit_runs/mae_transfer}
DATA=${DATA:-$RUNS/cube}
MINUTES=${MINUTES:-8}
export OMP_NUM_THREADS=1 MUJOCO_GL=${MUJOCO_GL:-egl}
COMMON=(--data "$RUNS/frames_train" --size vit_tiny --decoder-width 128 --decoder-depth 2
        --decoder-heads 4 --batch 16 --lr 5e-4 --workers 0 --threads 1 --device cpu --seed 0
        --save-every 100 --keep 1 --log-every 50 --eval-images 0)
HALF=$((MINUTES / 2))

timed() {  # timed RUN ARGS...: train (resuming a started run), adding its CPU seconds up
  local run=$1; shift
  [[ -f "$run/cpu_seconds" ]] && return 0
  local resume=()
  [[ -d "$run/checkpoints" ]] && resume=(--resume)
  mkdir -p "$run"
  /usr/bin/time -a -f "%U %S" -o "$run/time.txt" python -m fovit.mae train --out "$run" "$@" \
    "${resume[@]}" >> "$run/train.out" 2>&1
  awk '{s += $1 + $2} END {print s}' "$run/time.txt" > "$run/cpu_seconds"
}

steps() {  # steps PATTERN MINUTES: optimizer steps that fit the CPU minutes
  awk -v m="$2" '{print int(m * 60 / $1)}' "$RUNS/calibration/$1/seconds_per_step"
}

case "${1:-}" in
  record)
    python -m fovit_robot.record --task cube_transfer --episodes 120 --out "$DATA" --seed 0
    ;;
  frames)
    python - "$DATA" "$RUNS" <<'EOF'
import sys
from fovit_robot.data import format as fmt
from fovit_robot.data.export import export_frames
data, runs = sys.argv[1:]
count = fmt.read_meta(data).num_episodes
export_frames(data, f"{runs}/frames_train", episodes=range(count - 20))
export_frames(data, f"{runs}/frames_heldout", episodes=range(count - 20, count), stride=3)
EOF
    ;;
  calibrate)
    for pattern in fine foveated; do  # 20 steps minus 5 steps: the start-up cancels out
      run=$RUNS/calibration/$pattern
      timed "$run" --pattern "$pattern" --steps 20 "${COMMON[@]}"
      timed "${run}_5" --pattern "$pattern" --steps 5 "${COMMON[@]}"
      echo "$(cat "$run/cpu_seconds") $(cat "${run}_5/cpu_seconds")" |
        awk '{print ($1 - $2) / 15}' > "$run/seconds_per_step"
      echo "$pattern: $(cat "$run/seconds_per_step") CPU s/step"
    done
    ;;
  train)
    timed "$RUNS/fine$MINUTES" --pattern fine --steps "$(steps fine "$MINUTES")" "${COMMON[@]}"
    timed "$RUNS/fov$MINUTES" --pattern foveated --steps "$(steps foveated "$MINUTES")" \
      "${COMMON[@]}"
    timed "$RUNS/fine$HALF" --pattern fine --steps "$(steps fine "$HALF")" "${COMMON[@]}"
    timed "$RUNS/fine$HALF+fov$HALF" --pattern foveated --steps "$(steps foveated "$HALF")" \
      --init "$RUNS/fine$HALF" "${COMMON[@]}"
    # the encoder for policies (--vit-weights): the fine-then-foveated MAE's
    python -m fovit.mae export "$RUNS/fine$HALF+fov$HALF" --out "$RUNS/encoder_fine2fov.safetensors"
    ;;
  *)
    echo "usage: $0 record|frames|calibrate|train" >&2
    exit 2
    ;;
esac
