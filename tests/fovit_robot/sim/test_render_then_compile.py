"""Rendering with EGL, then torch.compile / meta tensors in the same process, must not crash.

Mesa's llvmpipe renderer loads the system libLLVM; Triton loaded after it used to segfault in its
static initialisers (see ``fovit_robot.sim._deps.load_triton_before_gl``). The order that crashed
runs in a subprocess so a regression fails this test instead of killing the whole run.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.sim

SCRIPT = textwrap.dedent(
    """
    import torch
    import fovit
    import fovit_robot

    env = fovit_robot.make("CubeTransfer", image_size=(48, 64))
    obs, _ = env.reset(seed=0)
    frame = obs["pixels"]["left_eye"]
    assert frame.shape == (48, 64, 3) and frame.any(), frame.shape
    env.close()

    foveator = fovit.Foveator(fovit.patterns.rings(2, [1, 2], [2, 3]))
    compiled = torch.compile(foveator, fullgraph=True)
    images, gaze = torch.rand(2, 3, 9, 11), torch.tensor([[0.2, -0.4], [1.5, 0.3]])
    torch.testing.assert_close(compiled(images, gaze).patches, foveator(images, gaze).patches)
    with torch.device("meta"):
        tokens = fovit.Foveator("foveated")(torch.empty(4, 3, 240, 320), torch.empty(4, 2))
    assert tokens.patches.shape == (4, 20, 3, 16, 16)
    print("ok")
    """
)


def test_render_then_compile_and_meta_device() -> None:
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    result = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=600, env=env
    )
    output = f"stdout:\n{result.stdout[-2000:]}\nstderr:\n{result.stderr[-4000:]}"
    assert result.returncode == 0, f"exit {result.returncode}\n{output}"
    assert result.stdout.strip().endswith("ok")
