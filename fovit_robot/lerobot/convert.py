"""A fovit policy file <-> a LeRobot ``pretrained_model`` folder, both ways, the same actions.

``python -m fovit_robot.lerobot convert SRC DST``: SRC a fovit policy (``policy.safetensors``, a
training run folder) gives the folder DST that ``lerobot-eval --policy.path=DST`` loads; SRC a
LeRobot folder (``OUT/checkpoints/last/pretrained_model[_ema]`` of ``lerobot-train
--policy.type=fovit``) gives the file DST that ``python -m fovit_robot.eval DST`` loads.

What moves: the network's weights unchanged (the fovit file's ``*`` are the folder's ``model.*``),
the config field by field (:meth:`FovitConfig.from_policy_config`,
:meth:`FovitConfig.policy_config`), and the state / action ranges between the fovit file's
normalisers and the folder's processors, which follow the same min-max rule
(:mod:`~fovit_robot.lerobot.processor_fovit`), so both compute the same actions.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import torch

from fovit_robot.lerobot.configuration_fovit import ACTION_KEY, STATE_KEY, FovitConfig
from fovit_robot.lerobot.modeling_fovit import FovitPolicy
from fovit_robot.lerobot.processor_fovit import fovit_min_max_stats, make_fovit_pre_post_processors
from fovit_robot.policy import GazePolicy
from fovit_robot.policy.modeling import MIN_HALF_RANGE

__all__ = ["convert", "fovit_to_lerobot", "is_lerobot_folder", "lerobot_to_fovit"]


def is_lerobot_folder(path: str | os.PathLike) -> bool:
    """True for a folder holding a LeRobot policy's ``config.json`` and ``model.safetensors``."""
    path = Path(path)
    return (path / "config.json").is_file() and (path / "model.safetensors").is_file()


def _identity(normalizer: torch.nn.Module) -> None:
    dim = normalizer.low.numel()
    normalizer.set_stats(-torch.ones(dim), torch.ones(dim))


def fovit_to_lerobot(
    policy: str | os.PathLike, out: str | os.PathLike, device: str = "cpu"
) -> Path:
    """Write the LeRobot folder of a fovit policy file (or training run folder).

    The folder is written under a temporary name beside ``out`` and renamed when complete.

    Raises:
        FileExistsError: ``out`` exists.
        FileNotFoundError, fovit.checkpoint.CheckpointError: no intact policy at ``policy``.
    """
    out = Path(out)
    if out.exists():
        raise FileExistsError(f"convert: {str(out)!r} exists; name a new folder")
    network = GazePolicy.load(policy).eval()
    stats = {
        STATE_KEY: {"min": network.state_norm.low.clone(), "max": network.state_norm.high.clone()},
        ACTION_KEY: {
            "min": network.action_norm.low.clone(),
            "max": network.action_norm.high.clone(),
        },
    }
    _identity(network.state_norm)  # LeRobot's processors scale, the network reads [-1, 1]
    _identity(network.action_norm)
    config = FovitConfig.from_policy_config(network.config, device=device)
    config.pretrained_path = Path(out)  # what the folder's config says when it is loaded
    lerobot_policy = FovitPolicy(config, network=network)
    config.pretrained_path = None
    preprocessor, postprocessor = make_fovit_pre_post_processors(config, stats)
    out.parent.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        lerobot_policy.save_pretrained(scratch)
        preprocessor.save_pretrained(scratch)
        postprocessor.save_pretrained(scratch)
        os.replace(scratch, out)
    except BaseException:
        shutil.rmtree(scratch, ignore_errors=True)
        raise
    return out


def lerobot_to_fovit(folder: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Write the fovit policy file of a LeRobot folder saved from ``--policy.type=fovit``.

    Raises:
        ValueError: not a fovit policy folder, its processors do not min-max scale the state and
            the action, or they do so over a range narrower than fovit's normaliser allows (not
            written by this package's processors; the two would then disagree).
    """
    from lerobot.configs import PreTrainedConfig
    from lerobot.processor import NormalizerProcessorStep, load_pretrained_policy_processors

    folder = Path(folder)
    if not is_lerobot_folder(folder):
        raise ValueError(
            f"convert: {str(folder)!r} is not a LeRobot policy folder (config.json and "
            "model.safetensors)"
        )
    config = PreTrainedConfig.from_pretrained(folder)
    if not isinstance(config, FovitConfig):
        raise ValueError(
            f"convert: {str(folder)!r} holds a {config.type!r} policy, not --policy.type=fovit"
        )
    config.device = "cpu"
    policy = FovitPolicy.from_pretrained(folder, config=config)
    preprocessor, _ = load_pretrained_policy_processors(folder)
    normalizers = [s for s in preprocessor.steps if isinstance(s, NormalizerProcessorStep)]
    if len(normalizers) != 1:
        raise ValueError(f"convert: {str(folder)!r}: expected one normaliser step in its processor")
    modes = {name: str(getattr(mode, "value", mode)) for name, mode in
             policy.config.normalization_mapping.items()}  # fmt: skip
    if modes.get("STATE") != "MIN_MAX" or modes.get("ACTION") != "MIN_MAX":
        raise ValueError(
            f"convert: fovit's normaliser is min-max; this policy normalises state / action as "
            f"{modes.get('STATE')} / {modes.get('ACTION')}"
        )
    stats = normalizers[0].stats or {}
    ranges = {}
    for key in (STATE_KEY, ACTION_KEY):
        if key not in stats or "min" not in stats[key] or "max" not in stats[key]:
            raise ValueError(f"convert: the processor has no min / max of {key!r}")
        low = torch.as_tensor(stats[key]["min"], dtype=torch.float32).reshape(-1)
        high = torch.as_tensor(stats[key]["max"], dtype=torch.float32).reshape(-1)
        narrow = torch.nonzero((high - low) / 2 < MIN_HALF_RANGE * (1 - 1e-3)).flatten().tolist()
        if narrow:
            raise ValueError(
                f"convert: {key!r} dims {narrow} span less than {2 * MIN_HALF_RANGE:g} in the "
                "processor's stats, where LeRobot's MIN_MAX and fovit's normaliser differ; "
                "rebuild the processors with make_fovit_pre_post_processors"
            )
        ranges[key] = {"min": low, "max": high}
    network = policy.model.cpu()
    network.set_stats(fovit_min_max_stats(ranges))
    network.save(out, extra={"converted_from": str(folder.resolve())})
    return Path(out)


def convert(source: str | os.PathLike, target: str | os.PathLike) -> Path:
    """Convert in the direction ``source`` says: a LeRobot folder -> a fovit file, anything
    else (a fovit policy file or run folder) -> a LeRobot folder."""
    if is_lerobot_folder(source):
        return lerobot_to_fovit(source, target)
    return fovit_to_lerobot(source, target)
