"""Gaze/frame synchronisation: batch and streaming, against values computed independently here."""

import numpy as np
import pytest

from fovit_robot.data.sync import (
    GazeSource,
    GazeSynchronizer,
    replay,
    simulate_tracker,
    sync_gaze,
)


def expected_gaze(times, samples, duplicates="mean"):
    """Reference: plain loops. samples: list of (frame index, value) in arrival order."""
    by_frame = {}
    for k, value in samples:
        by_frame.setdefault(k, []).append(np.asarray(value, float))
    merged = {}
    for k, values in by_frame.items():
        if duplicates == "first":
            merged[k] = values[0]
        elif duplicates == "last":
            merged[k] = values[-1]
        else:
            merged[k] = sum(values) / len(values)
    known = sorted(merged)
    out, sources = [], []
    for i, t in enumerate(times):
        before = [k for k in known if k <= i]
        after = [k for k in known if k >= i]
        if i in merged:
            out.append(merged[i])
            sources.append(GazeSource.MEASURED)
        elif before and after:
            p, j = before[-1], after[0]
            w = (t - times[p]) / (times[j] - times[p])
            out.append((1 - w) * merged[p] + w * merged[j])
            sources.append(GazeSource.INTERPOLATED)
        else:
            out.append(merged[(before or after)[-1 if before else 0]])
            sources.append(GazeSource.HELD)
    return np.array(out), np.array(sources)


def test_batch_by_frame_id_hand_computed():
    result = sync_gaze(
        frame_ids=[0, 1, 2, 3, 4, 5],
        sample_ids=[4, 1],  # out of order
        sample_gaze=[[0.6, -0.3], [0.0, 0.3]],
    )
    np.testing.assert_allclose(
        result.gaze,
        [[0.0, 0.3], [0.0, 0.3], [0.2, 0.1], [0.4, -0.1], [0.6, -0.3], [0.6, -0.3]],
        atol=1e-12,
    )
    assert list(result.source) == [2, 0, 1, 1, 0, 2]


def test_batch_interpolates_in_time_when_timestamps_are_given():
    # frame 1 is at 0.9 s of the 0..1 s span: 90% of the way, not half way as by id.
    result = sync_gaze([0, 1, 2], [0, 2], [[0.0, 0.0], [1.0, -1.0]], timestamps=[0.0, 0.9, 1.0])
    np.testing.assert_allclose(result.gaze[1], [0.9, -0.9])
    by_id = sync_gaze([0, 1, 2], [0, 2], [[0.0, 0.0], [1.0, -1.0]])
    np.testing.assert_allclose(by_id.gaze[1], [0.5, -0.5])


def test_batch_nan_duplicates_unmatched():
    ids = [0, 3, 3, 7, 99, 5]
    gaze = [[0.0, 0.0], [0.3, 0.3], [0.5, 0.1], [np.nan, 0.0], [0.9, 0.9], [np.inf, 1.0]]
    frames = [0, 3, 5, 7]  # ids with gaps
    for policy, at3 in (("mean", [0.4, 0.2]), ("first", [0.3, 0.3]), ("last", [0.5, 0.1])):
        result = sync_gaze(frames, ids, gaze, duplicates=policy)
        np.testing.assert_allclose(result.gaze, [[0, 0], at3, at3, at3])
        assert list(result.source) == [0, 0, 2, 2]
        assert (result.num_nan, result.num_unmatched, result.num_duplicates) == (2, 1, 1)
    with pytest.raises(ValueError, match="frame 3 has several"):
        sync_gaze(frames, ids, gaze, duplicates="error")


def test_batch_without_samples_raises_or_uses_default():
    with pytest.raises(ValueError, match="no usable gaze sample for any of the 3 frames"):
        sync_gaze([0, 1, 2], [1], [[np.nan, np.nan]])
    with pytest.raises(ValueError, match="no usable gaze sample"):
        sync_gaze([0, 1, 2], [], [])
    result = sync_gaze([0, 1, 2], [], [], default=(0.0, 0.0))
    assert result.gaze.shape == (3, 2) and not result.gaze.any()
    assert (result.source == GazeSource.DEFAULT).all()


