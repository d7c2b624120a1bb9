"""The policy's training step and inference after their throughput work compute what they did.

The reference here is the step as the trainer had it (fovit 41404b9): unfused AdamW, an EMA through
``state_dict()``, the DataLoader's default collate, two-pass ImageNet normalisation. The trainer's
losses and exported weights must equal it to float rounding, and each faster piece must equal the
piece it replaced; sampling with the image tokens' keys and values projected once gives the same
chunk as projecting them at every Euler step.
"""

from __future__ import annotations

import json

import pytest
import torch

from fovit import training
from fovit.training import read_jsonl

TINY = {
    "vit_depth": 1, "width": 32, "depth": 1, "num_heads": 2, "num_queries": 4,
    "qformer_layers": 2, "timestep_dim": 16, "timestep_hidden": 32, "image_size": [120, 160],
}  # fmt: skip


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    from fovit_robot.data import make_synthetic_dataset

    return make_synthetic_dataset(
        tmp_path_factory.mktemp("step") / "data", episodes=3, frames=12, image_size=(120, 160)
    )


def _two_pass(policy, batch):
    """The normalisation as it was: a [0, 1] copy of the frame, then (x - mean) / std."""
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    return (policy._raw_images(batch) - mean) / std


@pytest.mark.parametrize("image_size", [(120, 160), (96, 128)])
@pytest.mark.parametrize("dtype", [torch.uint8, torch.float32])
def test_one_pass_normalisation_equals_the_two_pass_one(image_size, dtype):
    from fovit_robot.policy import GazePolicy, make_config

    policy = GazePolicy(make_config("coarse", "cpu", **{**TINY, "image_size": list(image_size)}))
    torch.manual_seed(0)
    images = torch.randint(0, 256, (2, 3, 120, 160), dtype=torch.uint8)
    if dtype == torch.float32:
        images = images.float() / 255.0
    batch = {policy.config.image_key: images}
    got = policy._normalized_images(batch)
    assert got.shape == (2, 3, *image_size) and got.dtype == torch.float32
    torch.testing.assert_close(got, _two_pass(policy, batch), rtol=1e-5, atol=1e-5)
    assert torch.equal(batch[policy.config.image_key], images)  # the caller's frames untouched


def test_gaze_cache_serves_whole_batches_like_single_samples(data):
    from fovit_robot.data import EpisodeDataset
    from fovit_robot.train import GazeCacheDataset
    from fovit_robot.vocab import UNET_GAZE_KEY

    dataset = EpisodeDataset(data, 4, image_dtype="uint8", progress=False)
    gaze = torch.randn(len(dataset), 2)
    cached = GazeCacheDataset(dataset, gaze)
    indices = [5, 0, 17, 3]
    batch = EpisodeDataset.collate(cached.__getitems__(indices))
    stacked = torch.utils.data.default_collate([cached[i] for i in indices])
    assert set(batch) == set(stacked)
    for key, value in stacked.items():
        assert torch.equal(batch[key], value), key
    torch.testing.assert_close(batch[UNET_GAZE_KEY], gaze[indices])


class _StateDictEMA:
    def __init__(self, model, decay):
        self.decay = decay
        self.shadow = {k: v.detach().clone() for k, v in model.state_dict().items()}

    @torch.no_grad()
    def update(self, model):
        for name, value in model.state_dict().items():
            if self.shadow[name].is_floating_point():
                self.shadow[name].lerp_(value, 1.0 - self.decay)
            else:
                self.shadow[name].copy_(value)


def _reference_run(data, steps: int, warmup: int, lr: float, batch_size: int):
    """The old trainer's steps, from the same seeds in the same order as train_policy."""
    from fovit_robot.data import EpisodeDataset
    from fovit_robot.policy import GazePolicy, make_config

    training.seed_everything(0)
    config = make_config("fov-act", "cpu", **TINY)
    dataset = EpisodeDataset(data, config.chunk_size, image_dtype="uint8", progress=False)
    policy = GazePolicy(config, stats=dataset.stats)
    policy._normalized_images = lambda batch: _two_pass(policy, batch)
    training.seed_everything(0)
    loader = training.ResumableLoader(dataset, batch_size, seed=0)  # default collate
    groups = policy.trainable_parameter_groups()
    optimizer = torch.optim.AdamW(
        [{"params": groups["vit"]}, {"params": groups["head"]}],
        lr=lr, betas=(0.95, 0.999), weight_decay=1e-6, fused=False, foreach=False,
    )  # fmt: skip
    scheduler = training.cosine_schedule(optimizer, warmup, steps)
    ema = _StateDictEMA(policy, 0.99)
    trainable = [p for group in optimizer.param_groups for p in group["params"]]
    policy.train()
    batches, losses = iter(loader), []
    for _ in range(steps):
        loss, metrics = policy(next(batches))
        training.optimizer_step(
            loss, optimizer, training.grad_scaler("cpu"), parameters=trainable,
            clip_grad_norm=1.0, scheduler=scheduler,
        )  # fmt: skip
        ema.update(policy)
        losses.append(metrics["loss"])
    return losses, ema.shadow


