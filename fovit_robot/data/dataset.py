"""EpisodeDataset: chunked training samples from a recorded dataset, served from memory.

Every selected episode is verified (SHA-256 and structure) and decoded once, at construction, into
one contiguous uint8 image tensor (N, 3, H, W) and float32 vector tensors; the (frame -> action
chunk) index table is precomputed. A sample is then a handful of tensor gathers, so loading stays
far below a training step's time (``benchmarks/data_loading.py`` measures it).

Sample ``i`` (frame ``t`` of episode ``e``), with K = ``chunk_size``:

================================  =================  ==============================================
key                               shape, dtype       meaning
================================  =================  ==============================================
``observation.images.left_eye``   (3, H, W) float32  RGB in [0, 1] (``image_dtype="uint8"``: 0..255)
``observation.state``             (S,) float32       joint state at t (raw, not normalised)
``observation.gaze``              (2,) float32       left-eye gaze at t, (x, y) in [-1, 1]
``observation.gaze_right``        (2,) float32       right-eye gaze at t
``action``                        (K, A) float32     actions t .. t+K-1 of the same episode
``action.gaze``                   (K, 2) float32     left-eye gaze t .. t+K-1 (Fov-Act's extra dims)
``action_is_pad``                 (K,) bool          True where t+k is past the episode's end; the
                                                     padded rows repeat the episode's last row
``stage``                         () int64           task stage at t
``episode_index``                 () int64           dataset episode index e
``frame_index``                   () int64           t
``index``                         () int64           i (position in this dataset)
``timestamp``                     () float32         seconds since the episode start
================================  =================  ==============================================

Indexing with a list / tensor / slice of positions returns the same keys batched (leading B), built
by one gather per key. ``DataLoader(ds, batch_size=B)`` (and ``fovit.training.ResumableLoader``) get
that path through ``__getitems__``; pass ``collate_fn=EpisodeDataset.collate`` so that the batch is
not stacked a second time.

Images are float in [0, 1] by default (the convention of LeRobot and of :class:`fovit.Foveator`);
the ImageNet mean/std normalisation and the min-max normalisation of state and action (with
:attr:`EpisodeDataset.stats`) belong to the policy, which must undo them at inference.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch.utils.data import Dataset, default_collate

from fovit_robot.data import format as fmt
from fovit_robot.data.format import RunningStats
from fovit_robot.vocab import (
    ACTION_GAZE_KEY,
    ACTION_IS_PAD_KEY,
    ACTION_KEY,
    EPISODE_INDEX_KEY,
    FRAME_INDEX_KEY,
    GAZE_KEY,
    GAZE_RIGHT_KEY,
    IMAGE_KEY,
    INDEX_KEY,
    STAGE_KEY,
    STATE_KEY,
    STATS_KEYS,
    TIMESTAMP_KEY,
)

__all__ = [
    "EpisodeDataset",
    "SampleBatch",
    "read_dataset_meta",
    "split_episodes",
    "ACTION_GAZE_KEY",
    "ACTION_IS_PAD_KEY",
]


class SampleBatch(Sequence):
    """A gathered batch that also reads as a sequence of B per-sample dicts (views, made lazily).

    Attributes:
        batch: key -> (B, ...) tensor, as returned by ``dataset[indices]``.
    """

    def __init__(self, batch: dict[str, torch.Tensor]) -> None:
        self.batch = batch
        self._size = len(batch[INDEX_KEY])

    def __len__(self) -> int:
        return self._size

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:  # type: ignore[override]
        if not -self._size <= i < self._size:
            raise IndexError(f"sample {i} of a batch of {self._size}")
        return {key: value[i] for key, value in self.batch.items()}


def read_dataset_meta(root: str | os.PathLike, keys: Any = None) -> fmt.DatasetMeta:
    """The index of a fovit dataset, or a fovit description of a LeRobot dataset.

    Args:
        root: a fovit dataset (``meta.json``) or a LeRobot root (``meta/info.json``).
        keys: a :class:`fovit_robot.data.lerobot.KeyMap` (LeRobot roots only).

    Raises:
        FileNotFoundError: ``root`` is neither.
        ValueError: ``keys`` given for a fovit dataset; see also
            :func:`fovit_robot.data.format.read_meta`
            and :class:`fovit_robot.data.lerobot.LeRobotReader`.
    """
    from fovit_robot.data import lerobot

    if lerobot.is_lerobot_dataset(root):
        return lerobot.LeRobotReader(root, keys).fovit_meta()
    if keys is not None:
        raise ValueError(
            f"LeRobot keys were given, but {root} is a fovit dataset, not a LeRobot one"
        )
    if not (Path(root) / fmt.META_FILE).is_file():
        raise FileNotFoundError(
            f"no dataset at {Path(root)}: neither a fovit dataset ({fmt.META_FILE}) nor a LeRobot "
            f"dataset ({lerobot.INFO_PATH})"
        )
    return fmt.read_meta(root)


def split_episodes(
    root_or_count: str | os.PathLike | int, held_out: float = 0.1, seed: int = 0
) -> tuple[list[int], list[int]]:
    """Split episode indices into (train, held-out), at random but reproducibly.

    Args:
        root_or_count: a dataset directory, or the number of episodes.
        held_out: fraction of episodes held out, in [0, 1); at least one when > 0 and there are >=
            2.
        seed: permutation seed.

    Returns:
        (train, held_out) sorted lists of episode indices.
    """
    if isinstance(root_or_count, int) and not isinstance(root_or_count, bool):
        count = root_or_count
    else:
        count = read_dataset_meta(root_or_count).num_episodes
    if not 0.0 <= held_out < 1.0:
        raise ValueError(f"held_out must be a fraction in [0, 1), got {held_out!r}")
    if count < 1:
        raise ValueError(f"need at least one episode to split, got {count}")
    num_held = int(round(held_out * count))
    if held_out > 0 and count >= 2:
        num_held = min(max(num_held, 1), count - 1)
    order = np.random.default_rng(seed).permutation(count)
    return sorted(order[num_held:].tolist()), sorted(order[:num_held].tolist())


class EpisodeDataset(Dataset):
    """Training samples (image, state, gaze, action chunk) from a dataset written by DatasetWriter,
    or from a LeRobot dataset (v3.0 or v2.1, read by :class:`fovit_robot.data.lerobot.LeRobotReader`
    and decoded once into the same in-memory cache).

    Args:
        root: dataset directory (fovit's ``meta.json``, or a LeRobot root with ``meta/info.json``).
        chunk_size: K, the number of actions per sample (16 upstream).
        image_size: (H, W) to resize images to once at load (area filter when shrinking); None keeps
            the stored size (240x320).
        episodes: dataset episode indices to use (e.g. the train part of :func:`split_episodes`);
            None uses all.
        image_dtype: "float32" for [0, 1] floats (default) or "uint8" for 0..255 (4x less memory
            traffic per batch; convert on the device).
        verify: check each episode's SHA-256 against the index (corrupt episodes always raise;
            LeRobot datasets have no checksums, their files are checked for consistency).
        progress: show a progress bar while decoding.
        keys: for a LeRobot root, which of its features are the image, state, action, gazes and
            stage (a :class:`fovit_robot.data.lerobot.KeyMap`; default: fovit's own key names).

    Raises:
        CorruptEpisodeError: a selected episode is missing, truncated, modified or malformed.
        LeRobotFormatError: a LeRobot root that is malformed, or lacks a key of ``keys``.
        ValueError: bad arguments, or a dataset without episodes.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        chunk_size: int = 16,
        *,
        image_size: tuple[int, int] | None = None,
        episodes: Sequence[int] | None = None,
        image_dtype: Literal["float32", "uint8"] = "float32",
        verify: bool = True,
        progress: bool = True,
        keys: Any = None,
    ) -> None:
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
            raise ValueError(f"chunk_size must be a positive int, got {chunk_size!r}")
        if image_dtype not in ("float32", "uint8"):
            raise ValueError(f"image_dtype must be 'float32' or 'uint8', got {image_dtype!r}")
        if image_size is not None:
            if len(image_size) != 2 or not all(isinstance(s, int) and s > 0 for s in image_size):
                raise ValueError(f"image_size must be (H, W) positive ints, got {image_size!r}")
            image_size = (int(image_size[0]), int(image_size[1]))
        self.root = Path(root)
        from fovit_robot.data import lerobot

        self._reader = (
            lerobot.LeRobotReader(self.root, keys) if lerobot.is_lerobot_dataset(root) else None
        )
        self.meta = (
            self._reader.fovit_meta() if self._reader else read_dataset_meta(self.root, keys)
        )
        if self.meta.num_episodes == 0:
            raise ValueError(f"{self.root} holds no episodes")
        if episodes is None:
            episodes = range(self.meta.num_episodes)
        self.episodes = [int(e) for e in episodes]
        bad = [e for e in self.episodes if not 0 <= e < self.meta.num_episodes]
        if bad or not self.episodes or len(set(self.episodes)) != len(self.episodes):
            raise ValueError(
                f"episodes must be distinct indices in [0, {self.meta.num_episodes}); got "
                f"{list(episodes)!r}" + (f" ({bad} out of range)" if bad else "")
            )
        self.chunk_size = chunk_size
        self.image_dtype = image_dtype
        stored = tuple(self.meta.features[IMAGE_KEY]["shape"])
        self.image_size = image_size or (stored[0], stored[1])
        self._load(verify, progress)

    def _load(self, verify: bool, progress: bool) -> None:
        from fovit.images import resize
        from fovit_robot.data.progress import episode_bar

        lengths = [int(self.meta.episodes[e]["num_frames"]) for e in self.episodes]
        total = sum(lengths)
        height, width = self.image_size
        self._images = torch.empty((total, 3, height, width), dtype=torch.uint8)
        columns: dict[str, list[np.ndarray]] = {
            k: [] for k in (*STATS_KEYS, STAGE_KEY, TIMESTAMP_KEY)
        }
        start = 0
        bar = episode_bar(len(self.episodes), "decoding episodes", progress)
        with bar:
            for episode, length in zip(self.episodes, lengths, strict=True):
                if self._reader is not None:
                    frames = self._reader.read_episode(episode)
                else:
                    frames = fmt.load_episode(self.root, episode, meta=self.meta, verify=verify)
                images = frames[IMAGE_KEY]
                if images.shape[1:3] != self.image_size:
                    images = np.stack([resize(image, self.image_size) for image in images])
                self._images[start : start + length] = torch.from_numpy(images).permute(0, 3, 1, 2)
                for key in columns:
                    columns[key].append(frames[key])
                start += length
                bar.update(items=length)
        as_tensor = {k: torch.from_numpy(np.concatenate(v)) for k, v in columns.items()}
        self._vectors = {k: as_tensor[k].float() for k in STATS_KEYS}
        self._stage = as_tensor[STAGE_KEY].long()
        self._timestamp = as_tensor[TIMESTAMP_KEY].float()
        lengths_t = torch.tensor(lengths)
        starts = torch.cumsum(lengths_t, 0) - lengths_t
        self._episode_index = torch.repeat_interleave(torch.tensor(self.episodes), lengths_t)
        self._frame_index = torch.arange(total) - torch.repeat_interleave(starts, lengths_t)
        last = torch.repeat_interleave(starts + lengths_t - 1, lengths_t)
        steps = torch.arange(self.chunk_size)
        chunk = torch.arange(total)[:, None] + steps[None, :]
        self._chunk_is_pad = chunk > last[:, None]
        self._chunk_index = torch.minimum(chunk, last[:, None])
        self._episode_starts = starts
        self._episode_lengths = lengths_t
        self._stats = {k: RunningStats.of(self._vectors[k].double().numpy()) for k in STATS_KEYS}

    # -- accessors -------------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self._images)

    @property
    def num_episodes(self) -> int:
        return len(self.episodes)

    @property
    def state_dim(self) -> int:
        return self._vectors[STATE_KEY].shape[1]

    @property
    def action_dim(self) -> int:
        return self._vectors[ACTION_KEY].shape[1]

    @property
    def nbytes(self) -> int:
        """Memory held by the decoded cache (images, vectors and index tables), in bytes."""
        tensors = [self._images, self._chunk_index, self._chunk_is_pad, *self._vectors.values()]
        return sum(t.numel() * t.element_size() for t in tensors)

    @property
    def fps(self) -> float:
        return self.meta.fps

    @property
    def task(self) -> str:
        return self.meta.task

    @property
    def stats(self) -> dict[str, dict[str, torch.Tensor]]:
        """Statistics of the frames in this dataset (the selected episodes only).

        Returns:
            key ("observation.state", "action", "observation.gaze", "observation.gaze_right") ->
            {"min", "max", "mean", "std"} -> (D,) float32 tensors. With every episode selected they
            equal ``meta.json``'s statistics.
        """
        return {
            key: {
                name: torch.as_tensor(getattr(stats, name), dtype=torch.float32)
                for name in ("min", "max", "mean", "std")
            }
            for key, stats in self._stats.items()
        }

    def episode_range(self, position: int) -> tuple[int, int]:
        """(start, stop) sample positions of the ``position``-th selected episode."""
        start = int(self._episode_starts[position])
        return start, start + int(self._episode_lengths[position])

    # -- samples ---------------------------------------------------------------------------------

    def _positions(self, index: Any) -> torch.Tensor:
        count = len(self)
        if isinstance(index, slice):
            return torch.arange(count)[index]
        positions = torch.as_tensor(index)
        if positions.dtype == torch.bool or positions.is_floating_point():
            raise TypeError(f"index must be integers, got dtype {positions.dtype}")
        if positions.ndim != 1:
            raise IndexError(
                f"index must be an int or a 1-D sequence, got shape {tuple(positions.shape)}"
            )
        positions = positions.long()
        if positions.numel() and (positions.min() < -count or positions.max() >= count):
            raise IndexError(f"index out of range for a dataset of {count} samples: {index!r}")
        return torch.where(positions < 0, positions + count, positions)

    def __getitem__(
        self, index: int | Sequence[int] | torch.Tensor | slice
    ) -> dict[str, torch.Tensor]:
        """One sample (int index) or a batch (list, tensor or slice of indices); see the module
        docstring."""
        scalar = isinstance(index, int | np.integer) or (
            isinstance(index, torch.Tensor | np.ndarray) and index.ndim == 0
        )
        if scalar:  # gather a batch of one: every tensor is a fresh copy, never a view of the cache
            return {
                key: value[0] for key, value in self._batch(self._positions([int(index)])).items()
            }
        return self._batch(self._positions(index))

    def __getitems__(self, indices: Sequence[int]) -> SampleBatch:
        """What ``DataLoader(batch_size=B)`` calls: one vectorised gather for the whole batch.

        Returns a :class:`SampleBatch`: the default collate stacks its per-sample views as usual;
        :meth:`collate` returns the gathered batch directly (no second copy).
        """
        return SampleBatch(self._batch(self._positions(list(indices))))

    @staticmethod
    def collate(samples: Sequence[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
        """collate_fn for DataLoader / ResumableLoader: the batch from :meth:`__getitems__` as is.

        Anything else (a list of sample dicts) goes through torch's default collate.
        """
        if isinstance(samples, SampleBatch):
            return samples.batch
        return default_collate(list(samples))

    def _batch(self, positions: torch.Tensor) -> dict[str, torch.Tensor]:
        # index_select, not x[positions]: for the 4-D image cache it is ~10x faster on CPU.
        flat_chunk = self._chunk_index.index_select(0, positions).reshape(-1)
        chunk_shape = (len(positions), self.chunk_size, -1)
        images = self._images.index_select(0, positions)
        if self.image_dtype == "float32":
            images = images.float().div_(255.0)

        def rows(values: torch.Tensor) -> torch.Tensor:
            return values.index_select(0, positions)

        return {
            IMAGE_KEY: images,
            STATE_KEY: rows(self._vectors[STATE_KEY]),
            GAZE_KEY: rows(self._vectors[GAZE_KEY]),
            GAZE_RIGHT_KEY: rows(self._vectors[GAZE_RIGHT_KEY]),
            ACTION_KEY: self._vectors[ACTION_KEY].index_select(0, flat_chunk).reshape(chunk_shape),
            ACTION_GAZE_KEY: self._vectors[GAZE_KEY]
            .index_select(0, flat_chunk)
            .reshape(chunk_shape),
            ACTION_IS_PAD_KEY: rows(self._chunk_is_pad),
            STAGE_KEY: rows(self._stage),
            EPISODE_INDEX_KEY: rows(self._episode_index),
            FRAME_INDEX_KEY: rows(self._frame_index),
            INDEX_KEY: positions.clone(),
            TIMESTAMP_KEY: rows(self._timestamp),
        }

    def __repr__(self) -> str:
        return (
            f"EpisodeDataset({str(self.root)!r}, task={self.task!r}, episodes={self.num_episodes}, "
            f"samples={len(self)}, chunk_size={self.chunk_size}, image_size={self.image_size}, "
            f"image_dtype={self.image_dtype!r})"
        )
