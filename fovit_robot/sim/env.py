"""The seeded gymnasium environment over the AV-ALOHA workcell.

``AlohaEnv(task)`` (or ``fovit_robot.make(task)``) builds the MJCF for one task, compiles it with
MuJoCo and exposes the gymnasium API:

* action: (21,) float absolute position targets, in ``ACTUATOR_NAMES`` order
  [left arm 6 (rad), left gripper (0 closed .. 1 open), right arm 6, right gripper, AV arm 7].
  Targets outside the actuator ranges are clipped. One step at ``fps`` = 8.33 Hz runs 3 control
  ticks of 0.04 s (20 physics steps of 0.002 s each) with the target linearly interpolated from
  the previous target to the new one; at 25 Hz one tick.
* observation: ``agent_pos`` (21,) joint positions in the action layout (grippers normalised as
  in the action), ``environment_state`` (7 * n_objects,) the task objects' poses
  [x, y, z, qw, qx, qy, qz] in ``task.objects`` order, and ``pixels`` {camera: (H, W, 3) uint8}
  for the requested cameras (absent when ``cameras=()``).
* reward: the task stage (0..max_reward); ``terminated`` when it reaches ``max_reward`` (success);
  ``truncated`` at the episode limit.
* info: ``is_success``, ``stage``, ``max_reward`` and ``cameras`` {camera: intrinsics and pose}
  (see ``camera_info``) for the requested cameras.

Resets are deterministic: ``reset(seed=s)`` seeds ``self.np_random`` (a ``numpy.random.Generator``)
and three independent child generators are drawn from it for the object layout, the distractors and
the lighting, so the same seed gives bit-identical states and renders, and the object layout for a
seed does not depend on the distractor / lighting options. Nothing touches numpy's global RNG.

For scripted experts and tests the env also exposes:

* the raw MuJoCo ``model`` / ``data`` and the ``mjcf`` text it was compiled from (e.g. for
  ``pytorch_kinematics.build_chain_from_mjcf(env.mjcf, body="left_base_link")``; pytorch-kinematics
  0.10 needs its ``mjcf.JOINT_TYPE_MAP`` keyed by int, see ``docs/workcell.md``, "Kinematics");
* names: ``ACTUATOR_NAMES`` / ``ACTION_SLICES`` (action layout), ``ARM_JOINTS`` (per arm),
  ``FINGER_JOINTS``, ``GRIP_SITES`` (a site midway between each gripper's finger pads, x axis
  along the fingers, y axis along the opening), ``AV_CAMERA_SITE`` (between the eyes) and
  ``CAMERA_NAMES``; joint qpos indices come from the model, e.g. ``env.model.joint(n).qposadr``;
* ``object_pose(name)`` / ``site_pose(name)`` to read poses; ``set_object_pose``,
  ``set_robot_state``, ``get_state`` / ``set_state`` to write them (hand-placed states); and
  ``compute_stage()`` to score the current state.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fovit_robot.sim._deps import gl_help, import_gymnasium, import_mujoco, load_triton_before_gl
from fovit_robot.sim.distractors import DISTRACTORS, PARKED_POSITION, sample_distractors
from fovit_robot.sim.layout import (
    ACTION_DIM,
    ACTION_SLICES,
    ACTUATOR_NAMES,
    ARM_JOINTS,
    AV_CAMERA_SITE,
    AV_JOINTS,
    CAMERA_NAMES,
    CONTROL_DT,
    FINGER_CLOSED,
    FINGER_JOINTS,
    FINGER_OPEN,
    GRIP_SITES,
    HOME_ACTION,
    LEFT_ARM_JOINTS,
    MAIN_LIGHT,
    RIGHT_ARM_JOINTS,
    TICK_PHYSICS_STEPS,
)
from fovit_robot.sim.options import (
    check_bool,
    check_cameras,
    check_count,
    check_image_size,
    check_lighting,
    ticks_per_step,
)
from fovit_robot.sim.tasks import TASKS, ContactQuery, Task
from fovit_robot.sim.tasks.base import yaw_quat
from fovit_robot.sim.textures import paint_textures
from fovit_robot.sim.workcell import build_mjcf
from fovit_robot.vocab import (
    AGENT_POS_KEY,
    ENVIRONMENT_STATE_KEY,
    PIXELS_KEY,
    UPSTREAM_FPS,
    camera_description,
    resolve_task_name,
)

gym = import_gymnasium()


def _episode_seeds(generator: np.random.Generator) -> tuple[int, int, int]:
    """The seeds of an episode's object layout, distractors and lighting, drawn from the env's
    generator (``np_random``) as ``reset`` draws them."""
    layout, distractors, light = generator.integers(0, 2**63, size=3)
    return int(layout), int(distractors), int(light)


def start_layout(task: str | Task, seed: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The object poses ``reset(seed=seed)`` places, without building or simulating the env.

    Args:
        task: a task name (``CubeTransfer`` or ``cube_transfer``) or a :class:`Task`.
        seed: the episode seed.

    Returns:
        {object name: (position (3,), quaternion (4,))}, as the task's ``sample_layout``.
    """
    generator, _ = gym.utils.seeding.np_random(check_count(seed, "seed", minimum=0))
    layout_seed, _, _ = _episode_seeds(generator)
    return resolve_task(task).sample_layout(np.random.default_rng(layout_seed))


