"""The scripted-expert machinery shared by all tasks.

An expert plans a timeline of ``Phase`` s from the objects' initial poses (``plan``), then, at
every environment step, evaluates the current phase's gripper targets on the *current*
observation (closed loop: e.g. "2 mm left of where the cube is now"), moves each gripper's commanded
pose from where it was when the phase began towards that target along a minimum-jerk profile, and
turns it into joint targets with damped-least-squares IK warm-started from the previous solution.

Gaze and head follow the same timeline. Each phase names what the eyes look at (``look``): an
object, a gripper or a named point of the plan. The eyes take the target of the phase that will be
active ``lead`` (0.3-0.5 s) from now, so they arrive before the hand does, and ``HumanGaze`` adds
saccades, fixations and jitter. The AV arm is the operator's head: it looks at a low-pass filtered
version of the same target from a fixed distance, so the region of interest drifts back towards
the image centre a moment after each saccade (eyes lead, head follows).

Subclasses implement ``plan(ctx) -> list[Phase]`` and may add named points to ``self.points`` and
per-object gaze anchors to ``focus_offsets``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import torch

from fovit_robot.experts.gaze import GazeParams, HumanGaze, eye_camera
from fovit_robot.kinematics import arm_kinematics, av_kinematics, gripper_rotation, rotation_error
from fovit_robot.vocab import AGENT_POS_KEY, ENVIRONMENT_STATE_KEY, UPSTREAM_FPS

__all__ = [
    "Context",
    "Expert",
    "Phase",
    "matrix_from_rotvec",
    "minimum_jerk",
    "rotvec_from_matrix",
    "top_down",
]

Pose = tuple[np.ndarray, np.ndarray]  # position (3,), rotation (3, 3)
PoseFn = Callable[["Context"], Pose]
SIDES = ("left", "right")
EYES = ("left_eye", "right_eye")
GRIP_RAMP = 0.75  # a phase's gripper command reaches its goal at this fraction of the phase


def minimum_jerk(tau: float) -> float:
    """Minimum-jerk progress 10 tau^3 - 15 tau^4 + 6 tau^5 for tau in [0, 1] (clipped)."""
    tau = min(1.0, max(0.0, tau))
    return tau**3 * (10 - 15 * tau + 6 * tau * tau)


def rotvec_from_matrix(rotation: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) (axis times angle) of a rotation matrix (3, 3)."""
    matrix = torch.as_tensor(np.asarray(rotation, dtype=np.float64)).reshape(1, 3, 3)
    return rotation_error(matrix, torch.eye(3, dtype=torch.float64)[None])[0].numpy()


