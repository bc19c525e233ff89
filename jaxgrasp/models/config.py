"""Typed, JSON round-trippable model configurations and the presets `paper`, `small`, `tiny`.

A `ModelConfig` is saved beside every checkpoint (`to_dict` -> JSON -> `from_dict`). Radii are in
the normalised frame: both models centre the cloud on its valid-point mean and scale it by
1 / max radius before the encoder, as GCNGrasp-v1 does (docs/spec.md#4). The presets here are the
one
source of the model sizes; configs/*.py build experiments on them.

Every size is range-checked when a `ModelConfig` is built (by `from_dict`, by `--set`, by a
preset), naming the field (`model.num_points`, `model.sa[1].npoint`, `model.head_mlp[0]`), so that
a config.json asking for an absurd size is refused before anything is allocated.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from jaxgrasp.validation import check_range

ARCHS = ("v2", "v1")
MAX_POINTS = 2**19
"""Most points per cloud a model or data config may ask for (128x the paper's 4096)."""
MAX_WIDTH = 2**14
"""Widest layer a model config may ask for (16x the widest layer of the paper's sizes)."""
MAX_CHUNK = 2**16
"""Most grasps one evaluation chunk (`score_chunk`, `v1_chunk`) may hold."""
MAX_RADIUS = 2.0
"""Largest ball radius in the normalised frame: the cloud lies in the unit ball, so a ball of
radius 2 around any of its points already holds all of them."""


@dataclasses.dataclass(frozen=True)
class SAConfig:
    """One set-abstraction layer; checked by the `ModelConfig` that holds it, so that a message
    names its place (`model.sa[1].npoint`).

    Attributes:
      npoint: centres S (farthest point sampling), or None for group-all.
      radii: one ball radius per scale (normalised frame); () for group-all.
      nsamples: one group size per scale; () for group-all.
      mlps: one shared-MLP width tuple per scale (group-all: one).
    """

    npoint: int | None
    radii: tuple[float, ...]
    nsamples: tuple[int, ...]
    mlps: tuple[tuple[int, ...], ...]

    @property
    def out_features(self) -> int:
        return sum(m[-1] for m in self.mlps)

    @classmethod
    def from_dict(cls, d: dict[str, Any], name: str = "sa") -> SAConfig:
        """Inverse of `dataclasses.asdict` (JSON lists become tuples; values are checked as read).

        Raises:
          ValueError: `d` is not a dict of exactly these fields, naming it as `name`.
        """
        _check_keys(name, d, cls)
        return cls(
            npoint=d["npoint"],
            radii=_tuple(d["radii"]),
            nsamples=_tuple(d["nsamples"]),
            mlps=_tuples(d["mlps"]),
        )


def group_all(*mlp: int) -> SAConfig:
    return SAConfig(None, (), (), (tuple(mlp),))


def _check_widths(name: str, widths, *, empty_ok: bool = True) -> None:
    """Layer widths: a tuple of integers in [1, MAX_WIDTH] (at least one unless `empty_ok`)."""
    if not isinstance(widths, tuple):
        raise ValueError(f"{name}: expected a tuple of layer widths, got {widths!r}")
    if not widths and not empty_ok:
        raise ValueError(f"{name}: expected at least one layer width, got ()")
    for i, width in enumerate(widths):
        check_range(f"{name}[{i}]", width, 1, MAX_WIDTH, integer=True)


def _check_sa(name: str, sa: SAConfig, count: int, *, group_all_ok: bool = True) -> int:
    """Checks one SA layer that samples a level of `count` points; returns its own point count.

    npoint and every group size lie in [1, count] (a layer cannot pick more centres, or group more
    distinct points, than its input holds); radii in (0, MAX_RADIUS]; one entry per scale.
    """
    if not isinstance(sa, SAConfig):
        raise ValueError(f"{name}: expected an SAConfig, got {sa!r}")
    for field in ("radii", "nsamples", "mlps"):
        if not isinstance(getattr(sa, field), tuple):
            raise ValueError(f"{name}.{field}: expected a tuple, got {getattr(sa, field)!r}")
    if sa.npoint is None and not group_all_ok:
        raise ValueError(f"{name}.npoint: expected an integer in [1, {count}], got None "
                         "(group-all)")
    scales = 1 if sa.npoint is None else len(sa.radii)
    if (scales == 0 or len(sa.mlps) != scales
            or len(sa.nsamples) != (0 if sa.npoint is None else scales)
            or (sa.npoint is None and sa.radii)):
        raise ValueError(f"{name}: radii, nsamples and mlps need one entry per scale (group-all: "
                         f"no radius or group size, one MLP), got {sa}")
    if sa.npoint is not None:
        check_range(f"{name}.npoint", sa.npoint, 1, count, integer=True)
    for j, radius in enumerate(sa.radii):
        check_range(f"{name}.radii[{j}]", radius, 0.0, MAX_RADIUS, low_open=True)
    for j, k in enumerate(sa.nsamples):
        check_range(f"{name}.nsamples[{j}]", k, 1, count, integer=True)
    for j, mlp in enumerate(sa.mlps):
        _check_widths(f"{name}.mlps[{j}]", mlp, empty_ok=False)
    return 1 if sa.npoint is None else sa.npoint


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Sizes of GCNGrasp-v1 and v2 (shared encoder, GCN and heads).

    Attributes:
      num_points: N, the object points the data pipeline samples, in [1, MAX_POINTS] (models
        accept any N >= the first SA layer's npoint; this is the size data and benchmarks use).
      sa: the PointNet++ down path (last layer usually group-all); each layer's npoint and group
        sizes are at most the point count of the level it samples.
      embed_mlp: hidden widths after the last SA layer (Dense no bias + BN + ReLU), then a Dense to
        `embedding_dim` (docs/spec.md#4: 1024 -> 512 -> E).
      embedding_dim: E, the node-embedding width (300 for ConceptNet numberbatch vectors).
      gcn_layers: graph-convolution widths (input width is E + 1 for the latent flag).
      gcn_dropout: dropout between GCN layers, in [0, 1).
      dense_points: N', the points X' of v2's decoder output (farthest point sampling of X),
        in [contact_k, num_points].
      fp_mlps: v2 feature-propagation MLPs, one per SA layer; fp_mlps[i] outputs the features of
        level i (level 0 = X', level i = output of sa[i-1]), applied from the coarsest level down.
      contact_k: neighbours per control point in v2's ContactQuery.
      contact_mlp: v2 SA_group shared MLP (C'' = contact_mlp[-1]).
      head_mlp: hidden widths of the logit MLP of both models (docs/spec.md#4: 128-128-128-1 after
        the GCN).
      head_dropout: dropout of the logit MLP, in [0, 1).
      affordance_sa: v2 affordance SA layer over X' (npoint = N'' <= dense_points).
      affordance_mlp: hidden widths of the affordance score MLP.
      score_chunk: v2 eval scores grasps in chunks of this many (bounded memory at large B).
      v1_chunk: v1 eval encodes this many grasps at a time (`nn.scan`), bounding memory.
      arch: 'v2' (GCNGraspV2, the paper's model) or 'v1' (GCNGraspV1, the classifier baseline);
        part of the model config, so that a checkpoint of one never restores into the other.
    Every width is an integer in [1, MAX_WIDTH], every chunk in [1, MAX_CHUNK].

    Raises:
      ValueError: a size out of range or of the wrong type, naming the field.
    """

    num_points: int
    sa: tuple[SAConfig, ...]
    embed_mlp: tuple[int, ...]
    embedding_dim: int
    gcn_layers: tuple[int, ...]
    gcn_dropout: float
    dense_points: int
    fp_mlps: tuple[tuple[int, ...], ...]
    contact_k: int
    contact_mlp: tuple[int, ...]
    head_mlp: tuple[int, ...]
    head_dropout: float
    affordance_sa: SAConfig
    affordance_mlp: tuple[int, ...]
    score_chunk: int
    v1_chunk: int
    arch: str = "v2"

    def __post_init__(self):
        if self.arch not in ARCHS:
            raise ValueError(f"model.arch: expected one of {ARCHS}, got {self.arch!r}")
        check_range("model.num_points", self.num_points, 1, MAX_POINTS, integer=True)
        if not isinstance(self.sa, tuple) or not self.sa:
            raise ValueError(f"model.sa: expected a tuple of at least one SAConfig, "
                             f"got {self.sa!r}")
        count = _check_sa("model.sa[0]", self.sa[0], self.num_points, group_all_ok=False)
        for i, sa in enumerate(self.sa[1:], start=1):
            count = _check_sa(f"model.sa[{i}]", sa, count)
        _check_widths("model.embed_mlp", self.embed_mlp)
        check_range("model.embedding_dim", self.embedding_dim, 1, MAX_WIDTH, integer=True)
        _check_widths("model.gcn_layers", self.gcn_layers, empty_ok=False)
        check_range("model.gcn_dropout", self.gcn_dropout, 0.0, 1.0, high_open=True)
        check_range("model.dense_points", self.dense_points, 1, self.num_points, integer=True)
        if not isinstance(self.fp_mlps, tuple) or len(self.fp_mlps) != len(self.sa):
            raise ValueError(f"model.fp_mlps: expected one MLP per SA layer ({len(self.sa)}), "
                             f"got {self.fp_mlps!r}")
        for i, mlp in enumerate(self.fp_mlps):
            _check_widths(f"model.fp_mlps[{i}]", mlp, empty_ok=False)
        check_range("model.contact_k", self.contact_k, 1, self.dense_points, integer=True)
        _check_widths("model.contact_mlp", self.contact_mlp, empty_ok=False)
        _check_widths("model.head_mlp", self.head_mlp)
        check_range("model.head_dropout", self.head_dropout, 0.0, 1.0, high_open=True)
        _check_sa("model.affordance_sa", self.affordance_sa, self.dense_points, group_all_ok=False)
        _check_widths("model.affordance_mlp", self.affordance_mlp)
        check_range("model.score_chunk", self.score_chunk, 1, MAX_CHUNK, integer=True)
        check_range("model.v1_chunk", self.v1_chunk, 1, MAX_CHUNK, integer=True)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (lists and numbers only), JSON-serialisable."""
        return json_ready(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        """Inverse of `to_dict` (JSON lists become tuples; a dict without `arch` is 'v2').

        Values are taken as read, not cast: a float where an integer belongs (`"num_points": 2e9`)
        is refused by the range checks, naming the field.

        Raises:
          ValueError: a missing or unknown key, a value of the wrong type or out of range, naming
            the field (`model.sa[1].mlps`).
        """
        _check_keys("model", d, cls)
        for key in ("sa", "fp_mlps"):
            if not isinstance(d[key], list):
                raise ValueError(f"model.{key}: expected a list, got {d[key]!r}")
        return cls(
            num_points=d["num_points"],
            sa=tuple(SAConfig.from_dict(s, f"model.sa[{i}]") for i, s in enumerate(d["sa"])),
            embed_mlp=_tuple(d["embed_mlp"]),
            embedding_dim=d["embedding_dim"],
            gcn_layers=_tuple(d["gcn_layers"]),
            gcn_dropout=d["gcn_dropout"],
            dense_points=d["dense_points"],
            fp_mlps=_tuples(d["fp_mlps"]),
            contact_k=d["contact_k"],
            contact_mlp=_tuple(d["contact_mlp"]),
            head_mlp=_tuple(d["head_mlp"]),
            head_dropout=d["head_dropout"],
            affordance_sa=SAConfig.from_dict(d["affordance_sa"], "model.affordance_sa"),
            affordance_mlp=_tuple(d["affordance_mlp"]),
            score_chunk=d["score_chunk"],
            v1_chunk=d["v1_chunk"],
            arch=str(d.get("arch", "v2")),
        )

    def replace(self, **changes) -> ModelConfig:
        return dataclasses.replace(self, **changes)


def _tuple(value):
    """A JSON list as a tuple; anything else as it is (for the checks to name)."""
    return tuple(value) if isinstance(value, list) else value


def _tuples(value):
    """A JSON list of lists as a tuple of tuples; anything else as it is (for the checks)."""
    return tuple(_tuple(v) for v in value) if isinstance(value, list) else value


def _check_keys(name: str, d, cls) -> None:
    """`d` is a dict holding every field of `cls` without a default, and no other key."""
    fields = dataclasses.fields(cls)
    required = [f.name for f in fields if f.default is dataclasses.MISSING]
    if not isinstance(d, dict):
        raise ValueError(f"{name}: expected an object with keys {required}, got {d!r:.100}")
    if missing := [k for k in required if k not in d]:
        raise ValueError(f"{name}: missing key(s) {missing}")
    if unknown := sorted(set(d) - {f.name for f in fields}):
        raise ValueError(f"{name}: unknown key(s) {unknown}; expected {[f.name for f in fields]}")


def json_ready(value):
    """Tuples -> lists, recursively."""
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    return value


def paper_config() -> ModelConfig:
    """docs/spec.md#4 encoder (v1's PointNet++ MSG), 4096 points, E = 300, 6 GCN layers of 128."""
    return ModelConfig(
        num_points=4096,
        sa=(
            SAConfig(512, (0.1, 0.2, 0.4), (16, 32, 128),
                     ((32, 32, 64), (64, 64, 128), (64, 96, 128))),
            SAConfig(128, (0.2, 0.4, 0.8), (32, 64, 128),
                     ((64, 64, 128), (128, 128, 256), (128, 128, 256))),
            group_all(256, 512, 1024),
        ),
        embed_mlp=(512,),
        embedding_dim=300,
        gcn_layers=(128,) * 6,
        gcn_dropout=0.2,
        dense_points=1024,
        fp_mlps=((128, 128), (256, 128), (256, 256)),
        contact_k=16,
        contact_mlp=(64, 64),
        head_mlp=(128, 128),
        head_dropout=0.2,
        affordance_sa=SAConfig(128, (0.2,), (32,), ((128, 128),)),
        affordance_mlp=(64,),
        score_chunk=128,
        v1_chunk=8,
    )


def small_config() -> ModelConfig:
    """The shipped model's sizes: 1024 points, single-scale SA, small widths, for CPU training."""
    return ModelConfig(
        num_points=1024,
        sa=(
            SAConfig(256, (0.2,), (32,), ((32, 32, 64),)),
            SAConfig(64, (0.4,), (32,), ((64, 64, 128),)),
            group_all(128, 256),
        ),
        embed_mlp=(128,),
        embedding_dim=64,
        gcn_layers=(64,) * 3,
        gcn_dropout=0.2,
        dense_points=256,
        fp_mlps=((64, 64), (128, 64), (128, 128)),
        contact_k=16,
        contact_mlp=(32, 32),
        head_mlp=(64,),
        head_dropout=0.2,
        affordance_sa=SAConfig(64, (0.3,), (16,), ((32, 32),)),
        affordance_mlp=(32,),
        score_chunk=128,
        v1_chunk=16,
    )


def tiny_config() -> ModelConfig:
    """128 points and very small widths, for tests and CI."""
    return ModelConfig(
        num_points=128,
        sa=(SAConfig(32, (0.3, 0.6), (8, 8), ((8,), (8, 16))), group_all(16, 32)),
        embed_mlp=(16,),
        embedding_dim=8,
        gcn_layers=(16, 16),
        gcn_dropout=0.2,
        dense_points=64,
        fp_mlps=((16,), (16,)),
        contact_k=4,
        contact_mlp=(8,),
        head_mlp=(16,),
        head_dropout=0.2,
        affordance_sa=SAConfig(16, (0.4,), (8,), ((8,),)),
        affordance_mlp=(8,),
        score_chunk=4,
        v1_chunk=2,
    )

