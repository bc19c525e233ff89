"""The grasp-execution protocol (docs/spec.md#12): open at the pose, close, lift, tug.

Timeline at `Physics.timestep` (defaults: 2 ms, 600 steps, 1.2 s):

    [0, close_s)           the servo's target ramps from the pre-grasp opening to closed over
                           `close_ramp_s`, then holds; the hand stays at the pose; the object
                           is weightless (an upward force of its weight at its centre of mass,
                           ramped out over the last `release_s`): the world rests objects with
                           their lowest point on the table, and some of those poses do not stand
                           (a spoon on its bowl tips onto its handle before the fingers close)
    [close_s, +lift_s)     the hand rises `lift_height` (10 cm) along world +z, minimum-jerk
    [.., +hold_s)          the hand holds still
    6 x tug_s              a force of `tug_g` times the object's weight pulls its centre of mass
                           along world +z, -z, +x, -x, +y, -y in turn, each with raised-cosine
                           ramps over the first and last quarter of its window (GraspDataGen's tug
                           test, on all six axis directions)

A grasp whose hand, at the pose and open, already penetrates the object or the table by more than
`max_penetration` (1 mm) is a COLLISION and is not simulated. Of the others, a run that goes
unstable (a NaN state, MuJoCo's automatic reset, the object faster than `max_speed`, the hand torn
more than 5 cm from its mocap target) is UNSTABLE; one that ends without both fingers touching the
object is DROPPED; one whose object slid more than `max_slip` (2 cm, at the grasp centre) or
turned more than `max_slip_angle` (20 deg) relative to the hand between the end of closing and the
end is SLIPPED; the rest are HELD (success).
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = [
    "COLLISION",
    "DROPPED",
    "HELD",
    "OUTCOME_NAMES",
    "SLIPPED",
    "TUG_DIRECTIONS",
    "UNSTABLE",
    "Physics",
    "Protocol",
]

HELD, SLIPPED, DROPPED, COLLISION, UNSTABLE = range(5)
OUTCOME_NAMES = ("held", "slipped", "dropped", "collision", "unstable")
TUG_DIRECTIONS = np.array([[0, 0, 1], [0, 0, -1], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]],
                          np.float64)
GRAVITY = 9.81


@dataclasses.dataclass(frozen=True)
class Physics:
    """The simulator's settings (those a calibration sweeps).

    Attributes:
      timestep: seconds per step.
      friction: sliding friction of every contact (MuJoCo takes the larger of the two geoms').
      torsional: torsional friction (m), the pads' resistance to turning about the normal.
      impratio: friction-to-normal impedance ratio (elliptic cones; high values stop creep).
      table_z: height of the table plane in the object's frame.
      contact_timeconst: the contacts' solref time constant (s; damping ratio 1). MuJoCo scales a
        contact's stiffness by the bodies' effective mass, so at its default (0.02 s) a 15 g spoon
        squeezed by 30 N sinks into the pads and is pressed out; at 0.004 s (twice the timestep)
        a 4 g spoon holds as a 36 g one does. MuJoCo raises it to twice the timestep at
        larger steps.
    """

    timestep: float = 0.002
    friction: float = 1.0
    torsional: float = 0.005
    impratio: float = 10.0
    table_z: float = 0.0
    contact_timeconst: float = 0.004


@dataclasses.dataclass(frozen=True)
class Protocol:
    """Timing and thresholds of the protocol (seconds, metres, radians)."""

    close_s: float = 0.2
    close_ramp_s: float = 0.12
    release_s: float = 0.05
    lift_s: float = 0.35
    lift_height: float = 0.10
    hold_s: float = 0.05
    tug_s: float = 0.1
    tug_g: float = 1.0
    max_penetration: float = 0.001
    max_slip: float = 0.02
    max_slip_angle: float = float(np.deg2rad(20.0))
    max_speed: float = 5.0

    def steps(self, timestep: float) -> tuple[int, int]:
        """(steps to the end of closing, total steps) at `timestep`."""
        close = int(round(self.close_s / timestep))
        total = self.close_s + self.lift_s + self.hold_s + len(TUG_DIRECTIONS) * self.tug_s
        return close, int(round(total / timestep))

    def schedule(self, timestep: float, start_travel: np.ndarray, closed_travel: float,
                 mass: float):
        """The open-loop inputs of every step, applied before that step.

        Args:
          start_travel: [G] the fingers' pre-grasp travel.
          closed_travel: the servo's closing target.
          mass: the object's mass (kg), which scales the tug force.

        Returns:
          target [G, T] servo target, lift [T] hand height above the pose, force [T, 3] world
          force on the object's centre of mass (the support while closing, then the tugs).
        """
        _, total = self.steps(timestep)
        t = np.arange(total) * timestep
        ramp = np.clip(t / self.close_ramp_s, 0.0, 1.0)
        target = start_travel[:, None] + (closed_travel - start_travel[:, None]) * ramp[None]
        u = np.clip((t - self.close_s) / self.lift_s, 0.0, 1.0)
        lift = self.lift_height * u ** 3 * (10 - 15 * u + 6 * u ** 2)
        tug_start = self.close_s + self.lift_s + self.hold_s
        k = np.floor((t - tug_start) / self.tug_s).astype(int)
        active = (k >= 0) & (k < len(TUG_DIRECTIONS))
        phase = np.where(active, (t - tug_start) / self.tug_s - k, 0.0)
        edge = np.clip(np.minimum(phase, 1 - phase) / 0.25, 0.0, 1.0)
        envelope = np.where(active, 0.5 - 0.5 * np.cos(np.pi * edge), 0.0)
        force = (self.tug_g * mass * GRAVITY * envelope)[:, None] * \
            TUG_DIRECTIONS[np.clip(k, 0, len(TUG_DIRECTIONS) - 1)]
        support = np.clip((self.close_s - t) / self.release_s, 0.0, 1.0)
        force[:, 2] += mass * GRAVITY * support
        return target, lift, force


def quat_to_matrix(quat: np.ndarray) -> np.ndarray:
    """MuJoCo quaternions (w, x, y, z) [..., 4] -> rotation matrices [..., 3, 3]."""
    q = quat / np.linalg.norm(quat, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def matrix_to_quat(rot: np.ndarray) -> np.ndarray:
    """Rotation matrices [G, 3, 3] -> unit quaternions (w, x, y, z) [G, 4], w >= 0."""
    r = rot
    trace = r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2]
    cand = np.stack([
        np.stack([1 + trace, r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0],
                  r[:, 1, 0] - r[:, 0, 1]], -1),
        np.stack([r[:, 2, 1] - r[:, 1, 2], 1 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2],
                  r[:, 0, 1] + r[:, 1, 0], r[:, 0, 2] + r[:, 2, 0]], -1),
        np.stack([r[:, 0, 2] - r[:, 2, 0], r[:, 0, 1] + r[:, 1, 0],
                  1 - r[:, 0, 0] + r[:, 1, 1] - r[:, 2, 2], r[:, 1, 2] + r[:, 2, 1]], -1),
        np.stack([r[:, 1, 0] - r[:, 0, 1], r[:, 0, 2] + r[:, 2, 0], r[:, 1, 2] + r[:, 2, 1],
                  1 - r[:, 0, 0] - r[:, 1, 1] + r[:, 2, 2]], -1),
    ], 1)
    # The candidate with the largest diagonal term is the well-conditioned one.
    best = np.argmax(np.stack([trace, r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]], -1), -1)
    q = cand[np.arange(len(r)), best]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q * np.where(q[:, :1] < 0, -1.0, 1.0)


def slip(hand_pos, hand_quat, obj_pos, obj_quat, ref: int, end: int):
    """The object's motion relative to the hand from step `ref` to step `end`.

    The translation is that of the object point at the grasp centre (the hand's origin) at
    `ref`, in the hand frame: sliding between the pads. Turning about the pads shows in the angle.

    Args:
      hand_pos, obj_pos: [G, T, 3]; hand_quat, obj_quat: [G, T, 4] (w, x, y, z).

    Returns:
      (translation [G] m, rotation angle [G] rad).
    """
    rh0, ro0 = quat_to_matrix(hand_quat[:, ref]), quat_to_matrix(obj_quat[:, ref])
    rh1, ro1 = quat_to_matrix(hand_quat[:, end]), quat_to_matrix(obj_quat[:, end])
    centre = np.einsum("gji,gj->gi", ro0, hand_pos[:, ref] - obj_pos[:, ref])
    moved = obj_pos[:, end] + np.einsum("gij,gj->gi", ro1, centre) - hand_pos[:, end]
    rel0 = np.einsum("gji,gjk->gik", rh0, ro0)
    rel1 = np.einsum("gji,gjk->gik", rh1, ro1)
    cos = (np.einsum("gij,gij->g", rel0, rel1) - 1) / 2
    return np.linalg.norm(moved, axis=-1), np.arccos(np.clip(cos, -1.0, 1.0))
