"""benchmarks/cube_transfer_failures.py re-draws CubeTransfer's start states without simulating:
the positions must be the ones the environment's reset places the cube at."""

import importlib.util
from pathlib import Path

import numpy as np

from fovit_robot.sim.env import AlohaEnv

SCRIPT = Path(__file__).parents[3] / "benchmarks" / "cube_transfer_failures.py"


def test_redrawn_cube_starts_match_the_environment_reset() -> None:
    spec = importlib.util.spec_from_file_location("cube_transfer_failures", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    seeds = [100000, 100006, 123]
    env = AlohaEnv("CubeTransfer", image_size=(48, 64))
    try:
        for seed, start in zip(seeds, module.cube_starts(seeds), strict=True):
            env.reset(seed=seed)
            position, _ = env.object_pose("cube")
            np.testing.assert_allclose(start, position[:2], atol=1e-9)
    finally:
        env.close()
