"""View-planning episodes: a scene, a task, an initial view, and a fixed set of recorded views, each
rendered once with sensor noise (the benchmark of docs/spec.md#9).

    ep = make_episode('pan', 'pour', seed=3, protocol='hidden', num_views=48)
    cloud = ep.fused([ep.initial, 17])                   # initial view + recorded view 17
    k = snap_to_recorded(ep.view_positions, eye)         # a free-form pose -> nearest recorded view

Protocols (`PROTOCOLS`), one per benchmark folder:
- 'paper': the target alone; the initial view is drawn at random among the recorded views that see
  it (at least `min_target_pixels`), as the paper's "random initial views and seeds".
- 'hidden': the target alone; the initial view is drawn at random among those that also see under
  `MAX_VISIBLE` of the task region (self-occlusion). A thin or convex task part shows about half of
  itself from anywhere (a pan's handle: 39-53 % from each of the 48 views, in 8 draws of 8): a
  pair with no such view in `max_attempts` draws raises `NoQualifyingDraw`, and the benchmark
  lists the episode as excluded rather than fill it with an easier draw. Only with
  `hidden_fallback=True` (the demo) is the initial view then drawn among the `HIDDEN_FALLBACK`
  share of the views that see least of it.
- 'clutter': 2 to 4 other objects stand between the target and one recorded view (drawn at
  random); the scene qualifies when, by ray casting, they hide at least `MIN_OCCLUDED` of the task
  region that the target alone would show from some view and at least `MIN_BLOCKED` of it from a
  `MIN_BLOCKED_VIEWS` share of the recorded views; the initial view is drawn at random among the
  first kind.

The target is an instance the model never trained on: `jaxgrasp.data.writer` draws shape seeds
below 2**31, episodes draw them at or above (`UNSEEN_SHAPE_SEEDS`). The recorded views are a
straight top view plus elevation rings on a hemisphere around the target, so a request for "the
top view" or for any free-form pose snaps to one of them, as in the paper's own evaluation.
Every draw is a function of `(seed, attempt)`: the same arguments give the same episode.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxgrasp import validation
from jaxgrasp.world import camera, catalog, grasps, shapes
from jaxgrasp.world import scene as world_scene

PROTOCOLS = ("paper", "hidden", "clutter")
#: 'hidden': an initial view must see less than this share of the task region (docs/spec.md#9).
MAX_VISIBLE = 0.3
#: 'hidden': where no view sees under MAX_VISIBLE, the share of the views (those seeing least of
#: the task region) that the initial view is drawn from.
HIDDEN_FALLBACK = 0.2
#: 'clutter': other objects hide at least this share of the task region the target alone would
#: show from the initial view...
MIN_OCCLUDED = 0.5
#: ...and at least MIN_BLOCKED of it from at least MIN_BLOCKED_VIEWS of the recorded views.
MIN_BLOCKED = 0.2
MIN_BLOCKED_VIEWS = 0.1
#: 'clutter': occluders stand between the task region and a recorded view below this elevation
#: (as its sine: 40 degrees), one of the better half of those at showing the region when the target
#: stands alone, this far (m) clear of the objects already there.
CLUTTER_AIM_SIN = 0.643
CLUTTER_RING = (0.02, 0.08)
#: 'clutter': the occluders' classes, those that stand tall enough to hide something from a camera
#: above the table (a knife or a spoon lying flat hides nothing).
CLUTTER_CLASSES = ("bottle", "kettle", "watering_can")
#: 'clutter': occluders stand at least this much (m) taller than the task region's top.
CLUTTER_HEADROOM = 0.05
#: Shape seeds of episode targets start here; data sets draw theirs below (never trained on).
UNSEEN_SHAPE_SEEDS = 1 << 31
#: Elevations (degrees above the table plane) of the rings of recorded views, below the top view.
RING_ELEVATIONS_DEG = (15.0, 35.0, 55.0, 75.0)


class NoQualifyingDraw(ValueError):
    """No scene draw of an episode met its protocol's rule for the initial view."""


