"""Export the left-eye frames of a dataset as image files (e.g. for MAE pretraining).

PNG and JPEG datasets already hold one encoded image per frame: those bytes are written out as they
are (no re-encoding, identical pixels); "raw" datasets are encoded to PNG.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from fovit_robot import vocab
from fovit_robot.data import format as fmt

__all__ = ["export_frames"]


def export_frames(
    root: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    stride: int = 1,
    episodes: Sequence[int] | None = None,
    progress: bool = True,
) -> list[Path]:
    """Write every ``stride``-th left-eye frame of the selected episodes to ``out_dir``.

    Files are named ``<task>_ep<episode:06d>_f<frame:06d>.png`` (``.jpg`` for JPEG datasets) and
    written atomically; existing files are overwritten. Episodes are verified first.

    Args:
        root: dataset directory.
        out_dir: output folder (created).
        stride: keep frames 0, stride, 2 * stride, ... of each episode.
        episodes: dataset episode indices; None exports all.
        progress: show a progress bar.

    Returns:
        The written paths, in order.

    Raises:
        CorruptEpisodeError: a selected episode fails verification.
    """
    from fovit.utils import atomic_write_bytes
    from fovit_robot.data.progress import episode_bar

    if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
        raise ValueError(f"stride must be a positive int, got {stride!r}")
    meta = fmt.read_meta(root)
    selected = list(range(meta.num_episodes)) if episodes is None else [int(e) for e in episodes]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    suffix = ".jpg" if meta.image_codec == "jpeg" else ".png"
    written = []
    bar = episode_bar(len(selected), "exporting frames", progress)
    with bar:
        for episode in selected:
            frames = fmt.load_episode(root, episode, meta=meta, decode_images=False)
            count = len(frames[vocab.STATE_KEY])
            for t in range(0, count, stride):
                path = out / f"{meta.task}_ep{episode:06d}_f{t:06d}{suffix}"
                if meta.image_codec == "raw":
                    from fovit.images import write_image

                    write_image(path, frames[vocab.IMAGE_KEY][t])
                else:
                    encoded = frames[vocab.IMAGE_KEY + fmt.ENCODED_SUFFIX]
                    offsets = frames[vocab.IMAGE_KEY + fmt.OFFSETS_SUFFIX]
                    atomic_write_bytes(encoded[offsets[t] : offsets[t + 1]].tobytes(), path)
                written.append(path)
            bar.update(items=len(range(0, count, stride)))
    return written
