"""The torch range fovit supports: what ``pyproject.toml`` declares is what the tests run on.

``torch>=2.10``: the oldest torch these tests ran on, in a venv of its own, was 2.10.0 (the
Foveator, ViT and pattern tests, ``torch.compile(Foveator, fullgraph=True)`` included, which failed
there before the pooled size stopped being a NamedTuple property); the project's own venv has
2.14.1. torch 2.1 cannot even import ``fovit.profile`` (no ``aten._scaled_dot_product_flash_
attention_for_cpu``), so the old ``torch>=2.1`` was not true.
"""

from __future__ import annotations

import re
from pathlib import Path

import torch

PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"


def _version(text: str) -> tuple[int, ...]:
    return tuple(int(part) for part in re.findall(r"\d+", text)[:2])


def test_the_installed_torch_is_in_the_declared_range():
    declared = re.search(r'"torch>=([\d.]+)"', PYPROJECT.read_text())
    assert declared, "pyproject.toml declares no torch floor"
    floor = _version(declared.group(1))
    assert floor >= (2, 10), "the floor is the oldest torch the tests ran on"
    assert _version(torch.__version__.split("+")[0]) >= floor, (
        f"torch {torch.__version__} is older than pyproject.toml's torch>={declared.group(1)}"
    )
