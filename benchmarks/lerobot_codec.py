"""What each LeRobot export codec does to the left-eye frames: pixel error, size and speed.

    python -m fovit_robot.record --task cube_transfer --episodes 3 --out /tmp/cube3 --seed 0
    python benchmarks/lerobot_codec.py /tmp/cube3

For every codec of ``fovit_robot.data.lerobot.VIDEO_CODECS`` the dataset is exported to a
LeRobotDataset v3.0, read back with ``LeRobotReader`` and compared with the stored PNG frames:
max and mean absolute error in 0..255 levels over every pixel and channel, PSNR, bytes per frame
of the video, and export / read time per frame, side by side in one run. State, action, gaze,
stage and timestamps are compared too (they must be bit-exact for every codec).
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from fovit_robot import vocab
from fovit_robot.data import format as fmt
from fovit_robot.data.lerobot import VIDEO_CODECS, LeRobotReader, export_lerobot


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("data", help="a fovit dataset folder")
    args = parser.parse_args()
    meta = fmt.read_meta(args.data)
    stored = [fmt.load_episode(args.data, i, meta=meta) for i in range(meta.num_episodes)]
    frames = sum(len(e[vocab.STATE_KEY]) for e in stored)
    height, width = meta.features[vocab.IMAGE_KEY]["shape"][:2]
    print(f"{args.data}: {meta.num_episodes} episodes, {frames} frames of {height}x{width}")
    print(
        f"{'codec':<9} {'encoder':<11} {'max err':>7} {'mean err':>8} {'PSNR dB':>8} "
        f"{'bytes/frame':>11} {'export ms/f':>11} {'read ms/f':>9}  vectors"
    )
    with tempfile.TemporaryDirectory() as scratch:
        for name, codec in VIDEO_CODECS.items():
            out = Path(scratch) / name
            start = time.perf_counter()
            export_lerobot(args.data, out, codec=name, progress=False)
            export_s = time.perf_counter() - start
            start = time.perf_counter()
            reader = LeRobotReader(out)
            read = [reader.read_episode(i) for i in range(reader.num_episodes)]
            read_s = time.perf_counter() - start
            errors = np.concatenate(
                [
                    np.abs(r[vocab.IMAGE_KEY].astype(np.int16) - s[vocab.IMAGE_KEY]).ravel()
                    for r, s in zip(read, stored, strict=True)
                ]
            )
            mse = float(np.mean(errors.astype(np.float64) ** 2))
            psnr = math.inf if mse == 0 else 10 * math.log10(255**2 / mse)
            exact = all(
                np.array_equal(r[k], s[k])
                for r, s in zip(read, stored, strict=True)
                for k in (
                    vocab.STATE_KEY,
                    vocab.ACTION_KEY,
                    vocab.GAZE_KEY,
                    vocab.GAZE_RIGHT_KEY,
                    vocab.STAGE_KEY,
                    vocab.TIMESTAMP_KEY,
                )
            )
            video_bytes = sum(p.stat().st_size for p in out.glob("videos/**/*.mp4"))
            print(
                f"{name:<9} {codec.encoder:<11} {errors.max():>7d} {errors.mean():>8.3f} "
                f"{psnr:>8.2f} {video_bytes / frames:>11.0f} {1e3 * export_s / frames:>11.2f} "
                f"{1e3 * read_s / frames:>9.2f}  {'exact' if exact else 'DIFFER'}"
            )


if __name__ == "__main__":
    main()