def test_batch_rejects_bad_input():
    with pytest.raises(ValueError, match=r"frame_ids must be strictly increasing; frame_ids\[2\]"):
        sync_gaze([0, 2, 1], [0], [[0, 0]])
    with pytest.raises(ValueError, match="sample_gaze must be"):
        sync_gaze([0, 1], [0, 1], [[0, 0]])
    with pytest.raises(ValueError, match="duplicates must be one of"):
        sync_gaze([0, 1], [0], [[0, 0]], duplicates="median")
    with pytest.raises(ValueError, match="timestamps must be strictly increasing"):
        sync_gaze([0, 1], [0], [[0, 0]], timestamps=[1.0, 1.0])


@pytest.mark.parametrize("seed", range(6))
def test_streaming_with_latency_jitter_drops_matches_independent_reference(seed):
    rng = np.random.default_rng(100 + seed)
    count = 120
    period = 0.04
    times = np.cumsum(rng.uniform(0.8, 1.2, count) * period)  # jittery frame clock
    true_gaze = np.stack([np.sin(times * 3), np.cos(times * 2)], axis=1) * 0.8
    latency, jitter, bound = 0.05, 0.12, 0.14  # jitter of 3 frames reorders; some exceed the bound
    arrivals = simulate_tracker(
        true_gaze,
        timestamps=times,
        latency=latency,
        jitter=jitter,
        drop=0.25,
        duplicate=0.1,
        nan=0.05,
        seed=seed,
    )
    assert any(a.frame_id < b.frame_id for a, b in zip(arrivals[1:], arrivals[:-1], strict=True))
    sync = GazeSynchronizer(latency=bound)
    popped = replay(sync, times, arrivals, payloads=list(range(count)))

    accepted = [
        (a.frame_id, a.gaze)
        for a in arrivals
        if np.isfinite(a.gaze).all() and a.time - times[a.frame_id] <= bound
    ]
    want, want_source = expected_gaze(times, accepted)
    assert [f.frame_id for f in popped] == list(range(count))
    assert [f.payload for f in popped] == list(range(count))
    assert not any(f.forced for f in popped)
    np.testing.assert_allclose(np.stack([f.gaze for f in popped]), want, atol=1e-12)
    assert [int(f.source) for f in popped] == [int(s) for s in want_source]

    stats = sync.stats
    late = sum(1 for a in arrivals if np.isfinite(a.gaze).all()) - len(accepted)
    assert late > 0 and stats.late == late
    assert stats.accepted == len(accepted)
    assert stats.nan == sum(1 for a in arrivals if not np.isfinite(a.gaze).all())
    assert stats.samples == len(arrivals) == stats.accepted + stats.late + stats.nan

    accepted_ids = [k for k, _ in accepted]
    batch = sync_gaze(np.arange(count), accepted_ids, [g for _, g in accepted], timestamps=times)
    np.testing.assert_allclose(batch.gaze, want, atol=1e-12)


def test_streaming_pops_as_soon_as_gaze_is_final():
    # Frame ids as time; every sample arrives exactly 1 frame late; bound 1.
    sync = GazeSynchronizer(latency=1)
    popped_at = {}
    for k in range(10):
        sync.push_frame(k)
        if k >= 1:
            assert sync.push_gaze(k - 1, [k - 1, 0])
        for f in sync.pop_ready():
            popped_at[f.frame_id] = k
    # "mean": frame k is final once it expired, i.e. when frame k + 2 is pushed.
    assert popped_at == {k: k + 2 for k in range(8)}
    assert [f.frame_id for f in sync.flush()] == [8, 9]

    first = GazeSynchronizer(latency=1, duplicates="first")
    first.push_frame(0)
    first.push_gaze(0, [0.5, 0.5])
    (frame,) = first.pop_ready()  # the first sample is final at once
    assert frame.source == GazeSource.MEASURED and frame.gaze.tolist() == [0.5, 0.5]


