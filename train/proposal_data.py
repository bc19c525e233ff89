"""Training data of the grasp-proposal network, from the synthetic world (cached, resumable).

Each instance (a class and a shape seed from `TRAIN_SHAPE_SEEDS`, which no evaluation draws) is
one file `<root>/<class>-<k>.npz`:

    clouds    [C, P, 3] float32   segmented target points of C observations (world frame: the
                                  table is z = 0), zero-padded to P; counts [C] int32
    poses     [G, 4, 4] float32   the object's valid mesh grasps (its pool, contacts at the
                                  builder's `CONTACT_DEPTH`), spread over the object,
                                  G <= max_grasps
    contacts  [G, 2, 3] float32   finger +y, finger -y;  widths [G] float32
    visible   [C, G, 2] bool      contact seen in cloud c (the visibility rule below)

Observations: single noisy views and fused 2-3 views (the benchmark's depth noise, scaled by a
random factor; with `calibrate`, each view's depth scale is first recovered from the table, as
the benchmark's are, `jaxgrasp.world.calibration`), of the object alone or beside 1-2 occluders
(which hide parts of it; its grasps are checked against it and the table only, as the network
sees only the segmented object).
A contact is seen when an observed point lies within `label_radius` of it and the contact's
outward normal faces that point's camera, so a contact on the far side of a thin wall is not
moved onto the near side. Files are written atomically; a run that is stopped resumes where it
stopped, and a damaged file is made again. `<root>/data.json` records the settings the files were
made with; a root made with other settings is refused, not mixed.
"""

from __future__ import annotations

import dataclasses
import json
import zipfile
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from jaxgrasp.files import read_json, write_atomic, write_text_atomic
from jaxgrasp.models.proposer import CONTACT_DEPTH
from jaxgrasp.validation import check_range
from jaxgrasp.world import calibration, catalog, grasps, proposals, shapes
from jaxgrasp.world import scene as world_scene

#: Shape seeds of the proposal network's training instances (below the episodes' 2**31).
TRAIN_SHAPE_SEEDS = 1 << 30
#: Shape seeds of its held-out instances (experiments/proposals.py); never trained on.
HELD_OUT_SHAPE_SEEDS = (1 << 30) + (1 << 24)
KEYS = ("clouds", "counts", "poses", "contacts", "widths", "visible")


@dataclasses.dataclass(frozen=True)
class ProposalDataConfig:
    """The `data` section of a proposal experiment.

    Attributes:
      root: the cache folder.
      classes: catalog class names (() = every class).
      instances_per_class: objects per class.
      single_views, fused_views: observations per instance of one view / of 2-3 fused views.
      occluder_share: share of instances that stand beside 1-2 occluders.
      max_points: P, points kept per observation (a random subset).
      max_grasps: G, grasps kept per object (farthest point sampling of their centres).
      pool_contacts: mesh contacts sampled for the object's pool.
      label_radius: how far an observed point may lie from a contact it stands for (m).
      calibrate: recover each noisy view's depth scale from the table (z = 0) before fusing, as
        the benchmark's views are (`planner.bench.settings.BuildSettings.calibrate`).
      val_instances: instances per class (the last ones) kept for validation.
      seed: the generator's seed.
    """

    SECTION = "data"
    root: str = "data/proposals_calibrated"
    classes: tuple[str, ...] = ()
    instances_per_class: int = 16
    single_views: int = 4
    fused_views: int = 3
    occluder_share: float = 0.4
    max_points: int = 2048
    max_grasps: int = 768
    pool_contacts: int = 8000
    label_radius: float = 0.005
    calibrate: bool = True
    val_instances: int = 2
    seed: int = 0

    def __post_init__(self):
        for name in ("instances_per_class", "max_points", "max_grasps", "pool_contacts"):
            check_range(f"data.{name}", getattr(self, name), 1, integer=True)
        for name in ("single_views", "fused_views", "val_instances"):
            check_range(f"data.{name}", getattr(self, name), 0, integer=True)
        if self.single_views + self.fused_views < 1:
            raise ValueError("data.single_views, data.fused_views: expected at least one "
                             "observation")
        check_range("data.occluder_share", self.occluder_share, 0.0, 1.0)
        check_range("data.label_radius", self.label_radius, 0.0, 0.05, low_open=True)
        check_range("data.val_instances", self.val_instances, 0, self.instances_per_class - 1,
                    integer=True)
        for name in self.classes:
            catalog.get_class(name)

    @property
    def class_names(self) -> tuple[str, ...]:
        return self.classes or tuple(c.name for c in catalog.CLASSES)


def instance_name(class_name: str, k: int) -> str:
    return f"{class_name}-{k:03d}"


def shape_seed(class_name: str, k: int, base: int = TRAIN_SHAPE_SEEDS) -> int:
    """The shape seed of instance k of a class (distinct per class and k)."""
    return base + [c.name for c in catalog.CLASSES].index(class_name) * 4096 + k


def contact_normals(obj: shapes.PartMesh, contacts: np.ndarray) -> np.ndarray:
    """Outward face normals [..., 3] at contacts [..., 3] (of the nearest surface point)."""
    _, _, face = obj.mesh.nearest.on_surface(contacts.reshape(-1, 3))
    return obj.mesh.face_normals[face].reshape(contacts.shape)