@dataclass
class SimState:
    """A complete, restorable snapshot of an episode.

    Attributes:
        physics: MuJoCo's integration state (``mjSTATE_INTEGRATION``: time, qpos, qvel, act,
            warm-start, ctrl, applied forces, mocap poses, ...), a flat float64 array.
        task_flags: the task's sticky flags (e.g. ``{"right_grasped": True}``).
        step_count: environment steps taken in the episode.
        distractors: whether the distractors are active.
        light: the main light's parameters (type, pos, dir, ambient, diffuse), which random
            lighting changes.
    """

    physics: np.ndarray
    task_flags: dict[str, bool] = field(default_factory=dict)
    step_count: int = 0
    distractors: bool = False
    light: dict[str, np.ndarray] = field(default_factory=dict)


def _gripper_to_finger(value: float) -> float:
    return FINGER_CLOSED + value * (FINGER_OPEN - FINGER_CLOSED)


def _finger_to_gripper(value: float) -> float:
    return (value - FINGER_CLOSED) / (FINGER_OPEN - FINGER_CLOSED)


def resolve_task(task: str | Task) -> Task:
    """A fresh task instance from its name (or the instance itself).

    Raises:
        TypeError: neither a name nor a ``Task``.
        ValueError: the name is not one of ``TASKS`` in either spelling (the message lists them).
    """
    if isinstance(task, Task):
        return task
    return TASKS.get(resolve_task_name(task))()


