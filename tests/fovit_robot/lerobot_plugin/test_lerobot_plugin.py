"""fovit's policies inside real LeRobot: ``lerobot-train --policy.type=fovit`` for each variant on
a dataset fovit exported, reloading, ``lerobot-eval --env.type=fovit_workcell``, the converter both
ways, and a dataset written by ``LeRobotDataset.create`` imported and trained on by fovit.

Marked ``lerobot``: they need LeRobot (0.7+, Python >= 3.12), which ``.ci/run`` installs in a
venv of its own; elsewhere they are skipped with that reason.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

pytestmark = pytest.mark.lerobot
lerobot = pytest.importorskip(
    "lerobot", reason="LeRobot is not installed (it needs Python >= 3.12; .ci/run builds a venv)"
)

from fovit_robot import vocab  # noqa: E402
from fovit_robot.data.synthetic import make_synthetic_dataset  # noqa: E402
from fovit_robot.lerobot import FovitConfig, FovitPolicy  # noqa: E402
from fovit_robot.lerobot.convert import convert  # noqa: E402
from fovit_robot.policy import GazePolicy, PolicyRollout, make_config  # noqa: E402

SIZE = (96, 128)
VARIANTS = ("fine", "coarse", "fov-unet", "fov-act")
TINY = dict(
    vit_depth=1, width=32, depth=1, num_heads=2, num_queries=4, qformer_layers=2,
    timestep_dim=16, timestep_hidden=32, image_size=SIZE,
)  # fmt: skip
UNET = {"input_size": [48, 64], "decoder_channels": [8, 8, 8, 8, 8]}
PLUGIN = "--policy.discover_packages_path=fovit_robot.lerobot"


def tiny_flags() -> list[str]:
    flags = [f"--policy.{name}={value}" for name, value in TINY.items() if name != "image_size"]
    return [*flags, "--policy.preset=cpu", f"--policy.image_size=[{SIZE[0]},{SIZE[1]}]"]


def run(args: list[str], cwd: Path) -> str:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    result = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=900)
    if result.returncode != 0:
        raise AssertionError(f"{args[0]} failed:\n{result.stdout[-3000:]}\n{result.stderr[-5000:]}")
    return result.stdout + result.stderr


def script(name: str) -> str:
    return str(Path(sys.executable).parent / name)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    from fovit_robot.data.lerobot import export_lerobot

    root = tmp_path_factory.mktemp("plugin")
    source = make_synthetic_dataset(root / "source", episodes=3, frames=12, image_size=SIZE)
    export_lerobot(source, root / "exported", codec="h264", progress=False)
    gaze_args = [
        sys.executable, "-m", "fovit_robot.gaze", "train", "--data", str(source), "--steps", "1",
        "--batch", "4", "--input-size", "48", "64", "--decoder-channels", "8,8,8,8,8",
        "--checkpoint-every", "0", "--out", str(root / "gaze"),
    ]  # fmt: skip
    run(gaze_args, root)
    return root


@pytest.fixture(scope="module")
def trained(workdir) -> dict[str, Path]:
    """``lerobot-train`` 2 steps of each variant (EMA on) on the exported dataset."""
    folders = {}
    for variant in VARIANTS:
        out = workdir / f"train_{variant}"
        args = [
            script("lerobot-train"), PLUGIN, "--dataset.repo_id=local/exported",
            f"--dataset.root={workdir / 'exported'}", "--dataset.video_backend=pyav",
            "--policy.type=fovit", f"--policy.variant={variant}", *tiny_flags(), "--steps=2",
            "--batch_size=4", "--num_workers=0", "--log_freq=1", "--save_freq=2",
            "--env_eval_freq=0", "--trackio.enable=false", "--ema.type=constant",
            "--ema.decay=0.99", f"--output_dir={out}",
        ]  # fmt: skip
        if variant == "fov-unet":
            args.append(f"--policy.gaze_model_path={workdir / 'gaze'}")
        log = run(args, workdir)
        assert "step:2" in log and ("gaze_loss:" in log) == (variant == "fov-act"), log[-2000:]
        folders[variant] = out / "checkpoints" / "last" / "pretrained_model_ema"
    return folders


@pytest.mark.parametrize("variant", VARIANTS)
def test_lerobot_train_saves_a_policy_that_reloads(trained, variant):
    folder = trained[variant]
    config = json.loads((folder / "config.json").read_text())
    assert config["type"] == "fovit" and config["variant"] == variant
    assert config["input_features"].keys() == {vocab.IMAGE_KEY, vocab.STATE_KEY}
    assert config["output_features"]["action"]["shape"] == [21]
    if variant == "fov-unet":
        assert config["gaze_unet_decoder_channels"] == [8, 8, 8, 8, 8]
    policy = FovitPolicy.from_pretrained(folder)
    assert policy.model.config.variant == variant and policy.model.config.width == 32
    batch = {vocab.IMAGE_KEY: torch.rand(2, 3, *SIZE), vocab.STATE_KEY: torch.rand(2, 21)}
    policy.reset()
    assert policy.select_action(batch).shape == (2, 21)
    assert policy.predict_action_chunk(batch).shape == (2, 16, 21)


@pytest.mark.parametrize("variant", ["fov-unet", "fov-act"])
def test_lerobot_eval_runs_the_workcell(trained, workdir, variant):
    out = workdir / f"eval_{variant}"
    run([
        script("lerobot-eval"), "--env.discover_packages_path=fovit_robot.lerobot",
        f"--policy.path={trained[variant]}", "--env.type=fovit_workcell",
        "--env.task=CubeTransfer", f"--env.image_size=[{SIZE[0]},{SIZE[1]}]",
        "--env.episode_length=6", "--eval.n_episodes=2", "--eval.batch_size=2",
        "--eval.use_async_envs=false", "--seed=100000", f"--output_dir={out}",
    ], workdir)  # fmt: skip
    info = json.loads((out / "eval_info.json").read_text())
    episodes = info["per_task"][0]["metrics"]["per_episode"]
    assert [e["seed"] for e in episodes] == [100000, 100001]
    assert info["overall"]["n_episodes"] == 2


# -- the converter -------------------------------------------------------------------------------


def observations(steps: int = 4) -> list[dict[str, torch.Tensor]]:
    generator = torch.Generator().manual_seed(5)
    return [
        {
            vocab.IMAGE_KEY: torch.rand(2, 3, *SIZE, generator=generator),
            vocab.STATE_KEY: torch.randn(2, 21, generator=generator) * 0.3,
        }
        for _ in range(steps)
    ]


def lerobot_actions(folder: Path, batches: list[dict[str, torch.Tensor]]) -> torch.Tensor:
    """The actions LeRobot computes from a folder: its processors around the policy."""
    from lerobot.processor import load_pretrained_policy_processors

    policy = FovitPolicy.from_pretrained(folder)
    preprocessor, postprocessor = load_pretrained_policy_processors(folder)
    policy.reset()
    torch.manual_seed(11)
    actions = [postprocessor(policy.select_action(preprocessor(dict(b)))) for b in batches]
    torch.manual_seed(12)
    chunk = postprocessor(policy.predict_action_chunk(preprocessor(dict(batches[0]))))
    return torch.cat([torch.stack(actions).flatten(), chunk.flatten()])


def fovit_actions(path: Path, batches: list[dict[str, torch.Tensor]]) -> torch.Tensor:
    network = GazePolicy.load(path)
    rollout = PolicyRollout(network)
    rollout.reset()
    torch.manual_seed(11)
    actions = [rollout.select_action(b) for b in batches]
    torch.manual_seed(12)
    chunk = network.predict_chunk(batches[0])[..., :21]
    return torch.cat([torch.stack(actions).flatten(), chunk.flatten()])


@pytest.mark.parametrize("variant", ["fov-unet", "fov-act"])
def test_converter_round_trip_gives_the_same_actions(variant, tmp_path):
    from fovit_robot.gaze import GazeUNet

    torch.manual_seed(0)
    config = make_config(variant, "cpu", **TINY, **({"gaze_unet": UNET} if variant == "fov-unet"
                                                   else {}))  # fmt: skip
    low = torch.linspace(-1.0, 0.0, 21)
    low[3] = 0.25  # a joint that never moves: fovit's floor of the half range applies
    high = low + torch.linspace(0.1, 2.0, 21) * (low != 0.25)
    stats = {vocab.STATE_KEY: {"min": low, "max": high},
             "action": {"min": low - 0.5, "max": low + 1.5}}  # fmt: skip
    gaze_model = GazeUNet(**UNET) if variant == "fov-unet" else None
    network = GazePolicy(config, stats=stats, gaze_model=gaze_model).eval()
    original = tmp_path / "policy.safetensors"
    network.save(original)
    batches = observations()
    expected = fovit_actions(original, batches)

    folder = convert(original, tmp_path / "as_lerobot")
    torch.testing.assert_close(lerobot_actions(folder, batches), expected, rtol=0, atol=1e-5)
    back = convert(folder, tmp_path / "back.safetensors")
    torch.testing.assert_close(fovit_actions(back, batches), expected, rtol=0, atol=1e-5)
    again = GazePolicy.load(back)
    for key, value in network.state_dict().items():
        if "_norm." not in key:  # the weights move unchanged
            torch.testing.assert_close(again.state_dict()[key], value, rtol=0, atol=0, msg=key)
    # The ranges come back widened to fovit's rule (the still joint: its centre +- 1e-4), which
    # scales every value as before.
    assert again.state_norm.high[3] - again.state_norm.low[3] == pytest.approx(2e-4, rel=1e-3)
    values = torch.randn(5, 21)
    for name in ("state_norm", "action_norm"):
        torch.testing.assert_close(getattr(again, name).normalize(values),
                                   getattr(network, name).normalize(values))  # fmt: skip
    with pytest.raises(FileExistsError, match="exists"):
        convert(original, folder)


def test_converter_turns_a_lerobot_trained_folder_into_a_fovit_file(trained, tmp_path):
    folder = trained["fov-act"]
    path = convert(folder, tmp_path / "fov_act.safetensors")
    batches = observations()
    torch.testing.assert_close(
        fovit_actions(path, batches), lerobot_actions(folder, batches), rtol=0, atol=1e-5
    )
    run([sys.executable, "-m", "fovit_robot.lerobot", "convert", str(path), str(tmp_path / "f")],
        tmp_path)  # fmt: skip
    assert (tmp_path / "f" / "model.safetensors").is_file()


def test_config_fields_parse_from_the_command_line_and_presets_fill_the_rest():
    import draccus

    config = draccus.parse(FovitConfig, args=[
        "--variant=fov-act", "--preset=cpu", "--width=64", "--image_size=[120,160]",
        "--vit_final_norm=true", "--gaze_unet_decoder_channels=[8,8,8,8,8]",
        "--optimizer_betas=[0.9,0.99]",
    ])  # fmt: skip
    assert (config.width, config.depth, config.vit) == (64, 4, "vit_tiny")
    assert config.image_size == (120, 160) and config.vit_final_norm is True
    assert config.observation_delta_indices == list(range(16))
    assert config.image_observation_delta_indices == [0]
    optimizer, scheduler = config.get_optimizer_preset(), config.get_scheduler_preset()
    assert optimizer.betas == (0.9, 0.99) and optimizer.weight_decay == 1e-6
    assert optimizer.grad_clip_norm == 1.0 and scheduler.type == "fovit_cosine"
    assert config.vit_lr() == 1e-4
    with pytest.raises(ValueError, match="only for fov-unet"):
        FovitConfig(variant="fine", gaze_model_path="gaze")
    with pytest.raises(ValueError, match="unknown policy variant|policy variant"):
        FovitConfig(variant="fov-x")


# -- a dataset LeRobot wrote, in fovit ----------------------------------------------------------


def test_a_dataset_lerobot_wrote_imports_and_trains_in_fovit(tmp_path):
    """``LeRobotDataset.create`` + ``save_episode`` (video, 14-D state and action, the tasks
    as the index of tasks.parquet) -> ``python -m fovit_robot.data.lerobot import`` -> train."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from fovit_robot.data import EpisodeDataset
    from fovit_robot.data import format as fmt
    from fovit_robot.train import main as train_main

    features = {
        "observation.images.left_eye": {"dtype": "video", "shape": (64, 80, 3),
                                        "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (14,), "names": None},
        "action": {"dtype": "float32", "shape": (14,), "names": None},
    }  # fmt: skip
    root = tmp_path / "made_by_lerobot"
    dataset = LeRobotDataset.create("local/made", fps=10, features=features, root=root,
                                    use_videos=True)  # fmt: skip
    rng = np.random.default_rng(0)
    frames = []
    for episode, task in enumerate(("stack the cubes", "open the drawer")):
        for _ in range(6 + episode):
            frame = {
                "observation.images.left_eye": rng.integers(0, 255, (64, 80, 3), dtype=np.uint8),
                "observation.state": rng.normal(size=14).astype(np.float32),
                "action": rng.normal(size=14).astype(np.float32),
                "task": task,
            }
            frames.append(frame)
            dataset.add_frame(frame)
        dataset.save_episode()
    dataset.finalize()

    out = tmp_path / "imported"
    run([sys.executable, "-m", "fovit_robot.data.lerobot", "import", str(root), str(out),
         "--gaze-key", "none", "--gaze-right-key", "none"], tmp_path)  # fmt: skip
    meta = fmt.read_meta(out)
    assert meta.num_episodes == 2
    assert meta.info["lerobot"]["tasks"] == ["stack the cubes", "open the drawer"]
    first = fmt.load_episode(out, 0, meta=meta)
    np.testing.assert_array_equal(first[vocab.STATE_KEY], np.stack(
        [f["observation.state"] for f in frames[:6]]))  # fmt: skip
    assert EpisodeDataset(out, chunk_size=4, progress=False)[0][vocab.STATE_KEY].shape == (14,)
    tiny = [f"{k}={json.dumps(list(v) if isinstance(v, tuple) else v)}" for k, v in TINY.items()]
    assert train_main([
        "--data", str(out), "--policy", "fine", "--preset", "cpu", "--steps", "1", "--batch",
        "2", "--out", str(tmp_path / "run"), "--checkpoint-every", "0", "--set", *tiny,
    ]) == 0  # fmt: skip
    config = json.loads((tmp_path / "run" / "run.json").read_text())["config"]
    assert (config["state_dim"], config["action_dim"]) == (14, 14)
