"""How fast recorded episodes are written, decoded and served to a training loop (CPU).

    python benchmarks/data_loading.py                      # 24 episodes x 50 frames of 240x320
    python benchmarks/data_loading.py --episodes 8 --frames 30 --batches 20   # quicker
    python benchmarks/data_loading.py --image frame.npy    # codec sizes on your own (H, W, 3) frame

Prints, side by side in one run: bytes per frame and encode/decode time per codec; the writer's
throughput; EpisodeDataset's one-time verify + decode; and samples/s through a DataLoader at batch
64 (num_workers=0, so all of it is time the training loop waits) for three paths: one __getitem__
per sample, the batched __getitems__ gather (what DataLoader(batch_size=64) and
fovit.training.ResumableLoader use), and the same with collate_fn=EpisodeDataset.collate; each with
float32 and uint8 images. A tiny policy's CPU training step is ~50-200 ms at batch 16-64: loading
must stay well below that.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from fovit_robot.data.dataset import EpisodeDataset
from fovit_robot.data.format import read_meta
from fovit_robot.data.synthetic import make_synthetic_dataset, synthetic_episode


def codec_table(image: np.ndarray, repeats: int = 20) -> None:
    import cv2

    bgr = np.ascontiguousarray(image[..., ::-1])
    print(f"codec on one {image.shape} frame (raw {image.nbytes} bytes):")
    for name, ext, params in (
        ("png level 3 (default)", ".png", [cv2.IMWRITE_PNG_COMPRESSION, 3]),
        ("png level 1", ".png", [cv2.IMWRITE_PNG_COMPRESSION, 1]),
        ("jpeg q95", ".jpg", [cv2.IMWRITE_JPEG_QUALITY, 95]),
    ):
        start = time.perf_counter()
        for _ in range(repeats):
            _, data = cv2.imencode(ext, bgr, params)
        encode_ms = (time.perf_counter() - start) / repeats * 1e3
        start = time.perf_counter()
        for _ in range(repeats):
            decoded = cv2.imdecode(data, cv2.IMREAD_COLOR)
        decode_ms = (time.perf_counter() - start) / repeats * 1e3
        error = np.abs(decoded[..., ::-1].astype(int) - image).mean()
        print(
            f"  {name:22s} {data.size:7d} bytes ({image.nbytes / data.size:5.1f}x)  "
            f"encode {encode_ms:5.2f} ms  decode {decode_ms:5.2f} ms  mean |error| {error:.2f}"
        )


class PerSample(Dataset):
    """The dataset without __getitems__: one __getitem__ per sample, then default collate."""

    def __init__(self, dataset: EpisodeDataset) -> None:
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        return self.dataset[index]


def loader_rate(dataset: EpisodeDataset, mode: str, batches: int, batch_size: int) -> float:
    generator = torch.Generator().manual_seed(0)
    options = {"batch_size": batch_size, "shuffle": True, "drop_last": True, "generator": generator}
    if mode == "per-sample":
        loader = DataLoader(PerSample(dataset), **options)
    elif mode == "getitems":
        loader = DataLoader(dataset, **options)
    else:
        loader = DataLoader(dataset, collate_fn=EpisodeDataset.collate, **options)
    done = 0
    iterator = iter(loader)
    next(iterator)  # warm-up
    start = time.perf_counter()
    while done < batches:
        for _ in iterator:
            done += 1
            if done == batches:
                break
        else:
            iterator = iter(loader)
    return batches * batch_size / (time.perf_counter() - start)


MODES = {
    "per-sample": "__getitem__ x B + default collate",
    "getitems": "__getitems__ (one gather) + default collate",
    "collate": "__getitems__ + collate_fn=EpisodeDataset.collate",
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=24)
    parser.add_argument("--frames", type=int, default=50)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--batches", type=int, default=40)
    parser.add_argument(
        "--image", type=Path, help="an (H, W, 3) uint8 .npy frame for the codec table"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)  # the data path runs beside training, not instead of it
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s)")

    if args.image is not None:
        codec_table(np.load(args.image))
    sample = synthetic_episode(1, (240, 320), np.random.default_rng(0))["image"][0]
    codec_table(sample)

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "bench"
        start = time.perf_counter()
        make_synthetic_dataset(root, episodes=args.episodes, frames=args.frames)
        write_s = time.perf_counter() - start
        meta = read_meta(root)
        frames = meta.num_frames
        size = sum(e["bytes"] for e in meta.episodes)
        print(
            f"\nwrite: {frames} frames in {write_s:.2f} s = {frames / write_s:.0f} frames/s "
            f"(generate + PNG + sha256 + atomic rename), {size / frames:.0f} bytes/frame"
        )
        start = time.perf_counter()
        dataset = EpisodeDataset(root, chunk_size=16, progress=False)
        build_s = time.perf_counter() - start
        print(
            f"EpisodeDataset: {len(dataset)} samples verified and decoded in {build_s:.2f} s "
            f"({len(dataset) / build_s:.0f} frames/s), cache {dataset.nbytes / 2**20:.0f} MiB"
        )
        print(f"\nDataLoader, batch {args.batch_size}, num_workers=0, random order:")
        for image_dtype in ("float32", "uint8"):
            dataset.image_dtype = image_dtype
            for mode, label in MODES.items():
                rate = loader_rate(dataset, mode, args.batches, args.batch_size)
                print(
                    f"  {image_dtype:7s} images, {label:44s} {rate:7.0f} samples/s = "
                    f"{args.batch_size / rate * 1e3:6.1f} ms per batch"
                )


if __name__ == "__main__":
    main()
