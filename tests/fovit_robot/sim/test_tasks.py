"""fovit_robot.sim tasks: success detectors on hand-placed states, near misses, and reachability.

States are placed by qpos (``set_robot_state`` / ``set_object_pose``) and scored with
``compute_stage``. Objects "held" by a gripper sit at its grip site with the fingers closed 0.5 mm
into the object's faces, so the pads are in contact. At the home pose both grippers point at each
other horizontally with their fingers opening along world y, 18 cm apart at z = 0.2.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import fovit_robot
from fovit_robot.sim.env import AlohaEnv
from fovit_robot.sim.layout import (
    ACTION_SLICES,
    FINGER_CLOSED,
    FINGER_OPEN,
    GRIP_SITES,
    LEFT_ARM_JOINTS,
    RIGHT_ARM_JOINTS,
)
from fovit_robot.sim.tasks import ContactQuery, hook_package

pytestmark = pytest.mark.sim

SQUEEZE = 0.0005  # m each finger presses into the held object


def grip_value(half_width: float) -> float:
    """Normalised gripper target whose pads press SQUEEZE into an object of this half width."""
    return (half_width - SQUEEZE - FINGER_CLOSED) / (FINGER_OPEN - FINGER_CLOSED)


def top_down(side: str) -> np.ndarray:
    """Grip-site rotation (3, 3) pointing the fingers down, opening along world y."""
    approach = np.array([0.0, 0.0, -1.0])
    opening = np.array([0.0, 1.0, 0.0]) if side == "left" else np.array([0.0, -1.0, 0.0])
    return np.column_stack([approach, opening, np.cross(approach, opening)])


def solve_ik(
    env: AlohaEnv, side: str, position: np.ndarray, rotation: np.ndarray | None = None
) -> tuple[np.ndarray, float, float]:
    """Damped least-squares IK of one arm's grip site (best of two starting poses).

    Returns:
        joint angles (6,), position error (m), rotation error (rad).
    """
    model = env.model
    base = model.body(f"{side}_base_link").pos
    yaw = np.arctan2(position[1] - base[1], position[0] - base[0]) - (side == "right") * np.pi
    bent_over = [np.angle(np.exp(1j * yaw)), 0.0, 0.5, 0.0, 1.0, 0.0]  # gripper pointing down
    home = env.home_action()[ACTION_SLICES[f"{side}_arm"]]
    results = [_dls_ik(env, side, position, rotation, start) for start in (bent_over, home)]
    return min(results, key=lambda r: r[1] + 0.1 * r[2])


def _dls_ik(
    env: AlohaEnv, side: str, position: np.ndarray, rotation: np.ndarray | None, start
) -> tuple[np.ndarray, float, float]:
    model = env.model
    data = mujoco.MjData(model)
    data.qpos[:] = env.data.qpos
    names = LEFT_ARM_JOINTS if side == "left" else RIGHT_ARM_JOINTS
    joints = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in names]
    qadr, dadr = model.jnt_qposadr[joints], model.jnt_dofadr[joints]
    low, high = model.jnt_range[joints].T
    data.qpos[qadr] = start
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, GRIP_SITES[side])
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    for _ in range(300):
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        err_pos = position - data.site_xpos[site]
        current = data.site_xmat[site].reshape(3, 3)
        err_rot = np.zeros(3)
        if rotation is not None:
            err_rot = 0.5 * sum(np.cross(current[:, i], rotation[:, i]) for i in range(3))
        if np.linalg.norm(err_pos) < 1e-5 and np.linalg.norm(err_rot) < 1e-4:
            break
        mujoco.mj_jacSite(model, data, jacp, jacr, site)
        jac = np.vstack([jacp, jacr])[:, dadr] if rotation is not None else jacp[:, dadr]
        err = np.concatenate([err_pos, err_rot]) if rotation is not None else err_pos
        step = jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(len(err)), err)
        data.qpos[qadr] = np.clip(data.qpos[qadr] + step, low, high)
    angle = 0.0
    if rotation is not None:  # the true angle: the cross-product error is blind to 180 deg flips
        angle = np.arccos(np.clip((np.trace(current.T @ rotation) - 1) / 2, -1.0, 1.0))
    return data.qpos[qadr].copy(), float(np.linalg.norm(err_pos)), float(angle)


def grip_site(env: AlohaEnv, side: str) -> np.ndarray:
    return env.site_pose(GRIP_SITES[side])[0]


def hold(env: AlohaEnv, left: float = 1.0, right: float = 1.0, arms: dict | None = None) -> None:
    """Robot at home (or with the given arm joint angles) and the given gripper openings."""
    agent = env.home_action()
    agent[ACTION_SLICES["left_gripper"]] = left
    agent[ACTION_SLICES["right_gripper"]] = right
    for side, q in (arms or {}).items():
        agent[ACTION_SLICES[f"{side}_arm"]] = q
    env.set_robot_state(agent)


@pytest.fixture(scope="module")
def envs() -> dict[str, AlohaEnv]:
    return {task: fovit_robot.make(task, cameras=()) for task in fovit_robot.list_tasks()}


def test_cube_transfer(envs: dict[str, AlohaEnv]) -> None:
    env = envs["CubeTransfer"]
    env.reset(seed=0)
    cube = env.object_pose("cube")[0]
    # Right gripper touching the cube on the table (0.3 mm deep: placed exactly at rest height
    # it would not touch; after a physics step it has settled into contact).
    env.set_object_pose("cube", cube - [0, 0, 0.0003])
    q, err, _ = solve_ik(env, "right", cube + [0, 0, 0.012], top_down("right"))
    assert err < 1e-3
    hold(env, right=grip_value(0.015), arms={"right": q})
    assert env.compute_stage() == 1
    # Near miss: the left gripper holds the cube in the air, but the right never grasped it.
    hold(env, left=grip_value(0.015))
    env.set_object_pose("cube", grip_site(env, "left"))
    assert env.compute_stage() == 0
    # Right-only lift, then the hand-over: left-only is success (4); both holding is 3.
    hold(env, right=grip_value(0.015))
    env.set_object_pose("cube", grip_site(env, "right"))
    assert env.compute_stage() == 2
    meet = np.array([0.0, 0.1, 0.25])
    q_right, err_r, _ = solve_ik(env, "right", meet + [0, 0, 0.008], top_down("right"))
    horizontal = np.column_stack([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # fingers open along z
    q_left, err_l, _ = solve_ik(env, "left", meet - [0.004, 0, 0], horizontal)
    assert max(err_r, err_l) < 1e-3
    hold(env, grip_value(0.015), grip_value(0.015), arms={"left": q_left, "right": q_right})
    env.set_object_pose("cube", meet)
    assert env.compute_stage() == 3
    hold(env, left=grip_value(0.015))
    env.set_object_pose("cube", grip_site(env, "left"))
    assert env.compute_stage() == 4 == env.task.max_reward


def test_peg_insertion(envs: dict[str, AlohaEnv]) -> None:
    env = envs["PegInsertion"]
    env.reset(seed=0)
    hold(env, left=grip_value(0.022), right=grip_value(0.01))
    env.set_object_pose("socket", grip_site(env, "left"))
    env.set_object_pose("peg", grip_site(env, "right"))
    assert env.compute_stage() == 2
    socket = np.array([0.0, 0.1, 0.3])
    hold(env)
    env.set_object_pose("socket", socket)
    # Near miss: the peg is 1 cm inside the bore's +x mouth, resting on the bottom plate.
    resting_z = socket[2] - 0.018 + 0.01 - 0.0005
    env.set_object_pose("peg", [socket[0] + 0.05 + 0.06 - 0.01, socket[1], resting_z])
    assert env.compute_stage() == 3
    # Peg 4 cm inside: it reaches the pin at the socket's centre.
    env.set_object_pose("peg", [socket[0] + 0.05 + 0.06 - 0.04, socket[1], resting_z])
    assert env.compute_stage() == 4 == env.task.max_reward
    # Inserted from the other end works too, even without touching the plates.
    env.set_object_pose("peg", [socket[0] - 0.07, socket[1], socket[2]])
    assert env.compute_stage() == 4


def test_slot_insertion(envs: dict[str, AlohaEnv]) -> None:
    env = envs["SlotInsertion"]
    env.reset(seed=0)
    hold(env, grip_value(0.013), grip_value(0.013))
    env.set_object_pose("stick", (grip_site(env, "left") + grip_site(env, "right")) / 2)
    assert env.compute_stage() == 2
    hold(env)
    slot = env.object_pose("slot")[0]
    # Near miss: the stick lies on top of the far block, in the air.
    env.set_object_pose("stick", [slot[0], slot[1] + 0.032, 0.04 + 0.02 - 0.0005])
    assert env.compute_stage() == 3
    # Near miss: in the slot but 1.5 cm above its floor.
    env.set_object_pose("stick", [slot[0], slot[1], 0.015 + 0.02])
    assert env.compute_stage() < 4
    # Inserted to 3 mm above the floor, or down onto it: the pins overlap.
    env.set_object_pose("stick", [slot[0] + 0.03, slot[1], 0.003 + 0.02])
    assert env.compute_stage() == 4 == env.task.max_reward
    env.set_object_pose("stick", [slot[0], slot[1], 0.02 - 0.0003])
    assert env.compute_stage() == 4


def _hung_package_position(env: AlohaEnv, distance_along_rod: float) -> np.ndarray:
    """Package origin such that its loop's top bar rests (0.5 mm deep) on the rod at a distance."""
    base = env.object_pose("hook")[0]
    tilt = hook_package.HOOK_TILT
    axis = np.array([0.0, -np.sin(tilt), np.cos(tilt)])
    point = base + distance_along_rod * axis
    top_of_rod = hook_package.HOOK_RADIUS / np.sin(tilt)  # vertical half-height of the slanted rod
    bar_bottom = hook_package.PACKAGE_HALF[2] + hook_package.LOOP_OPENING
    return point + [0, 0, top_of_rod - 0.0005 - bar_bottom]


