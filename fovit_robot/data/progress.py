"""The progress bar of the data tools (record, decode, export, LeRobot import/export): one step per
episode, frames counted as items."""

from __future__ import annotations

from typing import Any

__all__ = ["episode_bar"]


def episode_bar(total: int, desc: str, progress: bool = True, initial: int = 0) -> Any:
    """A :class:`fovit.training.ProgressBar` over ``total`` episodes that counts frames.

    Args:
        total: episodes in the whole job.
        desc: the label in front ("record CubeTransfer").
        progress: False hides the bar; True draws it on rank 0.
        initial: episodes already done (a resumed recording).
    """
    from fovit.training import ProgressBar

    return ProgressBar(
        total,
        initial=initial,
        desc=desc,
        unit="ep",
        item_unit="frames",
        enabled=None if progress else False,
    )
