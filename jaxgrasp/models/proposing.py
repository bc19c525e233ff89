"""Grasp proposals from a point cloud: `propose_grasps`, and the shipped proposal model.

    net, variables, config = load_proposal_model()            # the shipped model
    props = propose_grasps(net, variables, cloud, key=jax.random.PRNGKey(0), count=128)
    props.poses[props.mask]                                    # [K', 4, 4], best first

The cloud (the segmented object's observed points, metres, any frame) is cut to the model's
`num_points` by a random subset drawn from `key`, on the host, so one compile serves every cloud
size; the network predicts a grasp at each of its S FPS points; `select_proposals` keeps `count`
of them as Contact-GraspNet does: farthest point sampling over the contacts whose success
probability reaches `min_score`, then the rest by score. The result is sorted by score.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp import gripper, ops, validation
from jaxgrasp.models.proposer import CONTACT_DEPTH, ProposalConfig, ProposalNet, grasp_poses

__all__ = [
    "DEFAULT_PROPOSAL_DIR",
    "MAX_CLOUD_EXTENT",
    "MIN_CLOUD_POINTS",
    "EXECUTION_OPENING",
    "Proposals",
    "load_proposal_model",
    "GRIPPER_REACH",
    "cloud_collisions",
    "obstacle_collisions",
    "opening_widths",
    "propose_grasps",
    "propose_unchecked",
    "save_proposal_model",
    "select_proposals",
]

DEFAULT_PROPOSAL_DIR = Path(__file__).resolve().parent.parent / "assets" / "models" / "proposals"
#: Fewer valid points than this is too sparse a cloud to propose on.
MIN_CLOUD_POINTS = 32
#: A segmented object wider than this (bounding-box diagonal, m) is taken for millimetres.
MAX_CLOUD_EXTENT = 5.0
#: A proposal is executed from the gripper's full opening (it opens, moves in, then closes), so
#: an error of the predicted width only shifts where the fingers start.
EXECUTION_OPENING = float(gripper.MAX_OPENING)
#: Clearance (m) around the gripper's boxes within which an observed point counts as a collision.
CLOUD_CLEARANCE = 0.003
#: Observed points the closing region must hold for a proposal to close on something.
MIN_POINTS_BETWEEN = 3
#: The gripper's boxes in its frame (x, y, z lower and upper bounds; y of the fingers is set by the
#: opening): the fingers' thickness, as `jaxgrasp.world.grasps`' collision model has it.
FINGER_THICKNESS = 0.01
#: Default success probability above which contacts are spread by FPS before filling by score.
MIN_SCORE = 0.3


class Proposals(NamedTuple):
    """K proposed grasps, best first.

    Attributes:
      poses: [K, 4, 4] float32 gripper poses in the cloud's frame (`jaxgrasp.gripper`).
      widths: [K] float32 predicted contact distances (m); `opening_widths` gives the opening.
      scores: [K] float32 success probabilities (0 where the observed points rule it out).
      contacts: [K, 3] float32 the +y finger's contact (an observed point).
      mask: [K] bool, False for slots the cloud could not fill.
    """

    poses: jax.Array
    widths: jax.Array
    scores: jax.Array
    contacts: jax.Array
    mask: jax.Array


def opening_widths(widths) -> jax.Array:
    """The opening a proposal is executed with: `EXECUTION_OPENING` for every one. [K] -> [K]."""
    return jnp.full(jnp.shape(widths), EXECUTION_OPENING, jnp.float32)


def _gripper_boxes(local: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Gripper-frame points [..., 3] at the execution opening -> (in the hand [...] bool: within
    `CLOUD_CLEARANCE` of a finger, the palm or the wrist; between [...] bool: in the closing
    region between the fingers)."""
    x, y, z = local[..., 0], local[..., 1], local[..., 2]
    c, half = CLOUD_CLEARANCE, EXECUTION_OPENING / 2
    ay, az = jnp.abs(y), jnp.abs(z)
    finger = (jnp.abs(x) <= 0.03 + c) & (az <= 0.01 + c) & (ay >= half - c) \
        & (ay <= half + FINGER_THICKNESS + c)
    palm = ((x >= -0.04 - c) & (x <= -0.03 + c) & (ay <= half + FINGER_THICKNESS + c)
            & (az <= 0.01 + c))
    wrist = (x >= -0.10) & (x < -0.04) & (ay <= 0.01 + c) & (az <= 0.01 + c)
    between = (jnp.abs(x) <= 0.03) & (az <= 0.01) & (ay < half - c)
    return finger | palm | wrist, between


