"""Gaze / frame synchronisation: one gaze per frame from an unreliable eye-tracker stream.

The recording loop shows frame ``k`` to the operator; the headset measures where the eyes looked on
it and echoes the sample back tagged with ``k``. Samples arrive late, out of order, twice, or never,
and a blink yields NaN. This module turns that stream into one gaze per frame:

- A sample tagged ``k`` is a measurement at frame ``k``'s time. **Interpolation runs over time**:
  the frame's timestamp when timestamps are given, otherwise the frame id itself (so without
  timestamps it is interpolation by frame id). Time is the physically right axis: the eyes move in
  time, and frames can be unevenly spaced (skipped ids, render jitter).
- A frame with a sample gets it (``MEASURED``); a frame between two measured frames gets the linear
  interpolation in time (``INTERPOLATED``); frames before the first / after the last sample hold the
  nearest one (``HELD``).
- NaN or infinite samples count as dropped. Several samples for one frame are merged by
  ``duplicates``: ``"mean"`` (default; a retransmission is identical, two real measurements
  average), ``"first"``, ``"last"`` (arrival order) or ``"error"``.
- With no usable sample at all there is nothing to interpolate: a ``ValueError`` unless a
  ``default`` gaze is given (e.g. ``(0, 0)``, the image centre), which then fills every frame
  (``DEFAULT``).
- Samples tagged with an id that is not a frame are ignored and counted as ``unmatched``.

Two APIs compute the same thing: :func:`sync_gaze` for a whole recording at once, and
:class:`GazeSynchronizer` for a live stream (push frames, push samples, pop frames whose gaze is
final). :func:`simulate_tracker` and :func:`replay` imitate a headset with latency, jitter, drops
and duplicates.

Example:
    >>> sync = GazeSynchronizer(latency=2)               # a sample arrives at most 2 frames late
    >>> sync.push_frame(0); sync.push_frame(1); sync.push_gaze(0, [0.0, 0.0])
    True
    >>> [f.frame_id for f in sync.pop_ready()]   # frame 0 waits: a duplicate may still arrive
    []
    >>> sync.push_frame(3); sync.push_gaze(3, [0.3, 0.0])
    True
    >>> [(f.frame_id, round(float(f.gaze[0]), 3)) for f in sync.flush()]
    [(0, 0.0), (1, 0.1), (3, 0.3)]
"""

from __future__ import annotations

import bisect
import enum
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import numpy as np

__all__ = [
    "GazeSource",
    "SyncResult",
    "sync_gaze",
    "SyncedFrame",
    "SyncStats",
    "GazeSynchronizer",
    "GazeArrival",
    "simulate_tracker",
    "replay",
]

DuplicatePolicy = Literal["mean", "first", "last", "error"]
_DUPLICATE_POLICIES = ("mean", "first", "last", "error")


class GazeSource(enum.IntEnum):
    """Where a frame's gaze came from."""

    MEASURED = 0  # the frame's own sample
    INTERPOLATED = 1  # linear in time between the nearest measured frames before and after
    HELD = 2  # before the first or after the last measured frame: the nearest sample, held
    DEFAULT = 3  # no usable sample at all: the ``default`` gaze


class SyncResult(NamedTuple):
    """Output of :func:`sync_gaze`.

    Attributes:
        gaze: (T, D) float64, one gaze per frame.
        source: (T,) int8, a :class:`GazeSource` per frame.
        num_nan: samples dropped because they were NaN or infinite.
        num_unmatched: samples whose frame id is not among the frames.
        num_duplicates: samples merged into an earlier sample of the same frame.
    """

    gaze: np.ndarray
    source: np.ndarray
    num_nan: int
    num_unmatched: int
    num_duplicates: int


def _check_policy(duplicates: str) -> None:
    if duplicates not in _DUPLICATE_POLICIES:
        raise ValueError(f"duplicates must be one of {_DUPLICATE_POLICIES}, got {duplicates!r}")


def _check_default(default: Sequence[float] | np.ndarray | None, dim: int) -> np.ndarray | None:
    if default is None:
        return None
    value = np.asarray(default, dtype=np.float64)
    if value.shape != (dim,) or not np.all(np.isfinite(value)):
        raise ValueError(f"default gaze must be {dim} finite numbers, got {default!r}")
    return value


