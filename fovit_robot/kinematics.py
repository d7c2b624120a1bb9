"""Forward and inverse kinematics of the AV-ALOHA arms on pytorch-kinematics chains.

The chains are built from the project's own MJCF (``fovit_robot.sim.workcell.build_mjcf``), so they
match the simulated robot exactly:

* ``arm_kinematics("left" | "right")``: 6-DoF ViperX arm from its base to the grip site (the point
  midway between the finger pads). Its frame: x = approach direction (along the fingers), y = the
  axis the fingers close along, z = x cross y (the back of the palm at home).
* ``av_kinematics()``: 7-DoF active-vision arm from its base to the stereo head's centre site
  (``av_camera_center``). Its frame: x = optical axis (the eyes look along +x), y = towards the left
  eye, z = image up.

``Kinematics.forward`` / ``jacobian`` work on batches of joint vectors in world coordinates,
``Kinematics.inverse`` is a batched damped-least-squares solver for position (+ orientation)
targets that keeps every joint inside its limits, and ``look_at_pose`` / ``Kinematics.look_at`` put
the head camera at a given distance from a fixation point with its optical axis on the point and
the image upright (camera x horizontal, image up pointing upwards).

pytorch-kinematics 0.10.0's ``build_chain_from_mjcf`` looks joint types up in a dict keyed by
``mujoco.mjtJoint`` enum members, which with current MuJoCo no longer match the numpy integers it
reads from the model (``KeyError: np.int32(3)``). ``chain_from_mjcf`` works around it locally: while
it builds a chain it swaps that module-level map for one keyed by plain ints, then restores it
(nothing in site-packages is modified).
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from fovit_robot.sim._deps import INSTALL_HINT, import_mujoco
from fovit_robot.sim.layout import ARM_HOME, AV_CAMERA_SITE, AV_HOME, BASE_BODIES, GRIP_SITES

__all__ = [
    "IKResult",
    "Kinematics",
    "arm_kinematics",
    "av_kinematics",
    "chain_from_mjcf",
    "gripper_rotation",
    "look_at_pose",
    "rotation_error",
]

DTYPE = torch.float64


def _import_pk() -> Any:
    try:
        import pytorch_kinematics
        import pytorch_kinematics.mjcf  # noqa: F401  (the submodule holding the joint-type map)
    except ModuleNotFoundError as err:
        raise ImportError(
            "fovit_robot.kinematics needs pytorch-kinematics, which is not installed: "
            + INSTALL_HINT
        ) from err
    return pytorch_kinematics


@contextlib.contextmanager
def _int_keyed_joint_map() -> Iterator[None]:
    """Temporarily key pytorch-kinematics' MJCF joint-type map by int (see the module docstring)."""
    pk_mjcf = _import_pk().mjcf
    original = pk_mjcf.JOINT_TYPE_MAP
    pk_mjcf.JOINT_TYPE_MAP = {int(key): value for key, value in original.items()}
    try:
        yield
    finally:
        pk_mjcf.JOINT_TYPE_MAP = original


def chain_from_mjcf(mjcf: str, root_body: str, end_frame: str) -> Any:
    """A ``pytorch_kinematics.SerialChain`` from ``root_body`` to a body or site, in float64.

    Args:
        mjcf: MJCF document text.
        root_body: the chain's root body (its frame is the chain's base frame).
        end_frame: a body or site name below ``root_body``.

    Returns:
        The serial chain; its forward kinematics are expressed in ``root_body``'s frame.
    """
    pk = _import_pk()
    with _int_keyed_joint_map():
        chain = pk.mjcf.build_chain_from_mjcf(mjcf, body=root_body)
    if end_frame not in chain.get_frame_names(exclude_fixed=False):
        raise ValueError(f"{end_frame!r} is not a body or site below {root_body!r} in the MJCF")
    return pk.SerialChain(chain, end_frame, root_body).to(dtype=DTYPE)


