"""Data order that survives a resume: a sampler that starts part-way and an endless loader.

A resumed run sees exactly the batches the uninterrupted run would have seen: the position (epoch,
batch) is part of every checkpoint.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import torch
from torch.utils.data import DataLoader, Dataset, DistributedSampler

from fovit.training.distributed import get_rank, get_world_size
from fovit.training.rng import check_seed

__all__ = ["ResumableSampler", "ResumableLoader"]


class ResumableSampler(DistributedSampler):
    """A DistributedSampler that can start part-way through an epoch.

    Order per epoch is DistributedSampler's (a permutation seeded by seed + epoch, split over
    ranks); ``set_position(epoch, start)`` skips the first ``start`` indices of this rank's share
    without loading them. Works without a process group when ``num_replicas`` and ``rank`` are
    given (or default to 1, 0).
    """

    def __init__(
        self,
        dataset: Dataset,
        num_replicas: int | None = None,
        rank: int | None = None,
        shuffle: bool = True,
        seed: int = 0,
        drop_last: bool = False,
    ) -> None:
        super().__init__(
            dataset,
            num_replicas=get_world_size() if num_replicas is None else num_replicas,
            rank=get_rank() if rank is None else rank,
            shuffle=shuffle,
            seed=check_seed(seed),
            drop_last=drop_last,
        )
        self.start_index = 0

    def set_position(self, epoch: int, start_index: int = 0) -> None:
        """Next iteration yields epoch ``epoch`` from this rank's ``start_index``-th index on."""
        if not 0 <= start_index <= self.num_samples:
            raise ValueError(f"start_index must be in [0, {self.num_samples}], got {start_index}")
        self.set_epoch(epoch)
        self.start_index = start_index

    def __iter__(self) -> Iterator[int]:
        indices = list(super().__iter__())
        return iter(indices[self.start_index :])

    def __len__(self) -> int:
        return self.num_samples - self.start_index


class ResumableLoader:
    """Endless, epoch-by-epoch batches whose position is part of a checkpoint.

    Iterating yields batches forever (epoch after epoch); ``epoch`` and ``batch_in_epoch`` always
    describe the position after the batch last yielded. ``state_dict()`` / ``load_state_dict()``
    make a resumed run continue with exactly the next batch. Before each epoch,
    ``dataset.set_epoch(epoch)`` is called when the dataset has it (workers are not persistent, so
    they see the new epoch).

    Args:
        dataset: a map-style dataset.
        batch_size: samples per batch on this process.
        shuffle: shuffle each epoch.
        drop_last: drop the last incomplete batch of an epoch (and make ranks' shares equal).
        seed: shuffling seed (the same on every rank).
        num_workers: DataLoader worker processes.
        num_replicas, rank: default to the process group's world size and rank.
        collate_fn, pin_memory: passed to DataLoader.
    """

    def __init__(
        self,
        dataset: Dataset,
        batch_size: int,
        *,
        shuffle: bool = True,
        drop_last: bool = True,
        seed: int = 0,
        num_workers: int = 0,
        num_replicas: int | None = None,
        rank: int | None = None,
        collate_fn: Callable[[list[Any]], Any] | None = None,
        pin_memory: bool = False,
    ) -> None:
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size must be a positive int, got {batch_size!r}")
        if isinstance(num_workers, bool) or not isinstance(num_workers, int) or num_workers < 0:
            raise ValueError(f"num_workers must be an int >= 0, got {num_workers!r}")
        self.dataset = dataset
        self.batch_size = batch_size
        self.drop_last = drop_last
        self.seed = check_seed(seed)
        self.num_workers = num_workers
        self.collate_fn = collate_fn
        self.pin_memory = pin_memory
        self.sampler = ResumableSampler(
            dataset, num_replicas, rank, shuffle=shuffle, seed=seed, drop_last=drop_last
        )
        if self.steps_per_epoch == 0:
            raise ValueError(
                f"dataset of {len(dataset)} samples gives no full batch of {batch_size} per "
                f"process ({self.sampler.num_replicas} processes): use a smaller batch or more data"
            )
        self.epoch = 0
        self.batch_in_epoch = 0

    @property
    def steps_per_epoch(self) -> int:
        """Batches per epoch on this process."""
        per_rank = self.sampler.num_samples
        return (
            per_rank // self.batch_size if self.drop_last else math.ceil(per_rank / self.batch_size)
        )

    def state_dict(self) -> dict[str, int]:
        """Position after the last yielded batch."""
        return {"epoch": self.epoch, "batch_in_epoch": self.batch_in_epoch, "seed": self.seed}

    def load_state_dict(self, state: Mapping[str, int]) -> None:
        """Continue from a saved position (the next batch is the one after it)."""
        if state.get("seed", self.seed) != self.seed:
            warnings.warn(
                f"data seed changed from {state['seed']} to {self.seed}: resumed order differs",
                stacklevel=2,
            )
        self.epoch = int(state["epoch"])
        self.batch_in_epoch = int(state["batch_in_epoch"])
        if self.batch_in_epoch > self.steps_per_epoch:
            raise ValueError(
                f"saved position batch {self.batch_in_epoch} exceeds {self.steps_per_epoch} "
                "batches per epoch: dataset, batch size or world size changed since the checkpoint"
            )

    def __iter__(self) -> Iterator[Any]:
        while True:
            if self.batch_in_epoch >= self.steps_per_epoch:
                self.epoch += 1
                self.batch_in_epoch = 0
            self.sampler.set_position(self.epoch, self.batch_in_epoch * self.batch_size)
            if hasattr(self.dataset, "set_epoch"):
                self.dataset.set_epoch(self.epoch)
            # A private generator: creating the iterator must not consume the global torch RNG,
            # whose state the checkpoint captures (it seeds worker base seeds).
            generator = torch.Generator().manual_seed(self.seed * 100_003 + self.epoch)
            loader = DataLoader(
                self.dataset,
                batch_size=self.batch_size,
                sampler=self.sampler,
                drop_last=self.drop_last,
                num_workers=self.num_workers,
                collate_fn=self.collate_fn,
                pin_memory=self.pin_memory,
                generator=generator,
                persistent_workers=False,
            )
            for batch in loader:
                self.batch_in_epoch += 1
                yield batch
            self.epoch += 1
            self.batch_in_epoch = 0
