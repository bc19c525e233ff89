"""The mesh judge: is a grasp (pose, width) on a part-labelled mesh valid, and where does it touch?

One judge for every frontend (the mesh pool, cloud samplers, a proposal network): a grasp is the
gripper pose [4, 4] (docs/spec.md#3 frame: approach +x, fingers +-y, origin midway between palm and
fingertips) and the opening `width` it is executed with, as a proposal network predicts it (about
the object's width at the contacts; a pool grasp is judged at its contact distance, the width its
collision check used).

Rules (all in the gripper frame, the object's solid from its watertight mesh):

- collision: the probe segments of `grasps.mesh_collisions` at that width (each finger's closing
  sweep from fully open to `width / 2 + FINGER_CLEARANCE`, at the fingers' front, middle and back
  and z = +-1 cm, the palm, the wrist) meet the solid, or one goes below the table `table_z`.
- closing lines (Dex-Net's line-of-action contact model, sampled along the pads): the pads are
  sampled at x = `PAD_X` (every 1 mm over [-0.03, 0.03]), z = 0. On each such line a ray leaves
  each finger's inner face, y = +-(width / 2 + FINGER_CLEARANCE), toward the other finger, of length
  `width + 2 * FINGER_CLEARANCE`; the finger's contact on that line is its ray's first hit, and it
  counts only on an entry face (a ray that starts inside the solid, an object wider than the
  opening, has no contact). A line closes when both fingers have a contact on it; it is antipodal
  when `grasps.friction_cone_ok` passes for its two contacts and the hit faces' outward normals
  (coefficient `friction`, cone half-angle atan(friction): 21.8 degrees at 0.4).
- closes: some line closes; antipodal: some line is antipodal; valid = ~collision & antipodal.
- contacts and parts: those of the antipodal line nearest the middle of the antipodal lines (of
  the closing lines where none is antipodal; the lower x on a tie), so the answer does not depend
  on the order a tracer reports rays in. `contact_parts` are the hit faces' `face_part`;
  `centre_parts` the part nearest the pose's origin (`PartMesh.nearest_part`, as
  `grasps.sample_grasps` and the pool label it).

Why lines and not a rigid pad's first touch: a grasp of the pool (and of docs/spec.md#11's rule:
"both closing rays meet the surface") holds along one closing line at an unknown depth s in the
pad; the judge does not know s, so it asks whether some line across the pad holds. A rigid flat
pad instead touches where it first meets the surface (a concave inner wall at the pad's ends); that
stricter rule left 69 % (mug) to 96 % (bottle) of today's pool grasps valid (measured with lines
every 5 mm), because the pool never modelled it; a frontend judged by it could not match the pool
it learns from.

Bad input is a ValueError naming the argument: `poses` not [G, 4, 4], not finite, or not a rigid
transform (rotation orthonormal to 1e-4 with det +1, last row [0, 0, 0, 1]); `widths` not [G],
not finite, <= 0 or above `MAX_OPENING` (by more than 1e-6, float rounding).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxgrasp.world import grasps, render
from jaxgrasp.world.shapes import PartMesh

__all__ = ["PAD_X", "Judgement", "judge_grasps", "judge_task_labels", "task_labels_judged"]

#: Gripper-frame x of the closing lines: the fingers span x in [-0.03, 0.03], sampled every 1 mm
#: (every 5 mm left 82-94 % of the pool's spoon, spatula and kettle grasps valid: their thin or
#: curved parts hold along a narrower band of lines than the spacing).
PAD_X = np.linspace(-0.03, 0.03, 61)
_WIDTH_SLACK = 1e-6
#: A rotation may be off orthonormal by this much (max |R^T R - I|): float32 poses built by a
#: network's Gram-Schmidt carry up to ~1e-4 where its two heads are nearly parallel (0.06 deg).
_RIGID_TOL = 1e-3


@dataclasses.dataclass(frozen=True)
class Judgement:
    """The judge's answer for G grasps.

    Attributes:
      valid: [G] bool ~collision & antipodal (an antipodal grasp closes).
      collision: [G] bool the gripper at its opening meets the object or the table.
      closes: [G] bool on some closing line both fingers touch the surface.
      antipodal: [G] bool some closing line's contacts pass the friction-cone test.
      contacts: [G, 2, 3] float32 the reported line's contacts of finger +y and finger -y; NaN
        where no line closes.
      contact_parts: [G, 2] int32 part of each contact's face (-1 where no line closes).
      centre_parts: [G] int32 part of the surface point nearest the pose's origin.
    """

    valid: np.ndarray
    collision: np.ndarray
    closes: np.ndarray
    antipodal: np.ndarray
    contacts: np.ndarray
    contact_parts: np.ndarray
    centre_parts: np.ndarray

    def __len__(self) -> int:
        return len(self.valid)


def _check_inputs(poses, widths) -> tuple[np.ndarray, np.ndarray]:
    poses = np.asarray(poses, np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"poses: expected shape [G, 4, 4], got {list(poses.shape)}")
    widths = np.asarray(widths, np.float64)
    if widths.shape != (len(poses),):
        raise ValueError(f"widths: expected shape [{len(poses)}] (one per pose), "
                         f"got {list(widths.shape)}")
    if not np.isfinite(poses).all():
        raise ValueError(f"poses: expected finite values, got {int((~np.isfinite(poses)).sum())} "
                         "NaN/inf entries")
    rot = poses[:, :3, :3]
    ortho = np.abs(np.einsum("gki,gkj->gij", rot, rot) - np.eye(3)).max((1, 2), initial=0.0)
    bad = (ortho > _RIGID_TOL) | (np.linalg.det(rot) <= 0) \
        | (np.abs(poses[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(1) > 1e-6)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"poses: expected rigid transforms (orthonormal rotation, det +1, last "
                         f"row [0, 0, 0, 1]), got {int(bad.sum())} that are not, first "
                         f"poses[{i}] = {poses[i].tolist()}")
    if not np.isfinite(widths).all():
        raise ValueError(f"widths: expected finite openings, got "
                         f"{int((~np.isfinite(widths)).sum())} NaN/inf")
    if (widths <= 0).any() or (widths > grasps.MAX_OPENING + _WIDTH_SLACK).any():
        i = int(np.flatnonzero((widths <= 0) | (widths > grasps.MAX_OPENING + _WIDTH_SLACK))[0])
        raise ValueError(f"widths: expected openings in (0, {grasps.MAX_OPENING}] m (the gripper's "
                         f"maximum opening), got widths[{i}] = {widths[i]}")
    return poses, widths


def _closing_lines(obj: PartMesh, poses, widths, use_embree):
    """The fingers' contacts along each closing line x = PAD_X of the pads.

    Returns:
      contacts [G, L, 2, 3] (finger +y, finger -y; meaningful where `hit`), faces [G, L, 2] int64,
      hit [G, L, 2] bool (the finger's ray meets an entry face within the opening), for L pad lines.
    """
    g, p = len(poses), len(PAD_X)
    start = widths / 2 + grasps.FINGER_CLEARANCE
    side = np.array([1.0, -1.0])
    local = np.zeros((g, p, 2, 3))
    local[..., 0] = PAD_X[:, None]
    local[..., 1] = side * start[:, None, None]
    origins = np.einsum("gij,glfj->glfi", poses[:, :3, :3], local) + poses[:, None, None, :3, 3]
    dirs = np.broadcast_to(-side[:, None] * poses[:, None, None, :3, 1], origins.shape)
    t, face = render.first_hits(obj.mesh, origins.reshape(-1, 3), dirs.reshape(-1, 3), use_embree)
    t, face = t.reshape(g, p, 2), face.reshape(g, p, 2)
    # A ray that starts inside the solid (a back face first) has no contact on its line.
    entry = np.sum(obj.mesh.face_normals[np.maximum(face, 0)] * dirs, -1) <= 0
    hit = (face >= 0) & entry & (t <= 2 * start[:, None, None])
    contacts = origins + np.where(hit, t, 0.0)[..., None] * dirs
    return contacts, face, hit


def _middle(lines):
    """[G, L] bool -> [G] index of the marked line nearest the middle of the marked ones (the lower
    x on a tie; 0 where none is marked)."""
    middle = np.sum(np.where(lines, PAD_X, 0.0), -1) / np.maximum(lines.sum(-1), 1)
    return np.argmin(np.where(lines, np.abs(PAD_X - middle[:, None]), np.inf), -1)


def _line_verdicts(obj: PartMesh, poses, widths, friction, use_embree):
    """The closing lines' verdict on each of G grasps: closes [G], antipodal [G], the reported
    line's contacts [G, 2, 3] (NaN where no line closes) and their parts [G, 2] (-1 there)."""
    g = len(poses)
    if g == 0:
        return (np.zeros(0, bool), np.zeros(0, bool), np.zeros((0, 2, 3)),
                np.zeros((0, 2), np.int64))
    contacts, faces, hit = _closing_lines(obj, poses, widths, use_embree)
    closing = hit.all(-1)
    normals = obj.mesh.face_normals[np.maximum(faces, 0)]
    antipodal = closing & grasps.friction_cone_ok(
        contacts.reshape(-1, 2, 3), normals.reshape(-1, 2, 3), friction).reshape(closing.shape)
    # The reported contacts: those of an antipodal line where there is one, else of a closing line.
    pick = _middle(np.where(antipodal.any(1, keepdims=True), antipodal, closing))
    take = (np.arange(g), pick)
    closes = closing.any(1)
    parts = np.where(closes[:, None], obj.face_part[np.maximum(faces[take], 0)], -1)
    return (closes, antipodal.any(1), np.where(closes[:, None, None], contacts[take], np.nan),
            parts)


def judge_grasps(obj: PartMesh, poses, widths, *, table_z: float | None = 0.0,
                 friction: float = grasps.FRICTION, use_embree: bool | None = None) -> Judgement:
    """Judges G grasps on `obj` by the module's rules.

    Args:
      obj: the object, in the frame of the poses (resting on the table z = `table_z`).
      poses: [G, 4, 4] gripper-to-object rigid transforms.
      widths: [G] the opening each grasp is executed with, in (0, MAX_OPENING] metres.
      table_z: the table's height; None for no table.
      friction: the contacts' friction coefficient.
      use_embree: the ray tracer (`jaxgrasp.world.render`; None picks).
    Returns:
      Judgement of the G grasps.
    Raises:
      ValueError: bad `poses` or `widths` (see the module docstring).
    """
    poses, widths = _check_inputs(poses, widths)
    if len(poses) == 0:
        no = np.zeros(0, bool)
        return Judgement(no, no, no, no, np.zeros((0, 2, 3), np.float32),
                         np.zeros((0, 2), np.int32), np.zeros(0, np.int32))
    closes, good, contacts, parts = _line_verdicts(obj, poses, widths, friction, use_embree)
    collision = grasps.mesh_collisions(obj, poses, widths, table_z, use_embree)
    return Judgement(~collision & good, collision, closes, good, contacts.astype(np.float32),
                     parts.astype(np.int32),
                     np.asarray(obj.nearest_part(poses[:, :3, 3]), np.int32).reshape(-1))


def judge_task_labels(obj: PartMesh, poses, widths, allowed, *, table_z: float | None = 0.0,
                      friction: float = grasps.FRICTION,
                      use_embree: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
    """`task_labels_judged(judge_grasps(obj, poses, widths, ...), obj.part_names, allowed)` and
    the verdict's `valid`, [G] int32 and [G] bool, computing only what they need: the closing
    lines of the grasps free of collision, the centre part of the valid ones (the same answer,
    tested).

    Raises:
      ValueError: bad `poses` or `widths` (as `judge_grasps`).
    """
    poses, widths = _check_inputs(poses, widths)
    if len(poses) == 0:
        return np.zeros(0, np.int32), np.zeros(0, bool)
    valid = ~grasps.mesh_collisions(obj, poses, widths, table_z, use_embree)
    free = np.flatnonzero(valid)
    _, good, _, parts = _line_verdicts(obj, poses[free], widths[free], friction, use_embree)
    valid[free] = good
    labels = np.full(len(poses), -1, np.int32)
    held = free[good]
    if len(held):
        labels[held] = grasps.part_labels(parts[good], obj.nearest_part(poses[held, :3, 3]),
                                          obj.part_names, allowed)
    return labels, valid


def task_labels_judged(judgement: Judgement, part_names, allowed) -> np.ndarray:
    """TaskGrasp labels of judged grasps for one task: [G] int32 in {1, 0, -1}.

    `grasps.task_labels`' rule on the judged contact and centre parts (1: both contacts and the
    centre on allowed parts, 0: they straddle allowed and other parts, -1: none is); an invalid
    grasp is -1.
    """
    # task_labels reads only contact_parts and centre_parts, which a Judgement holds.
    return np.where(judgement.valid, grasps.task_labels(judgement, part_names, allowed),
                    -1).astype(np.int32)
