"""Point clouds from a user's files: `read_cloud(path) -> CloudFile`, points in metres.

    cloud = read_cloud("scan.ply")                                   # .ply .pcd .npy .npz
    cloud = read_cloud("depth.png", intrinsics="camera.json")        # 16-bit depth PNG
    check_cloud_points(points, argument="points")                    # the value checks alone

Each format is read by the library that knows it best, imported only when a file of it is read:

- `.ply` (ascii, binary little/big-endian): trimesh's `exchange.ply.load_ply`, already in the
  `[world]` extra; it reads point-only PLY (a `vertex` element and no faces) and returns the
  vertices in their stored dtype, so binary float32 comes back bit for bit. Of a mesh PLY, the
  vertices are taken.
- `.pcd` (PCD v0.7 ascii, binary, binary_compressed): `pypcd4` (MapIV, BSD-3, released through
  2026), the maintained fork of `pypcd` (last release 2018), small where Open3D is hundreds of
  MB; binary_compressed's LZF comes from its `python-neo-lzf` dependency.
- `.npy` / `.npz`: NumPy, always with `allow_pickle=False`. An `.npy` holds [N, 3] or [N, >=3]
  (xyz first); an `.npz` holds the array under `points` or `xyz`, or a single array.
- `.png`: a 16-bit single-channel depth image, read with Pillow (installed with matplotlib; no
  OpenCV), with a pinhole intrinsics JSON `{"fx", "fy", "cx", "cy"}` plus optional `depth_scale`
  (metres per unit, default 0.001: millimetre depth) and `width` / `height` (checked against
  the image). Pixel (row v, column u) of depth d, z = d * depth_scale, back-projects to
  ((u - cx) z / fx, (v - cy) z / fy, z) in the OpenCV camera frame (x right, y down, z forward;
  pixel centres at integer coordinates): `jaxgrasp.world.camera.backproject`, the convention of
  the benchmark's rendered depth. Depth 0 is no return and is dropped.

Every bad input gets one ValueError that names the argument (`--cloud`, or `--intrinsics`) and
the file, what was found and what was expected. Points must be finite, at least `min_points`
(default 64) of them, and in metres: a cloud whose bounding-box diagonal exceeds `max_extent`
(default 5 m, well above any graspable object or table-top scene, far below the hundreds of
"metres" of a millimetre cloud) is refused as millimetres; a whole room's depth image would be
refused too: crop or segment it to the object first, as the grasp models expect.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

#: A cloud needs at least this many points (the proposal network samples from them).
MIN_POINTS = 64
#: Metres. A larger bounding-box diagonal reads as millimetres (a 5 cm object in mm is "50 m").
MAX_EXTENT = 5.0
#: Metres per depth unit when the intrinsics JSON gives none: millimetre depth (RealSense, Kinect).
DEFAULT_DEPTH_SCALE = 0.001
SUFFIXES = (".ply", ".pcd", ".npy", ".npz", ".png")
_MM_FIX = "divide the points by 1000, or crop the cloud to the object"


@dataclasses.dataclass(frozen=True, eq=False)
class CloudFile:
    """A point cloud read from a file.

    Attributes:
      points: [N, 3] float32 metres, read-only; the file's frame, or for a depth PNG the camera's
        (OpenCV axes), in either case moved by `camera_pose` when one was given.
      source: the format read: 'ply', 'pcd', 'npy', 'npz' or 'depth_png'.
      mask: for a depth PNG, [H, W] bool, True at the pixels the points came from (points are in
        row-major pixel order); None for the other formats.
    """

    points: np.ndarray
    source: str
    mask: np.ndarray | None = None


def check_cloud_points(points, *, argument: str = "--cloud", min_points: int = MIN_POINTS,
                       max_extent: float = MAX_EXTENT) -> np.ndarray:
    """Checks a cloud's values and returns it as a new [N, 3] float32 array.

    Args:
      points: [N, 3] floating array, metres.
      argument: how the error names the input ('--cloud', 'points', '--cloud scan.ply').
      min_points: the fewest points accepted.
      max_extent: metres; a larger bounding-box diagonal is refused as millimetres.

    Raises:
      ValueError: naming `argument`: not a float array, not [N, 3], empty, NaN or inf
        (how many), millimetres, fewer than `min_points` points.
    """
    return _check_points(points, argument, min_points, max_extent, _MM_FIX)


def _check_points(points, where, min_points, max_extent, mm_fix) -> np.ndarray:
    arr = np.asarray(points)
    if not np.issubdtype(arr.dtype, np.floating):
        raise ValueError(f"{where}: points of dtype {arr.dtype}: expected floating-point xyz")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{where}: points of shape {list(arr.shape)}: expected [N, 3]")
    if len(arr) == 0:
        raise ValueError(f"{where}: the cloud is empty (0 points): expected at least {min_points}")
    bad = int((~np.isfinite(arr).all(axis=1)).sum())
    if bad:
        raise ValueError(f"{where}: {bad} of {len(arr)} points are NaN or inf: expected finite xyz")
    arr = arr.astype(np.float32)
    diagonal = float(np.linalg.norm(arr.max(axis=0).astype(np.float64) - arr.min(axis=0)))
    if diagonal > max_extent:
        raise ValueError(f"{where}: bounding-box diagonal {diagonal:.4g} m, over {max_extent:g} m: "
                         f"looks like millimetres; expected metres ({mm_fix})")
    if len(arr) < min_points:
        raise ValueError(f"{where}: {len(arr)} points: too sparse, expected at least {min_points}")
    return arr


def read_cloud(path: str | os.PathLike, *, intrinsics: str | os.PathLike | Mapping | None = None,
               depth_scale: float | None = None, camera_pose=None, argument: str = "--cloud",
               min_points: int = MIN_POINTS, max_extent: float = MAX_EXTENT) -> CloudFile:
    """Reads a point cloud file (format by suffix, see the module docstring), checked.

    Args:
      path: a `.ply`, `.pcd`, `.npy`, `.npz` or 16-bit depth `.png` file.
      intrinsics: for a depth PNG only (and required there): the intrinsics JSON's path, or its
        content as a mapping. Its errors name `--intrinsics`.
      depth_scale: metres per depth unit; overrides the JSON's (depth PNG only).
      camera_pose: optional [4, 4] rigid transform from the file's (camera's) frame to the frame
        wanted; applied to the points of any format.
      argument: the name errors give the file.
      min_points, max_extent: as `check_cloud_points`, applied to the points as read.

    Returns:
      A `CloudFile`.

    Raises:
      ValueError: one per bad input, naming `argument` (or `--intrinsics`) and the file.
    """
    where = f"{argument} {path}"
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(f"{where}: unknown suffix {path.suffix or '(none)'!r}: expected one of "
                         f"{', '.join(SUFFIXES)} (.png: a 16-bit depth image)")
    if not path.is_file():
        raise ValueError(f"{where}: " + ("not a file" if path.exists() else "no such file"))
    if suffix != ".png" and (intrinsics is not None or depth_scale is not None):
        name = "--intrinsics" if intrinsics is not None else "depth_scale"
        raise ValueError(f"{name}: given for {path}, a {suffix} file: it applies only to a "
                         f"depth PNG")
    pose = None if camera_pose is None else _camera().check_pose(camera_pose, "camera_pose")
    if suffix == ".png":
        camera = _read_intrinsics(intrinsics, depth_scale, path)
        points, mask = _read_depth_png(path, where, camera)
        source = "depth_png"
        mm_fix = (f"depth_scale is {camera['depth_scale']:g} m per unit: check it, and that the "
                  f"depth is of the object alone")
    else:
        points, mask = _READERS[suffix](path, where), None
        source, mm_fix = suffix[1:], _MM_FIX
    points = _check_points(points, where, min_points, max_extent, mm_fix)
    if pose is not None:
        points = (points.astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]).astype(np.float32)
    points.flags.writeable = False
    if mask is not None:
        mask.flags.writeable = False
    return CloudFile(points, source, mask)


def _unreadable(where: str, what: str, err: Exception) -> ValueError:
    """The error for a file its library could not parse, with the library's reason (one line)."""
    if callable(getattr(err, "errors", None)):  # pypcd4's header check, a pydantic.ValidationError
        bad = sorted({str(e["loc"][0]) for e in err.errors() if e.get("loc")})
        reason = f"header entries missing or invalid: {', '.join(bad)}"
    else:
        reason = f"{type(err).__name__}: {(str(err).splitlines() or [''])[0]}"
    return ValueError(f"{where}: unreadable or damaged {what} file ({reason})")


