"""Task interface and the contact queries that reward stages are computed from.

A task contributes its objects to the MJCF (``add_objects``), draws their initial poses from a
``numpy.random.Generator`` (``sample_layout``) and maps the current contacts to an integer stage
(``stage``); success is ``stage == max_reward``. Stages follow upstream AV-ALOHA
(``docs/workcell.md``, "Tasks"): gripper geoms touching objects, objects touching the table, and
overlap of sensor "pin" geoms.

How "touch" and "overlap" are detected:

* touch: a MuJoCo contact between the two geom sets exists in ``data.contact`` (computed by the
  last ``mj_forward`` / ``mj_step``), i.e. the geoms interpenetrate by any amount;
* lifted: no geom of the body touches the table and every one of its collidable geoms is at
  least ``LIFT_MARGIN`` above it (signed distance from ``mj_geomDistance``). Contact alone is not
  enough: an object placed exactly at its resting height, or squeezed by both grippers, may have
  no table contact in one MuJoCo version and one in the next;
* overlap: sensor pins have ``contype = conaffinity = 0``, so MuJoCo never makes contacts for them
  and they exert no force. ``ContactQuery.overlap`` instead runs MuJoCo's narrow-phase distance
  ``mj_geomDistance`` on the two geoms and reports overlap when the signed distance is < 0.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from fovit_robot.sim.distractors import Footprint
from fovit_robot.sim.layout import GRIPPER_BODIES, TABLE_GEOM
from fovit_robot.sim.mjcf import sub

Pose = tuple[np.ndarray, np.ndarray]  # position (3,), quaternion (4,) w x y z
IDENTITY_QUAT = np.array([1.0, 0.0, 0.0, 0.0])
LIFT_MARGIN = 0.005  # m between an object and the table before it counts as lifted


def upright(**positions: np.ndarray) -> dict[str, Pose]:
    """Poses of objects standing as modelled (identity orientation) at the given (3,) positions:
    ``upright(cube=position)`` -> ``{"cube": (position, [1, 0, 0, 0])}``."""
    return {name: (position, IDENTITY_QUAT.copy()) for name, position in positions.items()}


def yaw_quat(yaw: float) -> np.ndarray:
    """Quaternion (4,) w x y z of a rotation by ``yaw`` radians about +z."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


@dataclass(frozen=True)
class ObjectSpec:
    """A task object reported in ``environment_state``.

    Attributes:
        name: MJCF body name.
        mocap: the body is a fixed mocap body (placed each reset, never moves) instead of free.
        footprint: half sizes (x, y) of the rectangle it covers on the table at reset, or None when
            it does not rest on the table (distractors need not avoid it).
    """

    name: str
    mocap: bool = False
    footprint: tuple[float, float] | None = None