def _check_increasing(name: str, values: np.ndarray) -> None:
    bad = np.flatnonzero(np.diff(values) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise ValueError(
            f"{name} must be strictly increasing; {name}[{i}]={values[i]!r} follows "
            f"{name}[{i - 1}]={values[i - 1]!r}"
        )


def sync_gaze(
    frame_ids: Sequence[int] | np.ndarray,
    sample_ids: Sequence[int] | np.ndarray,
    sample_gaze: Sequence[Sequence[float]] | np.ndarray,
    *,
    timestamps: Sequence[float] | np.ndarray | None = None,
    duplicates: DuplicatePolicy = "mean",
    default: Sequence[float] | np.ndarray | None = None,
) -> SyncResult:
    """Give every frame a gaze from samples tagged with frame ids (a whole recording at once).

    Args:
        frame_ids: (T,) int, strictly increasing (gaps allowed).
        sample_ids: (M,) int, the frame id each sample was measured on, in arrival order.
        sample_gaze: (M, D) float, the samples (NaN/inf rows are dropped).
        timestamps: (T,) float seconds, strictly increasing; None interpolates by frame id.
        duplicates: how several samples of one frame merge: "mean", "first", "last" or "error".
        default: (D,) gaze for every frame when no usable sample exists; None raises instead.

    Returns:
        A :class:`SyncResult` with gaze (T, D) float64 and source (T,) int8.

    Raises:
        ValueError: on malformed input, or when no usable sample exists and ``default`` is None.
    """
    _check_policy(duplicates)
    frames = np.asarray(frame_ids)
    if frames.ndim != 1 or frames.size == 0 or not np.issubdtype(frames.dtype, np.integer):
        raise ValueError(
            f"frame_ids must be a non-empty 1-D integer array, got {frames.dtype} {frames.shape}"
        )
    _check_increasing("frame_ids", frames)
    ids = np.asarray(sample_ids).reshape(-1)
    if ids.size and not np.issubdtype(ids.dtype, np.integer):
        raise ValueError(f"sample_ids must be integers, got dtype {ids.dtype}")
    values = np.asarray(sample_gaze, dtype=np.float64)
    if values.size == 0:
        values = values.reshape(0, _default_dim(default))
    if values.ndim != 2 or values.shape[0] != ids.size:
        raise ValueError(
            f"sample_gaze must be (M, D) with M = len(sample_ids) = {ids.size}, got {values.shape}"
        )
    dim = values.shape[1]
    fill = _check_default(default, dim)
    if timestamps is None:
        times = frames.astype(np.float64)
    else:
        times = np.asarray(timestamps, dtype=np.float64)
        if times.shape != frames.shape or not np.all(np.isfinite(times)):
            raise ValueError(f"timestamps must be {frames.shape} finite floats, got {times.shape}")
        _check_increasing("timestamps", times)

    finite = np.all(np.isfinite(values), axis=1)
    num_nan = int((~finite).sum())
    ids, values = ids[finite], values[finite]
    position = np.searchsorted(frames, ids)
    matched = (position < frames.size) & (frames[np.minimum(position, frames.size - 1)] == ids)
    num_unmatched = int((~matched).sum())
    position, values = position[matched], values[matched]

    # Merge duplicates, keeping arrival order within each frame (stable sort).
    order = np.argsort(position, kind="stable")
    position, values = position[order], values[order]
    known, first_index, counts = np.unique(position, return_index=True, return_counts=True)
    num_duplicates = int(position.size - known.size)
    if num_duplicates and duplicates == "error":
        dup = frames[known[counts > 1][0]]
        raise ValueError(f"frame {dup} has several gaze samples and duplicates='error'")
    if duplicates == "first":
        merged = values[first_index]
    elif duplicates == "last":
        merged = values[first_index + counts - 1]
    else:
        merged = (
            np.add.reduceat(values, first_index, axis=0) / counts[:, None] if known.size else values
        )

    count = frames.size
    if known.size == 0:
        if fill is None:
            raise ValueError(
                f"no usable gaze sample for any of the {count} frames ({num_nan} NaN, "
                f"{num_unmatched} unmatched); pass default=(x, y) to fill them"
            )
        gaze = np.broadcast_to(fill, (count, dim)).copy()
        return SyncResult(
            gaze,
            np.full(count, GazeSource.DEFAULT, np.int8),
            num_nan,
            num_unmatched,
            num_duplicates,
        )
    known_times = times[known]
    gaze = np.stack([np.interp(times, known_times, merged[:, d]) for d in range(dim)], axis=1)
    source = np.full(count, GazeSource.INTERPOLATED, np.int8)
    source[: known[0]] = GazeSource.HELD
    source[known[-1] + 1 :] = GazeSource.HELD
    source[known] = GazeSource.MEASURED
    gaze[known] = merged  # exact, not re-derived through interp
    return SyncResult(gaze, source, num_nan, num_unmatched, num_duplicates)


def _default_dim(default: Sequence[float] | np.ndarray | None) -> int:
    """Gaze dimension implied by ``default`` (2 when None); used when there are no samples."""
    return 2 if default is None else int(np.asarray(default).size)


@dataclass(frozen=True)
class SyncedFrame:
    """A frame popped from :class:`GazeSynchronizer`.

    Attributes:
        frame_id: the frame's id.
        timestamp: its time (the frame id when the stream has no timestamps).
        gaze: (D,) float64.
        source: how the gaze was obtained.
        forced: True when popped by ``max_delay`` before its gaze was final (a later sample might
            have changed it, so the batch result can differ for such frames). Never set by
            ``flush``: at the end of the stream no sample can come any more.
        payload: whatever was passed to :meth:`GazeSynchronizer.push_frame` (e.g. the image).
    """

    frame_id: int
    timestamp: float
    gaze: np.ndarray
    source: GazeSource
    forced: bool = False
    payload: Any = None


@dataclass
class SyncStats:
    """Counters of a :class:`GazeSynchronizer` (every pushed sample lands in exactly one bucket)."""

    frames: int = 0  # frames pushed
    samples: int = 0  # samples pushed
    accepted: int = 0  # used (first sample of a frame, or merged duplicates)
    duplicates: int = 0  # of the accepted, those merged into an earlier sample of the same frame
    late: int = 0  # arrived after the latency bound, or after their frame was popped
    nan: int = 0  # NaN or infinite
    unmatched: int = 0  # tagged with an id that was never pushed as a frame
    forced: int = 0  # frames popped before their gaze was final


@dataclass
class _Samples:
    """The samples of one frame, merged on the fly."""

    first: np.ndarray
    last: np.ndarray
    total: np.ndarray
    count: int = 1

    def add(self, value: np.ndarray) -> None:
        self.last = value
        self.total = self.total + value
        self.count += 1

    def value(self, policy: str) -> np.ndarray:
        if policy == "first":
            return self.first
        if policy == "last":
            return self.last
        return self.total / self.count


@dataclass
class _Frame:
    frame_id: int
    time: float
    payload: Any
    samples: _Samples | None = None


class GazeSynchronizer:
    """Streaming gaze/frame synchronisation with a latency bound.

    The synchroniser keeps a clock: the newest pushed frame's time, or a later ``now`` given to
    :meth:`push_gaze` / :meth:`pop_ready`. Times are timestamps (seconds) if frames are pushed with
    them, otherwise frame ids, and ``latency`` / ``max_delay`` are in the same unit.

    The latency bound is the promise that a sample for frame ``k`` arrives while ``clock - t_k <=
    latency``; once the clock passes that, frame ``k`` is *expired* and later samples for it are
    counted ``late`` and ignored. A frame's gaze is *final*, and the frame can be popped, when no
    acceptable sample could change it: it has its own sample and (with ``duplicates="first"``) that
    is enough, or it has expired; or, for a frame without a sample, a later frame has a final sample
    and every frame in between has expired. Frames pop strictly in order. When every sample arrives
    within the bound, the popped gaze equals :func:`sync_gaze` on the same samples, frame for frame.

    ``max_delay`` bounds how long a frame may wait (e.g. through a long tracker dropout): an older
    frame is popped anyway with the best estimate so far (``forced=True``). :meth:`flush` ends the
    stream and pops everything.

    Args:
        latency: the latency bound (>= 0), in the time unit above.
        dim: gaze dimension (2 for one eye, 4 for both).
        duplicates: "mean", "first", "last" or "error" (see the module docstring).
        default: (dim,) gaze used when no usable sample exists at all; None raises in :meth:`flush`
            instead.
        max_delay: pop frames older than this even if not final; None waits for finality.
    """

    def __init__(
        self,
        latency: float,
        *,
        dim: int = 2,
        duplicates: DuplicatePolicy = "mean",
        default: Sequence[float] | np.ndarray | None = None,
        max_delay: float | None = None,
    ) -> None:
        if not (np.isfinite(latency) and latency >= 0):
            raise ValueError(f"latency must be a finite number >= 0, got {latency!r}")
        if not (isinstance(dim, int) and dim >= 1):
            raise ValueError(f"dim must be a positive int, got {dim!r}")
        if max_delay is not None and not (np.isfinite(max_delay) and max_delay >= 0):
            raise ValueError(f"max_delay must be None or a finite number >= 0, got {max_delay!r}")
        _check_policy(duplicates)
        self.latency = float(latency)
        self.dim = dim
        self.duplicates = duplicates
        self.default = _check_default(default, dim)
        self.max_delay = None if max_delay is None else float(max_delay)
        self.stats = SyncStats()
        self._pending: list[_Frame] = []  # frames not popped yet, in id order, from index _head
        self._head = 0
        self._position: dict[int, int] = {}  # frame id -> index in _pending
        self._measured: list[int] = []  # sorted ids of pending frames that have samples
        self._future: dict[int, list[np.ndarray]] = {}  # samples for ids not pushed yet
        self._anchor: tuple[float, np.ndarray] | None = (
            None  # (time, gaze) of last popped measured frame
        )
        self._last_id: int | None = None
        self._last_time = -np.inf
        self._timestamps: bool | None = None  # whether frames come with timestamps
        self._clock = -np.inf
        self._popped_up_to: int | None = None  # id of the newest popped frame

    @property
    def num_pending(self) -> int:
        """Frames pushed but not popped yet."""
        return len(self._pending) - self._head

    def push_frame(
        self, frame_id: int, timestamp: float | None = None, payload: Any = None
    ) -> None:
        """Register a frame (ids strictly increasing; gaps allowed).

        Args:
            frame_id: the frame's id, as echoed back by the tracker.
            timestamp: its time in seconds; give it for every frame or for none.
            payload: anything to hand back with the popped frame (image, state...).
        """
        if isinstance(frame_id, bool) or not isinstance(frame_id, int | np.integer):
            raise TypeError(f"frame_id must be an int, got {type(frame_id).__name__}")
        frame_id = int(frame_id)
        if self._last_id is not None and frame_id <= self._last_id:
            raise ValueError(f"frame ids must increase: got {frame_id} after {self._last_id}")
        has_time = timestamp is not None
        if self._timestamps is None:
            self._timestamps = has_time
        elif has_time != self._timestamps:
            raise ValueError(f"give a timestamp for every frame or for none (frame {frame_id})")
        time = float(timestamp) if has_time else float(frame_id)
        if not np.isfinite(time) or time <= self._last_time:
            raise ValueError(
                f"timestamps must be finite and increase: got {time} after {self._last_time}"
            )
        self._last_id, self._last_time = frame_id, time
        self._clock = max(self._clock, time)
        self._position[frame_id] = len(self._pending)
        self._pending.append(_Frame(frame_id, time, payload))
        self.stats.frames += 1
        for early_id in sorted(i for i in self._future if i <= frame_id):
            early = self._future.pop(early_id)
            if early_id < frame_id:
                self.stats.unmatched += len(early)
            else:
                for value in early:
                    self._add_sample(self._pending[-1], value)

    def push_gaze(
        self, frame_id: int, gaze: Sequence[float] | np.ndarray, now: float | None = None
    ) -> bool:
        """Deliver one tracker sample.

        Args:
            frame_id: the id of the frame the sample was measured on.
            gaze: (dim,) float; NaN or inf counts as a dropped sample.
            now: the current time, if later than the newest frame's (advances the clock first).

        Returns:
            True if the sample was used (or kept for a frame not pushed yet), False if dropped.
        """
        value = np.asarray(gaze, dtype=np.float64).reshape(-1)
        if value.shape != (self.dim,):
            raise ValueError(f"gaze must have {self.dim} values, got shape {np.shape(gaze)}")
        if now is not None:
            self._advance(now)
        self.stats.samples += 1
        frame_id = int(frame_id)
        if not np.all(np.isfinite(value)):
            self.stats.nan += 1
            return False
        index = self._position.get(frame_id)
        if index is not None:
            frame = self._pending[index]
            if self._expired(frame.time):
                self.stats.late += 1
                return False
            self._add_sample(frame, value)
            return True
        if self._last_id is None or frame_id > self._last_id:
            self._future.setdefault(frame_id, []).append(value)
            return True
        if self._popped_up_to is not None and frame_id <= self._popped_up_to:
            self.stats.late += (
                1  # its frame (or a skipped id older than every pending frame) is gone
            )
        else:
            self.stats.unmatched += 1
        return False

    def pop_ready(self, now: float | None = None) -> list[SyncedFrame]:
        """Pop, in order, every frame whose gaze is final (and those older than ``max_delay``).

        Args:
            now: the current time, if later than the newest frame's (advances the clock first).
        """
        if now is not None:
            self._advance(now)
        out = []
        while self._head < len(self._pending):
            frame = self._pending[self._head]
            force = self.max_delay is not None and self._clock - frame.time > self.max_delay
            popped = self._pop_front(force=force, at_end=False)
            if popped is None:
                break
            out.append(popped)
        return out

    def flush(self) -> list[SyncedFrame]:
        """End of stream: pop every pending frame with the samples known now.

        Raises:
            ValueError: if frames are pending, no usable sample was ever seen and no ``default`` is
                set (the frames stay pending).
        """
        if (
            self.num_pending
            and self._anchor is None
            and not self._measured
            and self.default is None
        ):
            raise ValueError(
                f"no usable gaze sample for the {self.num_pending} pending frames; "
                "construct the GazeSynchronizer with default=(x, y) to fill them"
            )
        out = []
        while self._head < len(self._pending):
            popped = self._pop_front(force=True, at_end=True)
            assert popped is not None
            out.append(popped)
        self.stats.unmatched += sum(len(v) for v in self._future.values())
        self._future.clear()
        return out

    # -- internals ------------------------------------------------------------------------------

    def _advance(self, now: float) -> None:
        if not np.isfinite(now):
            raise ValueError(f"now must be a finite time, got {now!r}")
        self._clock = max(self._clock, float(now))

    def _expired(self, time: float) -> bool:
        return self._clock - time > self.latency

    def _add_sample(self, frame: _Frame, value: np.ndarray) -> None:
        if frame.samples is None:
            frame.samples = _Samples(value, value, value.copy())
            bisect.insort(self._measured, frame.frame_id)
        elif self.duplicates == "error":
            raise ValueError(
                f"frame {frame.frame_id} got a second gaze sample and duplicates='error'"
            )
        else:
            frame.samples.add(value)
            self.stats.duplicates += 1
        self.stats.accepted += 1

    def _sample_final(self, frame: _Frame) -> bool:
        return frame.samples is not None and (
            self.duplicates == "first" or self._expired(frame.time)
        )

    def _pop_front(self, force: bool, at_end: bool) -> SyncedFrame | None:
        """Pop the oldest pending frame if its gaze is final (or forced); None if it must wait."""
        frame = self._pending[self._head]
        final = False
        if frame.samples is not None:
            final = self._sample_final(frame)
            gaze, source = frame.samples.value(self.duplicates), GazeSource.MEASURED
        else:
            k = bisect.bisect_right(self._measured, frame.frame_id)
            if k < len(self._measured):
                after = self._pending[self._position[self._measured[k]]]
                before_after = self._pending[self._position[after.frame_id] - 1]
                final = self._expired(before_after.time) and self._sample_final(after)
                after_gaze = after.samples.value(self.duplicates)
                if self._anchor is None:
                    gaze, source = after_gaze, GazeSource.HELD
                else:
                    t0, g0 = self._anchor
                    w = (frame.time - t0) / (after.time - t0)
                    gaze, source = g0 + w * (after_gaze - g0), GazeSource.INTERPOLATED
            elif self._anchor is not None:
                gaze, source = self._anchor[1], GazeSource.HELD
            elif self.default is not None:
                gaze, source = self.default, GazeSource.DEFAULT
            else:
                return None  # nothing to give this frame yet, even when forced
        final = final or at_end
        if not (final or force):
            return None
        if not final:
            self.stats.forced += 1
        self._head += 1
        del self._position[frame.frame_id]
        self._popped_up_to = frame.frame_id
        if frame.samples is not None:
            self._measured.remove(frame.frame_id)
            self._anchor = (frame.time, gaze)
        if self._head > 1024 and self._head * 2 > len(self._pending):
            self._compact()
        return SyncedFrame(
            frame.frame_id,
            frame.time,
            np.array(gaze, dtype=np.float64),
            source,
            forced=not final,
            payload=frame.payload,
        )

    def _compact(self) -> None:
        self._pending = self._pending[self._head :]
        self._head = 0
        self._position = {f.frame_id: i for i, f in enumerate(self._pending)}


class GazeArrival(NamedTuple):
    """One simulated tracker sample: arrival time, the frame it belongs to, its value (dim,)."""

    time: float
    frame_id: int
    gaze: np.ndarray


def simulate_tracker(
    gaze: np.ndarray,
    *,
    timestamps: Sequence[float] | np.ndarray | None = None,
    latency: float = 0.0,
    jitter: float = 0.0,
    drop: float = 0.0,
    duplicate: float = 0.0,
    nan: float = 0.0,
    seed: int = 0,
) -> list[GazeArrival]:
    """Imitate an eye tracker that echoes frame ids back over an unreliable link.

    Frame ``k`` (id ``k``) is measured at ``timestamps[k]`` and its sample arrives ``latency + U(0,
    jitter)`` later, so jitter larger than the frame period reorders samples. Each sample is lost
    with probability ``drop``, replaced by NaN (a blink) with probability ``nan``, and sent twice
    (the copy with its own delay) with probability ``duplicate``.

    Args:
        gaze: (T, D) true gaze per frame.
        timestamps: (T,) frame times; None uses the frame ids.
        latency, jitter: delay = latency + U(0, jitter), in the time unit of ``timestamps``.
        drop, duplicate, nan: probabilities in [0, 1].
        seed: RNG seed.

    Returns:
        The arrivals sorted by arrival time (ties keep frame order).
    """
    gaze = np.asarray(gaze, dtype=np.float64)
    if gaze.ndim != 2:
        raise ValueError(f"gaze must be (T, D), got shape {gaze.shape}")
    for name, p in (("drop", drop), ("duplicate", duplicate), ("nan", nan)):
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"{name} must be a probability in [0, 1], got {p!r}")
    if latency < 0 or jitter < 0:
        raise ValueError(f"latency and jitter must be >= 0, got {latency!r}, {jitter!r}")
    times = (
        np.arange(len(gaze), dtype=np.float64)
        if timestamps is None
        else np.asarray(timestamps, float)
    )
    rng = np.random.default_rng(seed)
    arrivals = []
    for k in range(len(gaze)):
        if rng.random() < drop:
            continue
        value = np.full(gaze.shape[1], np.nan) if rng.random() < nan else gaze[k]
        copies = 2 if rng.random() < duplicate else 1
        for _ in range(copies):
            arrivals.append(GazeArrival(times[k] + latency + jitter * rng.random(), k, value))
    arrivals.sort(key=lambda a: (a.time, a.frame_id))
    return arrivals


