"""The simulated parallel-jaw gripper: TaskGrasp's size, in the project's gripper frame.

Gripper frame (`jaxgrasp.gripper`, docs/spec.md#3): approach +x, fingers along +-y, origin midway
between the palm (x = -0.03) and the fingertips (x = +0.03). The hand body's frame *is* this frame,
so a grasp pose [4, 4] from `jaxgrasp.world.grasps` executes as it is.

Collision geometry (boxes, gripper frame, metres), chosen to hold every probe segment of
`jaxgrasp.world.grasps.probe_segments` (the analytic collision model) on or inside a box:

    finger (each)  x in [-0.03, 0.03], z in [-0.01, 0.01], 1 cm thick in y; inner face at
                   y = +-(0.04 - q), q in [0, 0.04] the finger's closing travel
    palm           x in [-0.04, -0.03], y in [-0.05, 0.05], z in [-0.01, 0.01]
    wrist          x in [-0.10, -0.04], y, z in [-0.01, 0.01]

The fingers are two slide joints coupled by an equality (q_left = q_right), moved by one
force-limited position servo on their mean travel (the pattern of MuJoCo Menagerie's Panda hand:
`biastype="affine"`), so each finger presses with at most `GRIP_FORCE` newtons. The hand is a free
body driven through a weld to a mocap body; gravity is compensated on the hand, so the weld only
carries the protocol's motions and the contact forces.
"""

from __future__ import annotations

import numpy as np

from jaxgrasp import gripper as taskgrasp_gripper
from jaxgrasp.world import grasps

__all__ = [
    "BOXES",
    "FINGER_TRAVEL",
    "GRIP_FORCE",
    "MAX_OPENING",
    "check_poses",
    "check_widths",
    "gripper_xml",
    "opening_travel",
]

MAX_OPENING = float(taskgrasp_gripper.MAX_OPENING)
#: Each finger's travel from open (0) to closed (the inner faces meet at y = 0).
FINGER_TRAVEL = MAX_OPENING / 2
FINGER_THICKNESS = grasps.FINGER_THICKNESS
#: Largest squeeze force of each finger (N); the servo saturates at twice this on the coupled pair.
GRIP_FORCE = 30.0
#: Servo stiffness (N/m on the mean travel) and damping (N s/m). The closing target lies 1 cm
#: past full closure, so the servo saturates on any object (error >= 1 cm at contact).
SERVO_KP = 10000.0
SERVO_KV = 100.0
CLOSED_TARGET = FINGER_TRAVEL + 0.01
HAND_MASS = 0.5
FINGER_MASS = 0.05

#: Collision boxes at the open position, gripper frame: name -> (centre [3], half sizes [3]).
BOXES = {
    "finger_left": (np.array([0.0, MAX_OPENING / 2 + FINGER_THICKNESS / 2, 0.0]),
                    np.array([0.03, FINGER_THICKNESS / 2, 0.01])),
    "finger_right": (np.array([0.0, -MAX_OPENING / 2 - FINGER_THICKNESS / 2, 0.0]),
                     np.array([0.03, FINGER_THICKNESS / 2, 0.01])),
    "palm": (np.array([-0.035, 0.0, 0.0]),
             np.array([0.005, MAX_OPENING / 2 + FINGER_THICKNESS, 0.01])),
    "wrist": (np.array([-0.07, 0.0, 0.0]), np.array([0.03, 0.01, 0.01])),
}


def _vec(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.ravel(v))