def _as_batch(value: Any, width: int, name: str) -> torch.Tensor:
    tensor = torch.as_tensor(np.asarray(value) if not torch.is_tensor(value) else value)
    tensor = tensor.to(DTYPE)
    if tensor.ndim == 1:
        tensor = tensor.unsqueeze(0)
    if tensor.ndim != 2 or tensor.shape[1] != width:
        raise ValueError(
            f"{name} must have shape ({width},) or (B, {width}), got {tuple(tensor.shape)}"
        )
    if not torch.isfinite(tensor).all():
        raise ValueError(f"{name} must be finite, got {tensor.tolist()}")
    return tensor


def _as_rotations(value: Any, name: str) -> torch.Tensor:
    tensor = torch.as_tensor(np.asarray(value) if not torch.is_tensor(value) else value)
    tensor = tensor.to(DTYPE)
    if tensor.ndim == 2:
        tensor = tensor.unsqueeze(0)
    if tensor.ndim != 3 or tensor.shape[1:] != (3, 3):
        raise ValueError(f"{name} must have shape (3, 3) or (B, 3, 3), got {tuple(tensor.shape)}")
    if not torch.isfinite(tensor).all():
        raise ValueError(f"{name} must be finite")
    return tensor


def rotation_error(target: torch.Tensor, current: torch.Tensor) -> torch.Tensor:
    """Axis-angle vector of ``target @ current.T``: the rotation taking ``current`` to ``target``.

    Args:
        target: (B, 3, 3) rotation matrices.
        current: (B, 3, 3) rotation matrices in the same frame.

    Returns:
        (B, 3) rotation vectors (axis times angle in [0, pi]) in that frame.
    """
    delta = target @ current.transpose(-1, -2)
    skew = torch.stack(
        [
            delta[:, 2, 1] - delta[:, 1, 2],
            delta[:, 0, 2] - delta[:, 2, 0],
            delta[:, 1, 0] - delta[:, 0, 1],
        ],
        dim=-1,
    )
    sin_norm = torch.linalg.norm(skew, dim=-1)  # 2 sin(angle)
    cos_angle = 0.5 * (delta.diagonal(dim1=-2, dim2=-1).sum(-1) - 1)
    angle = torch.atan2(0.5 * sin_norm, cos_angle)
    axis = skew / torch.clamp(sin_norm, min=1e-12).unsqueeze(-1)
    near_pi = cos_angle < -0.99
    if near_pi.any():
        # sin(angle) -> 0: read the axis from the symmetric part,
        # (R + R^T) / 2 = cos I + (1 - cos) axis axis^T
        cos = cos_angle[near_pi].reshape(-1, 1, 1)
        symmetric = 0.5 * (delta[near_pi] + delta[near_pi].transpose(-1, -2))
        outer = (symmetric - cos * torch.eye(3, dtype=delta.dtype)) / (1 - cos)
        column = outer.diagonal(dim1=-2, dim2=-1).argmax(-1)
        pi_axis = outer[torch.arange(len(column)), :, column]
        pi_axis = pi_axis / torch.linalg.norm(pi_axis, dim=-1, keepdim=True)
        sign = torch.sign((pi_axis * skew[near_pi]).sum(-1))
        sign = torch.where(sign == 0, torch.ones_like(sign), sign)
        axis = axis.clone()
        axis[near_pi] = pi_axis * sign.unsqueeze(-1)
    return axis * angle.unsqueeze(-1)


def gripper_rotation(approach: Any, closing: Any) -> np.ndarray:
    """Grip-site rotation (3, 3) from an approach direction and a finger-closing axis (world).

    The columns are x = approach, y = closing made orthogonal to it, z = x cross y.

    Raises:
        ValueError: the two directions are (nearly) parallel or zero.
    """
    x = np.asarray(approach, dtype=np.float64).reshape(3)
    y = np.asarray(closing, dtype=np.float64).reshape(3)
    x_norm = np.linalg.norm(x)
    if x_norm < 1e-9:
        raise ValueError(f"approach must be a non-zero vector, got {approach!r}")
    x = x / x_norm
    y = y - x * (x @ y)
    y_norm = np.linalg.norm(y)
    if y_norm < 1e-6:
        raise ValueError(f"closing {closing!r} must not be parallel to approach {approach!r}")
    y = y / y_norm
    return np.stack([x, y, np.cross(x, y)], axis=1)


