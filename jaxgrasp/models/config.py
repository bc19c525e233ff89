"""Typed, JSON round-trippable model configurations and the presets `paper`, `small`, `tiny`.

A `ModelConfig` is saved beside every checkpoint (`to_dict` -> JSON -> `from_dict`). Radii are in
the normalised frame: both models centre the cloud on its valid-point mean and scale it by
1 / max radius before the encoder, as GCNGrasp-v1 does (SPEC 4).
"""

from __future__ import annotations

import dataclasses
from typing import Any

ARCHS = ("v2", "v1")


@dataclasses.dataclass(frozen=True)
class SAConfig:
    """One set-abstraction layer.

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

    def __post_init__(self):
        scales = 1 if self.npoint is None else len(self.radii)
        if len(self.mlps) != scales or (self.npoint is not None and len(self.nsamples) != scales):
            raise ValueError(f"SAConfig: radii, nsamples and mlps need one entry per scale, got {self}")

    @property
    def out_features(self) -> int:
        return sum(m[-1] for m in self.mlps)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SAConfig:
        return cls(
            npoint=d["npoint"],
            radii=tuple(float(r) for r in d["radii"]),
            nsamples=tuple(int(k) for k in d["nsamples"]),
            mlps=tuple(tuple(int(w) for w in m) for m in d["mlps"]),
        )


def group_all(*mlp: int) -> SAConfig:
    return SAConfig(None, (), (), (tuple(mlp),))


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Sizes of GCNGrasp-v1 and v2 (shared encoder, GCN and heads).

    Attributes:
      num_points: N, the object points the data pipeline samples (models accept any N >= the first
        SA layer's npoint; this is the size data and benchmarks use).
      sa: the PointNet++ down path (last layer usually group-all).
      embed_mlp: hidden widths after the last SA layer (Dense no bias + BN + ReLU), then a Dense to
        `embedding_dim` (SPEC 4: 1024 -> 512 -> E).
      embedding_dim: E, the node-embedding width (300 for ConceptNet numberbatch vectors).
      gcn_layers: graph-convolution widths (input width is E + 1 for the latent flag).
      gcn_dropout: dropout between GCN layers.
      dense_points: N', the points X' of v2's decoder output (farthest point sampling of X).
      fp_mlps: v2 feature-propagation MLPs, one per SA layer; fp_mlps[i] outputs the features of
        level i (level 0 = X', level i = output of sa[i-1]), applied from the coarsest level down.
      contact_k: neighbours per control point in v2's ContactQuery.
      contact_mlp: v2 SA_group shared MLP (C'' = contact_mlp[-1]).
      head_mlp: hidden widths of the logit MLP of both models (SPEC 4: 128-128-128-1 after the GCN).
      head_dropout: dropout of the logit MLP.
      affordance_sa: v2 affordance SA layer (npoint = N'').
      affordance_mlp: hidden widths of the affordance score MLP.
      score_chunk: v2 eval scores grasps in chunks of this many (bounded memory at large B).
      v1_chunk: v1 eval encodes this many grasps at a time (`nn.scan`), bounding memory.
      arch: 'v2' (GCNGraspV2, the paper's model) or 'v1' (GCNGraspV1, the classifier baseline);
        part of the model config, so that a checkpoint of one never restores into the other.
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
        if len(self.fp_mlps) != len(self.sa):
            raise ValueError(f"fp_mlps: expected one MLP per SA layer ({len(self.sa)}), got {len(self.fp_mlps)}")
        if self.sa[0].npoint is None or self.sa[0].npoint > self.num_points:
            raise ValueError(f"sa[0].npoint: expected an int <= num_points={self.num_points}")
        if not self.contact_k <= self.dense_points <= self.num_points:
            raise ValueError("expected contact_k <= dense_points <= num_points")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (lists and numbers only), JSON-serialisable."""
        return json_ready(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        """Inverse of `to_dict` (accepts JSON lists for tuples; a dict without `arch` is 'v2')."""
        ints = lambda xs: tuple(int(x) for x in xs)
        return cls(
            num_points=int(d["num_points"]),
            sa=tuple(SAConfig.from_dict(s) for s in d["sa"]),
            embed_mlp=ints(d["embed_mlp"]),
            embedding_dim=int(d["embedding_dim"]),
            gcn_layers=ints(d["gcn_layers"]),
            gcn_dropout=float(d["gcn_dropout"]),
            dense_points=int(d["dense_points"]),
            fp_mlps=tuple(ints(m) for m in d["fp_mlps"]),
            contact_k=int(d["contact_k"]),
            contact_mlp=ints(d["contact_mlp"]),
            head_mlp=ints(d["head_mlp"]),
            head_dropout=float(d["head_dropout"]),
            affordance_sa=SAConfig.from_dict(d["affordance_sa"]),
            affordance_mlp=ints(d["affordance_mlp"]),
            score_chunk=int(d["score_chunk"]),
            v1_chunk=int(d["v1_chunk"]),
            arch=str(d.get("arch", "v2")),
        )

    def replace(self, **changes) -> ModelConfig:
        return dataclasses.replace(self, **changes)


def json_ready(value):
    """Tuples -> lists, recursively."""
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    return value


def paper_config() -> ModelConfig:
    """SPEC 4 encoder (v1's PointNet++ MSG), 4096 points, E = 300, 6 GCN layers of 128."""
    return ModelConfig(
        num_points=4096,
        sa=(
            SAConfig(512, (0.1, 0.2, 0.4), (16, 32, 128), ((32, 32, 64), (64, 64, 128), (64, 96, 128))),
            SAConfig(128, (0.2, 0.4, 0.8), (32, 64, 128), ((64, 64, 128), (128, 128, 256), (128, 128, 256))),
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
    """1024 points, single-scale SA, small widths: trains on 2 CPU cores in minutes."""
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


PRESETS = {"paper": paper_config, "small": small_config, "tiny": tiny_config}


def get_config(name: str) -> ModelConfig:
    """Preset by name: 'paper', 'small' or 'tiny'."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise ValueError(f"config: expected one of {sorted(PRESETS)}, got {name!r}") from None
