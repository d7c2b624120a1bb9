"""MAE checkpoints: load a run's model, move it onto another pattern, export its encoder, and the
model a run starts from (``--init``)."""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from fovit import training
from fovit.checkpoint import CheckpointError
from fovit.mae.config import TrainConfig
from fovit.mae.model import MAE, resolve_pattern
from fovit.patterns import Pattern

__all__ = ["load_mae", "transfer_mae", "export_encoder", "initial_mae", "run_config"]


def check_pattern(config: Mapping[str, Any], pattern: Pattern | None, source: str) -> None:
    if pattern is None:
        return
    saved = Pattern.from_dict(config["encoder"]["pattern"])
    if saved != pattern:
        raise ValueError(
            f"{source} was trained on pattern {saved.name or 'custom'!r} ({saved.num_tokens} "
            f"tokens, canvas {saved.canvas}) but pattern {pattern.name or 'custom'!r} "
            f"({pattern.num_tokens} tokens, canvas {pattern.canvas}) was asked for"
        )


def _load_run_checkpoint(
    run_or_file: str | os.PathLike, map_location: Any = "cpu"
) -> tuple[Path, dict[str, Any]]:
    """A run folder's newest intact checkpoint (damaged newer ones skipped with a warning), or a
    checkpoint file, loaded and verified."""
    path = Path(run_or_file)
    if path.is_file():
        return path, training.load_checkpoint(path, map_location=map_location)
    if not path.exists():
        raise FileNotFoundError(f"{str(path)!r} is neither a checkpoint file nor a run folder")
    found = training.CheckpointManager(path / "checkpoints").load_latest(map_location)
    if found is None:
        raise FileNotFoundError(
            f"run folder {str(path)!r} holds no checkpoints (checkpoints/step_*.safetensors)"
        )
    return found


def run_config(run_or_file: str | os.PathLike) -> TrainConfig:
    """The TrainConfig a run was trained with (from its checkpoint, else its config.json)."""
    path, checkpoint = _load_run_checkpoint(run_or_file)
    saved = checkpoint["extra"].get("train")
    if saved is None:
        config_file = path.parent.parent / "config.json"
        if not config_file.is_file():
            raise ValueError(f"{str(path)!r} does not record its training settings")
        saved = json.loads(config_file.read_text(encoding="utf-8"))["train"]
    known = {field.name for field in dataclasses.fields(TrainConfig)}
    return TrainConfig(**{key: value for key, value in saved.items() if key in known})


def load_mae(
    run_or_file: str | os.PathLike,
    pattern: str | Pattern | None = None,
    map_location: Any = "cpu",
) -> MAE:
    """An MAE from a run folder (its newest intact checkpoint) or a checkpoint file, in eval mode.

    Args:
        run_or_file: ``RUN`` (as given to ``train --out``) or a checkpoint file in
            ``RUN/checkpoints/``.
        pattern: when given, the checkpoint's pattern must equal it (a clear error otherwise).
        map_location: where to load the tensors.

    Raises:
        FileNotFoundError: no such file or no checkpoint in the folder.
        fovit.checkpoint.CheckpointError: not an intact MAE training checkpoint.
    """
    path, ckpt = _load_run_checkpoint(run_or_file, map_location)
    config = ckpt["extra"].get("mae")
    if config is None or "model" not in ckpt["state"]:
        raise CheckpointError(f"{str(path)!r} is a training checkpoint but not an MAE one")
    check_pattern(config, None if pattern is None else resolve_pattern(pattern), str(path))
    mae = MAE.from_config(config)
    mae.load_state_dict(ckpt["state"]["model"])
    return mae.eval()


def transfer_mae(
    mae: MAE,
    pattern: str | Pattern | Mapping[str, Any],
    resample: str = "area",
    **changes: Any,
) -> MAE:
    """The MAE moved from its uniform grid onto another pattern, as :func:`fovit.from_timm` moves a
    timm ViT: the encoder's and the decoder's per-slot positional embeddings are resampled
    (:func:`fovit.vit.resample_pos_embed`), every other weight is kept. On its own pattern the MAE
    is copied (with ``changes``).

    Args:
        mae: an MAE on a uniform grid (:func:`fovit.patterns.grid`), or on ``pattern`` itself.
        pattern: the new pattern (same token size).
        resample: ``"area"`` or ``"bilinear"``.
        **changes: other values of ``mask_ratio``, ``gaze_std`` or the encoder's ``drop_path``.

    Returns:
        The new MAE (in the mode ``mae`` was in).

    Raises:
        ValueError: ``mae`` is not on a uniform grid, or the token size differs.
    """
    from fovit.patterns import grid_shape
    from fovit.vit import resample_pos_embed

    target = resolve_pattern(pattern)
    rows_cols = grid_shape(mae.pattern)
    if rows_cols is None and target != mae.pattern:
        raise ValueError(
            f"transfer_mae needs an MAE on a uniform grid (patterns.grid), got pattern "
            f"{mae.pattern.name or mae.pattern!r}"
        )
    if target.token_size != mae.pattern.token_size:
        raise ValueError(
            f"pattern {target.name or 'custom'!r} has token size {target.token_size}, the MAE "
            f"{mae.pattern.token_size}: the patch embedding and the pixel head cannot be reused"
        )
    allowed = {"mask_ratio", "gaze_std", "drop_path"}
    if set(changes) - allowed:
        raise TypeError(f"transfer_mae can change {sorted(allowed)}, got {sorted(changes)}")
    config = mae.config()
    encoder = dict(config.pop("encoder"))
    encoder["config"] = {
        **encoder["config"],
        **{k: v for k, v in changes.items() if k == "drop_path"},
    }
    encoder["pattern"] = target.to_dict()
    config.update({k: v for k, v in changes.items() if k != "drop_path"})
    moved = MAE(encoder, **config)
    state = mae.state_dict()
    for key in ("encoder.pos_embed", "decoder_pos"):
        if key in state and target != mae.pattern:
            grid_embed = state[key][0].reshape(*rows_cols, -1)
            state[key] = resample_pos_embed(grid_embed, target, resample)[None]
    moved.load_state_dict(state)
    return moved.train(mae.training)