class AlohaEnv(gym.Env):
    """AV-ALOHA bimanual task with a head-mounted stereo camera (see the module docstring).

    Args:
        task: a name from ``fovit_robot.list_tasks()`` or a ``Task`` instance.
        distractors: place the three distractors at every reset (overridable per reset with
            ``options={"distractors": bool}``).
        lighting: ``"default"`` or ``"random"`` (per reset: ``options={"lighting": ...}``).
        cameras: cameras rendered into ``pixels``, from ``CAMERA_NAMES``; ``()`` renders nothing.
        image_size: (H, W) of every rendered image.
        fps: control rate; 25 / n Hz for a whole number n of 0.04 s ticks (8.33 Hz = 3 ticks).
        shadows: render shadows (slow on CPU renderers, off by default).
        antialias: 4x multisample anti-aliasing (about 3x the render time on CPU, off by default).
        max_episode_steps: episode limit; default: the task's limit at 8.33 Hz scaled to ``fps``.
        render_mode: ``None`` or ``"rgb_array"`` (``render()`` returns the first camera's image).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    #: Names for scripted experts (the same constants as in ``fovit_robot.sim.layout``).
    ACTUATOR_NAMES = ACTUATOR_NAMES
    ACTION_SLICES = ACTION_SLICES
    ARM_JOINTS = ARM_JOINTS
    FINGER_JOINTS = FINGER_JOINTS
    GRIP_SITES = GRIP_SITES
    AV_CAMERA_SITE = AV_CAMERA_SITE
    CAMERA_NAMES = CAMERA_NAMES

    def __init__(
        self,
        task: str | Task = "CubeTransfer",
        *,
        distractors: bool = False,
        lighting: str = "default",
        cameras: tuple[str, ...] | list[str] | str = ("left_eye",),
        image_size: tuple[int, int] = (240, 320),
        fps: float = UPSTREAM_FPS,
        shadows: bool = False,
        antialias: bool = False,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        super().__init__()
        self.task = resolve_task(task)
        self.distractors = check_bool(distractors, "distractors")
        self.lighting = check_lighting(lighting)
        self.cameras = check_cameras(cameras)
        self.image_size = check_image_size(image_size)
        self.ticks_per_step = ticks_per_step(fps)
        self.fps = 1.0 / (self.ticks_per_step * CONTROL_DT)
        self.shadows = check_bool(shadows, "shadows")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": self.fps}
        if max_episode_steps is None:
            max_episode_steps = math.ceil(self.task.episode_steps * 3 / self.ticks_per_step)
        self.max_episode_steps = check_count(max_episode_steps, "max_episode_steps", minimum=1)

        self._mj = import_mujoco()
        self.antialias = check_bool(antialias, "antialias")
        self.mjcf = build_mjcf(self.task, self.image_size, antialias=self.antialias)
        self.model = self._mj.MjModel.from_xml_string(self.mjcf)
        paint_textures(self._mj, self.model)  # before any renderer uploads the textures
        self.data = self._mj.MjData(self.model)
        self._index_model()
        self._contacts = ContactQuery(self._mj, self.model)
        self._renderer: Any = None
        self._scene_option = self._mj.MjvOption()
        self._step_count = 0
        self._distractors_active = False
        self._needs_reset = True  # step() before the first reset() (or set_state()) is an error

        low, high = self.model.actuator_ctrlrange[self._actuators].T
        self.action_space = gym.spaces.Box(low=low, high=high, dtype=np.float64)
        spaces = {
            AGENT_POS_KEY: gym.spaces.Box(-np.inf, np.inf, (ACTION_DIM,), np.float64),
            ENVIRONMENT_STATE_KEY: gym.spaces.Box(
                -np.inf, np.inf, (7 * len(self.task.objects),), np.float64
            ),
        }
        if self.cameras:
            h, w = self.image_size
            spaces[PIXELS_KEY] = gym.spaces.Dict(
                {c: gym.spaces.Box(0, 255, (h, w, 3), np.uint8) for c in self.cameras}
            )
        self.observation_space = gym.spaces.Dict(spaces)
        self._home_state()

    # ---------------------------------------------------------------------------------- gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Start an episode: robot at home, objects (and distractors) placed from the seed.

        Args:
            seed: seeds the episode generator (a non-negative int, numpy integers included); the
                same seed gives the identical episode start.
            options: ``{"distractors": bool, "lighting": "default" | "random"}`` for this reset.

        Returns:
            (observation, info).

        Raises:
            TypeError: a seed that is not an int (bools and floats included), options that are not
                a dict, or an option of the wrong type (``distractors`` must be a bool).
            ValueError: a negative seed, an unknown option or lighting mode.
        """
        if seed is not None:
            seed = check_count(seed, "seed", minimum=0)
        if options is not None and not isinstance(options, dict):
            raise TypeError(f"options must be a dict or None, got {type(options).__name__}")
        options = dict(options or {})
        unknown = sorted(map(repr, set(options) - {"distractors", "lighting"}))
        if unknown:
            raise ValueError(
                f"unknown reset options [{', '.join(unknown)}]; known: ['distractors', 'lighting']"
            )
        distractors = check_bool(options.get("distractors", self.distractors), "distractors")
        lighting = check_lighting(options.get("lighting", self.lighting))
        super().reset(seed=seed)
        self._needs_reset = False
        layout_seed, distractor_seed, light_seed = _episode_seeds(self.np_random)

        self._home_state()
        layout = self.task.sample_layout(np.random.default_rng(layout_seed))
        for name, (pos, quat) in layout.items():
            self.set_object_pose(name, pos, quat, forward=False)
        if distractors:
            positions, yaws = sample_distractors(
                np.random.default_rng(distractor_seed),
                self.task.distractor_region,
                self.task.resting_centers(layout),
                self.task.footprints(layout),
                min_distance=self.task.distractor_min_distance,
            )
            self._set_distractors(True, positions, yaws)
        if lighting == "random":
            self._randomize_light(np.random.default_rng(light_seed))
        self._mj.mj_forward(self.model, self.data)
        return self._observation(), self._info(0)

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        """Advance one control step towards the absolute joint targets ``action`` (21,).

        Raises:
            gymnasium.error.ResetNeeded: ``reset()`` was never called.
            ValueError: the action has the wrong shape or contains NaN / inf (nothing is changed).
        """
        if self._needs_reset:
            raise gym.error.ResetNeeded(
                f"{type(self).__name__}({self.task.name}).step() before reset(): call "
                "env.reset(seed=...) first"
            )
        target = self._check_action(action)
        start = self.data.ctrl[self._actuators].copy()
        for tick in range(1, self.ticks_per_step + 1):
            self.data.ctrl[self._actuators] = start + (target - start) * (
                tick / self.ticks_per_step
            )
            self._mj.mj_step(self.model, self.data, nstep=TICK_PHYSICS_STEPS)
        stage = self.compute_stage()
        self._step_count += 1
        terminated = stage >= self.task.max_reward
        truncated = not terminated and self._step_count >= self.max_episode_steps
        return self._observation(), float(stage), terminated, truncated, self._info(stage)

    def render(self) -> np.ndarray | None:
        """The first requested camera's image (H, W, 3) uint8 (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            return None
        return self.render_camera(self.cameras[0] if self.cameras else "left_eye")

    def close(self) -> None:
        """Free the offscreen renderer."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------------ expert / test API
    @property
    def _max_episode_steps(self) -> int:
        """The episode limit under gymnasium's ``TimeLimit`` name, which vector-env runners
        (LeRobot's among them) look up through the wrappers."""
        return self.max_episode_steps

    @property
    def step_count(self) -> int:
        """Environment steps taken since the last reset."""
        return self._step_count

    @staticmethod
    def home_action() -> np.ndarray:
        """(21,) action that holds the home pose (grippers open)."""
        return np.array(HOME_ACTION, dtype=np.float64)

    def agent_pos(self) -> np.ndarray:
        """(21,) current joint positions in the action layout (grippers normalised)."""
        q = self.data.qpos[self._robot_qpos].copy()
        q[self._gripper_slots] = _finger_to_gripper(q[self._gripper_slots])
        return q

    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World pose of a body (task object, distractor, link): position (3,), quat (4,) wxyz."""
        body = self._id("body", name)
        return self.data.xpos[body].copy(), self.data.xquat[body].copy()

    def site_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World pose of a site (e.g. ``GRIP_SITES["left"]``): position (3,), rotation (3, 3)."""
        site = self._id("site", name)
        return self.data.site_xpos[site].copy(), self.data.site_xmat[site].reshape(3, 3).copy()

    def set_object_pose(
        self, name: str, position: np.ndarray, quat: np.ndarray | None = None, forward: bool = True
    ) -> None:
        """Place a task object or distractor (free or mocap body) and zero its velocity.

        Args:
            name: body name.
            position: (3,) world position of the body origin.
            quat: (4,) w x y z orientation; identity when None.
            forward: run ``mj_forward`` so positions and contacts are up to date.
        """
        position = np.asarray(position, dtype=np.float64).reshape(3)
        quat = np.array([1.0, 0, 0, 0]) if quat is None else np.asarray(quat, np.float64).reshape(4)
        quat = quat / np.linalg.norm(quat)
        body = self._id("body", name)
        mocap = self.model.body_mocapid[body]
        if mocap >= 0:
            self.data.mocap_pos[mocap] = position
            self.data.mocap_quat[mocap] = quat
        else:
            joint = self.model.body_jntadr[body]
            if joint < 0 or self.model.jnt_type[joint] != self._mj.mjtJoint.mjJNT_FREE:
                raise ValueError(f"body {name!r} is neither a free nor a mocap body")
            qpos, qvel = self.model.jnt_qposadr[joint], self.model.jnt_dofadr[joint]
            self.data.qpos[qpos : qpos + 7] = np.concatenate([position, quat])
            self.data.qvel[qvel : qvel + 6] = 0.0
        if forward:
            self._mj.mj_forward(self.model, self.data)

    def set_robot_state(self, agent_pos: np.ndarray, forward: bool = True) -> None:
        """Set all 21 joint positions (action layout), zero their velocities, hold them as targets.

        Args:
            agent_pos: (21,) joint positions, grippers normalised 0 closed .. 1 open.
            forward: run ``mj_forward`` so positions and contacts are up to date.
        """
        q = self._check_action(agent_pos, clip=False)
        fingers = q.copy()
        fingers[self._gripper_slots] = _gripper_to_finger(q[self._gripper_slots])
        self.data.qpos[self._robot_qpos] = fingers
        self.data.qpos[self._coupled_fingers] = fingers[self._gripper_slots]
        self.data.qvel[self._robot_dofs] = 0.0
        self.data.ctrl[self._actuators] = q
        if forward:
            self._mj.mj_forward(self.model, self.data)

    def compute_stage(self) -> int:
        """Run ``mj_forward``; the task stage of the current state (updates sticky flags)."""
        self._mj.mj_forward(self.model, self.data)
        self._contacts.update(self.data)
        return self.task.stage(self._contacts)

    def get_state(self) -> SimState:
        """Snapshot everything needed to continue the episode identically."""
        spec = self._mj.mjtState.mjSTATE_INTEGRATION
        physics = np.empty(self._mj.mj_stateSize(self.model, spec))
        self._mj.mj_getState(self.model, self.data, physics, spec)
        light = {key: getattr(self.model, key)[self._light].copy() for key in self._light_defaults}
        return SimState(
            physics, dict(self.task.flags), self._step_count, self._distractors_active, light
        )

    def set_state(self, state: SimState) -> None:
        """Restore a ``get_state`` snapshot (of an env built for the same task)."""
        spec = self._mj.mjtState.mjSTATE_INTEGRATION
        expected = self._mj.mj_stateSize(self.model, spec)
        if state.physics.shape != (expected,):
            raise ValueError(
                f"state.physics has shape {state.physics.shape}, expected ({expected},) for "
                f"task {self.task.name}"
            )
        self._mj.mj_setState(self.model, self.data, state.physics, spec)
        self.task.flags = copy.deepcopy(state.task_flags)
        self._step_count = state.step_count
        self._set_distractor_physics(state.distractors)
        for key, value in (state.light or self._light_defaults).items():
            getattr(self.model, key)[self._light] = value
        self._mj.mj_forward(self.model, self.data)
        self._needs_reset = False  # a restored snapshot is a state to step from

    def camera_info(self, name: str) -> dict[str, Any]:
        """Pinhole intrinsics and world pose of a camera at the current state.

        Returns:
            ``{"fovy": deg, "f": px, "cx": px, "cy": px, "height": H, "width": W,
            "position": (3,), "rotation": (3, 3)}``. The rotation's columns are the camera's
            x (right), y (up) and z axes in world coordinates; MuJoCo cameras look along -z, so a
            world point p projects to u = cx + f x_c / -z_c, v = cy - f y_c / -z_c with
            (x_c, y_c, z_c) = rotation.T @ (p - position).
        """
        camera = self._camera_id(name)
        return camera_description(
            float(self.model.cam_fovy[camera]),
            self.image_size,
            self.data.cam_xpos[camera].copy(),
            self.data.cam_xmat[camera].reshape(3, 3).copy(),
        )

    def render_camera(self, name: str) -> np.ndarray:
        """Render one camera (any of ``CAMERA_NAMES``) at the current state: (H, W, 3) uint8."""
        camera = self._camera_id(name)
        renderer = self._get_renderer()
        renderer.update_scene(self.data, camera=camera, scene_option=self._scene_option)
        return renderer.render()

    # --------------------------------------------------------------------------------- internals
    def _index_model(self) -> None:
        mj, model = self._mj, self.model
        self._actuators = np.array([self._id("actuator", n) for n in ACTUATOR_NAMES])
        joints = [
            *LEFT_ARM_JOINTS,
            FINGER_JOINTS["left"][0],
            *RIGHT_ARM_JOINTS,
            FINGER_JOINTS["right"][0],
            *AV_JOINTS,
        ]
        joint_ids = [self._id("joint", n) for n in joints]
        self._robot_qpos = model.jnt_qposadr[joint_ids]
        self._robot_dofs = np.concatenate(
            [
                model.jnt_dofadr[joint_ids],
                model.jnt_dofadr[
                    [self._id("joint", FINGER_JOINTS[s][1]) for s in ("left", "right")]
                ],
            ]
        )
        self._gripper_slots = np.array([6, 13])
        self._coupled_fingers = model.jnt_qposadr[
            [self._id("joint", FINGER_JOINTS[s][1]) for s in ("left", "right")]
        ]
        self._distractor_geoms = np.array([self._id("geom", d.name) for d in DISTRACTORS])
        self._distractor_bodies = np.array([self._id("body", d.name) for d in DISTRACTORS])
        self._light = self._id("light", MAIN_LIGHT)
        self._light_defaults = {
            key: getattr(model, key)[self._light].copy()
            for key in ("light_type", "light_pos", "light_dir", "light_ambient", "light_diffuse")
        }
        self._default_qpos = model.qpos0.copy()
        del mj

    def _id(self, kind: str, name: str) -> int:
        mj = self._mj
        obj = getattr(mj.mjtObj, f"mjOBJ_{kind.upper()}")
        index = mj.mj_name2id(self.model, obj, name)
        if index < 0:
            raise ValueError(f"the model has no {kind} named {name!r}")
        return index

    def _camera_id(self, name: str) -> int:
        if name not in CAMERA_NAMES:
            raise ValueError(f"unknown camera {name!r}; known cameras: {', '.join(CAMERA_NAMES)}")
        return self._id("camera", name)

    def _home_state(self) -> None:
        """Physics back to the model defaults with the robot at home and distractors parked."""
        self._mj.mj_resetData(self.model, self.data)
        for key, value in self._light_defaults.items():
            getattr(self.model, key)[self._light] = value
        self._set_distractors(False)
        self.set_robot_state(self.home_action(), forward=False)
        self.task.reset_flags()
        self._step_count = 0

    def _set_distractor_physics(self, active: bool) -> None:
        self.model.geom_contype[self._distractor_geoms] = int(active)
        self.model.geom_conaffinity[self._distractor_geoms] = int(active)
        self.model.body_gravcomp[self._distractor_bodies] = 0.0 if active else 1.0
        self._distractors_active = active

    def _set_distractors(
        self, active: bool, positions: np.ndarray | None = None, yaws: np.ndarray | None = None
    ) -> None:
        self._set_distractor_physics(active)
        for i, distractor in enumerate(DISTRACTORS):
            if active:
                assert positions is not None and yaws is not None
                pos, quat = positions[i], yaw_quat(float(yaws[i]))
            else:  # parked side by side under the table
                pos, quat = np.array(PARKED_POSITION) + [0.1 * i, 0, 0], np.array([1.0, 0, 0, 0])
            self.set_object_pose(distractor.name, pos, quat, forward=False)

    def _randomize_light(self, rng: np.random.Generator) -> None:
        model, light = self.model, self._light
        model.light_type[light] = self._mj.mjtLightType.mjLIGHT_SPOT
        model.light_pos[light] = [rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), 1.5]
        model.light_dir[light] = [0.0, 0.0, -1.0]
        model.light_ambient[light] = rng.uniform(0.0, 1.0, size=3)
        model.light_diffuse[light] = rng.uniform(0.1, 1.0, size=3)

    def _check_action(self, action: Any, clip: bool = True) -> np.ndarray:
        array = np.asarray(action)
        if array.shape != (ACTION_DIM,):
            raise ValueError(
                f"action must have shape ({ACTION_DIM},) [left arm 6, left gripper, right arm 6, "
                f"right gripper, AV arm 7], got shape {array.shape}"
            )
        if not np.issubdtype(array.dtype, np.number) or np.issubdtype(
            array.dtype, np.complexfloating
        ):
            raise ValueError(f"action must be real numbers, got dtype {array.dtype}")
        array = array.astype(np.float64)
        if not np.all(np.isfinite(array)):
            bad = np.flatnonzero(~np.isfinite(array)).tolist()
            raise ValueError(
                f"action contains NaN or inf at {[ACTUATOR_NAMES[i] for i in bad]}; "
                "the state was not changed"
            )
        if clip:
            array = np.clip(array, self.action_space.low, self.action_space.high)
        return array

    def _observation(self) -> dict[str, Any]:
        obs: dict[str, Any] = {
            AGENT_POS_KEY: self.agent_pos(),
            ENVIRONMENT_STATE_KEY: self._environment_state(),
        }
        if self.cameras:
            obs[PIXELS_KEY] = {c: self.render_camera(c) for c in self.cameras}
        return obs

    def _environment_state(self) -> np.ndarray:
        poses = [np.concatenate(self.object_pose(spec.name)) for spec in self.task.objects]
        return np.concatenate(poses)

    def _info(self, stage: int) -> dict[str, Any]:
        return {
            "is_success": stage >= self.task.max_reward,
            "stage": stage,
            "max_reward": self.task.max_reward,
            "cameras": {c: self.camera_info(c) for c in self.cameras},
        }

    def _get_renderer(self) -> Any:
        if self._renderer is None:
            height, width = self.image_size
            load_triton_before_gl()
            try:
                self._renderer = self._mj.Renderer(self.model, height=height, width=width)
            except Exception as err:
                raise RuntimeError(
                    gl_help(f"creating the offscreen renderer failed ({err})")
                ) from err
            flags = self._renderer.scene.flags
            flags[self._mj.mjtRndFlag.mjRND_SHADOW] = self.shadows
            flags[self._mj.mjtRndFlag.mjRND_REFLECTION] = False
            flags[self._mj.mjtRndFlag.mjRND_SKYBOX] = True  # the blue gradient backdrop
        return self._renderer
