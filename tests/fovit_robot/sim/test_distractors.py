"""Distractors: rejection sampling keeps them apart and off the task objects, for every task."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import fovit_robot
from fovit_robot.sim.distractors import DISTRACTORS, Footprint, sample_distractors
from fovit_robot.sim.tasks import TASKS

pytestmark = pytest.mark.sim
SEEDS = range(100)


def _sample(task_name: str, seed: int):
    task = TASKS.get(task_name)()
    rng = np.random.default_rng(seed)
    layout = task.sample_layout(rng)
    positions, yaws = sample_distractors(
        rng,
        task.distractor_region,
        task.resting_centers(layout),
        task.footprints(layout),
        min_distance=task.distractor_min_distance,
    )
    return task, layout, positions, yaws


@pytest.mark.parametrize("task_name", list(TASKS))
def test_sampler_keeps_distances_and_clearances(task_name: str) -> None:
    for seed in SEEDS:
        task, layout, positions, yaws = _sample(task_name, seed)
        (x0, x1), (y0, y1) = task.distractor_region
        xy = positions[:, :2]
        assert np.all((xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1))
        gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1)[np.triu_indices(len(xy), 1)]
        assert gaps.min() >= task.distractor_min_distance
        for center in task.resting_centers(layout):
            assert np.linalg.norm(xy - center, axis=1).min() >= task.distractor_min_distance
        for footprint in task.footprints(layout):
            radii = np.array([d.radius for d in DISTRACTORS])
            assert np.all(footprint.distance(xy) >= radii + 0.01)
        np.testing.assert_allclose(positions[:, 2], [d.half_height for d in DISTRACTORS])
        assert np.all((yaws >= 0) & (yaws < 2 * np.pi))


@pytest.mark.parametrize("task_name", list(TASKS))
def test_distractors_never_overlap_task_objects_in_the_simulator(task_name: str) -> None:
    """Exact geometry: MuJoCo's signed distance from each distractor to each task geom is > 0."""
    env = fovit_robot.make(task_name, cameras=(), distractors=True)
    model = env.model
    distractor_geoms = [model.geom(d.name).id for d in DISTRACTORS]
    task_bodies = [model.body(spec.name).id for spec in env.task.objects]
    task_geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] in task_bodies]
    task_geoms += [g for g in range(model.ngeom) if model.geom(g).name == "hook_wall"]
    yaws = set()
    for seed in SEEDS:
        env.reset(seed=seed)
        for d in distractor_geoms:
            for g in [*task_geoms, *(x for x in distractor_geoms if x != d)]:
                assert mujoco.mj_geomDistance(model, env.data, d, g, 0.05, None) > 0, (seed, d, g)
        yaws.add(round(float(env.object_pose(DISTRACTORS[0].name)[1][0]), 6))
    assert len(yaws) > 90  # random yaw per reset


def test_sampler_is_seeded_and_reports_impossible_regions() -> None:
    a = _sample("ThreadNeedle", 7)
    b = _sample("ThreadNeedle", 7)
    assert np.array_equal(a[2], b[2]) and np.array_equal(a[3], b[3])
    with pytest.raises(RuntimeError, match="could not place 3 distractors"):
        sample_distractors(
            np.random.default_rng(0),
            ((0.0, 0.05), (0.0, 0.05)),
            np.zeros((0, 2)),
            [Footprint((0.0, 0.0), (0.01, 0.01))],
            max_rounds=5,
        )