@dataclasses.dataclass(frozen=True, eq=False)
class Episode:
    """One view-planning episode (world frame).

    Attributes:
      class_name, task: the target's class and the task whose region must be revealed.
      seed: the episode seed; attempt: the scene draw (from `(seed, attempt)`) that qualified.
      protocol: one of PROTOCOLS. noise: the views' sensor noise (times VGN's; 0 none).
      shape_seed: the target instance's seed (>= UNSEEN_SHAPE_SEEDS).
      scene: the `Scene` (target first, then the occluders).
      region: [P, 3] ground-truth surface points of the task region.
      poses: [R, 4, 4] camera-to-world poses of the recorded views.
      views: R rendered `View`s, one per pose.
      region_seen: [R, P] bool, which region points each recorded view sees (occluders blocking).
      occluded: [R] float32, the share of the region points that the target alone would show
        from each view and that other objects hide (0 without occluders).
      initial: index of the initial view.
      intrinsics: the camera of every view.
    """

    class_name: str
    task: str
    seed: int
    attempt: int
    protocol: str
    noise: float
    shape_seed: int
    scene: world_scene.Scene
    region: np.ndarray
    poses: np.ndarray
    views: tuple
    region_seen: np.ndarray
    occluded: np.ndarray
    initial: int
    intrinsics: camera.Intrinsics

    @property
    def view_positions(self) -> np.ndarray:
        """[R, 3] camera centres of the recorded views (world frame)."""
        return self.poses[:, :3, 3]

    def fused(self, indices) -> world_scene.Cloud:
        """The fused cloud (table dropped) of the recorded views `indices`."""
        return world_scene.fuse([self.views[i] for i in indices])

    def surface(self, indices) -> np.ndarray:
        """[N, 3] float32 the target surface points where the pixel rays of the recorded views
        `indices` met it (before sensor noise): what those views really observed."""
        return np.concatenate([v.surface[v.object_index == 0] for v in
                               (self.views[i] for i in indices)])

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
    validation.check_range("views", count, 2, integer=True)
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