def test_hook_package(envs: dict[str, AlohaEnv]) -> None:
    env = envs["HookPackage"]
    env.reset(seed=0)
    package = env.object_pose("package")[0]
    arms = {}
    for side, dx in (("left", -0.04), ("right", 0.04)):
        arms[side], err, _ = solve_ik(env, side, package + [dx, 0, 0.03], top_down(side))
        assert err < 1e-3
    hold(env, grip_value(0.015), grip_value(0.015), arms=arms)
    assert env.compute_stage() == 1  # both touch it, but it stands on the table
    env.set_object_pose("package", package + [0, 0, 0.01])
    assert env.compute_stage() == 2
    hold(env)
    # Near miss: the loop hangs on the rod near its tip, far from the base pin.
    env.set_object_pose("package", _hung_package_position(env, 0.17))
    assert env.compute_stage() == 3
    env.set_object_pose("package", _hung_package_position(env, 0.03))
    assert env.compute_stage() == 4 == env.task.max_reward


def test_pour_test_tube(envs: dict[str, AlohaEnv]) -> None:
    env = envs["PourTestTube"]
    env.reset(seed=0)
    tube2 = env.object_pose("tube2")[0]
    half = 0.0145
    # Near misses: the ball on the table against tube 2's outside, or on its rim.
    env.set_object_pose("ball", tube2 + [half + 0.005 - 0.0003, 0, 0.005 - 0.0003 - tube2[2]])
    assert env.compute_stage() == 0
    env.set_object_pose("ball", tube2 + [0.013, 0, 0.05 + 0.005 - 0.0003])
    assert env.compute_stage() == 0
    hold(env, grip_value(half), grip_value(half))
    env.set_object_pose("tube1", grip_site(env, "right"))
    env.set_object_pose("tube2", grip_site(env, "left"))
    env.set_object_pose("ball", [0.3, -0.2, 0.005])
    assert env.compute_stage() == 2
    env.set_object_pose("ball", grip_site(env, "left") - [0, 0, 0.03])  # inside tube 2
    assert env.compute_stage() == 3 == env.task.max_reward


