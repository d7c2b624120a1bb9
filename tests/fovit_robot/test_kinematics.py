"""fovit_robot.kinematics: FK against MuJoCo, batched DLS IK, head look-at."""

from __future__ import annotations

import numpy as np
import pytest
import torch

mujoco = pytest.importorskip("mujoco")
pk = pytest.importorskip("pytorch_kinematics")

from fovit_robot import kinematics as kin  # noqa: E402
from fovit_robot.sim.layout import AV_CAMERA_SITE, GRIP_SITES  # noqa: E402
from fovit_robot.sim.tasks import TASKS  # noqa: E402
from fovit_robot.sim.workcell import build_mjcf  # noqa: E402


@pytest.fixture(scope="module")
def model_data():
    model = mujoco.MjModel.from_xml_string(build_mjcf(TASKS.get("CubeTransfer")()))
    return model, mujoco.MjData(model)


CHAINS = [
    ("left", GRIP_SITES["left"]),
    ("right", GRIP_SITES["right"]),
    ("av", AV_CAMERA_SITE),
]


def _chain(name: str) -> kin.Kinematics:
    return kin.av_kinematics() if name == "av" else kin.arm_kinematics(name)


@pytest.mark.parametrize(("name", "site"), CHAINS)
def test_forward_kinematics_matches_mujoco_sites(model_data, name, site):
    model, data = model_data
    chain = _chain(name)
    rng = np.random.default_rng(1)
    q = rng.uniform(chain.lower.numpy(), chain.upper.numpy(), size=(32, chain.num_joints))
    position, rotation = chain.forward(q)
    assert position.shape == (32, 3) and rotation.shape == (32, 3, 3)
    site_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
    addresses = [
        model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j)]
        for j in chain.joint_names
    ]
    for i in range(len(q)):
        data.qpos[addresses] = q[i]
        mujoco.mj_kinematics(model, data)
        assert np.linalg.norm(data.site_xpos[site_id] - position[i].numpy()) < 1e-3
        np.testing.assert_allclose(
            data.site_xmat[site_id].reshape(3, 3), rotation[i].numpy(), atol=1e-6
        )


def test_chain_build_leaves_pytorch_kinematics_untouched():
    import pytorch_kinematics.mjcf as pk_mjcf

    before = pk_mjcf.JOINT_TYPE_MAP
    chain = kin.chain_from_mjcf(
        build_mjcf(TASKS.get("PegInsertion")()), "right_base_link", "right_grip_site"
    )
    assert pk_mjcf.JOINT_TYPE_MAP is before
    assert len(chain.get_joint_parameter_names()) == 6
    with pytest.raises(ValueError, match="not a body or site"):
        kin.chain_from_mjcf(build_mjcf(TASKS.get("PegInsertion")()), "right_base_link", "nope")


@pytest.mark.parametrize("name", ["left", "right", "av"])
def test_batched_ik_reaches_pose_targets_within_limits(name):
    chain = _chain(name)
    rng = np.random.default_rng(2)
    q_true = chain.home.numpy() + rng.uniform(-0.6, 0.6, size=(16, chain.num_joints))
    q_true = chain.clamp(torch.as_tensor(q_true)).numpy()
    position, rotation = chain.forward(q_true)
    result = chain.inverse(position, rotation, max_iterations=100)
    assert result.q.shape == (16, chain.num_joints)
    assert bool(result.converged.all()), (result.position_error, result.rotation_error)
    reached, reached_rot = chain.forward(result.q)
    assert torch.linalg.norm(reached - position, dim=-1).max() < 1e-3
    assert kin.rotation_error(rotation, reached_rot).norm(dim=-1).max() < 1e-2
    assert bool(((result.q >= chain.lower - 1e-12) & (result.q <= chain.upper + 1e-12)).all())