def test_trainer_matches_the_step_it_had_before_its_speed_work(data, tmp_path):
    from fovit_robot.policy import GazePolicy
    from fovit_robot.train import PolicyTrainConfig, train_policy

    steps, lr, batch_size = 6, 1e-3, 4
    cfg = PolicyTrainConfig(
        data=str(data), out=str(tmp_path / "run"), steps=steps, policy="fov-act", batch_size=4,
        lr=lr, log_every=1, checkpoint_every=0, overrides=TINY, precision="fp32",
    )  # fmt: skip
    export = train_policy(cfg)
    logged = [row["loss"] for row in read_jsonl(tmp_path / "run" / "log.jsonl") if "loss" in row]
    warmup = json.loads((tmp_path / "run" / "run.json").read_text())["warmup"]
    losses, shadow = _reference_run(data, steps, warmup, lr, batch_size)
    assert logged == pytest.approx(losses, rel=1e-4, abs=1e-6)
    exported = GazePolicy.load(export).state_dict()
    for name, value in shadow.items():
        torch.testing.assert_close(exported[name], value, rtol=1e-4, atol=1e-5, msg=name)


def test_precision_is_recorded_and_a_resume_cannot_mix_precisions(data, tmp_path, capsys):
    from fovit_robot.train import main

    out = tmp_path / "run"
    args = [
        "--data", str(data), "--policy", "fov-act", "--steps", "2", "--out", str(out),
        "--batch", "4", "--checkpoint-every", "1", "--log-every", "1", "--set",
        *(f"{k}={json.dumps(v)}" for k, v in TINY.items()),
    ]  # fmt: skip
    assert main(args) == 0
    assert json.loads((out / "run.json").read_text())["precision"] == "fp32"  # this CPU's auto
    assert "train: precision fp32; process:" in capsys.readouterr().err
    assert main([*args[:5], "3", *args[6:], "--resume", "--precision", "bf16"]) == 2
    assert 'precision "fp32" -> "bf16"' in capsys.readouterr().err
    assert main([*args[:5], "3", *args[6:], "--resume"]) == 0  # auto keeps the run's own


def test_bf16_autocast_trains_close_to_fp32(data, tmp_path):
    from fovit_robot.train import PolicyTrainConfig, train_policy

    losses = {}
    for precision in ("fp32", "bf16"):
        out = tmp_path / precision
        train_policy(PolicyTrainConfig(
            data=str(data), out=str(out), steps=3, policy="fov-act", batch_size=4, lr=1e-3,
            log_every=1, checkpoint_every=0, overrides=TINY, precision=precision,
        ))  # fmt: skip
        losses[precision] = [r["loss"] for r in read_jsonl(out / "log.jsonl") if "loss" in r]
        assert json.loads((out / "run.json").read_text())["precision"] == precision
    assert losses["bf16"] == pytest.approx(losses["fp32"], rel=0.05)
    assert losses["bf16"] != losses["fp32"]  # it did run in bf16


def test_chunk_sampling_with_projected_image_tokens_equals_projecting_every_step():
    from fovit_robot.policy import GazePolicy, make_config

    policy = GazePolicy(make_config("fov-act", "cpu", **TINY)).eval()
    torch.manual_seed(0)
    batch = {
        policy.config.image_key: torch.randint(0, 256, (3, 3, 120, 160), dtype=torch.uint8),
        policy.config.state_key: torch.randn(3, 21),
    }
    cached = policy.predict_chunk(batch, generator=torch.Generator().manual_seed(1))
    policy.flow.project_image_tokens = lambda tokens: None  # project at every Euler step
    again = policy.predict_chunk(batch, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(cached, again, rtol=0, atol=0)
