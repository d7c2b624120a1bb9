"""The robot's names and numbers: joints, actuators, action layout, poses, timing, cameras.

Everything the rest of ``fovit_robot`` (env, tasks, experts, kinematics, datasets) needs to know
about the AV-ALOHA workcell without building it; ``fovit_robot.sim.workcell`` builds the MJCF from
these names. Plain constants, no imports of MuJoCo or of the builder. Where the numbers come from
(the upstream AV-ALOHA simulator, the paper "Look, Focus, Act") is in ``docs/workcell.md``.
"""

from __future__ import annotations

import math

from fovit_robot.vocab import ACTION_DIM  # noqa: F401 (the 21 of ACTUATOR_NAMES, re-exported)

#: Version of the workcell's look and geometry, stored in every recorded dataset's metadata
#: (``fovit_robot.data``; datasets without it were recorded with version 1).
#:
#: - 1: grey table on black, eyes pitched 45.8 deg down at home, thin light-grey finger pads.
#: - 2: the upstream look: eyes 22.9 deg down at home, the upstream's 1.21 x 0.76 m table with a
#:   wood-grain top, blue gradient sky box, aluminium frame, ViperX-like grippers and wrists
#:   (visual parts only: the robot's collision geoms, and so the grasps, are those of version 1),
#:   upstream object colours.
WORKCELL_VERSION = 2

# --------------------------------------------------------------------------------------------------
# Timing
PHYSICS_DT = 0.002  # s per mj_step
CONTROL_DT = 0.04  # s per control tick (20 physics steps)
TICK_PHYSICS_STEPS = round(CONTROL_DT / PHYSICS_DT)

# --------------------------------------------------------------------------------------------------
# Robot layout (docs/workcell.md, "Robot"): base position (m) and yaw (rad)
ARM_BASES: dict[str, tuple[tuple[float, float, float], float]] = {
    "left": ((-0.469, 0.032, 0.02), 0.0),
    "right": ((0.469, 0.032, 0.02), math.pi),
}
AV_BASE: tuple[tuple[float, float, float], float] = ((0.0, -0.513, 0.02), math.pi / 2)

ARM_JOINT_SUFFIXES = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")
AV_JOINT_SUFFIXES = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_1", "wrist_2", "wrist_3")
ARM_HOME = (0.0, -0.082, 1.06, 0.0, -0.953, 0.0)
GRIPPER_HOME = 1.0  # open
AV_HOME = (0.0, -0.6, 0.5, 0.0, 0.5, 0.0, 0.0)

# Gripper: two slide fingers 0..0.041 m, coupled by an equality constraint; the actuator target is
# normalised: 0 -> FINGER_CLOSED, 1 -> FINGER_OPEN (metres of travel of each finger).
FINGER_TRAVEL = 0.041
FINGER_CLOSED = 0.002
FINGER_OPEN = 0.037

LEFT_ARM_JOINTS = tuple(f"left_{s}" for s in ARM_JOINT_SUFFIXES)
RIGHT_ARM_JOINTS = tuple(f"right_{s}" for s in ARM_JOINT_SUFFIXES)
AV_JOINTS = tuple(f"av_{s}" for s in AV_JOINT_SUFFIXES)
#: The hinge joints of each arm, from the base.
ARM_JOINTS = {"left": LEFT_ARM_JOINTS, "right": RIGHT_ARM_JOINTS, "av": AV_JOINTS}
FINGER_JOINTS = {
    "left": ("left_left_finger", "left_right_finger"),
    "right": ("right_left_finger", "right_right_finger"),
}
GRIPPER_ACTUATORS = {"left": "left_gripper", "right": "right_gripper"}
#: The 21 actuators in action order: [left arm 6, left gripper, right arm 6, right gripper, AV 7].
ACTUATOR_NAMES = (
    *LEFT_ARM_JOINTS,
    "left_gripper",
    *RIGHT_ARM_JOINTS,
    "right_gripper",
    *AV_JOINTS,
)
#: Where each part of the robot lives in an action / ``agent_pos`` vector.
ACTION_SLICES = {
    "left_arm": slice(0, 6),
    "left_gripper": slice(6, 7),
    "right_arm": slice(7, 13),
    "right_gripper": slice(13, 14),
    "av": slice(14, 21),
}
HOME_ACTION = (*ARM_HOME, GRIPPER_HOME, *ARM_HOME, GRIPPER_HOME, *AV_HOME)

#: Site midway between the finger pads of each gripper (the point to bring to a grasp target).
GRIP_SITES = {"left": "left_grip_site", "right": "right_grip_site"}
#: Bodies whose geoms count as "the gripper" for contact stages (palm and both fingers).
GRIPPER_BODIES = {
    side: (f"{side}_gripper_link", f"{side}_left_finger_link", f"{side}_right_finger_link")
    for side in ("left", "right")
}
BASE_BODIES = {"left": "left_base_link", "right": "right_base_link", "av": "av_base_link"}

# --------------------------------------------------------------------------------------------------
# Cameras (the pinhole model they follow: ``fovit_robot.vocab.pinhole_intrinsics``)
#: Site midway between the two eyes on the AV arm's last link.
AV_CAMERA_SITE = "av_camera_center"
EYE_FOVY = 95.0
EYE_BASELINE = 0.06
#: Downward pitch (rad) of the stereo camera relative to the AV arm's last link. With ``AV_HOME``
#: the last link already points 22.9 deg below the horizontal, the upstream eye pitch.
EYE_MOUNT_PITCH = 0.0
CAMERA_NAMES = ("left_eye", "right_eye", "overhead", "left_wrist", "right_wrist", "worms_eye")

# --------------------------------------------------------------------------------------------------
# The scene
TABLE_GEOM = "table"
#: Half sizes (m) of the table top, whose upper face is z = 0: the upstream 1.21 x 0.76 m table.
TABLE_HALF = (0.605, 0.38, 0.02)
MAIN_LIGHT = "main_light"