def test_thread_needle(envs: dict[str, AlohaEnv]) -> None:
    env = envs["ThreadNeedle"]
    env.reset(seed=0)
    hold(env, left=grip_value(0.01))
    env.set_object_pose("needle", grip_site(env, "left"))
    assert env.compute_stage() == 0  # near miss: held by the left, but never threaded
    hold(env, right=grip_value(0.01))
    env.set_object_pose("needle", grip_site(env, "right"))
    assert env.compute_stage() == 2
    wall = env.object_pose("wall")[0]
    hole = wall - [0, 0, 0.01]
    # The needle's tip enters the hole (centred, touching nothing): threaded, and it stays so.
    hold(env)
    env.set_object_pose("needle", hole + [0.01 + 0.05 - 0.008, 0, 0])
    assert env.compute_stage() == 4
    env.set_object_pose("needle", hole + [0.2, 0, 0])
    assert env.compute_stage() == 4
    # Near miss: the left holds it, but it still sticks through the hole.
    hold(env, left=grip_value(0.01))
    left = grip_site(env, "left")
    env.set_object_pose("needle", left)
    env.set_object_pose("wall", left + [0.04, 0, 0.01])
    assert env.compute_stage() == 4
    env.set_object_pose("wall", wall)
    assert env.compute_stage() == 5 == env.task.max_reward