def seen_contacts(contacts: np.ndarray, normals: np.ndarray, points: np.ndarray,
                  viewpoints: np.ndarray, radius: float) -> np.ndarray:
    """[G, 2] bool: an observed point lies within `radius` of the contact and the contact's
    normal faces that point's camera. contacts, normals [G, 2, 3]; points, viewpoints [N, 3]."""
    if len(points) == 0:
        return np.zeros(contacts.shape[:2], bool)
    dist, idx = cKDTree(points).query(contacts.reshape(-1, 3), distance_upper_bound=radius)
    near = np.isfinite(dist)
    toward = viewpoints[np.minimum(idx, len(points) - 1)] - contacts.reshape(-1, 3)
    facing = np.sum(normals.reshape(-1, 3) * toward, -1) > 0
    return (near & facing).reshape(contacts.shape[:2])


def _observations(scene, config: ProposalDataConfig, rng: np.random.Generator):
    """The instance's clouds: single views, then fused 2-3 views (target points only)."""
    poses = world_scene.candidate_poses(scene, 24)
    clouds = []
    for i in range(config.single_views + config.fused_views):
        n_views = 1 if i < config.single_views else int(rng.integers(2, 4))
        picked = rng.choice(len(poses), n_views, replace=False)
        views = [world_scene.observe(scene, poses[j], noise_rng=rng, noise=rng.uniform(0.5, 1.5))
                 for j in picked]
        if config.calibrate:
            views = [calibration.rescale_view(v, scene.table_z) for v in views]
        clouds.append(world_scene.fuse(views).target())
    return clouds


def make_instance(class_name: str, k: int, config: ProposalDataConfig,
                  base: int = TRAIN_SHAPE_SEEDS) -> dict[str, np.ndarray]:
    """The arrays of one instance (see the module docstring); a function of its arguments."""
    seed = shape_seed(class_name, k, base)
    rng = np.random.default_rng([config.seed, seed])
    scene = world_scene.make_scene(shapes.make_object(class_name, seed), rng)
    if rng.random() < config.occluder_share:
        scene = world_scene.add_occluders(scene, rng, int(rng.integers(1, 3)))
    target = scene.target
    pool = proposals.make_pool(target, rng, contacts=config.pool_contacts,
                               depth_range=(CONTACT_DEPTH, CONTACT_DEPTH))
    if len(pool) > config.max_grasps:
        pool = pool.take(np.sort(grasps.spread(pool.poses[:, :3, 3], config.max_grasps,
                                               start=int(rng.integers(len(pool))))))
    normals = contact_normals(target, pool.contacts.astype(np.float64))
    clouds = _observations(scene, config, rng)
    c, p = len(clouds), config.max_points
    points, counts = np.zeros((c, p, 3), np.float32), np.zeros(c, np.int32)
    visible = np.zeros((c, len(pool), 2), bool)
    for i, cloud in enumerate(clouds):
        visible[i] = seen_contacts(pool.contacts.astype(np.float64), normals,
                                   cloud.points.astype(np.float64),
                                   cloud.viewpoints.astype(np.float64), config.label_radius)
        keep = rng.permutation(len(cloud.points))[:p]
        points[i, :len(keep)], counts[i] = cloud.points[keep], len(keep)
    return {"clouds": points, "counts": counts, "poses": pool.poses, "contacts": pool.contacts,
            "widths": pool.widths, "visible": visible}


def read_instance(path: Path) -> dict[str, np.ndarray] | None:
    """The arrays of an instance file, or None when it is missing or damaged."""
    try:
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: f[k] for k in KEYS}
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError):
        return None
    c, g = len(arrays["clouds"]), len(arrays["poses"])
    if arrays["visible"].shape != (c, g, 2) or arrays["contacts"].shape != (g, 2, 3):
        return None
    return arrays


def data_settings(config: ProposalDataConfig) -> dict:
    """What each instance file depends on (`make_instance`): the config but its root, the
    validation split and which instances there are (so a root can grow by classes and
    instances)."""
    settings = dataclasses.asdict(config)
    for name in ("root", "val_instances", "classes", "instances_per_class"):
        settings.pop(name)
    return settings


def check_root(config: ProposalDataConfig) -> None:
    """Records the settings in `<root>/data.json`, or checks them against the recorded ones.

    Raises:
      ValueError naming the root and the settings that differ.
    """
    root, wanted = Path(config.root), data_settings(config)
    manifest = root / "data.json"
    if not manifest.is_file():
        if any(root.glob("*.npz")):
            raise ValueError(f"data.root {root}: holds instance files but no data.json, made by "
                             "another version; choose another data.root or remove them")
        root.mkdir(parents=True, exist_ok=True)
        write_text_atomic(manifest, json.dumps(wanted, indent=1))
        return
    recorded = read_json(manifest)
    differ = sorted(k for k in set(wanted) | set(recorded) if wanted.get(k) != recorded.get(k))
    if differ:
        changes = ", ".join(f"{k}: {recorded.get(k)!r} there, {wanted.get(k)!r} now"
                            for k in differ)
        raise ValueError(f"data.root {root}: its files were made with other settings "
                         f"({changes}); choose another data.root")


def build(config: ProposalDataConfig, progress: bool = True) -> list[Path]:
    """Makes every instance file that is missing or damaged; returns all the files, in order.

    Raises:
      ValueError: the root was made with other settings (`check_root`).
    """
    root = Path(config.root)
    check_root(config)
    jobs = [(c, k) for c in config.class_names for k in range(config.instances_per_class)]
    paths = [root / f"{instance_name(c, k)}.npz" for c, k in jobs]
    todo = [(job, path) for job, path in zip(jobs, paths) if read_instance(path) is None]
    for (c, k), path in tqdm(todo, desc="proposal data", disable=not progress, dynamic_ncols=True):
        arrays = make_instance(c, k, config)
        write_atomic(path, lambda f, a=arrays: np.savez(f, **a))
    return paths