#: Every point `_gripper_boxes` can flag lies within this distance (m) of the grasp's origin.
GRIPPER_REACH = 0.12


def cloud_collisions(poses: jax.Array, points: jax.Array, mask: jax.Array,
                     table_z: float | jax.Array | None = None) -> jax.Array:
    """Which grasps [S, 4, 4] the observed points [N, 3] (mask [N]) rule out: [S] bool.

    A grasp is ruled out when, at the execution opening, an observed point lies within
    `CLOUD_CLEARANCE` of a finger (x in [-0.03, 0.03], 2 cm high), of the palm (x in [-0.04,
    -0.03]) or of the wrist (x in [-0.10, -0.04], 2 cm square); when fewer than
    `MIN_POINTS_BETWEEN` points lie between the fingers (nothing to close on); or, with
    `table_z`, when a corner of the open gripper lies below the table. Only what was observed
    can be checked: an unseen part may still be in the way. Pure, jit- and vmap-safe.
    """
    rot, trans = poses[:, :3, :3], poses[:, :3, 3]
    local = jnp.einsum("sji,snj->sni", rot, points[None] - trans[:, None])
    hand, between = _gripper_boxes(local)
    hits = jnp.sum(hand & mask[None], axis=1)
    inside = jnp.sum(between & mask[None], axis=1)
    ruled_out = (hits > 0) | (inside < MIN_POINTS_BETWEEN)
    if table_z is not None:
        half = EXECUTION_OPENING / 2
        corners = jnp.array([[sx * 0.03, sy * (half + FINGER_THICKNESS), sz * 0.01]
                             for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
                            + [[-0.10, 0.0, 0.0]])
        lowest = jnp.min(jnp.einsum("sij,cj->sci", rot, corners)[..., 2], axis=1) + trans[:, 2]
        ruled_out = ruled_out | (lowest < table_z)
    return ruled_out


def obstacle_collisions(poses: jax.Array, points: jax.Array, mask: jax.Array) -> jax.Array:
    """Which grasps [S, 4, 4] other objects' points rule out: [S] bool.

    `points` [S, N, 3] (mask [S, N]) are the scene's points besides the object's, per grasp (all
    of them, or those within `GRIPPER_REACH` of its origin). A grasp is ruled out when one lies
    within `CLOUD_CLEARANCE` of its fingers, palm or wrist at the execution opening (the boxes of
    `cloud_collisions`), or between its fingers (closing would take it too). Pure, jit- and
    vmap-safe.
    """
    rot, trans = poses[:, :3, :3], poses[:, :3, 3]
    local = jnp.einsum("sji,snj->sni", rot, points - trans[:, None])
    hand, between = _gripper_boxes(local)
    return jnp.any((hand | between) & mask, axis=1)


def select_proposals(points: jax.Array, scores: jax.Array, mask: jax.Array, count: int,
                     min_score: float | jax.Array = MIN_SCORE):
    """Contact-GraspNet's selection of `count` of S predictions.

    Farthest point sampling over the valid contacts scoring >= `min_score` picks up to `count`;
    the remaining slots take the other valid predictions in descending score. Pure, jit- and
    vmap-safe.

    Args:
      points: [S, 3] contacts; scores: [S] probabilities; mask: [S] bool; count: static int.

    Returns:
      (index [count] int32 sorted by descending score, valid [count] bool): slot i is valid when
      i < the number of valid predictions.
    """
    above = mask & (scores >= min_score)
    n_above = jnp.minimum(jnp.sum(above), count)
    spread = ops.farthest_point_sampling_unchecked(points, count, above, jnp.argmax(above))
    chosen = jnp.zeros(scores.shape, jnp.int32).at[spread].max(
        (jnp.arange(count) < n_above).astype(jnp.int32)) > 0
    rest = jnp.argsort(-jnp.where(mask & ~chosen, scores, -jnp.inf), stable=True)[:count]
    slot = jnp.arange(count)
    index = jnp.where(slot < n_above, spread, rest[jnp.maximum(slot - n_above, 0)])
    valid = slot < jnp.minimum(jnp.sum(mask), count)
    order = jnp.argsort(-jnp.where(valid, scores[index], -jnp.inf), stable=True)
    return index[order].astype(jnp.int32), valid[order]


def propose_unchecked(model: ProposalNet, variables, points: jax.Array, mask: jax.Array,
                      count: int, min_score: float | jax.Array = MIN_SCORE,
                      table_z: float | jax.Array | None = None,
                      depth: float | jax.Array = CONTACT_DEPTH) -> Proposals:
    """`propose_grasps` on one cut cloud, without checks: points [N, 3], mask [N] with
    N = `model.config.num_points`. Pure, jit- and vmap-safe."""
    out = model.apply(variables, points[None], mask[None], train=False)
    out = jax.tree.map(lambda x: x[0], out)
    poses = grasp_poses(out.points, out.baseline, out.approach, out.widths, depth)
    free = ~cloud_collisions(poses, points, mask, table_z)
    probs = jax.nn.sigmoid(out.logits) * free
    index, valid = select_proposals(out.points, probs, out.mask, count, min_score)
    return Proposals(poses[index], out.widths[index], jnp.where(valid, probs[index], 0.0),
                     out.points[index], valid)


@functools.partial(jax.jit, static_argnames=("model", "count", "with_table"))
def _propose(model, variables, points, mask, count, min_score, table_z, with_table, depth):
    return propose_unchecked(model, variables, points, mask, count, min_score,
                             table_z if with_table else None, depth)


def cut_cloud(cloud: np.ndarray, size: int, key: jax.Array) -> tuple[np.ndarray, np.ndarray]:
    """A random subset of at most `size` of the points [P, 3], zero-padded: ([size, 3], [size])."""
    seed = np.asarray(jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key)
                      else key).astype(np.uint32).ravel()
    idx = np.random.default_rng(seed).permutation(len(cloud))[:size]
    out = np.zeros((size, 3), np.float32)
    out[:len(idx)] = cloud[idx]
    return out, np.arange(size) < len(idx)