def test_streaming_ignores_late_samples():
    sync = GazeSynchronizer(latency=2)
    for k in range(5):
        sync.push_frame(k)
    assert sync.push_gaze(4, [0.4, 0.0])
    assert sync.push_gaze(3, [0.3, 0.0])
    assert not sync.push_gaze(0, [9.0, 9.0])  # 4 - 0 > 2: too late
    frames = sync.flush()
    np.testing.assert_allclose([f.gaze[0] for f in frames], [0.3, 0.3, 0.3, 0.3, 0.4])
    assert [f.source for f in frames] == [2, 2, 2, 0, 0]
    assert sync.stats.late == 1
    assert not sync.push_gaze(1, [0.0, 0.0])  # its frame is gone
    assert sync.stats.late == 2


def test_streaming_max_delay_forces_frames_through_a_dropout():
    sync = GazeSynchronizer(latency=1, max_delay=3)
    sync.push_frame(0)
    sync.push_gaze(0, [0.2, -0.2])
    out = []
    for k in range(1, 12):
        sync.push_frame(k)
        out += sync.pop_ready()
    # Frames 0..(11 - 4) were popped; frame 0 is measured and final, the rest of the dropout is
    # held.
    assert [f.frame_id for f in out] == list(range(8))
    assert not out[0].forced and all(f.forced for f in out[1:])
    assert all(f.source == GazeSource.HELD and f.gaze.tolist() == [0.2, -0.2] for f in out[1:])
    assert sync.stats.forced == 7
    sync.push_gaze(11, [0.6, 0.2])
    rest = sync.flush()
    # The remaining frames interpolate from frame 0 to frame 11 (forced frames are not anchors).
    np.testing.assert_allclose(
        [f.gaze[0] for f in rest], [0.2 + 0.4 * k / 11 for k in range(8, 12)], atol=1e-12
    )


def test_streaming_no_samples_and_defaults():
    sync = GazeSynchronizer(latency=1, max_delay=0)
    for k in range(3):
        sync.push_frame(k)
    assert sync.pop_ready() == []  # nothing to give them, even when overdue
    with pytest.raises(ValueError, match="no usable gaze sample for the 3 pending frames"):
        sync.flush()
    assert sync.num_pending == 3
    with_default = GazeSynchronizer(latency=1, default=(0.0, 0.0))
    for k in range(3):
        with_default.push_frame(k)
    with_default.push_gaze(1, [np.nan, 0.0])
    frames = with_default.flush()
    assert [f.source for f in frames] == [GazeSource.DEFAULT] * 3
    assert with_default.stats.nan == 1


def test_streaming_sample_before_frame_gaps_and_four_dims():
    sync = GazeSynchronizer(latency=5, dim=4)
    assert sync.push_gaze(2, [0.1, 0.2, 0.3, 0.4])  # arrives before its frame is pushed
    assert sync.push_gaze(1, [0.0, 0.0, 0.0, 0.0])  # id 1 will be skipped
    sync.push_frame(0)
    sync.push_frame(2)
    sync.push_frame(5)
    assert not sync.push_gaze(3, [1, 1, 1, 1])  # 3 is a gap between pushed frames
    assert sync.stats.unmatched == 2
    frames = sync.flush()
    assert [f.frame_id for f in frames] == [0, 2, 5]
    np.testing.assert_allclose(frames[0].gaze, [0.1, 0.2, 0.3, 0.4])
    with pytest.raises(ValueError, match="gaze must have 4 values"):
        sync.push_gaze(6, [0.0, 0.0])


def test_streaming_rejects_bad_frames():
    sync = GazeSynchronizer(latency=0.1)
    sync.push_frame(3, timestamp=1.0)
    with pytest.raises(ValueError, match="frame ids must increase: got 3 after 3"):
        sync.push_frame(3, timestamp=2.0)
    with pytest.raises(ValueError, match="timestamps must be finite and increase"):
        sync.push_frame(4, timestamp=0.5)
    with pytest.raises(ValueError, match="for every frame or for none"):
        sync.push_frame(5)
    with pytest.raises(TypeError, match="frame_id must be an int"):
        sync.push_frame(6.0, timestamp=3.0)
    with pytest.raises(ValueError, match="latency must be"):
        GazeSynchronizer(latency=-1)
    with pytest.raises(ValueError, match="duplicates='error'"):
        strict = GazeSynchronizer(latency=1, duplicates="error")
        strict.push_frame(0)
        strict.push_gaze(0, [0, 0])
        strict.push_gaze(0, [0, 0])
