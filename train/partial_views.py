"""Partial views of TaskGrasp-world objects: one rendered depth view, back-projected, in the frame
of the object's (mean-centred) cloud, for evaluation (the "partial" setting) and for training on
incomplete inputs (not the planner's candidate camera positions).
Camera elevations are in degrees (`*_deg`), distances in metres.

The object's mesh is rebuilt from its scan's meta.json (`jaxgrasp.data.object_mesh`, synthetic world
only) and rendered alone on the table. Grasps and labels stay those of the complete object, so the
affordance target (the representative point) may lie on a part the view does not see: training on
such views teaches the field to lean toward the hidden task part.
"""

from __future__ import annotations

import os
import warnings
import zlib
from pathlib import Path

import numpy as np

from jaxgrasp.validation import check_range

EVAL_RADIUS = 0.55
EVAL_ELEVATION_DEG = (20.0, 70.0)


def _render_object(data, obj: str, eyes: np.ndarray) -> list[np.ndarray]:
    """[M, 3] float32 points of `obj` seen from each camera offset of `eyes` [V, 3] (from the
    object's centre), in the centred frame of `data.cloud(obj)`; the mesh is rebuilt once."""
    from jaxgrasp.data import object_mesh
    from jaxgrasp.world import camera, scene

    sc = scene.Scene((object_mesh(data.root, obj),))
    offset = data.cloud_mean(obj)
    out = []
    for eye in np.asarray(eyes, np.float64).reshape(-1, 3):
        view = scene.observe(sc, camera.look_at_pose(sc.centre + eye, sc.centre))
        points = view.points[view.object_index == 0]
        if len(points) == 0:
            raise ValueError(f"{obj}: the partial view from offset {np.round(eye, 3).tolist()} "
                             "saw no point of the object")
        out.append((points - offset).astype(np.float32))
    return out


def partial_cloud(data, obj: str, seed: int = 0) -> np.ndarray:
    """The evaluation view of `obj`: [M, 3] in the centred frame of `data.cloud(obj)`.

    One camera of a fixed band of 16 eyes around the object (radius 0.55 m, elevation 20-70
    degrees), chosen by (seed, object id).
    """
    from jaxgrasp.world import scene

    eyes = scene.candidate_eyes(np.zeros(3), 16, EVAL_RADIUS, EVAL_ELEVATION_DEG)
    eye = eyes[np.random.default_rng([seed, zlib.crc32(obj.encode())]).integers(len(eyes))]
    return _render_object(data, obj, eye[None])[0]


def random_eyes(rng: np.random.Generator, count: int, radius=(0.45, 0.7),
                elevation_deg=(10.0, 80.0)) -> np.ndarray:
    """[count, 3] camera offsets from the object's centre: azimuth uniform, elevation (degrees)
    and distance (metres) uniform in their ranges."""
    az = rng.uniform(0, 2 * np.pi, count)
    el = np.radians(rng.uniform(*elevation_deg, count))
    r = rng.uniform(*radius, count)
    return np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)], -1)


def training_views(data, objects, count: int, seed: int = 0, progress: bool = False,
                   cache_dir: str | Path | None = None) -> dict[str, list[np.ndarray]]:
    """`count` random partial views of each object: obj -> [count x [M, 3]] (centred frame).

    Views are drawn from a wider band than the evaluation's (elevation 10-80 degrees, 0.45-0.7 m),
    from a stream of their own (seeded by (seed, object id, 1)), so they never repeat the
    evaluation camera by construction. With `cache_dir`, each object's views are kept in
    `<cache_dir>/<obj>-<seed>-<count>.npz` and read back on the next run (views are rendered once
    per data set); a cache file that cannot be read is rendered again and replaced.
    """
    from tqdm import tqdm

    check_range("count", count, 0, integer=True)
    out = {}
    for obj in tqdm(list(objects), desc="partial views", disable=not progress, dynamic_ncols=True):
        path = Path(cache_dir) / f"{obj}-{seed}-{count}.npz" if cache_dir is not None else None
        if path is not None and (views := _read_cached(path, count)) is not None:
            out[obj] = views
            continue
        rng = np.random.default_rng([seed, zlib.crc32(obj.encode()), 1])
        out[obj] = _render_object(data, obj, random_eyes(rng, count))
        if path is not None:
            _write_cached(path, out[obj])
    return out


def _write_cached(path: Path, views: list[np.ndarray]) -> None:
    """Writes beside, then renames (a killed run leaves no half file); a read-only data folder
    only costs the cache, with a warning."""
    tmp = path.with_name(path.stem + ".partial.npz")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(tmp, *views)
        os.replace(tmp, path)
    except OSError as err:
        warnings.warn(f"partial-view cache {path} not written ({err}); views are rendered again "
                      "next run")


def _read_cached(path: Path, count: int) -> list[np.ndarray] | None:
    try:
        with np.load(path) as f:
            views = [f[f"arr_{i}"] for i in range(count)]
    except (OSError, KeyError, ValueError):
        return None
    ok = all(v.ndim == 2 and v.shape[1] == 3 and len(v) and np.isfinite(v).all() for v in views)
    return views if ok else None
