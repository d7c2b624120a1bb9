"""Pretraining images: folder loading (and its bad inputs), augmentation, synthetic generator."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from fovit import images
from fovit.training import ResumableLoader, sample_rng


def _picture(height: int = 40, width: int = 60, seed: int = 0) -> np.ndarray:
    return images.generate_image(sample_rng(seed), (height, width))


def test_synthetic_images_are_deterministic_and_varied():
    a = images.SyntheticImages(4, (48, 64), seed=7)
    b = images.SyntheticImages(4, (48, 64), seed=7)
    c = images.SyntheticImages(4, (48, 64), seed=8)
    first = a.image(0)
    assert first.shape == (48, 64, 3) and first.dtype == np.uint8
    assert np.array_equal(first, b.image(0))
    assert not np.array_equal(first, a.image(1)) and not np.array_equal(first, c.image(0))
    assert first.std() > 10  # not a flat picture
    item = a[0]
    assert item.shape == (3, 48, 64) and item.dtype == torch.float32
    with pytest.raises(IndexError):
        a.image(4)
    with pytest.raises(ValueError, match="num_images"):
        images.SyntheticImages(0)


def test_tensor_conversions_round_trip():
    picture = _picture()
    tensor = images.to_tensor(picture)
    assert tensor.shape == (3, 40, 60)
    mean = torch.tensor(images.IMAGENET_MEAN).view(3, 1, 1)
    std = torch.tensor(images.IMAGENET_STD).view(3, 1, 1)
    torch.testing.assert_close(
        tensor, (torch.from_numpy(picture).permute(2, 0, 1) / 255 - mean) / std
    )
    assert np.array_equal(images.to_uint8(tensor), picture)


def test_random_resized_crop_sizes_scales_and_flip():
    picture = np.zeros((100, 200, 3), np.uint8)
    picture[:, :100] = 255  # left half white
    transform = images.TrainTransform((32, 48), flip_prob=0.5)
    means = []
    for index in range(64):
        rng = sample_rng(0, index)
        out = images.random_resized_crop(picture, (32, 48), rng)
        assert out.shape == (32, 48, 3)
        means.append(transform(picture, sample_rng(1, index)).shape)
    assert set(means) == {(3, 32, 48)}
    # the crop's area fraction lies in [0.2, 1]: track it with a coordinate image
    ys, xs = np.mgrid[0:100, 0:200]
    coords = np.stack([ys, xs, np.zeros_like(ys)], -1).astype(np.uint8)
    for index in range(32):
        out = images.random_resized_crop(coords, (50, 50), sample_rng(2, index), scale=(0.2, 1.0))
        span_y = int(out[..., 0].max()) - int(out[..., 0].min()) + 1
        span_x = int(out[..., 1].max()) - int(out[..., 1].min()) + 1
        assert 0.2 * 0.8 <= span_y * span_x / (100 * 200) <= 1.0
    # flips happen about half the time and mirror the picture
    flipped = sum(
        transform(picture, sample_rng(3, i))[0, :, :4].mean()
        < transform(picture, sample_rng(3, i))[0, :, -4:].mean()
        for i in range(40)
    )
    assert 8 <= flipped <= 32
    with pytest.raises(ValueError, match="scale"):
        images.random_resized_crop(picture, 8, sample_rng(0), scale=(0.0, 1.0))
    with pytest.raises(ValueError, match="size"):
        images.TrainTransform((0, 8))


def test_resize_center_crop_keeps_aspect():
    picture = _picture(60, 120)
    out = images.resize_center_crop(picture, (30, 30))
    assert out.shape == (30, 30, 3)
    np.testing.assert_allclose(
        out.astype(float).mean(), picture[:, 30:90].astype(float).mean(), atol=2.0
    )


def test_image_folder_recursive_skips_unreadable_and_loads_in_order(tmp_path):
    paths = images.write_synthetic_images(tmp_path / "set", 3, (32, 40), seed=1)
    nested = tmp_path / "set" / "deeper" / "more"
    images.write_image(nested / "photo.JPG", _picture(50, 30))
    (tmp_path / "set" / "broken.png").write_bytes(b"this is not a png")
    (tmp_path / "set" / "empty.jpeg").write_bytes(b"")
    (tmp_path / "set" / "notes.txt").write_text("ignored: not an image suffix")
    with pytest.warns(UserWarning, match="skipped 2 of 6 image files"):
        folder = images.ImageFolder(tmp_path / "set", images.TrainTransform(24), seed=3)
    assert len(folder) == 4
    assert sorted(p.name for p, _ in folder.skipped) == ["broken.png", "empty.jpeg"]
    assert {p.name for p in folder.files} == {p.name for p in paths} | {"photo.JPG"}
    assert np.array_equal(
        images.read_image(paths[0]), images.SyntheticImages(3, (32, 40), seed=1).image(0)
    )
    batch = next(iter(ResumableLoader(folder, 4, num_workers=0)))
    assert batch.shape == (4, 3, 24, 24)
    folder.set_epoch(0)
    again = folder[1]
    assert torch.equal(again, folder[1])  # per-sample seeded augmentation
    folder.set_epoch(1)
    assert not torch.equal(again, folder[1])


def test_image_folder_bad_inputs(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        images.ImageFolder(tmp_path / "missing", images.TrainTransform(8))
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="holds no images"):
        images.ImageFolder(tmp_path / "empty", images.TrainTransform(8))
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "a.png").write_bytes(b"junk")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(ValueError, match="none of its 1 image files is readable"):
            images.ImageFolder(tmp_path / "bad", images.TrainTransform(8))
    (tmp_path / "file.png").write_bytes(b"x")
    with pytest.raises(ValueError, match="is not a folder"):
        images.ImageFolder(tmp_path / "file.png", images.TrainTransform(8))
    with pytest.raises(ValueError, match="cannot decode"):
        images.read_image(tmp_path / "bad" / "a.png")
    with pytest.raises(TypeError, match="uint8"):
        images.write_image(tmp_path / "x.png", np.zeros((4, 4, 3), np.float32))


def test_truncated_file_found_at_load_time_is_replaced_and_counted(tmp_path):
    paths = images.write_synthetic_images(tmp_path, 3, (16, 16), seed=0)
    data = paths[1].read_bytes()
    paths[1].write_bytes(data[:40])  # valid signature, truncated body: passes the header check
    folder = images.ImageFolder(tmp_path, images.EvalTransform(16))
    with pytest.warns(UserWarning, match="using the next image instead"):
        item = folder[1]
    assert folder.decode_failures == 1
    torch.testing.assert_close(item, images.to_tensor(images.read_image(paths[2])))
    with pytest.warns(UserWarning, match="skipped 1 of 3"):
        assert len(images.ImageFolder(tmp_path, images.EvalTransform(16), verify="decode")) == 2
