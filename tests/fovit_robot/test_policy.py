"""GazePolicy and its parts on tiny configs: flow matching, AdaLN-Zero, Q-Former, inference."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from fovit_robot.policy import (
    AdaLNZeroBlock,
    FlowTransformer,
    GazePolicy,
    PolicyConfig,
    PolicyRollout,
    QFormer,
    TemporalEnsembler,
    TimestepEmbedding,
    euler_sample,
    flow_matching_loss,
    make_config,
    observation_to_batch,
)

IMAGE_SIZE = (120, 160)


def tiny_config(variant: str, **overrides) -> PolicyConfig:
    options = dict(
        vit_depth=1, width=32, depth=1, num_heads=2, num_queries=4, qformer_layers=2,
        timestep_dim=16, timestep_hidden=32, image_size=IMAGE_SIZE, replan_every=2,
        gaze_unet={"input_size": [48, 64], "decoder_channels": [8, 8, 8, 8, 8]},
    )  # fmt: skip
    return make_config(variant, "cpu", **{**options, **overrides})


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from fovit_robot.data import EpisodeDataset, make_synthetic_dataset

    root = make_synthetic_dataset(
        tmp_path_factory.mktemp("policy") / "data", episodes=2, frames=20, image_size=IMAGE_SIZE
    )
    return EpisodeDataset(root, chunk_size=16, progress=False)


def env_observation(sample: dict) -> dict:
    image = (sample["observation.images.left_eye"] * 255).round().byte().permute(1, 2, 0).numpy()
    return {"agent_pos": sample["observation.state"].numpy(), "pixels": {"left_eye": image}}


def act(rollout: PolicyRollout, observation: dict) -> np.ndarray:
    """One env step of a single-env rollout, as fovit_robot.eval takes it."""
    config = rollout.policy.config
    batch = observation_to_batch(observation, config.image_key, state_key=config.state_key)
    return rollout.select_action(batch)[0].numpy()


# ------------------------------------------------------------------------------------- config


def test_config_presets_and_validation():
    paper = make_config("fov-unet", "paper")
    assert (paper.vit, paper.width, paper.depth, paper.chunk_size, paper.flow_steps) == (
        "vit_base", 512, 8, 16, 8,
    )  # fmt: skip
    assert paper.pattern == "foveated" and paper.proprio_dim == 23 and paper.output_dim == 21
    assert make_config("fov-act", "cpu").output_dim == 23
    assert make_config("fine").pattern == "fine" and make_config("coarse").proprio_dim == 21
    assert PolicyConfig.from_dict(paper.to_dict()) == paper
    with pytest.raises(ValueError, match="unknown policy variant 'fov'; expected one of: fine, "):
        PolicyConfig(variant="fov")
    with pytest.raises(ValueError, match="divisible by num_heads"):
        PolicyConfig(width=100, num_heads=8)
    with pytest.raises(ValueError, match="replan_every"):
        PolicyConfig(replan_every=17)
    with pytest.raises(ValueError, match="dropout"):
        PolicyConfig(dropout=1.5)
    with pytest.raises(ValueError, match="chunk_size must be a positive int"):
        PolicyConfig(chunk_size=0)
    with pytest.raises(ValueError, match="unknown size preset 'huge'; expected one of: paper, cpu"):
        make_config("fine", "huge")
    with pytest.raises(ValueError, match="unknown PolicyConfig fields"):
        make_config("fine", "cpu", widht=3)
    with pytest.raises(ValueError, match="unknown ViT size 'resnet'; expected one of: vit_tiny"):
        PolicyConfig(vit="resnet")


# ------------------------------------------------------------------------------------ pieces


def test_timestep_embedding_varies_with_t():
    t = torch.tensor([0.1, 0.5, 0.9])
    scaled = TimestepEmbedding(8, frequency_dim=256, scale=1000.0).sinusoid(t)
    unscaled = TimestepEmbedding(8, frequency_dim=256, scale=1.0).sinusoid(t)
    cos = torch.nn.functional.cosine_similarity
    # Scaled: different times give clearly different features; unscaled (upstream): nearly the same.
    assert cos(scaled[0], scaled[2], dim=0) < 0.5
    assert cos(unscaled[0], unscaled[2], dim=0) > 0.95
    embedding = TimestepEmbedding(32, 64, 64)
    out = embedding(torch.linspace(0, 1, 5))
    assert out.shape == (5, 32) and (out[0] - out[-1]).abs().max() > 1e-3


def test_adaln_zero_blocks_start_as_identity_and_learn():
    torch.manual_seed(0)
    block = AdaLNZeroBlock(32, 4)
    x, cond, context = torch.randn(2, 5, 32), torch.randn(2, 32), torch.randn(2, 7, 32)
    torch.testing.assert_close(block(x, cond, context, None), x)
    flow = FlowTransformer(action_dim=3, chunk_size=4, dim=32, depth=2, num_heads=4,
                           timestep_dim=16, timestep_hidden=32)  # fmt: skip
    out = flow(torch.randn(2, 4, 3), torch.rand(2), torch.randn(2, 1, 32), context)
    assert torch.count_nonzero(out) == 0  # zero-initialised output layer
    out.sum().backward()
    # The zero-initialised output layer still gets a gradient, so training moves it.
    assert flow.final.linear.weight.grad.abs().sum() > 0


def test_qformer_respects_the_validity_mask():
    torch.manual_seed(0)
    qformer = QFormer(
        in_dim=12, dim=16, num_tokens=6, num_queries=3, num_layers=3, num_heads=2
    ).eval()
    tokens = torch.randn(2, 6, 12)
    valid = torch.tensor([[True, True, False, True, False, True]] * 2)
    out = qformer(tokens, valid)
    assert out.shape == (2, 3, 16)
    changed = tokens.clone()
    changed[:, 2] += 10.0  # an invalid token: no effect
    torch.testing.assert_close(qformer(changed, valid), out)
    changed[:, 0] += 10.0  # a valid token: an effect
    assert (qformer(changed, valid) - out).abs().max() > 1e-3
    assert torch.isfinite(qformer(tokens, torch.zeros(2, 6, dtype=torch.bool))).all()


def test_flow_matching_loss_masks_padding_and_weights_dims():
    torch.manual_seed(0)
    actions = torch.randn(3, 4, 5)
    is_pad = torch.zeros(3, 4, dtype=torch.bool)
    is_pad[:, 2:] = True
    zero_velocity = lambda x, t: torch.zeros_like(x)  # noqa: E731

    def loss_of(a, pad=is_pad, weights=None):
        return flow_matching_loss(zero_velocity, a, pad, weights, torch.Generator().manual_seed(1))

    base, per_dim = loss_of(actions)
    changed = actions.clone()
    changed[:, 2:] = 100.0  # only padded steps change
    torch.testing.assert_close(loss_of(changed)[0], base)
    assert loss_of(changed, pad=None)[0] > 10 * base
    weights = torch.tensor([1.0, 1.0, 1.0, 3.0, 3.0])
    torch.testing.assert_close(loss_of(actions, weights=weights)[0], (per_dim * weights).mean())


def test_euler_sampling_integrates_the_velocity():
    target = torch.randn(2, 4, 3)
    z0 = torch.randn(2, 4, 3, generator=torch.Generator().manual_seed(5))

    # The optimal velocity for a single target: (A - x_t) / (1 - t); Euler lands on A exactly.
    def velocity(x, t):
        return (target - x) / (1 - t.view(-1, 1, 1))

    out = euler_sample(velocity, (2, 4, 3), 8, torch.device("cpu"),
                       generator=torch.Generator().manual_seed(5))  # fmt: skip
    torch.testing.assert_close(out, target)
    const = euler_sample(lambda x, t: torch.ones_like(x), (2, 4, 3), 3, torch.device("cpu"),
                         generator=torch.Generator().manual_seed(5))  # fmt: skip
    torch.testing.assert_close(const, z0 + 1)


def test_temporal_ensembler_weights_oldest_first():
    ensembler = TemporalEnsembler(chunk_size=4, decay=0.5)
    ensembler.add(0, torch.arange(4.0).view(4, 1))  # plan 0 predicts 0, 1, 2, 3 for steps 0..3
    ensembler.add(2, torch.full((4, 1), 10.0))  # plan 2 predicts 10 for steps 2..5
    assert ensembler.action(1).item() == 1.0
    weights = np.exp(-0.5 * np.arange(2))
    expected = (weights * [2.0, 10.0]).sum() / weights.sum()
    assert math.isclose(ensembler.action(2).item(), expected, rel_tol=1e-6)
    assert ensembler.action(4).item() == 10.0  # plan 0 has expired
    ensembler.enabled = False
    ensembler.add(3, torch.full((4, 1), -1.0))
    assert ensembler.action(3).item() == -1.0
    with pytest.raises(RuntimeError, match="no plan covers"):
        ensembler.action(9)


# ---------------------------------------------------------------------------------- variants


@pytest.mark.parametrize("variant", ["fine", "coarse", "fov-unet", "fov-act"])
def test_every_variant_learns_and_acts(variant, dataset):
    torch.manual_seed(0)
    policy = GazePolicy(tiny_config(variant), stats=dataset.stats)
    batch = dataset[list(range(0, len(dataset), 7))]  # 6 samples

    def fixed_loss() -> float:
        policy.eval()
        with torch.no_grad():
            return policy(batch, generator=torch.Generator().manual_seed(0))[0].item()

    before = fixed_loss()
    optimizer = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=1e-2)
    policy.train()
    for _ in range(12):
        loss, metrics = policy(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert ("gaze_loss" in metrics) == (variant == "fov-act")
    after = fixed_loss()
    assert after < 0.8 * before, (before, after)

    policy.eval()
    rollout = PolicyRollout(policy)
    rollout.reset(seed=0)
    low, high = dataset.stats["action"]["min"], dataset.stats["action"]["max"]
    for step in range(3):
        action = act(rollout, env_observation(dataset[step]))
        assert action.shape == (21,) and action.dtype == np.float32 and np.isfinite(action).all()
        assert np.all(action >= low.numpy() - 1e-4) and np.all(action <= high.numpy() + 1e-4)
    assert (rollout.last_gaze is None) == (variant in ("fine", "coarse"))
    chunk = policy.predict_chunk(dataset[[0, 1]])
    assert chunk.shape == (2, 16, 23 if variant == "fov-act" else 21)


def test_checkpoint_round_trip(dataset, tmp_path):
    torch.manual_seed(0)
    policy = GazePolicy(tiny_config("fov-unet"), stats=dataset.stats).eval()
    path = tmp_path / "policy.safetensors"
    policy.save(path)
    again = GazePolicy.load(path)
    assert again.config == policy.config
    for key, value in policy.state_dict().items():
        assert torch.equal(value, again.state_dict()[key]), key
    torch.testing.assert_close(again.state_norm.low, dataset.stats["observation.state"]["min"])
    batch = dataset[[0, 5]]
    first = policy.predict_chunk(batch, generator=torch.Generator().manual_seed(3))
    second = again.predict_chunk(batch, generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(first, second)
    assert again.gaze_model.frozen and not again.gaze_model.training


def test_fov_act_gaze_feeds_the_next_foveation(dataset):
    torch.manual_seed(0)
    policy = GazePolicy(tiny_config("fov-act", replan_every=1), stats=dataset.stats).eval()
    with torch.no_grad():  # make the predicted gaze non-trivial: bias the gaze outputs
        policy.flow.final.linear.bias[21:] = torch.tensor([0.3, -0.2])
    seen: list[torch.Tensor] = []
    hook = policy.vit.foveator.register_forward_pre_hook(
        lambda module, args: seen.append(args[1].clone())
    )
    rollout = PolicyRollout(policy)
    rollout.reset(seed=0)
    for step in range(4):
        act(rollout, env_observation(dataset[step]))
    hook.remove()
    assert len(seen) == 4
    torch.testing.assert_close(seen[0], torch.zeros(1, 2))  # first plan: image centre
    for step in range(1, 4):
        start, chunk = [p for p in rollout.ensembler.plans if p[0] == step - 1][0]
        torch.testing.assert_close(seen[step], chunk[:, step - start, 21:].view(1, 2))
    assert not torch.allclose(seen[1], seen[0])


def test_frozen_unet_does_not_change_during_policy_training(dataset):
    torch.manual_seed(0)
    policy = GazePolicy(tiny_config("fov-unet"), stats=dataset.stats)
    unet_state = {k: v.clone() for k, v in policy.gaze_model.state_dict().items()}
    optimizer = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=1e-2)
    policy.train()
    assert not policy.gaze_model.training and policy.vit.training
    for step in range(3):
        loss, _ = policy(dataset[[step, step + 5, step + 10]])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    for key, value in policy.gaze_model.state_dict().items():
        assert torch.equal(value, unet_state[key]), f"{key} changed"
    assert any("running_mean" in k for k in unet_state)


def test_bad_inputs_are_named(dataset):
    policy = GazePolicy(tiny_config("fov-act"), stats=dataset.stats)
    batch = dict(dataset[[0, 1]])
    del batch["action.gaze"]
    with pytest.raises(KeyError, match="action.gaze"):
        policy(batch)
    with pytest.raises(ValueError, match=r"action must be \(B, 16, 21\)"):
        policy({**dataset[[0, 1]], "action": torch.zeros(2, 8, 21)})
    with pytest.raises(ValueError, match="takes no gaze_model"):
        from fovit_robot.gaze import GazeUNet

        GazePolicy(tiny_config("fine"), gaze_model=GazeUNet())
    with pytest.raises(RuntimeError, match="eval"):
        act(PolicyRollout(policy.train()), env_observation(dataset[0]))
    with pytest.raises(KeyError, match="stats lack"):
        policy.set_stats({"action": dataset.stats["action"]})


def test_inputs_are_declared_in_the_config(dataset):
    """The policy reads the image and state keys and sizes its config declares (like LeRobot's
    input_features), so a dataset with other names or sizes needs no code change."""
    from fovit_robot.train import check_policy_inputs

    config = tiny_config("fine")
    assert config.input_features == {
        "observation.images.left_eye": (3, *IMAGE_SIZE),
        "observation.state": (21,),
    }
    assert config.output_features == {"action": (21,)}
    assert tiny_config("fov-act").output_features == {"action": (21,), "action.gaze": (2,)}
    check_policy_inputs(config, dataset)

    wrist = tiny_config(
        "fine", image_key="observation.images.wrist", state_key="observation.joints", state_dim=14
    )
    state_stats = dataset.stats["observation.state"]
    stats = {"observation.joints": {k: v[:14] for k, v in state_stats.items()},
             "action": dataset.stats["action"]}  # fmt: skip
    torch.manual_seed(0)
    policy = GazePolicy(wrist, stats=stats).eval()
    sample = dataset[[0, 1]]
    batch = {
        "observation.images.wrist": sample["observation.images.left_eye"],
        "observation.joints": sample["observation.state"][:, :14],
    }
    assert policy.predict_chunk(batch).shape == (2, 16, 21)
    observation = env_observation(dataset[0])
    observation = {"agent_pos": observation["agent_pos"][:14],
                   "pixels": {"wrist": observation["pixels"]["left_eye"]}}  # fmt: skip
    assert act(PolicyRollout(policy), observation).shape == (21,)
    with pytest.raises(KeyError, match="lacks the state 'observation.joints'"):
        policy.predict_chunk(
            {**sample, "observation.images.wrist": batch["observation.images.wrist"]}
        )
    with pytest.raises(
        ValueError, match=r"observation.joints must have 14 dims \(config.state_dim"
    ):
        policy.predict_chunk({**batch, "observation.joints": sample["observation.state"]})
    with pytest.raises(
        ValueError, match=r"PolicyConfig.image_key\) but the dataset.s samples hold"
    ):
        check_policy_inputs(wrist, dataset)
    with pytest.raises(ValueError, match="policy config's state_dim is 14; set --set state_dim=21"):
        check_policy_inputs(tiny_config("fine", state_dim=14), dataset)
    with pytest.raises(TypeError, match="state_key must be a non-empty batch key"):
        tiny_config("fine", state_key="")


def test_policies_saved_before_the_inputs_were_declared_still_load(dataset, tmp_path):
    """A config written before ``state_key`` existed takes the default keys and sizes."""
    from fovit import checkpoint

    torch.manual_seed(0)
    policy = GazePolicy(tiny_config("fov-act"), stats=dataset.stats).eval()
    old = policy.config.to_dict()
    del old["state_key"]
    path = tmp_path / "old_policy.safetensors"
    checkpoint.save(path, "gaze_policy", policy.state_dict(), {"config": old, "step": 3})
    again = GazePolicy.load(path)
    assert again.config == policy.config and again.config.state_key == "observation.state"
    assert PolicyConfig.from_dict(old) == policy.config
    batch = dataset[[0, 1]]
    first = policy.predict_chunk(batch, generator=torch.Generator().manual_seed(1))
    second = again.predict_chunk(batch, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(first, second, rtol=0, atol=0)


def test_rollout_is_batched_over_environments(dataset):
    """B envs in one rollout: the plans are the network's chunks for the whole batch and each
    step's action is their temporal ensemble, exactly as computed by hand."""
    torch.manual_seed(0)
    policy = GazePolicy(tiny_config("fov-unet", replan_every=2), stats=dataset.stats).eval()
    rollout = PolicyRollout(policy)
    rollout.reset(seed=7)
    steps = [dataset[[t, t + 5]] for t in range(4)]
    observations = [{k: s[k] for k in ("observation.images.left_eye", "observation.state")}
                    for s in steps]  # fmt: skip
    actions = torch.stack([rollout.select_action(batch) for batch in observations])
    assert actions.shape == (4, 2, 21)

    generator = torch.Generator().manual_seed(7)
    first = policy.predict_chunk(observations[0], generator=generator)  # (2, 16, 21)
    second = policy.predict_chunk(observations[2], generator=generator)
    weights = torch.tensor([1.0, math.exp(-policy.config.ensemble_decay)])
    weights = weights / weights.sum()
    expected = torch.stack([
        first[:, 0], first[:, 1],
        weights[0] * first[:, 2] + weights[1] * second[:, 0],
        weights[0] * first[:, 3] + weights[1] * second[:, 1],
    ])  # fmt: skip
    torch.testing.assert_close(actions, expected)
    with pytest.raises(ValueError, match="the batch has 1 environments"):
        rollout.select_action({k: v[:1] for k, v in observations[0].items()})


def test_a_config_passed_in_is_left_unchanged(dataset, tmp_path):
    """GazePolicy records what it resolved (the UNet's architecture, the ViT options a
    checkpoint filled in) in its own config; the caller's config stays as it was."""
    import copy

    import fovit
    from fovit_robot.gaze import GazeUNet

    vit_file = tmp_path / "vit.safetensors"
    fovit.create_vit("vit_tiny", pattern="foveated", depth=1, final_norm=True).save(vit_file)
    config = tiny_config("fov-unet", vit_weights=str(vit_file))
    before = copy.deepcopy(config)
    unet = GazeUNet(input_size=(64, 80), decoder_channels=(8, 8, 8, 8, 8))
    policy = GazePolicy(config, stats=dataset.stats, gaze_model=unet)
    assert config == before and config.gaze_unet != unet.config() and config.vit_options == {}
    assert policy.config.gaze_unet == {"input_size": [64, 80], "decoder_channels": [8] * 5}
    assert policy.config.vit_options["final_norm"] is True
    assert policy.config is not config
    again = GazePolicy(PolicyConfig.from_dict(policy.config.to_dict()), load_vit_weights=False)
    assert again.gaze_model.config() == unet.config() and again.vit.config.final_norm