def check_cloud(name: str, cloud, mask=None) -> np.ndarray:
    """The valid points [P', 3] float32 of a cloud [P, 3] (and optional mask [P]), checked.

    Raises:
      ValueError naming `name`: not [P, 3], NaN/inf, fewer than `MIN_CLOUD_POINTS` points, or an
      extent over `MAX_CLOUD_EXTENT` (a cloud in millimetres).
    """
    cloud = np.asarray(validation.check_array(name, cloud, (None, 3)))
    if mask is not None:
        mask = np.asarray(validation.check_array("mask", mask, (cloud.shape[0],), kind="bool"))
        cloud = cloud[mask]
    bad = ~np.isfinite(cloud).all(1)
    if bad.any():
        raise ValueError(f"{name}: {int(bad.sum())} of {len(cloud)} points are NaN or inf")
    if len(cloud) < MIN_CLOUD_POINTS:
        raise ValueError(f"{name}: {len(cloud)} valid points, too sparse to propose grasps on "
                         f"(expected at least {MIN_CLOUD_POINTS})")
    extent = float(np.linalg.norm(cloud.max(0) - cloud.min(0)))
    if extent > MAX_CLOUD_EXTENT:
        raise ValueError(f"{name}: the cloud is {extent:.1f} m across, expected one object in "
                         f"metres (at most {MAX_CLOUD_EXTENT} m); millimetres? divide by 1000")
    return cloud.astype(np.float32)


