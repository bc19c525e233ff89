"""View-planning episodes: a scene, a task, an initial view that hides the task region, and a fixed
set of recorded views, each rendered once (the benchmark of SPEC section 9).

    ep = make_episode('pan', 'pour', seed=3, num_views=48, intr=camera.Intrinsics().scaled(0.25))
    cloud = ep.fused([ep.initial, 17])                   # initial view + recorded view 17
    k = snap_to_recorded(ep.view_positions, eye)         # a free-form pose -> nearest recorded view

The target is an instance the model never trained on: `jaxgrasp.data.writer` draws shape seeds
below 2**31, episodes draw them at or above (`UNSEEN_SHAPE_SEEDS`). The recorded views are a
straight top view plus elevation rings on a hemisphere around the target, so a request for "the
top view" or for any free-form pose snaps to one of them, as in the paper's own evaluation.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxgrasp import _checks
from jaxgrasp.world import camera, catalog, grasps, shapes
from jaxgrasp.world import scene as world_scene

#: An initial view must see less than this share of the task region (SPEC section 9).
MAX_VISIBLE = 0.3
#: Shape seeds of episode targets start here; data sets draw theirs below (never trained on).
UNSEEN_SHAPE_SEEDS = 1 << 31
#: Elevations (degrees above the table plane) of the rings of recorded views, below the top view.
RING_ELEVATIONS_DEG = (15.0, 35.0, 55.0, 75.0)


@dataclasses.dataclass(frozen=True, eq=False)
class Episode:
    """One view-planning episode (world frame).

    Attributes:
      class_name, task: the target's class and the task whose region must be revealed.
      seed: the episode seed; attempt: the scene draw (from `(seed, attempt)`) that qualified.
      shape_seed: the target instance's seed (>= UNSEEN_SHAPE_SEEDS).
      scene: the `Scene` (target first, then the occluders).
      region: [P, 3] ground-truth surface points of the task region.
      poses: [R, 4, 4] camera-to-world poses of the recorded views.
      views: R rendered `View`s, one per pose.
      region_seen: [R, P] bool, which region points each recorded view sees.
      initial: index of the initial view (sees < MAX_VISIBLE of the region).
      intrinsics: the camera of every view.
    """

    class_name: str
    task: str
    seed: int
    attempt: int
    shape_seed: int
    scene: world_scene.Scene
    region: np.ndarray
    poses: np.ndarray
    views: tuple
    region_seen: np.ndarray
    initial: int
    intrinsics: camera.Intrinsics

    @property
    def view_positions(self) -> np.ndarray:
        """[R, 3] camera centres of the recorded views (world frame)."""
        return self.poses[:, :3, 3]

    def fused(self, indices) -> world_scene.Cloud:
        """The fused cloud (table dropped) of the recorded views `indices`."""
        return world_scene.fuse([self.views[i] for i in indices])

    def visible(self, indices) -> float:
        """Share of the task region seen by at least one of the recorded views `indices`."""
        return float(self.region_seen[list(indices)].any(0).mean())


def recorded_poses(centre, count: int, radius: float = 0.6,
                   elevations_deg=RING_ELEVATIONS_DEG) -> np.ndarray:
    """[count, 4, 4] look-at poses toward `centre`: view 0 straight above, then rings.

    The `count - 1` ring views are shared among the rings in proportion to each ring's
    circumference (cos of its elevation, at least one each); ring k starts at azimuth offset
    k * golden angle so the rings do not line up.

    Raises:
      ValueError: count < 2 (a planner needs at least two views to choose from).
    """
    _checks.check_range("views", count, 2, integer=True)
    elevations_rad = np.radians(np.asarray(elevations_deg[:count - 1], np.float64))
    weights = np.cos(elevations_rad)
    per_ring = np.maximum(1, np.floor(weights / weights.sum() * (count - 1))).astype(int)
    while per_ring.sum() < count - 1:
        per_ring[np.argmax(weights * (count - 1) / weights.sum() - per_ring)] += 1
    while per_ring.sum() > count - 1:
        per_ring[np.argmax(per_ring)] -= 1
    centre = np.asarray(centre, np.float64)
    eyes = [centre + [0.0, 0.0, radius]]
    golden = np.pi * (3.0 - np.sqrt(5.0))
    for k, (elev_rad, n) in enumerate(zip(elevations_rad, per_ring)):
        azimuth_rad = k * golden + 2 * np.pi * np.arange(n) / n
        ring = np.stack([np.cos(elev_rad) * np.cos(azimuth_rad),
                         np.cos(elev_rad) * np.sin(azimuth_rad), np.full(n, np.sin(elev_rad))], 1)
        eyes.extend(centre + radius * ring)
    return np.stack([camera.look_at_pose(e, centre) for e in eyes])


def snap_to_recorded(view_positions, position) -> int:
    """Index of the recorded view [R, 3] nearest to a free-form camera position [3] (ties: lowest
    index), as the paper's evaluation snaps a requested pose to its nearest recorded view."""
    d = np.linalg.norm(np.asarray(view_positions, np.float64) - np.asarray(position), axis=1)
    return int(np.argmin(d))