def test_ik_out_of_reach_stays_within_limits():
    chain = kin.arm_kinematics("left")
    far = torch.tensor([[2.0, 0.0, 0.3], [0.0, 0.0, -1.0]], dtype=torch.float64)
    result = chain.inverse(far, max_iterations=60)
    assert not bool(result.converged.any())
    assert bool(((result.q >= chain.lower) & (result.q <= chain.upper)).all())
    assert torch.isfinite(result.q).all()


def test_rotation_error_is_the_relative_rotation_vector():
    rng = np.random.default_rng(3)
    for angle in (0.0, 0.3, 2.0, 3.0, np.pi - 1e-4, np.pi):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        delta = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
        base = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        base *= np.sign(np.linalg.det(base))
        error = kin.rotation_error(
            torch.as_tensor(delta @ base)[None], torch.as_tensor(base)[None]
        )[0].numpy()
        assert abs(np.linalg.norm(error) - angle) < 1e-6
        if 1e-3 < angle < np.pi - 1e-3:
            np.testing.assert_allclose(error / np.linalg.norm(error), axis, atol=1e-6)


def test_look_at_puts_the_optical_axis_on_the_point_upright(model_data):
    model, data = model_data
    av = kin.av_kinematics()
    viewpoint = av.forward(av.home)[0][0]
    fixations = torch.tensor(
        [[0.0, 0.1, 0.02], [-0.15, 0.0, 0.1], [0.1, 0.25, 0.25], [0.2, -0.05, 0.05]],
        dtype=torch.float64,
    )
    result = av.look_at(fixations, 0.4, viewpoint, max_iterations=100)
    assert bool(result.converged.all())
    position, rotation = av.forward(result.q)
    to_point = fixations - position
    np.testing.assert_allclose(torch.linalg.norm(to_point, dim=-1).numpy(), 0.4, atol=2e-3)
    forward = rotation[:, :, 0]
    cosine = (forward * to_point).sum(-1) / torch.linalg.norm(to_point, dim=-1)
    assert bool((cosine > np.cos(0.012)).all())
    assert rotation[:, 2, 1].abs().max() < 0.012  # head y (image rows) horizontal
    assert bool((rotation[:, 2, 2] > 0).all())  # image up points upwards

    # In MuJoCo the point then projects to the image centre of the (cyclopean) head camera:
    # the left eye sees it displaced to the right by the 3 cm half-baseline only.
    from fovit_robot.experts.gaze import project

    addresses = [
        model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j)]
        for j in av.joint_names
    ]
    camera = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "left_eye")
    for i in range(len(fixations)):
        data.qpos[addresses] = result.q[i].numpy()
        mujoco.mj_kinematics(model, data)
        mujoco.mj_camlight(model, data)
        gaze = project(
            fixations[i].numpy(),
            {
                "position": data.cam_xpos[camera],
                "rotation": data.cam_xmat[camera].reshape(3, 3),
                "f": 120 / np.tan(np.radians(model.cam_fovy[camera]) / 2),
                "width": 320,
                "height": 240,
            },
        )
        expected_x = (120 / np.tan(np.radians(47.5))) * 0.03 / 0.4 / 160
        assert abs(gaze[0] - expected_x) < 0.02 and abs(gaze[1]) < 0.02


def test_bad_inputs_raise_clear_errors():
    chain = kin.arm_kinematics("right")
    with pytest.raises(ValueError, match=r"q must have shape \(6,\)"):
        chain.forward(np.zeros(5))
    with pytest.raises(ValueError, match="finite"):
        chain.forward(np.full(6, np.nan))
    with pytest.raises(ValueError, match="target_rotation"):
        chain.inverse(np.zeros(3), np.eye(4))
    with pytest.raises(ValueError, match="side"):
        kin.arm_kinematics("middle")
    with pytest.raises(ValueError, match="vertical"):
        kin.look_at_pose([0, 0, 0], 0.4, [0, 0, 1])
    with pytest.raises(ValueError, match="distance"):
        kin.look_at_pose([0, 0, 0], -1.0, [0, -1, 1])
    with pytest.raises(ValueError, match="parallel"):
        kin.gripper_rotation([1, 0, 0], [2, 0, 0])