def test_success_terminates_the_episode(envs: dict[str, AlohaEnv]) -> None:
    env = envs["PourTestTube"]
    env.reset(seed=1)
    tube2 = env.object_pose("tube2")[0]
    env.set_object_pose("ball", tube2 - [0, 0, 0.03])
    obs, reward, terminated, truncated, info = env.step(env.home_action())
    assert reward == 3 and terminated and not truncated and info["is_success"]


# Points each arm must reach with the fingers pointing down (None: position only), per task,
# at the corners of the objects' randomisation ranges.
def _corners(xs: tuple[float, float], ys: tuple[float, float]) -> list[tuple[float, float]]:
    return [(x, y) for x in xs for y in ys]


REACH = {
    "CubeTransfer": [
        (side, (x, y, 0.027), True)
        for side in ("left", "right")
        for x, y in _corners((-0.05, 0.05), (0.05, 0.15))
    ],
    "PegInsertion": [
        ("right", (x + 0.03, y, 0.02), True) for x, y in _corners((0.1, 0.2), (-0.1, 0.1))
    ]
    + [("left", (x, y, 0.035), True) for x, y in _corners((-0.2, -0.1), (-0.1, 0.1))],
    "SlotInsertion": [
        (side, (x + dx, y, 0.03), True)
        for x, y in _corners((-0.08, 0.08), (-0.1, 0.0))
        for side, dx in (("left", -0.12), ("right", 0.12))
    ]
    + [
        (side, (x + dx, y, 0.1), True)
        for x, y in _corners((-0.05, 0.05), (0.1, 0.15))
        for side, dx in (("left", -0.12), ("right", 0.12))
    ],
    "HookPackage": [
        (side, (x + dx, y, 0.08), True)
        for x, y in _corners((-0.1, 0.1), (0.0, 0.15))
        for side, dx in (("left", -0.04), ("right", 0.04))
    ]
    + [
        (side, (x + dx, 0.25, z - 0.04), False)
        for x in (-0.1, 0.1)
        for z in (0.2, 0.3)
        for side, dx in (("left", -0.04), ("right", 0.04))
    ],
    "PourTestTube": [("right", (x, y, 0.08), True) for x, y in _corners((0.05, 0.1), (-0.05, 0.05))]
    + [("left", (x, y, 0.08), True) for x, y in _corners((-0.1, -0.05), (-0.05, 0.05))],
    "ThreadNeedle": [
        ("right", (x + 0.02, y, 0.02), True) for x, y in _corners((0.15, 0.2), (-0.025, 0.1))
    ]
    + [("left", (x - 0.07, y, 0.05), False) for x, y in _corners((-0.025, 0.025), (-0.025, 0.1))],
}


@pytest.mark.parametrize("task", list(REACH))
def test_arms_reach_every_object_range(envs: dict[str, AlohaEnv], task: str) -> None:
    env = envs[task]
    env.reset(seed=0)
    for side, point, down in REACH[task]:
        _, err_pos, err_rot = solve_ik(env, side, np.array(point), top_down(side) if down else None)
        assert err_pos < 2e-3 and err_rot < 2e-2, (side, point, err_pos, err_rot)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_scripted_grasp_lifts_carries_and_drops_the_cube(
    envs: dict[str, AlohaEnv], seed: int
) -> None:
    """Physical grasping: closed fingers lift the cube by friction, and it falls when opened."""
    env = envs["CubeTransfer"]
    env.reset(seed=seed)
    cube = env.object_pose("cube")[0]
    action = env.home_action()

    def move(target: np.ndarray, gripper: float, steps: int) -> tuple[float, dict]:
        q, err, angle = solve_ik(env, "right", target, top_down("right"))
        assert err < 1e-3 and angle < 1e-2
        action[ACTION_SLICES["right_arm"]] = q
        action[ACTION_SLICES["right_gripper"]] = gripper
        for _ in range(steps):
            _, reward, _, _, info = env.step(action)
        return reward, info

    move(cube + [0, 0, 0.1], 1.0, 6)
    move(cube + [0, 0, 0.012], 1.0, 5)
    move(cube + [0, 0, 0.012], 0.0, 3)
    reward, _ = move(cube + [0, 0, 0.15], 0.0, 6)
    assert reward == 2 and env.object_pose("cube")[0][2] > 0.14
    # A fast 20 cm carry (0.24 s), then a hold: the cube stays between the fingers.
    reward, _ = move(np.array([0.12, -0.02, 0.25]), 0.0, 2)
    reward, _ = move(np.array([0.12, -0.02, 0.25]), 0.0, 8)
    offset = env.object_pose("cube")[0] - env.site_pose(GRIP_SITES["right"])[0]
    assert reward == 2 and np.linalg.norm(offset) < 0.02
    reward, _ = move(np.array([0.12, -0.02, 0.25]), 1.0, 8)
    assert reward == 0 and env.object_pose("cube")[0][2] == pytest.approx(0.015, abs=2e-3)