def _read_ply(path: Path, where: str) -> np.ndarray:
    from trimesh.exchange.ply import load_ply
    try:
        with open(path, "rb") as f:
            vertices = load_ply(f).get("vertices")
    except Exception as err:  # noqa: BLE001 - a parser of arbitrary bytes raises anything
        raise _unreadable(where, "PLY", err) from None
    # trimesh leaves out an empty vertex element: such a file is an empty cloud.
    return np.zeros((0, 3), np.float32) if vertices is None else vertices


def _read_pcd(path: Path, where: str) -> np.ndarray:
    from pypcd4 import PointCloud
    try:
        cloud = PointCloud.from_path(path)
    except Exception as err:  # noqa: BLE001 - as in _read_ply
        raise _unreadable(where, "PCD", err) from None
    fields, declared = tuple(cloud.fields), cloud.metadata.points
    if not {"x", "y", "z"} <= set(fields):
        raise ValueError(f"{where}: fields {', '.join(fields)}: expected x, y and z")
    if len(cloud.pc_data) != declared:
        raise ValueError(f"{where}: damaged PCD file: the header declares {declared} points, "
                         f"the data holds {len(cloud.pc_data)}")
    if declared == 0:
        return np.zeros((0, 3), np.float32)
    return np.stack([cloud.pc_data[name] for name in "xyz"], axis=1)


def _read_npy(path: Path, where: str) -> np.ndarray:
    try:
        with open(path, "rb") as f:
            array = np.lib.format.read_array(f, allow_pickle=False)
    except Exception as err:  # noqa: BLE001 - as in _read_ply
        raise _unreadable(where, ".npy", err) from None
    return _xyz_columns(array, where)