class ContactQuery:
    """Answers "do these geoms touch / overlap" for the current ``mujoco.MjData``.

    Geom sets are named: ``"left_gripper"`` / ``"right_gripper"`` (palm and finger geoms),
    ``"table"``, any body name (all collidable geoms of that body), or any geom name.
    """

    def __init__(self, mujoco: Any, model: Any) -> None:
        self._mujoco = mujoco
        self._model = model
        self._data: Any = None
        self._masks: dict[str, np.ndarray] = {}
        self._pairs = np.zeros((0, 2), dtype=np.int64)
        for side, bodies in GRIPPER_BODIES.items():
            self._masks[f"{side}_gripper"] = self._body_mask(bodies)
        self._masks["table"] = self._geom_mask([TABLE_GEOM])
        self._table_geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, TABLE_GEOM)

    def update(self, data: Any) -> None:
        """Read the contact list of ``data`` (call after mj_forward or mj_step)."""
        self._data = data
        self._pairs = np.array(data.contact.geom[: data.ncon], dtype=np.int64).reshape(-1, 2)

    def mask(self, name: str) -> np.ndarray:
        """Boolean (ngeom,) membership mask of a named geom set."""
        if name not in self._masks:
            mj = self._mujoco
            body = mj.mj_name2id(self._model, mj.mjtObj.mjOBJ_BODY, name)
            if body >= 0:
                self._masks[name] = self._body_mask([name])
            elif mj.mj_name2id(self._model, mj.mjtObj.mjOBJ_GEOM, name) >= 0:
                self._masks[name] = self._geom_mask([name])
            else:
                raise ValueError(f"unknown geom set {name!r}: not a body or geom of the model")
        return self._masks[name]

    def touching(self, a: str, b: str) -> bool:
        """True when any geom of set ``a`` is in contact with any geom of set ``b``."""
        if not len(self._pairs):
            return False
        mask_a, mask_b = self.mask(a), self.mask(b)
        g1, g2 = self._pairs[:, 0], self._pairs[:, 1]
        return bool(np.any((mask_a[g1] & mask_b[g2]) | (mask_b[g1] & mask_a[g2])))

    def on_table(self, body: str) -> bool:
        """True when the body touches the table."""
        return self.touching(body, "table")

    def lifted(self, body: str, margin: float = LIFT_MARGIN) -> bool:
        """True when the body is off the table: no table contact and ``margin`` (m) of clearance."""
        if self.on_table(body):
            return False
        mj = self._mujoco
        table = self._table_geom
        for geom in np.flatnonzero(self.mask(body)):
            gap = mj.mj_geomDistance(self._model, self._data, int(geom), table, 2 * margin, None)
            if gap < margin:
                return False
        return True

    def overlap(self, geom_a: str, geom_b: str) -> bool:
        """True when the two geoms interpenetrate (signed distance < 0), contacts or not."""
        mj = self._mujoco
        ids = [mj.mj_name2id(self._model, mj.mjtObj.mjOBJ_GEOM, g) for g in (geom_a, geom_b)]
        if min(ids) < 0:
            raise ValueError(f"unknown geom in overlap({geom_a!r}, {geom_b!r})")
        return mj.mj_geomDistance(self._model, self._data, ids[0], ids[1], 0.01, None) < 0.0

    def _geom_mask(self, names: list[str]) -> np.ndarray:
        mj = self._mujoco
        mask = np.zeros(self._model.ngeom, dtype=bool)
        for name in names:
            mask[mj.mj_name2id(self._model, mj.mjtObj.mjOBJ_GEOM, name)] = True
        return mask

    def _body_mask(self, bodies: tuple[str, ...] | list[str]) -> np.ndarray:
        mj = self._mujoco
        ids = [mj.mj_name2id(self._model, mj.mjtObj.mjOBJ_BODY, b) for b in bodies]
        collidable = (self._model.geom_contype != 0) | (self._model.geom_conaffinity != 0)
        return np.isin(self._model.geom_bodyid, ids) & collidable


class Task(abc.ABC):
    """One AV-ALOHA task: its objects, their randomisation and its contact-based stages.

    Class attributes:
        name: registry name, e.g. ``"CubeTransfer"``.
        max_reward: the final stage; reaching it is success and ends the episode.
        episode_steps: episode limit in environment steps at 8.33 Hz (scaled for other rates).
        objects: the objects whose poses make up ``environment_state``, in order.
        distractor_region: ((x_min, x_max), (y_min, y_max)) for distractor centres.
        distractor_min_distance: minimum distance between distractors and to object centres.
        description: one line saying what has to be done.
        stages: the stage ladder of a two-handed task (:class:`TwoHandedStages`), read by the
            default :meth:`stage`.
    """

    name: ClassVar[str]
    max_reward: ClassVar[int]
    episode_steps: ClassVar[int]
    objects: ClassVar[tuple[ObjectSpec, ...]]
    distractor_region: ClassVar[tuple[tuple[float, float], tuple[float, float]]]
    distractor_min_distance: ClassVar[float] = 0.08
    description: ClassVar[str] = ""
    stages: ClassVar[TwoHandedStages | None] = None

    def __init__(self) -> None:
        self.flags: dict[str, bool] = {}
        self.reset_flags()

    @abc.abstractmethod
    def add_objects(self, worldbody: Any) -> None:
        """Append the task's bodies to the MJCF ``<worldbody>`` element."""

    @abc.abstractmethod
    def sample_layout(self, rng: np.random.Generator) -> dict[str, Pose]:
        """Draw the initial pose of every object in ``objects`` (body frame, world coordinates)."""

    def stage(self, contacts: ContactQuery) -> int:
        """Current stage in 0..max_reward from the contacts (may update sticky ``flags``).

        A two-handed task declares its ladder as ``stages`` (a :class:`TwoHandedStages`); the
        others override this method.
        """
        if self.stages is None:
            raise NotImplementedError(f"{type(self).__name__} defines neither stage() nor stages")
        return self.stages(contacts)

    def reset_flags(self) -> None:
        """Clear sticky per-episode flags (called on reset)."""
        self.flags = {}

    def footprints(self, layout: dict[str, Pose]) -> list[Footprint]:
        """Rectangles the objects cover on the table at ``layout`` (for distractor placement)."""
        out = []
        for spec in self.objects:
            if spec.footprint is not None:
                pos = layout[spec.name][0]
                out.append(Footprint((float(pos[0]), float(pos[1])), spec.footprint))
        return out

    def resting_centers(self, layout: dict[str, Pose]) -> np.ndarray:
        """(M, 2) xy centres of the objects that rest on the table at ``layout``."""
        centers = [layout[s.name][0][:2] for s in self.objects if s.footprint is not None]
        return np.array(centers, dtype=float).reshape(-1, 2)