def propose_grasps(model: ProposalNet, variables, cloud, mask=None, *, count: int = 128,
                   key: jax.Array, min_score: float = MIN_SCORE,
                   table_z: float | None = None, depth: float = CONTACT_DEPTH) -> Proposals:
    """Proposes `count` grasps on a segmented object's observed points.

    Args:
      model, variables: as `load_proposal_model` returns them.
      cloud: [P, 3] float points in metres (any frame; the poses come back in it).
      mask: optional [P] bool, True = real point.
      count: proposals K, 1 <= K <= the model's S predictions (static: one compile per K).
      key: a PRNG key, for the subset of a cloud larger than the model's `num_points`.
      min_score: success probability above which contacts are spread before filling by score.
      table_z: the table's height in the cloud's frame, if known: grasps reaching below it are
        ruled out.

    Every prediction is first checked against the observed points (`cloud_collisions`); a
    ruled-out one scores 0, so it is proposed only after every other.

    Returns:
      `Proposals`, sorted by score; `mask` is False for slots the cloud could not fill.

    Raises:
      ValueError: naming the argument (see `check_cloud`; `count` out of range).
    """
    config: ProposalConfig = model.config
    count = validation.check_positive_int("count", count, config.num_predictions)
    validation.check_range("min_score", min_score, 0.0, 1.0)
    if table_z is not None:
        validation.check_range("table_z", table_z, -MAX_CLOUD_EXTENT, MAX_CLOUD_EXTENT)
    points = check_cloud("cloud", cloud, mask)
    cut, cut_mask = cut_cloud(points, config.num_points, key)
    validation.check_range("depth", depth, -0.03, 0.03)
    return _propose(model, variables, cut, cut_mask, count, jnp.float32(min_score),
                    jnp.float32(0.0 if table_z is None else table_z), table_z is not None,
                    jnp.float32(depth))


# ---------------------------------------------------------------- model folders


def _template(model: ProposalNet):
    n = model.config.num_points
    return jax.eval_shape(lambda k: model.init(k, jnp.zeros((1, n, 3)), jnp.ones((1, n), bool)),
                          jax.random.PRNGKey(0))


def load_proposal_model(
        directory: str | Path | None = None) -> tuple[ProposalNet, dict, ProposalConfig]:
    """Loads a proposal model folder (default: the shipped one) -> (model, variables, config).

    A folder holds config.json (`{"kind": "proposals", "model": ProposalConfig}`) and
    variables/ (params + batch_stats, orbax).

    Raises:
      FileNotFoundError: no such folder; ValueError: config.json does not read or describe a
      proposal model (naming the file); CheckpointMismatchError / CorruptCheckpointError: the
      weights do not fit the config or do not read.
    """
    from jaxgrasp.files import read_json
    from jaxgrasp.models.loading import VARIABLES, _folder_variables

    directory = Path(directory) if directory is not None else DEFAULT_PROPOSAL_DIR
    if not (directory / "config.json").is_file() or not (directory / VARIABLES).is_dir():
        raise FileNotFoundError(f"{directory}: not a proposal model folder (config.json, "
                                f"{VARIABLES}/)")
    meta = read_json(directory / "config.json")
    if meta.get("kind") != "proposals" or not isinstance(meta.get("model"), dict):
        raise ValueError(f"{directory / 'config.json'}: expected a proposal model "
                         "({'kind': 'proposals', 'model': {...}})")
    try:
        config = ProposalConfig.from_dict(meta["model"])
    except ValueError as err:
        raise ValueError(f"{directory / 'config.json'}: {err}") from None
    model = ProposalNet(config)
    return model, _folder_variables(directory, _template(model)), config


def save_proposal_model(directory: str | Path, config: ProposalConfig, variables: dict,
                        extra: dict[str, Any] | None = None) -> Path:
    """Writes a proposal model folder (config.json, variables/, and `extra` as export.json).
    An existing model folder there is replaced only once the new one is complete."""
    import orbax.checkpoint as ocp

    from jaxgrasp.files import replace_folder

    def fill(folder: Path) -> None:
        (folder / "config.json").write_text(
            json.dumps({"kind": "proposals", "model": config.to_dict()}, indent=1))
        with ocp.StandardCheckpointer() as ckptr:
            ckptr.save((folder / "variables").resolve(),
                       {"params": variables["params"], "batch_stats": variables["batch_stats"]})
        (folder / "export.json").write_text(json.dumps(extra or {}, indent=1))

    return replace_folder(directory, fill)