def replay(
    synchronizer: GazeSynchronizer,
    timestamps: Sequence[float] | np.ndarray,
    arrivals: Iterable[GazeArrival],
    payloads: Sequence[Any] | None = None,
) -> list[SyncedFrame]:
    """Drive a synchroniser in time order: frame k at ``timestamps[k]``, samples on arrival.

    Pops after every event and flushes at the end, so the result has one entry per frame, in order.

    Args:
        synchronizer: a fresh synchroniser (timestamps are pushed with the frames).
        timestamps: (T,) frame times.
        arrivals: samples from :func:`simulate_tracker` (or a real log), any order.
        payloads: optional (T,) objects handed back with the frames.
    """
    times = np.asarray(timestamps, dtype=np.float64)
    events = sorted(arrivals, key=lambda a: (a.time, a.frame_id))
    out: list[SyncedFrame] = []
    next_event = 0
    for k, t in enumerate(times):
        while next_event < len(events) and events[next_event].time < t:
            event = events[next_event]
            synchronizer.push_gaze(event.frame_id, event.gaze, now=event.time)
            out += synchronizer.pop_ready()
            next_event += 1
        synchronizer.push_frame(k, float(t), None if payloads is None else payloads[k])
        out += synchronizer.pop_ready()
    for event in events[next_event:]:
        synchronizer.push_gaze(event.frame_id, event.gaze, now=event.time)
        out += synchronizer.pop_ready()
    return out + synchronizer.flush()