def bimanual_stage(
    left: bool, right: bool, lifted: bool, meets_target: bool, done: bool, done_stage: int = 4
) -> int:
    """The stage ladder the two-handed tasks share; a later rung wins over an earlier one.

    Args:
        left, right: each gripper touches its object.
        lifted: the held objects are off the table.
        meets_target: the carried object touches its target while lifted (stage 3; pass False for
            tasks without that rung).
        done: the task's final contact (pin overlap) holds.
        done_stage: the stage ``done`` gives (4, or 3 for tasks with three stages).

    Returns:
        0 none; 1 both grippers touch; 2 both touch and lifted; 3 ``meets_target``; ``done_stage``.
    """
    stage = 0
    if left and right:
        stage = 1
    if left and right and lifted:
        stage = 2
    if meets_target and lifted:
        stage = 3
    if done:
        stage = done_stage
    return stage


@dataclass(frozen=True)
class TwoHandedStages:
    """The contacts that drive :func:`bimanual_stage` for a two-handed task.

    Attributes:
        left, right: the body each gripper has to touch (the same name for one shared object).
        done: the two geoms whose overlap is the final stage (pins).
        target: (carried body, target) whose contact while lifted is stage 3; None for tasks
            without that rung.
        done_stage: the stage ``done`` gives (4, or 3 for tasks with three stages).
    """

    left: str
    right: str
    done: tuple[str, str]
    target: tuple[str, str] | None = None
    done_stage: int = 4

    def __call__(self, contacts: ContactQuery) -> int:
        """The current stage from ``contacts`` (held bodies count as lifted when all are)."""
        return bimanual_stage(
            contacts.touching(self.left, "left_gripper"),
            contacts.touching(self.right, "right_gripper"),
            all(contacts.lifted(body) for body in dict.fromkeys((self.right, self.left))),
            meets_target=self.target is not None and contacts.touching(*self.target),
            done=contacts.overlap(*self.done),
            done_stage=self.done_stage,
        )


def uniform_position(
    rng: np.random.Generator, x: tuple[float, float], y: tuple[float, float], z: float
) -> np.ndarray:
    """Position (3,) with x, y uniform in the given ranges and fixed z."""
    return np.array([rng.uniform(*x), rng.uniform(*y), z])


def add_free_body(worldbody: Any, name: str, pos: tuple[float, ...]) -> Any:
    """Append a free-floating body with a ``freejoint`` named ``f"{name}_joint"``.

    Args:
        worldbody: the MJCF ``<worldbody>`` element.
        name: body name.
        pos: initial body position (x, y, z).

    Returns:
        The new ``<body>`` element.
    """
    body = sub(worldbody, "body", name=name, pos=pos)
    sub(body, "freejoint", name=f"{name}_joint")
    return body


def add_pin(parent: Any, name: str, size: tuple[float, ...], **placement: Any) -> Any:
    """Append a sensor "pin": a geom of class ``"sensor"`` that never collides, whose overlap
    with another pin (:meth:`ContactQuery.overlap`) marks a stage.

    Args:
        parent: the body the pin moves with.
        name: geom name.
        size: MJCF size of the box (or of ``type``'s shape).
        **placement: ``pos``, ``quat`` and ``type`` (default ``"box"``) as MJCF takes them.

    Returns:
        The new ``<geom>`` element.
    """
    attributes = {"type": "box", **placement}
    return sub(parent, "geom", name=name, class_="sensor", **attributes, size=size)


def add_object_geom(
    parent: Any,
    name: str,
    size: tuple[float, ...],
    rgba: tuple[float, ...],
    *,
    mass: float | None = None,
    pos: tuple[float, ...] | None = None,
    type: str = "box",
) -> Any:
    """Append a collidable geom of class ``"object"`` (attributes in a fixed order).

    Args:
        parent: the element the geom is added to (a body or the worldbody).
        name: geom name.
        size: MJCF geom size.
        rgba: colour.
        mass: geom mass, or None for MuJoCo's density default.
        pos: position in the parent frame, or None for the origin.
        type: MJCF geom type.

    Returns:
        The new ``<geom>`` element.
    """
    return sub(
        parent,
        "geom",
        name=name,
        class_="object",
        type=type,
        pos=pos,
        size=size,
        rgba=rgba,
        mass=mass,
    )
