#!/usr/bin/env bash
# CubeTransfer end to end at CPU size (about an hour on 2 cores):
#   record scripted demonstrations -> train the gaze UNet -> train a fov-unet policy -> evaluate.
# Every stage resumes when re-run (an interrupted script picks up where it stopped).
# Sizes can be changed through the environment, e.g. EPISODES=100 POLICY_STEPS=5000 ./examples/...
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL="${MUJOCO_GL:-egl}"

DATA=${DATA:-data/cube}
RUNS=${RUNS:-runs/cube}
EPISODES=${EPISODES:-200}
GAZE_STEPS=${GAZE_STEPS:-500}
POLICY=${POLICY:-fov-unet}
POLICY_STEPS=${POLICY_STEPS:-2100}
TIME_LIMIT=${TIME_LIMIT:-45}  # minutes of policy optimisation at most
TIME_CLOCK=${TIME_CLOCK:-wall}  # or cpu: count this process's CPU time (fair on a shared machine)
WORKERS=${WORKERS:-2}  # recording and evaluation processes
EVAL_EPISODES=${EVAL_EPISODES:-50}

resume_if_exists() { if [ -e "$1" ]; then echo "--resume"; fi; }

# 1. Demonstrations (successful episodes only; seeds 0, 1, ...).
python -m fovit_robot.record --task cube_transfer --episodes "$EPISODES" --out "$DATA" --seed 0 --workers "$WORKERS" \
  $(resume_if_exists "$DATA/meta.json")

# 2. Gaze UNet (fov-unet only); prints the held-out gaze error in pixels.
GAZE_ARGS=()
if [ "$POLICY" = "fov-unet" ]; then
  if [ ! -e "$RUNS/gaze/gaze.safetensors" ]; then
    python -m fovit_robot.gaze train --data "$DATA" --steps "$GAZE_STEPS" --batch 16 --lr 6e-4 \
      --decoder-channels 64,32,16,16,8 --heatmap-loss 1e-3 --checkpoint-every 50 --out "$RUNS/gaze" \
      $(resume_if_exists "$RUNS/gaze/run.json")
  fi
  python -m fovit_robot.gaze eval "$RUNS/gaze"
  GAZE_ARGS=(--gaze-model "$RUNS/gaze")
fi

# 3. Policy (EMA weights exported to $RUNS/$POLICY/policy.safetensors; success curve in evals.jsonl).
if [ ! -e "$RUNS/$POLICY/policy.safetensors" ]; then
  python -m fovit_robot.train --data "$DATA" --policy "$POLICY" "${GAZE_ARGS[@]}" --preset cpu \
    --batch 32 --steps "$POLICY_STEPS" --lr 3e-4 --warmup 100 --time-limit "$TIME_LIMIT" \
    --time-clock "$TIME_CLOCK" --eval-every 650 --eval-episodes 20 --checkpoint-every 100 --out "$RUNS/$POLICY" \
    $(resume_if_exists "$RUNS/$POLICY/run.json")
fi

# 4. Evaluation on the fixed seeds, with a video of the first episode.
python -m fovit_robot.eval "$RUNS/$POLICY" --episodes "$EVAL_EPISODES" --workers "$WORKERS" \
  --video "$RUNS/$POLICY/eval.mp4" --json "$RUNS/$POLICY/eval.json"
