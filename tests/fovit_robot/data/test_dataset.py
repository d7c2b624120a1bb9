"""EpisodeDataset (chunks, padding, batching, splits, stats) and the synthetic dataset helper."""

import numpy as np
import pytest
import torch
from torch.utils.data import BatchSampler, DataLoader, SequentialSampler

from fovit_robot import vocab
from fovit_robot.data import format as fmt
from fovit_robot.data.dataset import EpisodeDataset, split_episodes
from fovit_robot.data.export import export_frames
from fovit_robot.data.format import CorruptEpisodeError, load_episode, read_meta
from fovit_robot.data.synthetic import SQUARE_COLOR, gaze_to_pixel, make_synthetic_dataset

SIZE = (48, 64)
K = 6


@pytest.fixture(scope="module")
def synthetic_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("synthetic")
    return make_synthetic_dataset(root, episodes=4, frames=10, image_size=SIZE, frames_jitter=3)


@pytest.fixture(scope="module")
def stored(synthetic_root):
    meta = read_meta(synthetic_root)
    return [load_episode(synthetic_root, i, meta=meta) for i in range(meta.num_episodes)]


def test_synthetic_dataset_is_plausible(synthetic_root, stored):
    meta = read_meta(synthetic_root)
    lengths = [e["num_frames"] for e in meta.episodes]
    assert meta.seeds == [0, 1, 2, 3] and len(set(lengths)) > 1
    for episode in stored:
        gaze = episode[vocab.GAZE_KEY]
        assert np.abs(gaze).max() <= 0.7 + 1e-6
        # The coloured square sits where the gaze points, in every frame.
        u, v = np.floor(gaze_to_pixel(gaze, SIZE)).astype(int).T
        images = episode[vocab.IMAGE_KEY]
        np.testing.assert_array_equal(
            images[np.arange(len(u)), v, u], np.tile(SQUARE_COLOR, (len(u), 1))
        )
        # Smooth joints; the action is the next state; the stage climbs to 4.
        assert np.abs(np.diff(episode[vocab.STATE_KEY], axis=0)).max() < 0.3
        np.testing.assert_allclose(episode[vocab.ACTION_KEY][:-1], episode[vocab.STATE_KEY][1:])
        assert episode[vocab.STAGE_KEY][-1] == 4 and np.all(np.diff(episode[vocab.STAGE_KEY]) >= 0)


def test_samples_match_the_stored_episodes(synthetic_root, stored):
    dataset = EpisodeDataset(synthetic_root, chunk_size=K, progress=False)
    assert len(dataset) == sum(len(e[vocab.STATE_KEY]) for e in stored)
    assert (dataset.state_dim, dataset.action_dim, dataset.num_episodes) == (21, 21, 4)
    position = 0
    for e, episode in enumerate(stored):
        length = len(episode[vocab.STATE_KEY])
        for t in range(length):
            sample = dataset[position]
            image = sample[vocab.IMAGE_KEY]
            assert image.shape == (3, *SIZE) and image.dtype == torch.float32
            want = torch.from_numpy(episode[vocab.IMAGE_KEY][t]).permute(2, 0, 1).float() / 255
            torch.testing.assert_close(image, want, rtol=0, atol=0)
            torch.testing.assert_close(
                sample[vocab.STATE_KEY], torch.from_numpy(episode[vocab.STATE_KEY][t])
            )
            torch.testing.assert_close(
                sample[vocab.GAZE_KEY], torch.from_numpy(episode[vocab.GAZE_KEY][t])
            )
            torch.testing.assert_close(
                sample[vocab.GAZE_RIGHT_KEY], torch.from_numpy(episode[vocab.GAZE_RIGHT_KEY][t])
            )
            # The chunk: actions t..t+K-1, padded past the end by repeating the last action.
            rows = [min(t + k, length - 1) for k in range(K)]
            torch.testing.assert_close(
                sample["action"], torch.from_numpy(episode[vocab.ACTION_KEY][rows])
            )
            torch.testing.assert_close(
                sample["action.gaze"], torch.from_numpy(episode[vocab.GAZE_KEY][rows])
            )
            assert sample["action_is_pad"].tolist() == [t + k >= length for k in range(K)]
            assert (sample["episode_index"].item(), sample["frame_index"].item()) == (e, t)
            assert (
                sample["index"].item() == position
                and sample["stage"].item() == episode[vocab.STAGE_KEY][t]
            )
            position += 1


def test_last_frame_chunk_is_all_padding_and_never_leaks_into_the_next_episode(
    synthetic_root, stored
):
    dataset = EpisodeDataset(synthetic_root, chunk_size=K, image_dtype="uint8", progress=False)
    start, stop = dataset.episode_range(0)
    last = dataset[stop - 1]
    assert last["action_is_pad"].tolist() == [False] + [True] * (K - 1)
    expected = torch.from_numpy(stored[0][vocab.ACTION_KEY][-1]).expand(K, -1)
    torch.testing.assert_close(last["action"], expected)
    first_of_next = dataset[stop]
    assert first_of_next["episode_index"].item() == 1 and first_of_next["frame_index"].item() == 0
    assert not first_of_next["action_is_pad"].any()
    image = last[vocab.IMAGE_KEY]
    assert image.dtype == torch.uint8
    np.testing.assert_array_equal(image.permute(1, 2, 0).numpy(), stored[0][vocab.IMAGE_KEY][-1])