def look_at_pose(fixation: Any, distance: Any, viewpoint: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """Head pose that looks at ``fixation`` from ``distance`` along the ray from ``viewpoint``.

    The head sits on the line from ``viewpoint`` through ``fixation``, ``distance`` before the
    fixation point, its optical axis (head x) on the point, its y axis horizontal (image rows stay
    level) and its z axis (image up) pointing upwards.

    Args:
        fixation: (3,) or (B, 3) world point to look at.
        distance: float or (B,) metres from the head to the fixation point.
        viewpoint: (3,) or (B, 3) world point the head looks from (the direction, not the place:
            e.g. the head's home position).

    Returns:
        position (B, 3) and rotation (B, 3, 3) of the head frame in world coordinates.

    Raises:
        ValueError: the view direction is vertical (the horizon is undefined) or degenerate.
    """
    fixation = _as_batch(fixation, 3, "fixation")
    viewpoint = _as_batch(viewpoint, 3, "viewpoint").expand_as(fixation)
    distance = torch.as_tensor(distance, dtype=DTYPE).reshape(-1).expand(fixation.shape[0])
    if not (distance > 0).all():
        raise ValueError(f"distance must be > 0, got {distance.tolist()}")
    direction = fixation - viewpoint
    norm = torch.linalg.norm(direction, dim=-1, keepdim=True)
    if (norm < 1e-6).any():
        raise ValueError("viewpoint coincides with the fixation point")
    x_axis = direction / norm
    up = torch.tensor([0.0, 0.0, 1.0], dtype=DTYPE).expand_as(x_axis)
    y_axis = torch.cross(up, x_axis, dim=-1)
    y_norm = torch.linalg.norm(y_axis, dim=-1, keepdim=True)
    if (y_norm < 1e-3).any():
        raise ValueError("the view direction is vertical: the image's upright is undefined")
    y_axis = y_axis / y_norm
    z_axis = torch.cross(x_axis, y_axis, dim=-1)
    position = fixation - distance.unsqueeze(-1) * x_axis
    return position, torch.stack([x_axis, y_axis, z_axis], dim=-1)


@dataclass
class IKResult:
    """Outcome of ``Kinematics.inverse``.

    Attributes:
        q: (B, n) joint positions (inside the joint limits).
        position_error: (B,) metres between the reached and the target position.
        rotation_error: (B,) radians between the reached and the target orientation (0 when no
            orientation was asked for).
        converged: (B,) bool, both errors within tolerance.
        iterations: iterations run.
    """

    q: torch.Tensor
    position_error: torch.Tensor
    rotation_error: torch.Tensor
    converged: torch.Tensor
    iterations: int


class Kinematics:
    """One serial chain of the workcell in world coordinates.

    Args:
        chain: a float64 ``pytorch_kinematics.SerialChain`` in its root body's frame.
        base_position: (3,) world position of the root body.
        base_rotation: (3, 3) world rotation of the root body.
        lower: (n,) joint lower limits (rad).
        upper: (n,) joint upper limits (rad).
        home: (n,) rest posture (the null-space target of redundant chains).
        name: a label, e.g. ``"left"``.
    """

    def __init__(
        self,
        chain: Any,
        base_position: Any,
        base_rotation: Any,
        lower: Any,
        upper: Any,
        home: Any,
        name: str = "",
    ) -> None:
        self.chain = chain
        self.name = name
        self.joint_names: list[str] = list(chain.get_joint_parameter_names())
        self.num_joints = len(self.joint_names)
        self.base_position = torch.as_tensor(np.asarray(base_position), dtype=DTYPE).reshape(3)
        self.base_rotation = torch.as_tensor(np.asarray(base_rotation), dtype=DTYPE).reshape(3, 3)
        self.lower = torch.as_tensor(np.asarray(lower), dtype=DTYPE).reshape(self.num_joints)
        self.upper = torch.as_tensor(np.asarray(upper), dtype=DTYPE).reshape(self.num_joints)
        self.home = torch.as_tensor(np.asarray(home), dtype=DTYPE).reshape(self.num_joints)

    def __repr__(self) -> str:
        return f"Kinematics({self.name!r}, joints={self.joint_names})"

    # -- forward --------------------------------------------------------------------------------
    def _to_world(self, matrix: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        rotation = self.base_rotation @ matrix[:, :3, :3]
        position = matrix[:, :3, 3] @ self.base_rotation.T + self.base_position
        return position, rotation

    def forward(self, q: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """End-frame pose of ``q`` (n,) or (B, n): position (B, 3) and rotation (B, 3, 3)."""
        q = _as_batch(q, self.num_joints, "q")
        return self._to_world(self.chain.forward_kinematics(q).get_matrix())

    def jacobian(self, q: Any) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """World-frame geometric Jacobian (B, 6, n) (rows: linear, angular) and the end pose."""
        q = _as_batch(q, self.num_joints, "q")
        jac, matrix = self.chain.jacobian(q, ret_eef_pose=True)
        rot = self.base_rotation
        jac = torch.cat([rot @ jac[:, :3], rot @ jac[:, 3:]], dim=1)
        position, rotation = self._to_world(matrix)
        return jac, position, rotation

    def clamp(self, q: torch.Tensor) -> torch.Tensor:
        """``q`` (B, n) clipped into the joint limits."""
        return torch.maximum(torch.minimum(q, self.upper), self.lower)

    # -- inverse --------------------------------------------------------------------------------
    def inverse(
        self,
        target_position: Any,
        target_rotation: Any | None = None,
        q_init: Any | None = None,
        *,
        max_iterations: int = 50,
        position_tolerance: float = 1e-3,
        rotation_tolerance: float = 1e-2,
        damping: float = 0.02,
        rotation_weight: float = 0.3,
        max_step: float = 0.3,
        posture_gain: float = 0.05,
    ) -> IKResult:
        """Batched damped-least-squares IK for end-frame targets, within the joint limits.

        Each iteration solves ``dq = J^T (J J^T + damping^2 I)^-1 e`` for the pose error ``e``
        (position in m, orientation as a rotation vector scaled by ``rotation_weight`` m/rad), caps
        the step at ``max_step`` rad, pulls redundant chains towards ``home`` in the Jacobian's null
        space and clips the joints into their limits. Samples stop updating once converged.

        Args:
            target_position: (3,) or (B, 3) world positions of the end frame.
            target_rotation: (3, 3) or (B, 3, 3) world orientations, or None for position only.
            q_init: (n,) or (B, n) start configurations (default ``home``); warm-start from the
                previous solution when tracking a moving target.
            max_iterations: iteration cap.
            position_tolerance: metres.
            rotation_tolerance: radians.
            damping: the damping factor (larger: slower but steadier near singularities).
            rotation_weight: metres per radian of orientation error in the least-squares error.
            max_step: largest joint change per iteration (rad).
            posture_gain: null-space pull towards ``home`` per iteration (0 disables it).

        Returns:
            An ``IKResult`` (its ``q`` is (B, n)).
        """
        position = _as_batch(target_position, 3, "target_position")
        batch = position.shape[0]
        rotation = (
            None if target_rotation is None else _as_rotations(target_rotation, "target_rotation")
        )
        if rotation is not None and rotation.shape[0] != batch:
            rotation = rotation.expand(batch, 3, 3) if rotation.shape[0] == 1 else rotation
            if rotation.shape[0] != batch:
                raise ValueError(
                    f"target_rotation has batch {rotation.shape[0]}, target_position {batch}"
                )
        q = (
            self.home.expand(batch, -1)
            if q_init is None
            else _as_batch(q_init, self.num_joints, "q_init")
        )
        if q.shape[0] == 1 and batch > 1:
            q = q.expand(batch, -1)
        if q.shape[0] != batch:
            raise ValueError(f"q_init has batch {q.shape[0]}, target_position {batch}")
        if max_iterations < 0:
            raise ValueError(f"max_iterations must be >= 0, got {max_iterations}")
        q = self.clamp(q.clone())
        n = self.num_joints
        rows = 3 if rotation is None else 6
        eye = torch.eye(rows, dtype=DTYPE)
        active = torch.ones(batch, dtype=torch.bool)
        pos_err = rot_err = torch.zeros(batch, dtype=DTYPE)
        iterations = 0
        for iterations in range(max_iterations + 1):
            jac, reached, reached_rot = self.jacobian(q)
            e_pos = position - reached
            pos_err = torch.linalg.norm(e_pos, dim=-1)
            if rotation is None:
                error, jac = e_pos, jac[:, :3]
                rot_err = torch.zeros(batch, dtype=DTYPE)
            else:
                e_rot = rotation_error(rotation, reached_rot)
                rot_err = torch.linalg.norm(e_rot, dim=-1)
                error = torch.cat([e_pos, rotation_weight * e_rot], dim=-1)
                jac = torch.cat([jac[:, :3], rotation_weight * jac[:, 3:]], dim=1)
            active = (pos_err > position_tolerance) | (rot_err > rotation_tolerance)
            if not active.any() or iterations == max_iterations:
                break
            jac_t = jac.transpose(1, 2)
            solve = torch.linalg.solve(jac @ jac_t + damping**2 * eye, error.unsqueeze(-1))
            step = (jac_t @ solve).squeeze(-1)
            if posture_gain > 0:
                pinv = jac_t @ torch.linalg.inv(jac @ jac_t + damping**2 * eye)
                null = torch.eye(n, dtype=DTYPE) - pinv @ jac
                step = step + posture_gain * (null @ (self.home - q).unsqueeze(-1)).squeeze(-1)
            largest = step.abs().amax(-1, keepdim=True)
            step = step * torch.clamp(max_step / torch.clamp(largest, min=1e-12), max=1.0)
            q = torch.where(active.unsqueeze(-1), self.clamp(q + step), q)
        return IKResult(q, pos_err, rot_err, ~active, iterations)

    def look_at(
        self,
        fixation: Any,
        distance: Any,
        viewpoint: Any,
        q_init: Any | None = None,
        **ik_options: Any,
    ) -> IKResult:
        """IK that points this chain's end frame (the head) at ``fixation`` (see ``look_at_pose``).

        Args:
            fixation: (3,) or (B, 3) world point.
            distance: float or (B,) metres from the head to the point.
            viewpoint: (3,) or (B, 3) point the head looks from (sets the viewing direction).
            q_init: start configuration(s).
            **ik_options: passed to ``inverse``.
        """
        position, rotation = look_at_pose(fixation, distance, viewpoint)
        return self.inverse(position, rotation, q_init, **ik_options)


# --------------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=4)
def _workcell(mjcf: str | None) -> tuple[str, Any, Any]:
    mujoco = import_mujoco()
    if mjcf is None:
        from fovit_robot.sim.tasks import TASKS
        from fovit_robot.sim.workcell import build_mjcf

        mjcf = build_mjcf(TASKS.get("CubeTransfer")())
    model = mujoco.MjModel.from_xml_string(mjcf)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    return mjcf, model, data


def _build(mjcf: str | None, root: str, end: str, home: Any, name: str) -> Kinematics:
    mujoco = import_mujoco()
    text, model, data = _workcell(mjcf)
    chain = chain_from_mjcf(text, root, end)
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, root)
    joints = [
        mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j)
        for j in chain.get_joint_parameter_names()
    ]
    lower, upper = model.jnt_range[joints].T
    return Kinematics(
        chain,
        data.xpos[body].copy(),
        data.xmat[body].reshape(3, 3).copy(),
        lower,
        upper,
        home,
        name,
    )


@functools.lru_cache(maxsize=8)
def arm_kinematics(side: str, mjcf: str | None = None) -> Kinematics:
    """The 6-DoF chain of the ``"left"`` or ``"right"`` arm, base to grip site (cached).

    Args:
        side: "left" or "right".
        mjcf: the workcell MJCF to read (default: the standard workcell; the arms are the same in
            every task).
    """
    if side not in ("left", "right"):
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    return _build(mjcf, BASE_BODIES[side], GRIP_SITES[side], ARM_HOME, side)


@functools.lru_cache(maxsize=4)
def av_kinematics(mjcf: str | None = None) -> Kinematics:
    """The 7-DoF active-vision chain, base to the stereo head's centre site (cached)."""
    return _build(mjcf, BASE_BODIES["av"], AV_CAMERA_SITE, AV_HOME, "av")