def gripper_xml(friction: float, torsional: float) -> tuple[str, str]:
    """MJCF of the gripper: (bodies for <worldbody>, the <equality>/<tendon>/<actuator> blocks).

    Bodies: `target` (mocap) and `hand` (free joint) with children `finger_left`, `finger_right`
    (slide joints `left`, `right`). Gripper geoms have contype 2 / conaffinity 1: they touch the
    object and the table (contype 1) but not each other.
    """
    geom = (f'contype="2" conaffinity="1" condim="4" friction="{friction:g} {torsional:g} 0.0001"')
    fingers = []
    for side, sign in (("left", 1.0), ("right", -1.0)):
        centre, half = BOXES[f"finger_{side}"]
        fingers.append(
            f'<body name="finger_{side}" gravcomp="1" pos="{_vec(centre)}">'
            f'<inertial pos="0 0 0" mass="{FINGER_MASS}" diaginertia="1e-5 1e-5 1e-5"/>'
            f'<joint name="{side}" type="slide" axis="0 {-sign:g} 0" range="0 {FINGER_TRAVEL}"'
            f' damping="1" armature="0.01"/>'
            f'<geom name="finger_{side}" type="box" size="{_vec(half)}" {geom}/></body>')
    palm, wrist = BOXES["palm"], BOXES["wrist"]
    bodies = (
        '<body name="target" mocap="true"/>'
        '<body name="hand" gravcomp="1"><freejoint name="hand"/>'
        f'<inertial pos="-0.05 0 0" mass="{HAND_MASS}" diaginertia="5e-4 5e-4 5e-4"/>'
        f'<geom name="palm" type="box" pos="{_vec(palm[0])}" size="{_vec(palm[1])}" {geom}/>'
        f'<geom name="wrist" type="box" pos="{_vec(wrist[0])}" size="{_vec(wrist[1])}" {geom}/>'
        + "".join(fingers) + "</body>")
    blocks = (
        '<equality><weld body1="hand" body2="target" relpose="0 0 0 1 0 0 0" solref="0.01 1"/>'
        '<joint joint1="left" joint2="right" polycoef="0 1 0 0 0" solref="0.005 1"/></equality>'
        '<tendon><fixed name="travel"><joint joint="left" coef="0.5"/>'
        '<joint joint="right" coef="0.5"/></fixed></tendon>'
        f'<actuator><general name="grip" tendon="travel" ctrlrange="0 {CLOSED_TARGET}"'
        f' forcerange="{-2 * GRIP_FORCE} {2 * GRIP_FORCE}" gainprm="{SERVO_KP}"'
        f' biastype="affine" biasprm="0 {-SERVO_KP} {-SERVO_KV}"/></actuator>')
    return bodies, blocks


def check_poses(poses, name: str = "poses", tol: float = 1e-4) -> np.ndarray:
    """Checks grasp poses: [G, 4, 4] (or one [4, 4]) finite rigid transforms -> [G, 4, 4] float64.

    Raises:
      ValueError: naming `name`, on a wrong shape, a NaN / inf, a rotation that is not orthonormal
        with determinant +1 (within `tol`), or a last row other than [0, 0, 0, 1].
    """
    poses = np.asarray(poses, np.float64)
    if poses.shape == (4, 4):
        poses = poses[None]
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"{name}: expected shape [G, 4, 4], got {list(poses.shape)}")
    bad = ~np.isfinite(poses).all((1, 2))
    if bad.any():
        raise ValueError(f"{name}: grasp {int(np.argmax(bad))} has a NaN or inf entry")
    rot = poses[:, :3, :3]
    ortho = np.abs(np.einsum("gji,gjk->gik", rot, rot) - np.eye(3)).max((1, 2))
    det = np.linalg.det(rot)
    last = np.abs(poses[:, 3] - [0, 0, 0, 1]).max(1)
    bad = (ortho > tol) | (np.abs(det - 1) > tol) | (last > tol)
    if bad.any():
        g = int(np.argmax(bad))
        raise ValueError(f"{name}: grasp {g} is not a rigid transform (|R^T R - I| = "
                         f"{ortho[g]:.2g}, det R = {det[g]:.4g}, last row {poses[g, 3].tolist()}); "
                         f"expected a rotation with det +1 and last row [0, 0, 0, 1]")
    return poses


def check_widths(widths, count: int, name: str = "widths") -> np.ndarray:
    """Checks pre-grasp openings [G] in [0, MAX_OPENING] metres -> [G] float64."""
    widths = np.asarray(widths, np.float64).reshape(-1)
    if widths.shape != (count,):
        raise ValueError(f"{name}: expected shape [{count}], got {list(widths.shape)}")
    if not np.isfinite(widths).all():
        raise ValueError(f"{name}: expected finite widths, got a NaN or inf")
    if (widths < 0).any() or (widths > MAX_OPENING + 1e-9).any():
        worst = float(widths[np.argmax(np.abs(widths - MAX_OPENING / 2))])
        raise ValueError(f"{name}: expected widths in [0, {MAX_OPENING}] m (the gripper's "
                         f"opening), got {worst:.4g}")
    return widths


def opening_travel(widths: np.ndarray) -> np.ndarray:
    """Finger travel [G] that leaves an opening of `widths` [G] metres between the inner faces."""
    return (MAX_OPENING - np.asarray(widths, np.float64)) / 2
