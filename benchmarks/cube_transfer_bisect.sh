#!/usr/bin/env bash
# One point of the CubeTransfer bisect: examples/train_cube_transfer.sh as it is at fovit commit $1,
# with one thread and the policy's time limit on the process CPU clock (fair on a shared machine).
#
#   benchmarks/cube_transfer_bisect.sh 75c66a4            # workcell v1, the code of its day
#   benchmarks/cube_transfer_bisect.sh c1f77a2            # workcell v2, the code of its day
#   benchmarks/cube_transfer_bisect.sh main main_today    # any commit; the second argument names the run
#   SEED=1 benchmarks/cube_transfer_bisect.sh c1f77a2     # another training seed of a finished point
#   python benchmarks/cube_transfer_bisect.py $HOME/bisect_runs/*/   # the table of the finished points
#
# The recipe is the example's own: 200 demonstrations from seed 0, gaze UNet 500 steps, fov-unet
# --preset cpu --batch 32 --steps 2100 --lr 3e-4 --warmup 100, final EMA policy, 50 episodes at seeds
# 100000.. Each point is ~1.5 CPU-hours; run two at a time. Resumable: re-run the same command.
# The commit is checked out as a worktree under $BISECT_TREES (default $HOME/bisect/<commit>); data and
# runs go to $BISECT_RUNS/<name> (default $HOME/bisect_runs), the output to $BISECT_RUNS/<name>.log.
# With SEED=N (N > 0) the point's recording and gaze UNet are reused and only the policy is trained
# again, with --seed N and the example's flags, into runs/fov-unet-seedN, then evaluated the same way.
set -euo pipefail
commit=${1:?usage: cube_transfer_bisect.sh COMMIT [NAME]}
name=${2:-$commit}
repo=$(cd "$(dirname "$0")/.." && pwd)
trees=${BISECT_TREES:-$HOME/bisect}
runs=${BISECT_RUNS:-$HOME/bisect_runs}
tree=$trees/$commit
if [ ! -e "$tree/examples/train_cube_transfer.sh" ]; then
  mkdir -p "$trees"
  git -C "$repo" worktree add --detach "$tree" "$commit"
fi
out=$runs/$name
mkdir -p "$out"
cd "$tree"
export PYTHONPATH=$tree OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 MUJOCO_GL=egl
seed=${SEED:-0}
if [ "$seed" = 0 ]; then
  echo "start $(date -Is) commit $(git rev-parse HEAD)" >> "$out/times.log"
  DATA=$out/data RUNS=$out/runs WORKERS=1 TIME_CLOCK=cpu TIME_LIMIT=600 \
    bash examples/train_cube_transfer.sh 2>&1 | tee -a "$runs/$name.log"
  echo "end $(date -Is)" >> "$out/times.log"
  exit 0
fi
ls "$out/runs/gaze/run.json" > /dev/null  # the seed-0 point first: its recording and gaze UNet
policy=$out/runs/fov-unet-seed$seed
resume=(); [ -e "$policy/run.json" ] && resume=(--resume)
echo "start seed $seed $(date -Is) commit $(git rev-parse HEAD)" >> "$out/times.log"
{
  if [ ! -e "$policy/eval.json" ]; then
    if ! ls "$policy"/policy.* > /dev/null 2>&1; then
      python -m fovit_robot.train --data "$out/data" --policy fov-unet --gaze-model "$out/runs/gaze" \
        --preset cpu --batch 32 --steps 2100 --lr 3e-4 --warmup 100 --time-limit 600 --time-clock cpu \
        --eval-every 650 --eval-episodes 20 --checkpoint-every 100 --seed "$seed" --out "$policy" "${resume[@]}"
    fi
    python -m fovit_robot.eval "$policy" --episodes 50 --workers 1 --json "$policy/eval.json"
  fi
} 2>&1 | tee -a "$runs/$name-seed$seed.log"
echo "end seed $seed $(date -Is)" >> "$out/times.log"
