"""The grasp-proposal network (the paper's frontend, after Contact-GraspNet; docs/spec.md#11).

A PointNet++ (multi-scale set abstraction, a group-all level, feature propagation back to the
first level's FPS points) reads the segmented object's observed points in metres and predicts,
at each of those S points, a grasp whose contact is the point:

    success logit  [S]      is a valid grasp's contact here?
    baseline       [S, 3]   unit direction from this contact to the other finger's contact
    approach       [S, 3]   unit approach direction, orthogonal to the baseline
    width logits   [S, W]   the contact distance, as W bins over [0, max_width]

`grasp_poses` turns (contact, baseline, approach, width) into this project's gripper convention
(`jaxgrasp.gripper`: approach +x, fingers +-y, origin midway between palm and fingertips): the
observed contact is the +y finger's, so y = -baseline, and it sits `CONTACT_DEPTH` along the
approach axis from the origin (near the fingertips, where Contact-GraspNet puts its contacts).

Unlike GCNGrasp the cloud is only centred (its masked mean), never scaled: widths, radii and the
gripper are metric.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp import gripper, modules, validation
from jaxgrasp.models.config import SAConfig, _check_keys, _check_sa, _check_widths, _tuple, _tuples

__all__ = [
    "CONTACT_DEPTH",
    "ProposalConfig",
    "ProposalNet",
    "ProposalOutput",
    "grasp_poses",
    "orthonormal_heads",
    "proposal_small_config",
    "proposal_tiny_config",
    "width_bin_centres",
]

#: Where the contacts lie along the approach axis in the gripper frame (m). The fingers span
#: x in [-0.03, 0.03]: 0.02 leaves 1 cm of finger beyond the contact.
CONTACT_DEPTH = 0.02


@dataclasses.dataclass(frozen=True)
class ProposalConfig:
    """Sizes of a `ProposalNet` (radii in metres).

    Attributes:
      num_points: N, points of the (cut, padded) input cloud.
      sa: set-abstraction levels; the first one's `npoint` is S, the points predicted at, and the
        last one is group-all.
      fp_mlps: one feature-propagation MLP per level above the first (coarse to fine).
      head_mlp: the shared per-point trunk before the heads.
      width_bins: W, bins of the width head over [0, max_width].
      max_width: the gripper's opening (m).
    """

    num_points: int
    sa: tuple[SAConfig, ...]
    fp_mlps: tuple[tuple[int, ...], ...]
    head_mlp: tuple[int, ...]
    width_bins: int = 10
    max_width: float = float(gripper.MAX_OPENING)

    def __post_init__(self):
        validation.check_range("proposals.num_points", self.num_points, 16, 2**16, integer=True)
        if len(self.sa) < 2 or self.sa[-1].npoint is not None:
            raise ValueError("proposals.sa: expected >= 2 levels, the last one group-all")
        count = self.num_points
        for i, level in enumerate(self.sa):
            count = _check_sa(f"proposals.sa[{i}]", level, count,
                              group_all_ok=i == len(self.sa) - 1)
        if len(self.fp_mlps) != len(self.sa) - 1:
            raise ValueError(f"proposals.fp_mlps: expected {len(self.sa) - 1} MLPs (one per level "
                             f"above the first), got {len(self.fp_mlps)}")
        for i, mlp in enumerate(self.fp_mlps):
            _check_widths(f"proposals.fp_mlps[{i}]", mlp, empty_ok=False)
        _check_widths("proposals.head_mlp", self.head_mlp, empty_ok=False)
        validation.check_range("proposals.width_bins", self.width_bins, 2, 256, integer=True)
        validation.check_range("proposals.max_width", self.max_width, 0.0, 1.0, low_open=True)

    @property
    def num_predictions(self) -> int:
        """S, the points a grasp is predicted at."""
        return self.sa[0].npoint

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ProposalConfig:
        """Inverse of `to_dict` (JSON lists become tuples; values checked as read)."""
        _check_keys("proposals", d, cls)
        return cls(
            num_points=d["num_points"],
            sa=tuple(SAConfig.from_dict(s, f"proposals.sa[{i}]") for i, s in enumerate(d["sa"])),
            fp_mlps=_tuples(d["fp_mlps"]),
            head_mlp=_tuple(d["head_mlp"]),
            width_bins=d.get("width_bins", cls.width_bins),
            max_width=d.get("max_width", cls.max_width),
        )

    def replace(self, **changes) -> ProposalConfig:
        return dataclasses.replace(self, **changes)


def proposal_small_config() -> ProposalConfig:
    """The shipped proposal model: 1024 points in, grasps at 256, sized for CPU training."""
    return ProposalConfig(
        num_points=1024,
        sa=(
            SAConfig(256, (0.015, 0.03, 0.06), (8, 16, 32),
                     ((16, 16, 32), (32, 32, 64), (32, 32, 64))),
            SAConfig(64, (0.05, 0.1), (16, 32), ((64, 64, 128), (64, 64, 128))),
            SAConfig(None, (), (), ((256, 256),)),
        ),
        fp_mlps=((256, 128), (128, 128)),
        head_mlp=(128,),
    )


def proposal_tiny_config() -> ProposalConfig:
    """128 points and tiny widths, for tests and CI."""
    return ProposalConfig(
        num_points=128,
        sa=(SAConfig(32, (0.02, 0.05), (8, 8), ((8,), (8, 16))),
            SAConfig(None, (), (), ((16, 32),))),
        fp_mlps=((16,),),
        head_mlp=(16,),
        width_bins=4,
    )


def width_bin_centres(config: ProposalConfig) -> np.ndarray:
    """[W] float32: the centre of each width bin (m)."""
    edges = np.linspace(0.0, config.max_width, config.width_bins + 1)
    return ((edges[:-1] + edges[1:]) / 2).astype(np.float32)


def _unit(v: jax.Array) -> jax.Array:
    return v / jnp.maximum(jnp.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def orthonormal_heads(raw_baseline: jax.Array, raw_approach: jax.Array):
    """(baseline, approach) [..., 3] units from raw head outputs: the approach made orthogonal to
    the baseline (Gram-Schmidt), as Contact-GraspNet does. Where the raw approach is (nearly)
    parallel to the baseline, the approach is the baseline's cross product with z (with x when
    the baseline is vertical), so that every pose stays a rotation."""
    baseline = _unit(raw_baseline)
    approach = raw_approach - jnp.sum(raw_approach * baseline, -1, keepdims=True) * baseline
    norm = jnp.linalg.norm(approach, axis=-1, keepdims=True)
    vertical = jnp.abs(baseline[..., 2:3]) > 0.9
    axis = jnp.where(vertical, jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 0.0, 1.0]))
    fallback = _unit(jnp.cross(baseline, axis))
    degenerate = norm <= 1e-6 * jnp.maximum(
        jnp.linalg.norm(raw_approach, axis=-1, keepdims=True), 1e-30)
    return baseline, jnp.where(degenerate, fallback, approach / jnp.maximum(norm, 1e-30))


def grasp_poses(contacts: jax.Array, baseline: jax.Array, approach: jax.Array,
                widths: jax.Array, depth: float = CONTACT_DEPTH) -> jax.Array:
    """Gripper poses [..., 4, 4] from contacts [..., 3], unit baselines [..., 3], unit approaches
    [..., 3] (orthogonal to the baselines) and contact distances [...] (m).

    The contact is the +y finger's: rotation columns [approach, -baseline, approach x -baseline];
    the other contact is `contact + width * baseline`; both lie at gripper x = `depth`, so the
    origin is `contact + width / 2 * baseline - depth * approach`.
    """
    y = -baseline
    z = jnp.cross(approach, y)
    rot = jnp.stack([approach, y, z], axis=-1)
    origin = contacts + widths[..., None] / 2 * baseline - depth * approach
    top = jnp.concatenate([rot, origin[..., None]], axis=-1)
    bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0], contacts.dtype),
                              top.shape[:-2] + (1, 4))
    return jnp.concatenate([top, bottom], axis=-2)


class ProposalOutput(NamedTuple):
    """Per-point predictions of a batch of Bt clouds at their S FPS points (input frame).

    Attributes:
      points: [Bt, S, 3] the contacts (the first level's FPS points).
      mask: [Bt, S] bool, False where the cloud had fewer than S points.
      logits: [Bt, S] success logits.
      baseline: [Bt, S, 3] unit.
      approach: [Bt, S, 3] unit, orthogonal to the baseline.
      width_logits: [Bt, S, W].
      widths: [Bt, S] the most likely bin's centre (m).
    """

    points: jax.Array
    mask: jax.Array
    logits: jax.Array
    baseline: jax.Array
    approach: jax.Array
    width_logits: jax.Array
    widths: jax.Array


class ProposalNet(nn.Module):
    """The proposal network. `apply(variables, points [Bt, N, 3], mask [Bt, N], train=False)`
    -> `ProposalOutput`."""

    config: ProposalConfig

    @nn.compact
    def __call__(self, points: jax.Array, mask: jax.Array, train: bool = False) -> ProposalOutput:
        c = self.config
        w = mask[..., None].astype(points.dtype)
        centre = jnp.sum(points * w, 1) / jnp.maximum(jnp.sum(w, 1), 1.0)
        xyz, features, level_mask = points - centre[:, None], None, mask
        levels = []
        for sa in c.sa:
            xyz, features, level_mask = modules.SetAbstraction(
                sa.npoint, sa.radii, sa.nsamples, sa.mlps)(xyz, features, level_mask, train)
            levels.append((xyz, features, level_mask))
        coarse = levels[-1]
        for fine, mlp in zip(reversed(levels[:-1]), c.fp_mlps, strict=True):
            up = modules.FeaturePropagation(mlp)(fine[0], coarse[0], fine[1], coarse[1], fine[2],
                                                 coarse[2], train)
            coarse = (fine[0], up, fine[2])
        xyz, h, pmask = coarse
        h = modules.SharedMLP(c.head_mlp)(h, pmask, train)
        out = nn.Dense(7 + c.width_bins, name="heads")(h)
        baseline, approach = orthonormal_heads(out[..., 1:4], out[..., 4:7])
        width_logits = out[..., 7:]
        widths = jnp.asarray(width_bin_centres(c))[jnp.argmax(width_logits, -1)]
        return ProposalOutput(xyz + centre[:, None], pmask, out[..., 0], baseline, approach,
                              width_logits, widths)