def check_protocol(protocol: str) -> None:
    """ValueError naming `protocol` unless it is one of PROTOCOLS."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol: expected one of {list(PROTOCOLS)}, got {protocol!r}")


def make_episode(class_name: str, task: str, seed: int, *, protocol: str = "paper",
                 num_views: int = 48, intr: camera.Intrinsics = camera.Intrinsics().scaled(0.4),
                 noise: float = 1.0, min_target_pixels: int = 1000, max_attempts: int = 60,
                 radius: float = 0.6, hidden_fallback: bool = False) -> Episode:
    """The episode of `(class_name, task, seed)` under `protocol` (see the module docstring).

    A scene draw qualifies when some recorded view meets the protocol's rule and sees at least
    `min_target_pixels` target pixels (counted at 640x480, scaled to `intr`); the initial view is
    drawn at random among those. Every view is rendered with `noise` times VGN's depth noise.

    Raises:
      ValueError: unknown or non-affording pair, unknown protocol, num_views < 2 or noise < 0;
        `NoQualifyingDraw` (a ValueError): no qualifying draw in `max_attempts`.
    """
    check_pair(class_name, task)
    check_protocol(protocol)
    validation.check_range("views", num_views, 2, integer=True)
    validation.check_range("noise", noise, 0)
    pixels = min_target_pixels * intr.width * intr.height / (640 * 480)
    for attempt in range(max_attempts):
        rng = np.random.default_rng([seed, attempt])
        shape_seed = UNSEEN_SHAPE_SEEDS + int(rng.integers(1 << 31))
        alone = world_scene.make_scene(shapes.make_object(class_name, shape_seed), rng)
        poses = recorded_poses(alone.centre, num_views, radius)
        region = world_scene.task_region_points(alone, task)
        seen_alone = _region_seen(alone, poses, region, intr)
        sc, seen, occluded = alone, seen_alone, np.zeros(num_views, np.float32)
        if protocol == "clutter":
            low = np.flatnonzero(poses[:, 2, 3] - alone.centre[2] < radius * CLUTTER_AIM_SIN)
            shown = seen_alone[low].mean(1)
            aims = low[shown >= np.median(shown)]
            aim = poses[int(rng.choice(aims)), :3, 3]
            try:
                sc = world_scene.add_occluders(alone, rng, int(rng.integers(2, 5)),
                                               CLUTTER_CLASSES, CLUTTER_RING, toward=aim,
                                               near=region.mean(0),
                                               min_height=region[:, 2].max() + CLUTTER_HEADROOM)
            except RuntimeError:
                continue        # no room for that many between the target and the aimed view
            seen = _region_seen(sc, poses, region, intr)
            shown = seen_alone.sum(1)
            occluded = np.where(shown > 0, (seen_alone & ~seen).sum(1) / np.maximum(shown, 1),
                                0.0).astype(np.float32)
        candidates = _initial_candidates(protocol, seen, occluded, hidden_fallback)
        if len(candidates) == 0:
            continue
        views = tuple(world_scene.observe(sc, poses[i], intr, noise=noise,
                                          noise_rng=np.random.default_rng([seed, attempt, i])
                                          if noise > 0 else None)
                      for i in range(num_views))
        target_pixels = np.array([np.count_nonzero(views[i].image.object_index == 0)
                                  for i in candidates])
        candidates = candidates[target_pixels >= pixels]
        if len(candidates) == 0:
            continue
        initial = int(rng.choice(candidates))
        return Episode(class_name, task, seed, attempt, protocol, float(noise), shape_seed, sc,
                       region, poses, views, seen, occluded, initial, intr)
    raise NoQualifyingDraw(f"{max_attempts} scene draws of {class_name} (seed {seed}) had no "
                           f"recorded view that qualifies as the {protocol!r} protocol's initial "
                           f"view of the {task!r} region with >= {min_target_pixels} target "
                           "pixels")


def redraw_view(episode: Episode, index: int, stream: int) -> world_scene.View:
    """Recorded view `index` of `episode` rendered again with new sensor noise, drawn from
    `(seed, attempt, index, stream)` (`stream` >= 1; the recorded draw is the stream-free one), so
    the same arguments give the same view and any other stream an independent draw."""
    validation.check_range("index", index, 0, len(episode.poses) - 1, integer=True)
    validation.check_range("stream", stream, 1, integer=True)
    rng = np.random.default_rng([episode.seed, episode.attempt, index, stream]) \
        if episode.noise > 0 else None
    return world_scene.observe(episode.scene, episode.poses[index], episode.intrinsics,
                               noise=episode.noise, noise_rng=rng)


def _region_seen(scene: world_scene.Scene, poses, region, intr) -> np.ndarray:
    """[R, P] bool: which region points [P, 3] each pose [R, 4, 4] sees."""
    return world_scene.visible_masks(scene, poses, region, intr)


def _initial_candidates(protocol: str, seen: np.ndarray, occluded: np.ndarray,
                        hidden_fallback: bool = False) -> np.ndarray:
    """Recorded views that the protocol allows as the initial view (before the pixel count)."""
    every = np.arange(len(seen))
    if protocol == "paper":
        return every
    if protocol == "hidden":
        share = seen.mean(1)
        if (share < MAX_VISIBLE).any() or not hidden_fallback:
            return every[share < MAX_VISIBLE]
        return every[share <= np.quantile(share, HIDDEN_FALLBACK)]
    if (occluded >= MIN_BLOCKED).mean() < MIN_BLOCKED_VIEWS:
        return every[:0]
    return every[occluded >= MIN_OCCLUDED]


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
