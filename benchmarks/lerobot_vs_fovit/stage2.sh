#!/usr/bin/env bash
# i25 measurement, stage 2 (resumable; re-run to continue): fov-unet on CubeTransfer, the same data
# and steps, trained by python -m fovit_robot.train and by lerobot-train, each evaluated on seeds
# 100000..100049. One process at a time, one thread each. Phase A runs both trainers to step $TIMING (100)
# (the timing comparison), phase B continues both to the end (exact resume), phase C evaluates.
set -euo pipefail
HERE=$(cd "$(dirname "$0")" && pwd)
export PYTHONPATH="$HERE/../.." OMP_NUM_THREADS=1 MUJOCO_GL=egl
mkdir -p "${RUNS:-$HOME/i25_runs}" && cd "${RUNS:-$HOME/i25_runs}"
until grep -q "STAGE1 DONE" stage1.log; do sleep 60; done
STEPS=2100
TIMING=${TIMING:-100}  # phase A: both trainers to this step (their timing), then on to STEPS
LAST=$(printf %06d $STEPS)
M="$HOME/venv/bin/python $HERE/monitor.py"
if [ ! -e cube_lerobot/meta/info.json ]; then
  rm -rf cube_lerobot
  ~/venv/bin/python -m fovit_robot.data.lerobot export cube cube_lerobot --codec lossless > export.log 2>&1
fi
FOVIT=(~/venv/bin/python -m fovit_robot.train --data cube --policy fov-unet --gaze-model gaze --preset cpu
  --batch 32 --steps $STEPS --lr 3e-4 --warmup 100 --no-gaze-cache --time-clock cpu
  --checkpoint-every 100 --log-every 10 --seed 0 --out fovit_fov_unet)
LR=(~/venv312/bin/lerobot-train --policy.discover_packages_path=fovit_robot.lerobot)
LR_NEW=("${LR[@]}" --dataset.repo_id=local/cube --dataset.root=cube_lerobot --policy.type=fovit
  --policy.variant=fov-unet --policy.preset=cpu --policy.gaze_model_path=gaze --policy.optimizer_lr=3e-4
  --policy.scheduler_warmup_steps=100 --batch_size=32 --steps=$STEPS --ema.type=constant --ema.decay=0.99
  --save_freq=100 --log_freq=10 --num_workers=0 --seed=0 --env_eval_freq=0 --trackio.enable=false
  --output_dir=lerobot_fov_unet)
LR_RESUME=("${LR[@]}" --resume=true --config_path=lerobot_fov_unet/checkpoints/last/pretrained_model/train_config.json)
fovit_resume() { [ -e fovit_fov_unet/run.json ] && echo --resume || true; }
lerobot_at() { [ -e lerobot_fov_unet/checkpoints/$(printf %06d "$1")/training_state ]; }
# phase A
if [ ! -e fovit_fov_unet/checkpoints/step_$(printf %08d $TIMING).safetensors ] && [ ! -e fovit_fov_unet/policy.safetensors ]; then
  $M timing_fovit.csv fovit:fovit_fov_unet $TIMING -- "${FOVIT[@]}" $(fovit_resume)
fi
if ! lerobot_at $TIMING; then
  if [ -e lerobot_fov_unet/checkpoints/last/pretrained_model/train_config.json ]; then
    $M timing_lerobot.csv lerobot:lerobot_train.log $TIMING -- "${LR_RESUME[@]}"
  else
    rm -rf lerobot_fov_unet
    $M timing_lerobot.csv lerobot:lerobot_train.log $TIMING -- "${LR_NEW[@]}"
  fi
fi
echo PHASE A DONE
# phase B
[ -e fovit_fov_unet/policy.safetensors ] || $M timing_fovit.csv fovit:fovit_fov_unet 0 -- "${FOVIT[@]}" --resume
lerobot_at $STEPS || $M timing_lerobot.csv lerobot:lerobot_train.log 0 -- "${LR_RESUME[@]}"
echo PHASE B DONE
# phase C: evaluations on the same 50 seeds, each trainer's policy in both evaluators
mkdir -p converted
EV=(~/venv312/bin/lerobot-eval --env.discover_packages_path=fovit_robot.lerobot --env.type=fovit_workcell
  --env.task=CubeTransfer --eval.n_episodes=50 --eval.batch_size=1 --eval.use_async_envs=false --seed=100000)
[ -e eval_fovit_by_fovit.json ] || ~/venv/bin/python -m fovit_robot.eval fovit_fov_unet --task CubeTransfer \
  --episodes 50 --json eval_fovit_by_fovit.json >> eval.log 2>&1
[ -e eval_lerobot_by_lerobot/eval_info.json ] || { rm -rf eval_lerobot_by_lerobot; "${EV[@]}" \
  --policy.path=lerobot_fov_unet/checkpoints/$LAST/pretrained_model_ema --output_dir=eval_lerobot_by_lerobot >> eval.log 2>&1; }
[ -e converted/lerobot_as_fovit.safetensors ] || ~/venv312/bin/python -m fovit_robot.lerobot convert \
  lerobot_fov_unet/checkpoints/$LAST/pretrained_model_ema converted/lerobot_as_fovit.safetensors >> eval.log 2>&1
[ -e eval_lerobot_by_fovit.json ] || ~/venv/bin/python -m fovit_robot.eval converted/lerobot_as_fovit.safetensors \
  --task CubeTransfer --episodes 50 --json eval_lerobot_by_fovit.json >> eval.log 2>&1
[ -e converted/fovit_as_lerobot/model.safetensors ] || ~/venv312/bin/python -m fovit_robot.lerobot convert \
  fovit_fov_unet/policy.safetensors converted/fovit_as_lerobot >> eval.log 2>&1
[ -e eval_fovit_by_lerobot/eval_info.json ] || { rm -rf eval_fovit_by_lerobot; "${EV[@]}" \
  --policy.path=converted/fovit_as_lerobot --output_dir=eval_fovit_by_lerobot >> eval.log 2>&1; }
echo STAGE2 DONE