def matrix_from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a rotation vector (3,) (Rodrigues' formula)."""
    rotvec = np.asarray(rotvec, dtype=np.float64).reshape(3)
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.eye(3)
    k = rotvec / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def top_down(closing: Any) -> np.ndarray:
    """Grip rotation (3, 3) pointing straight down with the fingers closing along ``closing``."""
    return gripper_rotation((0.0, 0.0, -1.0), closing)


def quat_to_matrix(quat: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit quaternion (4,) w x y z."""
    w, x, y, z = np.asarray(quat, dtype=np.float64) / np.linalg.norm(quat)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass
class Context:
    """What an expert sees at one step.

    Attributes:
        t: seconds since the episode start.
        step: environment steps since the episode start.
        q: (21,) joint positions (``agent_pos``).
        objects: {task object name: (position (3,), quaternion (4,) w x y z)}.
        info: the env's info dict of this step.
    """

    t: float
    step: int
    q: np.ndarray
    objects: dict[str, tuple[np.ndarray, np.ndarray]]
    info: dict[str, Any] = field(default_factory=dict)

    def pos(self, name: str) -> np.ndarray:
        """Current position (3,) of a task object."""
        return self.objects[name][0].copy()

    def rot(self, name: str) -> np.ndarray:
        """Current rotation (3, 3) of a task object."""
        return quat_to_matrix(self.objects[name][1])


@dataclass
class Phase:
    """One stretch of the plan.

    Attributes:
        name: label (reported as ``Expert.phase``).
        duration: seconds.
        left, right: the gripper's target pose as a function of the current context, reached
            at the end of the phase; None keeps the current commanded pose.
        left_grip, right_grip: gripper command at the end of the phase (0 closed .. 1 open),
            ramped linearly over the first 75% of the phase; None keeps it.
        look: the gaze target during the phase: a task object, "left_gripper" /
            "right_gripper", or a key of ``Expert.points``.
        joint_space: move the arms along a straight line in joint space to the IK solution of
            the target (free-space reaches: avoids wrist flips on the way) instead of along a
            straight line in Cartesian space.
    """

    name: str
    duration: float
    left: PoseFn | None = None
    right: PoseFn | None = None
    left_grip: float | None = None
    right_grip: float | None = None
    look: str = ""
    joint_space: bool = False


class Expert:
    """Base class of the scripted experts (see the module docstring).

    Args:
        fps: the environment's control rate (steps per second).
        gaze: gaze timing and noise.
        head_distance: metres between the stereo head and the point it looks at.
        head_lag: time constant (s) with which the head follows the gaze target.
        image_size: (H, W) of the eye images, for the gaze when ``info`` carries no camera.
    """

    task: ClassVar[str] = ""
    #: gaze anchor of each object relative to its body origin (world axes, m)
    focus_offsets: ClassVar[dict[str, tuple[float, float, float]]] = {}

    def __init__(
        self,
        fps: float = UPSTREAM_FPS,
        gaze: GazeParams | None = None,
        head_distance: float = 0.4,
        head_lag: float = 0.35,
        image_size: tuple[int, int] = (240, 320),
    ) -> None:
        from fovit_robot.sim.tasks import TASKS

        if not fps > 0:
            raise ValueError(f"fps must be > 0, got {fps!r}")
        if not head_distance > 0:
            raise ValueError(f"head_distance must be > 0, got {head_distance!r}")
        self.fps = float(fps)
        self.dt = 1.0 / self.fps
        self.head_distance = float(head_distance)
        self.head_lag = float(head_lag)
        self.image_size = tuple(image_size)
        self.object_names = [spec.name for spec in TASKS.get(self.task).objects]
        self.arms = {side: arm_kinematics(side) for side in SIDES}
        self.av = av_kinematics()
        head_position, head_rotation = self.av.forward(self.av.home)
        self.head_viewpoint = head_position[0].numpy()
        #: the point the head looks at from its home pose (where it starts each episode)
        self.head_home_point = (
            self.head_viewpoint + self.head_distance * head_rotation[0, :, 0].numpy()
        )
        self.gaze_model = HumanGaze(gaze)
        self.reset()

    # -- public API -----------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        """Forget the episode; the next ``act`` plans a new one. ``seed`` fixes gaze noise."""
        self.rng = np.random.default_rng(seed)
        self.gaze_model.reset(np.random.default_rng(self.rng.integers(2**63)))
        #: named gaze targets of the plan: a point (3,) or a function of the context
        self.points: dict[str, Any] = {}
        self.phases: list[Phase] = []
        self.phase = ""
        self.look = ""
        self.gaze_right = np.zeros(2)
        self._planned = False
        self._step = 0
        self._phase_index = -1
        self._phase_start_time = 0.0
        self._start_pose: dict[str, Pose] = {}
        self._command_pose: dict[str, Pose] = {}
        self._start_grip: dict[str, float] = {}
        self._grip: dict[str, float] = {}
        self._q_arm: dict[str, torch.Tensor] = {}
        self._start_q: dict[str, torch.Tensor] = {}
        self._q_goal: dict[str, torch.Tensor] = {}
        self._q_av: torch.Tensor | None = None
        self._head_point: np.ndarray | None = None

    def plan(self, ctx: Context) -> list[Phase]:
        """The phases of the episode from the initial context (implemented per task)."""
        raise NotImplementedError

    def act(
        self, observation: dict[str, Any], info: dict[str, Any]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Action and left-eye gaze for the current observation.

        Args:
            observation: the env's observation (``agent_pos``, ``environment_state``, optional
                ``pixels``).
            info: the env's info (its ``cameras`` entries for the eyes are used for the gaze
                when present; otherwise the eye cameras are computed from the AV arm's joints).

        Returns:
            action (21,) absolute joint targets and gaze (2,) for the left eye, (x, y) in [-1, 1]
            with (-1, -1) the top-left corner. The right eye's gaze is in ``gaze_right``.
        """
        ctx = self._context(observation, info)
        if not self._planned:
            self._begin(ctx)
        self._advance_phase(ctx.t)
        phase = self.phases[self._phase_index]
        tau = (ctx.t - self._phase_start_time) / phase.duration if phase.duration > 0 else 1.0
        progress = minimum_jerk(tau)
        action = np.empty(21)
        for side, arm_slice, grip_index in (("left", slice(0, 6), 6), ("right", slice(7, 13), 13)):
            target_fn = getattr(phase, side)
            start_pos, start_rot = self._start_pose[side]
            arm = self.arms[side]
            if target_fn is None:
                pos, rot = start_pos, start_rot
                q = arm.inverse(pos, rot, self._q_arm[side], max_iterations=12).q
            elif phase.joint_space:
                goal_pos, goal_rot = target_fn(ctx)
                goal = arm.inverse(goal_pos, goal_rot, self._q_goal[side], max_iterations=30).q
                self._q_goal[side] = goal
                start_q = self._start_q[side]
                q = start_q + (goal - start_q) * progress
                pos, rot = (value[0].numpy() for value in arm.forward(q))
            else:
                goal_pos, goal_rot = target_fn(ctx)
                pos = start_pos + (goal_pos - start_pos) * progress
                delta = rotvec_from_matrix(start_rot.T @ goal_rot)
                rot = start_rot @ matrix_from_rotvec(delta * progress)
                q = arm.inverse(
                    pos, rot, self._q_arm[side], max_iterations=12, position_tolerance=5e-4
                ).q
            self._command_pose[side] = (pos, rot)
            self._q_arm[side] = q
            action[arm_slice] = q[0].numpy()
            goal_grip = getattr(phase, f"{side}_grip")
            grip = self._start_grip[side]
            if goal_grip is not None:
                grip = grip + (goal_grip - grip) * min(1.0, max(0.0, tau / GRIP_RAMP))
            self._grip[side] = grip
            action[grip_index] = grip

        # Eyes lead the hand: they take the target of the phase `lead` seconds ahead.
        ahead = self.phases[self._phase_at(ctx.t + self.gaze_model.lead)]
        self.look = ahead.look
        point = self.focus(ahead.look, ctx)
        gaze = self.gaze_model.update(ctx.t, ahead.look, point, self._eye_cameras(ctx))
        self.gaze_right = gaze["right_eye"]

        # The head follows the gaze target with a lag.
        alpha = 1.0 - math.exp(-self.dt / self.head_lag) if self.head_lag > 0 else 1.0
        self._head_point = self._head_point + alpha * (point - self._head_point)
        result = self.av.look_at(
            self._head_point,
            self.head_distance,
            self.head_viewpoint,
            self._q_av,
            max_iterations=12,
            position_tolerance=1e-3,
        )
        self._q_av = result.q
        action[14:21] = result.q[0].numpy()
        self._step += 1
        return action, gaze["left_eye"]

    # -- helpers for subclasses -----------------------------------------------------------------
    def focus(self, key: str, ctx: Context) -> np.ndarray:
        """World point (3,) the gaze target ``key`` refers to at the current step."""
        if key in ctx.objects:
            return ctx.pos(key) + np.asarray(self.focus_offsets.get(key, (0.0, 0.0, 0.0)))
        if key in ("left_gripper", "right_gripper"):
            return self.grip_pose(key.split("_")[0], ctx)[0]
        if key in self.points:
            point = self.points[key]
            return np.asarray(point(ctx) if callable(point) else point, dtype=np.float64)
        raise ValueError(f"unknown gaze target {key!r} in task {self.task}")

    def grip_pose(self, side: str, ctx: Context) -> Pose:
        """Measured grip-site pose of one arm from the joint positions."""
        q = ctx.q[0:6] if side == "left" else ctx.q[7:13]
        pos, rot = self.arms[side].forward(q)
        return pos[0].numpy(), rot[0].numpy()

    def holding(self, side: str, obj: str, ctx: Context, desired: np.ndarray) -> np.ndarray:
        """Grip-site position (3,) that brings a held object's origin to ``desired`` (3,).

        Uses the measured in-hand offset (grip site minus object), so an object that slipped or
        was grasped off-centre still ends up where it should (the closed loop of a careful
        operator who watches the object, not the hand).
        """
        site = self.grip_pose(side, ctx)[0]
        return np.asarray(desired, dtype=np.float64) + (site - ctx.pos(obj))

    def holding_pose(
        self, side: str, obj: str, ctx: Context, position: np.ndarray, rotation: np.ndarray
    ) -> Pose:
        """Grip-site pose that puts a held object at ``position`` (3,) / ``rotation`` (3, 3).

        Like ``holding`` but for a change of orientation too (e.g. tilting a tube to pour): the
        measured pose of the grip site relative to the object is kept.
        """
        site_pos, site_rot = self.grip_pose(side, ctx)
        obj_rot = ctx.rot(obj)
        local_pos = obj_rot.T @ (site_pos - ctx.pos(obj))
        local_rot = obj_rot.T @ site_rot
        return np.asarray(position) + rotation @ local_pos, rotation @ local_rot

    def commanded_pose(self, side: str) -> Pose:
        """The pose the gripper was last commanded to (its IK target)."""
        return self._command_pose[side]

    @property
    def total_duration(self) -> float:
        """Seconds the planned phases take."""
        return float(sum(p.duration for p in self.phases))

    # -- internals ------------------------------------------------------------------------------
    def _context(self, observation: dict[str, Any], info: dict[str, Any]) -> Context:
        q = np.asarray(observation[AGENT_POS_KEY], dtype=np.float64)
        state = np.asarray(observation[ENVIRONMENT_STATE_KEY], dtype=np.float64)
        if q.shape != (21,) or state.shape != (7 * len(self.object_names),):
            raise ValueError(
                f"{self.task} expert needs agent_pos (21,) and environment_state "
                f"({7 * len(self.object_names)},), got {q.shape} and {state.shape}: is the "
                "observation from this task's env?"
            )
        objects = {
            name: (state[7 * i : 7 * i + 3], state[7 * i + 3 : 7 * i + 7])
            for i, name in enumerate(self.object_names)
        }
        return Context(self._step * self.dt, self._step, q, objects, dict(info or {}))

    def _begin(self, ctx: Context) -> None:
        self.phases = list(self.plan(ctx))
        if not self.phases:
            raise RuntimeError(f"{type(self).__name__}.plan returned no phases")
        for side, arm_slice, grip_index in (("left", slice(0, 6), 6), ("right", slice(7, 13), 13)):
            self._q_arm[side] = torch.as_tensor(ctx.q[arm_slice]).reshape(1, 6)
            self._command_pose[side] = self.grip_pose(side, ctx)
            self._grip[side] = float(ctx.q[grip_index])
        self._q_av = torch.as_tensor(ctx.q[14:21]).reshape(1, 7)
        self._head_point = self.head_home_point.copy()
        self._planned = True

    def _phase_at(self, t: float) -> int:
        end = 0.0
        for index, phase in enumerate(self.phases):
            end += phase.duration
            if t < end - 1e-9:
                return index
        return len(self.phases) - 1

    def _advance_phase(self, t: float) -> None:
        index = self._phase_at(t)
        while self._phase_index < index:
            if self._phase_index >= 0:  # finish the grip ramps of the phase being left
                ending = self.phases[self._phase_index]
                for side in SIDES:
                    goal = getattr(ending, f"{side}_grip")
                    if goal is not None:
                        self._grip[side] = float(goal)
            self._phase_index += 1
            self._phase_start_time = sum(p.duration for p in self.phases[: self._phase_index])
            self._start_pose = dict(self._command_pose)
            self._start_grip = dict(self._grip)
            self._start_q = dict(self._q_arm)
            self._q_goal = dict(self._q_arm)
        self.phase = self.phases[self._phase_index].name

    def _eye_cameras(self, ctx: Context) -> dict[str, dict[str, Any]]:
        cameras = (ctx.info or {}).get("cameras", {})
        out = {eye: cameras[eye] for eye in EYES if eye in cameras}
        if len(out) < len(EYES):
            pos, rot = self.av.forward(ctx.q[14:21])
            size = self.image_size
            if out:
                first = next(iter(out.values()))
                size = (int(first["height"]), int(first["width"]))
            for eye in EYES:
                if eye not in out:
                    out[eye] = eye_camera(pos[0].numpy(), rot[0].numpy(), eye, size)
        return out