def check_pair(class_name: str, task: str) -> None:
    """ValueError naming the pair unless `class_name` is a catalog class that affords `task`."""
    if class_name not in catalog.CLASS_BY_NAME:
        raise ValueError(f"pair {class_name}:{task}: unknown class {class_name!r}; known: "
                         f"{sorted(catalog.CLASS_BY_NAME)}")
    if task not in catalog.TASKS:
        raise ValueError(f"pair {class_name}:{task}: unknown task {task!r}; known: "
                         f"{list(catalog.TASKS)}")
    if not catalog.allowed_parts(class_name, task):
        raise ValueError(f"pair {class_name}:{task}: {class_name} does not afford {task!r} "
                         "(no task region to reveal)")


def make_episode(class_name: str, task: str, seed: int, *, num_views: int = 48,
                 intr: camera.Intrinsics = camera.Intrinsics().scaled(0.25),
                 occluders: int | None = None, min_target_pixels: int = 1000,
                 max_attempts: int = 60, radius: float = 0.6) -> Episode:
    """The episode of `(class_name, task, seed)`, deterministic.

    Scenes are drawn from `(seed, attempt)`: an unseen target instance and `occluders` other
    objects (None: 0 to 4, drawn per scene). A draw qualifies when one of its recorded views sees under MAX_VISIBLE of the task
    region and at least `min_target_pixels` target pixels (counted at 640x480: scaled to `intr`);
    the most hidden such view is the initial one.

    Raises:
      ValueError: unknown or non-affording pair, num_views < 2, or no qualifying draw.
    """
    check_pair(class_name, task)
    _checks.check_range("views", num_views, 2, integer=True)
    pixels = min_target_pixels * intr.width * intr.height / (640 * 480)
    for attempt in range(max_attempts):
        rng = np.random.default_rng([seed, attempt])
        shape_seed = UNSEEN_SHAPE_SEEDS + int(rng.integers(1 << 31))
        target = shapes.make_object(class_name, shape_seed)
        count = int(rng.integers(0, 5)) if occluders is None else occluders
        sc = world_scene.make_scene(target, rng, num_occluders=count)
        poses = recorded_poses(sc.centre, num_views, radius)
        region = world_scene.task_region_points(sc, task)
        seen = np.stack([world_scene.visible_mask(sc, p, region, intr) for p in poses])
        hidden = np.flatnonzero(seen.mean(1) < MAX_VISIBLE)
        if len(hidden) == 0:
            continue
        # Render the hidden candidates first: the rest only once the draw qualifies.
        rendered = {int(i): world_scene.observe(sc, poses[i], intr) for i in hidden}
        target_pixels = np.array([np.count_nonzero(rendered[i].object_index == 0)
                                  for i in hidden])
        hidden = hidden[target_pixels >= pixels]
        if len(hidden) == 0:
            continue
        initial = int(hidden[np.argmin(seen[hidden].mean(1))])
        views = tuple(rendered[i] if i in rendered else world_scene.observe(sc, poses[i], intr)
                      for i in range(len(poses)))
        return Episode(class_name, task, seed, attempt, shape_seed, sc, region, poses, views,
                       seen, initial, intr)
    raise ValueError(f"{max_attempts} scene draws of {class_name} (seed {seed}) had no recorded "
                     f"view seeing under {MAX_VISIBLE:.0%} of the {task!r} region and "
                     f">= {min_target_pixels} target pixels")


def labelled_cloud_grasps(episode: Episode, cloud: world_scene.Cloud, count: int,
                          rng: np.random.Generator, candidates: int = 1000):
    """(GraspSet or None, labels [G] int32) sampled on an observed target cloud
    (`sample_grasps_on_cloud` from `candidates` contacts, normals toward each point's camera),
    labelled from the mesh parts at the contacts.

    When fewer than `count` grasps are found the count drops to a quarter until some are (the
    normals are estimated once); G = 0 (None) when the cloud has under 16 points or none is
    found: the views showed nothing graspable."""
    allowed = catalog.allowed_parts(episode.class_name, episode.task)
    if len(cloud.points) < 16:
        return None, np.zeros(0, np.int32)
    normals = grasps.estimate_normals(cloud.points.astype(np.float64), cloud.viewpoints)
    while count >= 1:
        try:
            found = grasps.sample_grasps_on_cloud(cloud.points, cloud.viewpoints, count, rng,
                                                  obj=episode.scene.target, normals=normals,
                                                  candidates=candidates)
        except (RuntimeError, ValueError):
            # RuntimeError: fewer than `count` found; ValueError: no contact pair at all (the
            # collision check of an empty set fails to reshape).
            count //= 4
            continue
        return found, grasps.task_labels(found, episode.scene.target.part_names, allowed)
    return None, np.zeros(0, np.int32)
