#!/usr/bin/env bash
# MAE pretraining on generated images, on a CPU in a few minutes: a vit_tiny encoder on the foveated
# pattern (20 tokens, 5 visible), then the held-out masked-token loss against the per-token-mean
# baseline, the encoder exported for policies, and a reconstruction picture.
#
#   bash examples/mae_synthetic.sh                 # OUT=runs/mae_synthetic STEPS=150: ~3.5 min here
#   THREADS=1 bash examples/mae_synthetic.sh       # faster on a CPU that other jobs keep busy
#   OUT=/tmp/mae STEPS=40 bash examples/mae_synthetic.sh
#
# Interrupt it at any time and run it again: --resume continues from the newest checkpoint.
set -euo pipefail
OUT=${OUT:-runs/mae_synthetic}
STEPS=${STEPS:-150}

python -m fovit.mae train --out "$OUT" --pattern foveated --size vit_tiny \
    --decoder-width 128 --decoder-depth 2 --decoder-heads 4 \
    --steps "$STEPS" --batch 32 --lr 1e-3 --synthetic-images 4800 --workers 1 \
    --save-every 50 --log-every 5 --eval-images 128 --seed 0 --resume ${THREADS:+--threads "$THREADS"}
python -m fovit.mae export "$OUT" --out "$OUT/encoder.safetensors"
python -m fovit.mae show "$OUT" --out "$OUT/reconstruction.png"
python -m fovit.mae show "$OUT" --gaze 0.5 -0.4 --out "$OUT/reconstruction_gaze.png"
OUT="$OUT" python - <<'PY'
import os

import fovit

vit = fovit.create_vit("vit_tiny", "foveated", weights=os.path.join(os.environ["OUT"], "encoder.safetensors"))
print(f"encoder loads with create_vit: {sum(p.numel() for p in vit.parameters())} parameters")
PY