def test_batches_equal_stacked_samples_and_work_with_dataloaders(synthetic_root):
    dataset = EpisodeDataset(synthetic_root, chunk_size=K, progress=False)
    picks = [3, 0, len(dataset) - 1, 17]
    batch = dataset[picks]
    for key, value in batch.items():
        assert value.shape[0] == len(picks), key
        torch.testing.assert_close(value, torch.stack([dataset[i][key] for i in picks]))
    torch.testing.assert_close(dataset[-1]["index"], torch.tensor(len(dataset) - 1))
    torch.testing.assert_close(dataset[2:5]["index"], torch.arange(2, 5))

    first_eight = dataset[list(range(8))]
    sequential = BatchSampler(SequentialSampler(dataset), 8, False)
    loaders = {
        "default collate": DataLoader(dataset, batch_size=8),
        "EpisodeDataset.collate": DataLoader(dataset, batch_size=8, collate_fn=dataset.collate),
        "batch sampler": DataLoader(dataset, batch_size=None, sampler=sequential),
    }
    for name, loader in loaders.items():
        batch = next(iter(loader))
        assert batch.keys() == first_eight.keys(), name
        for key in batch:
            torch.testing.assert_close(batch[key], first_eight[key], msg=f"{name}: {key}")
    assert (
        first_eight["action"].shape == (8, K, 21)
        and first_eight["action_is_pad"].dtype == torch.bool
    )
    with pytest.raises(IndexError, match="out of range"):
        dataset[len(dataset)]
    # A sample is a copy: writing into it leaves the cache alone.
    sample = dataset[0]
    sample[vocab.STATE_KEY].fill_(123.0)
    assert dataset[0][vocab.STATE_KEY].abs().max() < 100


def test_stats_and_episode_subsets(synthetic_root, stored):
    full = EpisodeDataset(synthetic_root, chunk_size=K, progress=False)
    meta = read_meta(synthetic_root)
    for key in vocab.STATS_KEYS:
        for name in ("min", "max", "mean", "std"):
            want = torch.as_tensor(getattr(meta.stats[key], name), dtype=torch.float32)
            torch.testing.assert_close(full.stats[key][name], want)

    train, held_out = split_episodes(synthetic_root, held_out=0.25, seed=0)
    assert sorted(train + held_out) == [0, 1, 2, 3] and len(held_out) == 1
    assert split_episodes(4, held_out=0.25, seed=0) == (train, held_out)
    subset = EpisodeDataset(synthetic_root, chunk_size=K, episodes=train, progress=False)
    assert len(subset) == sum(len(stored[e][vocab.STATE_KEY]) for e in train)
    assert set(subset[list(range(len(subset)))]["episode_index"].tolist()) == set(train)
    actions = np.concatenate([stored[e][vocab.ACTION_KEY] for e in train]).astype(np.float64)
    torch.testing.assert_close(
        subset.stats["action"]["mean"], torch.tensor(actions.mean(0), dtype=torch.float32)
    )
    torch.testing.assert_close(
        subset.stats["action"]["std"], torch.tensor(actions.std(0), dtype=torch.float32)
    )
    torch.testing.assert_close(
        subset.stats["action"]["max"], torch.tensor(actions.max(0), dtype=torch.float32)
    )
    with pytest.raises(ValueError, match="episodes must be distinct indices in"):
        EpisodeDataset(synthetic_root, episodes=[0, 0], progress=False)
    with pytest.raises(ValueError, match="out of range"):
        EpisodeDataset(synthetic_root, episodes=[7], progress=False)
    with pytest.raises(ValueError, match="chunk_size must be a positive int"):
        EpisodeDataset(synthetic_root, chunk_size=0, progress=False)


def test_resize_at_load(synthetic_root, stored):
    dataset = EpisodeDataset(synthetic_root, chunk_size=K, image_size=(24, 32), progress=False)
    image = dataset[0][vocab.IMAGE_KEY]
    assert image.shape == (3, 24, 32)
    # Area filter at exactly half size: each output pixel is the mean of a 2x2 block.
    block = stored[0][vocab.IMAGE_KEY][0].astype(np.float64).reshape(24, 2, 32, 2, 3).mean((1, 3))
    np.testing.assert_allclose(image.permute(1, 2, 0).numpy() * 255, block, atol=0.51)


def test_corrupt_episode_stops_the_dataset(tmp_path):
    root = make_synthetic_dataset(tmp_path / "d", episodes=2, frames=4, image_size=(16, 16))
    path = root / fmt.episode_file_name(1)
    path.write_bytes(path.read_bytes()[:-10])
    with pytest.raises(CorruptEpisodeError, match="episode_000001.npz"):
        EpisodeDataset(root, progress=False)
    EpisodeDataset(root, episodes=[0], progress=False)  # the intact one is usable alone


def test_export_frames_writes_the_stored_pixels(synthetic_root, stored, tmp_path):
    from fovit.images import read_image

    paths = export_frames(
        synthetic_root, tmp_path / "frames", stride=3, episodes=[1], progress=False
    )
    length = len(stored[1][vocab.STATE_KEY])
    assert [p.name for p in paths] == [
        f"synthetic_ep000001_f{t:06d}.png" for t in range(0, length, 3)
    ]
    for path, t in zip(paths, range(0, length, 3), strict=True):
        np.testing.assert_array_equal(read_image(path), stored[1][vocab.IMAGE_KEY][t])
