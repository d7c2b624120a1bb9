"""Time the Foveator against a ViT-B forward on its tokens, and against a naive per-token loop;
measure what gradients to the pixels cost against the forward, for every built-in pattern.

Same process, same inputs: a batch of 64 RGB 240x320 frames with random per-sample gaze, the
foveated pattern. Prints the medians, the ratio foveation / ViT-B forward (target: at most 3%), and
the speed-up of the batched Foveator over a Python loop that crops and area-resizes every box of
every sample. Timings interleave the measurements round by round, so load from other processes hits
all of them alike.

Then, for each pattern of ``--backward-patterns`` (default: every built-in) at the same batch, the
backward/forward cost ratios of a Foveator whose input images require grad: time (median forward
with autograd recording vs median ``backward`` of a random upstream gradient) and peak memory (the
most bytes of tensors alive at once that each pass allocates: ``torch.cuda.max_memory_allocated`` on
CUDA, :class:`fovit.profile.TensorMemoryTracker` on CPU). The whole-pixel and the sub-pixel modes
are measured.

    python benchmarks/foveate.py                       # CPU, all cores torch uses
    python benchmarks/foveate.py --threads 2 --rounds 5 --out /tmp/foveate.json
    python benchmarks/foveate.py --device cuda --dtype bfloat16
    python benchmarks/foveate.py --threads 1 --rounds 1 --naive-rounds 0 --backward-rounds 3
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
from fovit.profile import TensorMemoryTracker
from fovit.training import ProgressBar
from fovit.utils import atomic_write_text

BUILT_IN_PATTERNS = ("foveated", "fine", "coarse", "stt")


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


def _peak_bytes(fn: Callable[[], object], device: torch.device) -> tuple[int, object]:
    """(most bytes of new tensors alive at once while ``fn`` runs, what ``fn`` returned)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        before = torch.cuda.memory_allocated(device)
        torch.cuda.reset_peak_memory_stats(device)
        result = fn()
        torch.cuda.synchronize(device)
        return torch.cuda.max_memory_allocated(device) - before, result
    with TensorMemoryTracker() as tracker:
        result = fn()
    return tracker.peak, result


def backward_costs(
    pattern: str,
    images: torch.Tensor,
    gaze: torch.Tensor,
    subpixel: bool,
    rounds: int,
) -> dict[str, float]:
    """Forward (with autograd) and backward of the Foveator w.r.t. the pixels: times and peaks.

    Args:
        pattern: a registered pattern name.
        images: (B, C, H, W) float, not requiring grad (a leaf copy that does is made here).
        gaze: (B, 2).
        subpixel: the Foveator's mode; in sub-pixel mode the gaze requires grad too.
        rounds: timed forward + backward pairs (medians reported).

    Returns:
        forward_ms, backward_ms, forward_peak_mb, backward_peak_mb and the two ratios.
    """
    device = images.device
    foveator = fovit.Foveator(pattern, subpixel=subpixel).to(device)
    leaf = images.detach().clone().requires_grad_()
    gaze = gaze.detach().clone().requires_grad_(subpixel)
    upstream = torch.randn(
        foveator(leaf, gaze).patches.shape, generator=torch.Generator().manual_seed(1)
    ).to(device, images.dtype)
    # warm-up (and the Foveator's shape-only tables get built, so neither pass below counts them)
    foveator(leaf, gaze).patches.backward(upstream)
    forward_s, backward_s = [], []
    holder: list[torch.Tensor] = []  # the forward's output, handed to the timed backward
    for _ in range(rounds):
        leaf.grad = gaze.grad = None
        forward_s.append(_time(lambda: holder.append(foveator(leaf, gaze).patches), device))
        backward_s.append(_time(lambda: holder.pop().backward(upstream), device))
    leaf.grad = gaze.grad = None
    forward_peak, patches = _peak_bytes(lambda: foveator(leaf, gaze).patches, device)
    backward_peak, _ = _peak_bytes(lambda: patches.backward(upstream), device)
    forward_ms = 1000 * statistics.median(forward_s)
    backward_ms = 1000 * statistics.median(backward_s)
    return {
        "forward_ms": forward_ms,
        "backward_ms": backward_ms,
        "backward_over_forward_time": backward_ms / forward_ms,
        "forward_peak_mb": forward_peak / 1e6,
        "backward_peak_mb": backward_peak / 1e6,
        "backward_over_forward_memory": backward_peak / forward_peak,
    }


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
    parser.add_argument(
        "--backward-patterns",
        default=",".join(BUILT_IN_PATTERNS),
        help="comma-separated patterns whose backward/forward cost is measured",
    )
    parser.add_argument(
        "--backward-rounds", type=int, default=3, help="timed backward rounds (0: skip)"
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--dtype", default="float32", choices=["float32", "bfloat16", "float16"])
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="also write the results as JSON (atomically)")
    args = parser.parse_args(argv)
    if min(args.batch, args.height, args.width, args.rounds, args.foveate_iters) < 1:
        parser.error("--batch, --height, --width, --rounds and --foveate-iters must be >= 1")
    if args.backward_rounds < 0 or args.naive_rounds < 0:
        parser.error("--backward-rounds and --naive-rounds must be >= 0")
    backward_patterns = [name for name in args.backward_patterns.split(",") if name]
    for name in backward_patterns:
        fovit.get_pattern(name)  # an unknown name fails before anything is timed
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
    if args.backward_rounds:
        print(
            f"gradients to the pixels, batch {args.batch}: backward / forward (forward with "
            "autograd recording; peak = most bytes of new tensors alive at once)"
        )
        print(
            f"  {'pattern':<10} {'mode':<9} {'fwd ms':>8} {'bwd ms':>8} {'time x':>7} "
            f"{'fwd MB':>8} {'bwd MB':>8} {'memory x':>8}"
        )
        backward: list[dict[str, object]] = []
        for name in backward_patterns:
            for subpixel in (False, True):
                costs = backward_costs(name, images, gaze, subpixel, args.backward_rounds)
                mode = "subpixel" if subpixel else "whole"
                backward.append({"pattern": name, "mode": mode, **costs})
                print(
                    f"  {name:<10} {mode:<9} {costs['forward_ms']:8.1f} "
                    f"{costs['backward_ms']:8.1f} {costs['backward_over_forward_time']:7.2f} "
                    f"{costs['forward_peak_mb']:8.1f} {costs['backward_peak_mb']:8.1f} "
                    f"{costs['backward_over_forward_memory']:8.2f}"
                )
        results["backward"] = backward
    if args.out:
        atomic_write_text(json.dumps(results, indent=2) + "\n", args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