def export_encoder(
    run_or_file: str | os.PathLike,
    out: str | os.PathLike,
    pattern: str | Pattern | None = None,
) -> Path:
    """Write the encoder alone (a ViT file, see :meth:`fovit.vit.FoveatedViT.save`), loadable
    with ``fovit.create_vit(..., weights=out)`` / ``load_vit``; with ``pattern``, an MAE on a
    uniform grid is first moved onto it (:func:`transfer_mae`)."""
    mae = load_mae(run_or_file)
    if pattern is not None and resolve_pattern(pattern) != mae.pattern:
        mae = transfer_mae(mae, pattern)
    out = Path(out)
    mae.encoder.save(out)
    return out


def initial_mae(cfg: TrainConfig, pattern: Pattern) -> MAE:
    """The MAE a run starts from: fresh, or from ``cfg.init``.

    ``cfg.init`` may be an MAE run folder or training checkpoint (encoder and decoder; moved onto
    ``pattern`` with :func:`transfer_mae` when that differs), a fovit ViT checkpoint
    (``python -m fovit.mae export``) or a timm ViT checkpoint (``.safetensors`` / ``.pth`` in
    timm's key names): then only the encoder starts pretrained, resampled onto ``pattern`` where
    needed. The architecture must agree with ``cfg`` (``--size``, ``--depth``, decoder options).
    """
    # TrainConfig fields that are MAE constructor arguments of the same name.
    names = ("mask_ratio", "decoder_width", "decoder_depth", "decoder_heads", "norm_pix_loss")
    settings = {name: getattr(cfg, name) for name in (*names, "gaze_std")}
    depth = {} if cfg.depth is None else {"depth": cfg.depth}
    if cfg.init is None:
        return MAE(cfg.size, pattern, drop_path=cfg.drop_path, **depth, **settings)
    from fovit.factory import create_vit
    from fovit.vit import VIT_SIZES

    init = Path(cfg.init)
    if not init.exists():
        raise FileNotFoundError(f"--init {str(init)!r} does not exist")
    saved_mae = _read_mae(init)
    if saved_mae is None:  # an encoder: fovit or timm
        encoder = create_vit(cfg.size, pattern, weights=init, drop_path=cfg.drop_path, **depth)
        return MAE(encoder, **settings)
    wanted = {**VIT_SIZES.get(cfg.size), **depth}
    differing = [
        f"{name} {getattr(saved_mae.encoder.config, name)} in --init vs {value} asked"
        for name, value in wanted.items()
        if getattr(saved_mae.encoder.config, name) != value
    ]
    differing += [
        f"{name} {getattr(saved_mae, name)!r} in --init vs {settings[name]!r} asked"
        for name in ("decoder_width", "decoder_depth", "decoder_heads", "norm_pix_loss")
        if getattr(saved_mae, name) != settings[name]
    ]
    if differing:
        raise ValueError(f"--init {str(init)!r} has another architecture: {'; '.join(differing)}")
    changes = dict(mask_ratio=cfg.mask_ratio, gaze_std=cfg.gaze_std, drop_path=cfg.drop_path)
    return transfer_mae(saved_mae, pattern, **changes).train()


def _read_mae(path: Path) -> MAE | None:
    """The MAE in a run folder or training checkpoint, None for any other (encoder) file."""
    from fovit import checkpoint as checkpoint_format
    from fovit.timm import is_timm_checkpoint

    if path.is_dir():
        return load_mae(path)
    kind = checkpoint_format.file_kind(path)
    if kind == training.CHECKPOINT_KIND:
        return load_mae(path)  # CheckpointError if it is not an MAE's
    if kind is not None or is_timm_checkpoint(path):
        return None  # a ViT file or a timm checkpoint
    try:  # an old .pt file: a training checkpoint, or else an encoder
        training.load_checkpoint(path)
    except (checkpoint_format.CorruptCheckpointError, checkpoint_format.UnsafeCheckpointError):
        raise
    except CheckpointError:
        return None
    return load_mae(path)
