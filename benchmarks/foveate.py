"""Time the Foveator against a ViT-B forward on its tokens, and against a naive per-token loop.

Same process, same inputs: a batch of 64 RGB 240x320 frames with random per-sample gaze, the
foveated pattern. Prints the medians, the ratio foveation / ViT-B forward (target: at most 3%), and
the speed-up of the batched Foveator over a Python loop that crops and area-resizes every box of
every sample. Timings interleave the measurements round by round, so load from other processes hits
all of them alike.

    python benchmarks/foveate.py                       # CPU, all cores torch uses
    python benchmarks/foveate.py --threads 2 --rounds 5 --out /tmp/foveate.json
    python benchmarks/foveate.py --device cuda --dtype bfloat16
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable

import torch
import torch.nn.functional as F

import fovit
from fovit.training import ProgressBar
from fovit.utils import atomic_write_text


def naive_foveate(images: torch.Tensor, gaze: torch.Tensor, pattern: fovit.Pattern) -> torch.Tensor:
    """Reference: per sample, per token, crop the (zero-padded) box and area-resize it.

    Returns:
        (B, N, C, p, p).
    """
    batch, channels, height, width = images.shape
    canvas_h, canvas_w = pattern.canvas
    p = pattern.token_size
    boxes = pattern.boxes.tolist()
    out = images.new_zeros(batch, len(boxes), channels, p, p)
    for b in range(batch):
        gx, gy = gaze[b].tolist()
        shift_y = int(torch.floor(torch.tensor(canvas_h / 2 - (gy + 1) / 2 * height + 0.5)))
        shift_x = int(torch.floor(torch.tensor(canvas_w / 2 - (gx + 1) / 2 * width + 0.5)))
        for n, (y0, x0, size) in enumerate(boxes):
            top, left = y0 - shift_y, x0 - shift_x
            r0, r1 = max(top, 0), min(top + size, height)
            c0, c1 = max(left, 0), min(left + size, width)
            crop = images.new_zeros(channels, size, size)
            if r1 > r0 and c1 > c0:
                crop[:, r0 - top : r1 - top, c0 - left : c1 - left] = images[b, :, r0:r1, c0:c1]
            out[b, n] = F.avg_pool2d(crop[None], size // p)[0]
    return out


def _time(fn: Callable[[], object], device: torch.device) -> float:
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    start = time.perf_counter()
    fn()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return time.perf_counter() - start


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pattern", default="foveated")
    parser.add_argument("--model", default="vit_base")
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--rounds", type=int, default=5, help="timed rounds (median reported)")
    parser.add_argument("--foveate-iters", type=int, default=5, help="Foveator calls per round")
    parser.add_argument("--naive-rounds", type=int, default=2, help="rounds that also run the loop")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--dtype", default="float32", choices=["float32", "bfloat16", "float16"])
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="also write the results as JSON (atomically)")
    args = parser.parse_args(argv)
    if min(args.batch, args.height, args.width, args.rounds, args.foveate_iters) < 1:
        parser.error("--batch, --height, --width, --rounds and --foveate-iters must be >= 1")
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    dtype = getattr(torch, args.dtype)

    generator = torch.Generator().manual_seed(args.seed)
    images = torch.randn(args.batch, 3, args.height, args.width, generator=generator)
    gaze = torch.rand(args.batch, 2, generator=generator) * 2 - 1
    images, gaze = images.to(device, dtype), gaze.to(device)
    foveator = fovit.Foveator(args.pattern).to(device)
    vit = fovit.create_vit(args.model, pattern=args.pattern).to(device, dtype).eval()

    with torch.no_grad():
        tokens = foveator(images, gaze)
        naive = naive_foveate(images.float().cpu(), gaze.cpu(), foveator.pattern)
        error = (tokens.patches.float().cpu() - naive).abs().max().item()
        vit.forward_tokens(tokens)  # warm-up

        foveate_s, vit_s, naive_s = [], [], []
        with ProgressBar(args.rounds, desc="rounds", unit="round") as bar:
            for round_index in range(args.rounds):
                per_call = [
                    _time(lambda: foveator(images, gaze), device) for _ in range(args.foveate_iters)
                ]
                foveate_s.append(statistics.median(per_call))
                vit_s.append(_time(lambda: vit.forward_tokens(tokens), device))
                if round_index < args.naive_rounds:
                    naive_s.append(
                        _time(lambda: naive_foveate(images, gaze, foveator.pattern), device)
                    )
                bar.update(1)

    foveate_ms = 1000 * statistics.median(foveate_s)
    vit_ms = 1000 * statistics.median(vit_s)
    results = {
        "pattern": args.pattern,
        "model": args.model,
        "batch": args.batch,
        "image": [args.height, args.width],
        "device": str(device),
        "dtype": args.dtype,
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "foveate_ms": foveate_ms,
        "vit_forward_ms": vit_ms,
        "foveate_over_vit": foveate_ms / vit_ms,
        "max_abs_error_vs_naive": error,
        "foveate_ms_rounds": [1000 * s for s in foveate_s],
        "vit_forward_ms_rounds": [1000 * s for s in vit_s],
    }
    print(
        f"{args.pattern} pattern, batch {args.batch} x 3 x {args.height} x {args.width}, "
        f"{device} {args.dtype}, {torch.get_num_threads()} threads"
    )
    print(f"  Foveator                 median {foveate_ms:9.2f} ms")
    print(f"  {args.model} forward_tokens median {vit_ms:9.2f} ms")
    print(f"  foveation / ViT forward  {100 * foveate_ms / vit_ms:9.2f} %   (target <= 3 %)")
    if naive_s:
        naive_ms = 1000 * statistics.median(naive_s)
        results.update(naive_loop_ms=naive_ms, speedup_vs_naive=naive_ms / foveate_ms)
        print(f"  naive per-token loop     median {naive_ms:9.2f} ms")
        print(f"  speed-up over the loop   {naive_ms / foveate_ms:9.1f} x")
    print(f"  max |Foveator - naive|   {error:.2e}")
    if args.out:
        atomic_write_text(json.dumps(results, indent=2) + "\n", args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