def _read_npz(path: Path, where: str) -> np.ndarray:
    try:
        with open(path, "rb") as f, np.lib.npyio.NpzFile(f, allow_pickle=False) as archive:
            keys = archive.files
            single = keys[0] if len(keys) == 1 else None
            key = next((k for k in ("points", "xyz") if k in keys), single)
            array = None if key is None else archive[key]
    except Exception as err:  # noqa: BLE001 - as in _read_ply
        raise _unreadable(where, ".npz", err) from None
    if key is None:
        raise ValueError(f"{where}: arrays {', '.join(keys) or '(none)'}: expected one named "
                         f"'points' or 'xyz', or a single array")
    return _xyz_columns(array, where)


def _xyz_columns(array: np.ndarray, where: str) -> np.ndarray:
    if array.ndim == 2 and array.shape[0] == 3 and array.shape[1] > 3:
        raise ValueError(f"{where}: an array of shape {list(array.shape)}: expected [N, 3]; "
                         f"transpose it")
    if array.ndim != 2 or array.shape[1] < 3:
        raise ValueError(f"{where}: an array of shape {list(array.shape)}: expected [N, 3] "
                         f"(or [N, >=3], xyz first)")
    return array[:, :3]


_READERS = {".ply": _read_ply, ".pcd": _read_pcd, ".npy": _read_npy, ".npz": _read_npz}


def _camera():
    """`jaxgrasp.world.camera`, imported on use (it imports JAX): the world's pinhole convention,
    so that a depth PNG back-projects as the benchmark's rendered depth does."""
    from jaxgrasp.world import camera
    return camera


def _read_depth_png(path: Path, where: str, camera: dict) -> tuple[np.ndarray, np.ndarray]:
    """-> ([N, 3] camera-frame metres in row-major pixel order, [H, W] mask of depth > 0)."""
    from PIL import Image
    try:
        with Image.open(path) as image:
            image.load()
            mode, depth = image.mode, np.asarray(image)
    except Exception as err:  # noqa: BLE001 - as in _read_ply
        raise _unreadable(where, "PNG", err) from None
    # Pillow opens a 16-bit grayscale PNG as I;16 (before Pillow 10, as I).
    if mode not in ("I;16", "I;16B", "I;16L", "I"):
        kind = {"L": "an 8-bit grayscale image", "1": "a 1-bit image"}.get(
            mode, f"a colour or palette image (mode {mode})")
        raise ValueError(f"{where}: {kind}: expected a 16-bit single-channel depth PNG")
    height, width = depth.shape
    for key, size in (("width", width), ("height", height)):
        if camera.get(key, size) != size:
            raise ValueError(f"{camera['argument']}: {key} = {camera[key]}, but {path} is "
                             f"{width} x {height} pixels")
    world = _camera()
    intr = world.Intrinsics(width, height, *(float(camera[k]) for k in ("fx", "fy", "cx", "cy")))
    metres = depth.astype(np.float64) * float(camera["depth_scale"])
    points, flat = world.backproject(metres, intr, np.eye(4))
    mask = np.zeros(depth.size, bool)
    mask[flat] = True
    return points, mask.reshape(depth.shape)


def _read_intrinsics(intrinsics, depth_scale, png: Path) -> dict:
    """The intrinsics (fx, fy, cx, cy, depth_scale, optional width, height), checked, and under
    'argument' the name their errors give them."""
    if intrinsics is None:
        raise ValueError(f"--intrinsics: none given for the depth PNG {png}: expected a JSON "
                         f"file with fx, fy, cx, cy")
    if isinstance(intrinsics, Mapping):
        where, values = "--intrinsics (mapping)", dict(intrinsics)
    else:
        where = f"--intrinsics {intrinsics}"
        try:
            values = json.loads(Path(intrinsics).read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise ValueError(f"{where}: unreadable JSON ({type(err).__name__}: {err})") from None
    if not isinstance(values, dict):
        raise ValueError(f"{where}: a JSON {type(values).__name__}: expected an object with "
                         f"fx, fy, cx, cy")
    missing = [k for k in ("fx", "fy", "cx", "cy") if k not in values]
    if missing:
        raise ValueError(f"{where}: missing {', '.join(missing)} (found: "
                         f"{', '.join(map(str, values)) or 'none'}): expected fx, fy, cx, cy, "
                         f"optional depth_scale, width, height")
    scale_where = where
    if depth_scale is not None:
        values["depth_scale"], scale_where = depth_scale, "depth_scale"
    values.setdefault("depth_scale", DEFAULT_DEPTH_SCALE)
    for key in ("fx", "fy", "cx", "cy", "depth_scale", "width", "height"):
        if key not in values:
            continue
        value, at = values[key], scale_where if key == "depth_scale" else where
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        if not (number and math.isfinite(value)):
            raise ValueError(f"{at}: {key} = {value!r}: expected a finite number")
        if key not in ("cx", "cy") and value <= 0:
            raise ValueError(f"{at}: {key} = {value!r}: expected a positive number")
    return {**values, "argument": where}