def test_bimanual_stage_ladder_later_rungs_win():
    from fovit_robot.sim.tasks.base import bimanual_stage

    assert bimanual_stage(False, False, False, False, False) == 0
    assert bimanual_stage(True, False, True, False, False) == 0  # one hand is not enough
    assert bimanual_stage(True, True, False, False, False) == 1
    assert bimanual_stage(True, True, True, False, False) == 2
    assert bimanual_stage(True, True, False, True, False) == 1  # target contact counts only lifted
    assert bimanual_stage(False, True, True, True, False) == 3
    assert bimanual_stage(False, False, False, False, True) == 4
    assert bimanual_stage(True, True, True, False, True, done_stage=3) == 3


def test_two_handed_stages_read_the_declared_contacts():
    """The declared ladder asks for exactly the contacts the two-handed tasks used to spell out."""
    from fovit_robot.sim.tasks import TASKS
    from fovit_robot.sim.tasks.base import Task, TwoHandedStages

    class Contacts:  # a stand-in ContactQuery: which pairs touch, which bodies are lifted
        def __init__(self, touching=(), lifted=(), overlap=()):
            self.pairs, self.up, self.pins = set(touching), set(lifted), set(overlap)

        def touching(self, a, b):
            return (a, b) in self.pairs

        def lifted(self, body):
            return body in self.up

        def overlap(self, a, b):
            return (a, b) in self.pins

    peg = TASKS.get("PegInsertion")()
    assert peg.stages == TwoHandedStages("socket", "peg", ("peg", "socket_pin"), ("peg", "socket"))
    held = [("socket", "left_gripper"), ("peg", "right_gripper")]
    assert peg.stage(Contacts(held, lifted=["peg"])) == 1  # the socket is still down
    assert peg.stage(Contacts(held, lifted=["peg", "socket"])) == 2
    assert peg.stage(Contacts([*held, ("peg", "socket")], lifted=["peg", "socket"])) == 3
    assert peg.stage(Contacts(overlap=[("peg", "socket_pin")])) == 4
    pour = TASKS.get("PourTestTube")()
    assert pour.stage(Contacts(overlap=[("ball", "tube2_pin")])) == 3 == pour.max_reward

    class Unfinished(Task):
        def add_objects(self, worldbody): ...

        def sample_layout(self, rng): ...

    with pytest.raises(NotImplementedError, match="Unfinished defines neither stage"):
        Unfinished().stage(Contacts())


@pytest.mark.parametrize("task, body", [("CubeTransfer", "cube"), ("HookPackage", "package")])
def test_lifted_needs_clearance_not_only_no_contact(
    envs: dict[str, AlohaEnv], task: str, body: str
) -> None:
    """Resting exactly at table height or hovering 2 mm above it (no contact) is not lifted."""
    env = envs[task]
    env.reset(seed=1)
    rest = env.object_pose(body)[0]
    query = ContactQuery(mujoco, env.model)
    for dz, lifted in ((-0.0003, False), (0.0, False), (0.002, False), (0.01, True)):
        env.set_object_pose(body, rest + [0, 0, dz])
        query.update(env.data)
        assert query.on_table(body) is (dz < 0), dz
        assert query.lifted(body) is lifted, dz
