"""Point cloud files: every format read back from bytes written here by hand, every bad input."""

import io
import json
import re
import struct
import zlib

import numpy as np
import pytest

from jaxgrasp.data.cloud_files import CloudFile, check_cloud_points, read_cloud

N = 100
FMT = "%.6f"


@pytest.fixture
def points():
    rng = np.random.default_rng(0)
    return (rng.uniform(-0.1, 0.1, (N, 3)) + [0.0, 0.0, 0.6]).astype(np.float32)


def printed(points):
    """The float32 values that `points` printed with FMT hold."""
    return np.array([[float(FMT % v) for v in row] for row in points], np.float32)


# -- hand-written files -----------------------------------------------------------------------

def ply_bytes(points, encoding, dtype="float"):
    props = [("x", dtype), ("y", dtype), ("z", dtype), ("red", "uchar")]
    header = (f"ply\nformat {encoding} 1.0\ncomment by hand\nelement vertex {len(points)}\n"
              + "".join(f"property {t} {n}\n" for n, t in props) + "end_header\n").encode()
    if encoding == "ascii":
        fmt = "%d" if dtype == "int" else FMT
        return header + "".join(" ".join(fmt % v for v in p) + " 7\n" for p in points).encode()
    order = "<" if encoding == "binary_little_endian" else ">"
    f = "f" if dtype == "float" else "d"
    return header + b"".join(struct.pack(f"{order}{f}{f}{f}B", *p, 7) for p in points)


def pcd_bytes(points, data):
    """x, y, z not first and an extra float field (intensity) and a packed rgb."""
    n = len(points)
    header = ("# .PCD v0.7 - by hand\nVERSION 0.7\nFIELDS rgb x y z intensity\n"
              "SIZE 4 4 4 4 4\nTYPE U F F F F\nCOUNT 1 1 1 1 1\n"
              f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n")
    header = header.encode()
    rgb = np.full(n, 0x00FF8800, np.uint32)
    intensity = np.linspace(0, 1, n).astype(np.float32)
    if data == "ascii":
        rows = (f"{c} " + " ".join(FMT % v for v in p) + f" {i:.3f}\n"
                for c, p, i in zip(rgb, points, intensity))
        return header + "".join(rows).encode()
    if data == "binary":
        rows = (struct.pack("<Iffff", c, *p, i) for c, p, i in zip(rgb, points, intensity))
        return header + b"".join(rows)
    # binary_compressed: the fields one after another (struct of arrays), LZF-coded with literal
    # runs only (control byte L - 1 < 32, then L bytes), which every LZF decoder must accept.
    columns = [rgb.astype("<u4"), *(points[:, k].astype("<f4") for k in range(3)),
               intensity.astype("<f4")]
    raw = b"".join(c.tobytes() for c in columns)
    runs = (raw[i:i + 32] for i in range(0, len(raw), 32))
    lzf = b"".join(bytes([len(run) - 1]) + run for run in runs)
    return header + struct.pack("<II", len(lzf), len(raw)) + lzf


def png_bytes(image, bit_depth=16, colour_type=0):
    """A PNG by hand: IHDR, one zlib IDAT with filter 0 rows, IEND."""
    height, width = image.shape[:2]
    sample = ">u2" if bit_depth == 16 else "u1"
    raw = b"".join(b"\0" + np.ascontiguousarray(row).astype(sample).tobytes() for row in image)

    def chunk(kind, data):
        crc = struct.pack(">I", zlib.crc32(kind + data))
        return struct.pack(">I", len(data)) + kind + data + crc

    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, colour_type, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw))
            + chunk(b"IEND", b""))


def write(tmp_path, name, content):
    path = tmp_path / name
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(json.dumps(content))
    return path


def depth_image(seed=1, shape=(12, 16)):
    rng = np.random.default_rng(seed)
    depth = rng.integers(400, 900, shape).astype(np.uint16)       # millimetres
    depth[rng.random(shape) < 0.3] = 0                             # no return
    return depth


INTRINSICS = {"fx": 20.0, "fy": 22.0, "cx": 7.5, "cy": 5.5, "width": 16, "height": 12}


def brute_force_backprojection(depth, fx, fy, cx, cy, scale):
    out = []
    for v in range(depth.shape[0]):
        for u in range(depth.shape[1]):
            if depth[v, u]:
                z = float(depth[v, u]) * scale
                out.append(((u - cx) * z / fx, (v - cy) * z / fy, z))
    return np.array(out)


# -- round trips ------------------------------------------------------------------------------

@pytest.mark.parametrize("encoding", ["binary_little_endian", "binary_big_endian"])
@pytest.mark.parametrize("dtype", ["float", "double"])
def test_ply_binary_round_trip_is_exact(tmp_path, points, encoding, dtype):
    cloud = read_cloud(write(tmp_path, "c.ply", ply_bytes(points, encoding, dtype)))
    assert isinstance(cloud, CloudFile) and cloud.source == "ply" and cloud.mask is None
    assert cloud.points.dtype == np.float32 and cloud.points.shape == (N, 3)
    np.testing.assert_array_equal(cloud.points, points)


def test_ply_ascii_round_trip_to_printed_precision(tmp_path, points):
    cloud = read_cloud(write(tmp_path, "c.PLY", ply_bytes(points, "ascii")))
    np.testing.assert_array_equal(cloud.points, printed(points))


@pytest.mark.parametrize("data", ["binary", "binary_compressed"])
def test_pcd_binary_round_trip_is_exact(tmp_path, points, data):
    cloud = read_cloud(write(tmp_path, "c.pcd", pcd_bytes(points, data)))
    assert cloud.source == "pcd" and cloud.points.dtype == np.float32
    np.testing.assert_array_equal(cloud.points, points)


def test_pcd_ascii_round_trip_to_printed_precision(tmp_path, points):
    cloud = read_cloud(write(tmp_path, "c.pcd", pcd_bytes(points, "ascii")))
    np.testing.assert_array_equal(cloud.points, printed(points))


@pytest.mark.parametrize("columns", [3, 6])
def test_npy_round_trip_takes_xyz(tmp_path, points, columns):
    array = np.concatenate([points.astype(np.float64), np.ones((N, columns - 3))], axis=1)
    np.save(tmp_path / "c.npy", array)
    cloud = read_cloud(tmp_path / "c.npy")
    assert cloud.source == "npy"
    np.testing.assert_array_equal(cloud.points, points)


@pytest.mark.parametrize("key, other", [("points", "normals"), ("xyz", "rgb"), ("cloud", None)])
def test_npz_round_trip_by_key(tmp_path, points, key, other):
    others = {} if other is None else {other: np.zeros((N, 3))}
    np.savez(tmp_path / "c.npz", **{key: points}, **others)
    cloud = read_cloud(tmp_path / "c.npz")
    assert cloud.source == "npz"
    np.testing.assert_array_equal(cloud.points, points)


@pytest.mark.parametrize("scale", [None, 0.0005])
def test_depth_png_matches_a_per_pixel_loop(tmp_path, scale):
    depth = depth_image()
    png = write(tmp_path, "d.png", png_bytes(depth))
    intrinsics = write(tmp_path, "k.json", INTRINSICS)
    cloud = read_cloud(png, intrinsics=intrinsics, depth_scale=scale)
    k = INTRINSICS
    expected = brute_force_backprojection(depth, k["fx"], k["fy"], k["cx"], k["cy"],
                                          scale or 0.001)
    assert cloud.source == "depth_png" and cloud.points.dtype == np.float32
    np.testing.assert_allclose(cloud.points, expected, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(cloud.mask, depth > 0)


def test_depth_png_with_a_pose_and_intrinsics_as_a_mapping(tmp_path):
    depth = depth_image()
    angle = 0.7
    pose = np.eye(4)
    c, s = np.cos(angle), np.sin(angle)
    pose[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    pose[:3, 3] = [0.1, -0.2, 0.3]
    intrinsics = {"fx": 20, "fy": 22, "cx": 7.5, "cy": 5.5, "depth_scale": 0.001}
    png = write(tmp_path, "d.png", png_bytes(depth))
    cloud = read_cloud(png, intrinsics=intrinsics, camera_pose=pose)
    camera = brute_force_backprojection(depth, 20, 22, 7.5, 5.5, 0.001)
    expected = camera @ pose[:3, :3].T + pose[:3, 3]
    np.testing.assert_allclose(cloud.points, expected, rtol=1e-6, atol=1e-6)


def test_read_cloud_returns_read_only_arrays(tmp_path, points):
    np.save(tmp_path / "c.npy", points)
    cloud = read_cloud(tmp_path / "c.npy")
    with pytest.raises(ValueError, match="read-only"):
        cloud.points[0, 0] = 1.0


def test_check_cloud_points_on_an_array(points):
    out = check_cloud_points(points.astype(np.float64), argument="points")
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, points)
    with pytest.raises(ValueError, match=r"^points: 3 of 100 points are NaN or inf"):
        check_cloud_points(np.where(np.arange(N)[:, None] < 3, np.nan, points), argument="points")
    with pytest.raises(ValueError, match=r"^points: 100 points: too sparse, expected at least 200"):
        check_cloud_points(points, argument="points", min_points=200)
    with pytest.raises(ValueError, match=r"^--cloud: bounding-box diagonal 0\.3\d+ m, over 0\.1 m"):
        check_cloud_points(points, max_extent=0.1)
    with pytest.raises(ValueError, match=r"^--cloud: points of shape \[100, 4\]: expected \[N, "):
        check_cloud_points(np.ones((N, 4)))


# -- bad input --------------------------------------------------------------------------------

def npy(array):
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


def npz(**arrays):
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


_P = np.random.default_rng(2).uniform(-0.1, 0.1, (N, 3)).astype(np.float32)
_NAN = np.where(np.arange(N)[:, None] % 10 == 0, np.inf, _P)
_OBJECTS = np.array([None] * 3, dtype=object)
_INT_PLY = ply_bytes((_P * 100).astype(int), "ascii", "int")
BAD_CLOUDS = {  # case: (file name, content, the message after "--cloud PATH: ")
    "unknown suffix": ("c.xyz", b"0 0 0\n", r"unknown suffix '\.xyz': expected one of \.ply, "),
    "no suffix": ("cloud", b"", r"unknown suffix '\(none\)'"),
    "damaged ply": ("c.ply", ply_bytes(_P, "binary_little_endian")[:-50],
                    r"unreadable or damaged PLY file \(ValueError: "),
    "not a ply": ("c.ply", b"hello", r"unreadable or damaged PLY file"),
    "empty ply": ("c.ply", ply_bytes(_P[:0], "ascii"), r"the cloud is empty \(0 points\)"),
    "int ply": ("c.ply", _INT_PLY, r"points of dtype int32: expected floating-point xyz"),
    "damaged pcd": ("c.pcd", pcd_bytes(_P, "binary")[:-40],
                    r"damaged PCD file: the header declares 100 points, the data holds 98"),
    "not a pcd": ("c.pcd", b"\x00\x01garbage", r"unreadable or damaged PCD file \(header "
                  r"entries missing or invalid: count, fields, points, size, type, width\)$"),
    "bad pcd type": ("c.pcd", pcd_bytes(_P, "ascii").replace(b"TYPE U F", b"TYPE U Q"),
                     r"unreadable or damaged PCD file \(header entries missing or invalid: "
                     r"type\)$"),
    "damaged compressed pcd": ("c.pcd", pcd_bytes(_P, "binary_compressed")[:-40],
                               r"unreadable or damaged PCD file"),
    "pcd without z": ("c.pcd", pcd_bytes(_P, "ascii").replace(b"rgb x y z", b"rgb x y w"),
                      r"fields rgb, x, y, w, intensity: expected x, y and z"),
    "empty pcd": ("c.pcd", pcd_bytes(_P[:0], "binary"), r"the cloud is empty \(0 points\)"),
    "damaged npy": ("c.npy", npy(_P)[:-7], r"unreadable or damaged \.npy file"),
    "npz named npy": ("c.npy", npz(points=_P), r"unreadable or damaged \.npy file"),
    "npy of objects": ("c.npy", npy(_OBJECTS), r"unreadable or damaged \.npy.*allow_pickle=False"),
    "npy 1-D": ("c.npy", npy(_P.ravel()),
                r"an array of shape \[300\]: expected \[N, 3\] \(or \[N, >=3\], xyz first\)"),
    "npy [N, 2]": ("c.npy", npy(_P[:, :2]), r"an array of shape \[100, 2\]: expected \[N, 3\]"),
    "npy 3-D": ("c.npy", npy(_P[None]), r"an array of shape \[1, 100, 3\]"),
    "npy int": ("c.npy", npy(np.ones((N, 3), int)), r"points of dtype int64: expected floating"),
    "npy empty": ("c.npy", npy(_P[:0]), r"the cloud is empty \(0 points\): expected at least 64"),
    "npy nan": ("c.npy", npy(_NAN), r"10 of 100 points are NaN or inf: expected finite xyz"),
    "npy millimetres": ("c.npy", npy(_P * 1000),
                        r"bounding-box diagonal 3\d\d\.\d m, over 5 m: looks like millimetres; "
                        r"expected metres \(divide the points by 1000, or crop the cloud to the "
                        r"object\)$"),
    "npy sparse": ("c.npy", npy(_P[:10]), r"10 points: too sparse, expected at least 64"),
    "npz keys": ("c.npz", npz(a=_P, b=_P),
                 r"arrays a, b: expected one named 'points' or 'xyz', or a single array"),
    "npz objects": ("c.npz", npz(points=_OBJECTS), r"unreadable or damaged \.npz.*allow_pickle"),
    "npz not a zip": ("c.npz", npy(_P), r"unreadable or damaged \.npz file \(BadZipFile"),
    "npz transposed": ("c.npz", npz(xyz=_P.T),
                       r"an array of shape \[3, 100\]: expected \[N, 3\]; transpose it"),
}


@pytest.mark.parametrize("case", BAD_CLOUDS)
def test_bad_cloud_files_name_the_argument_and_file(tmp_path, case):
    name, content, message = BAD_CLOUDS[case]
    path = write(tmp_path, name, content)
    with pytest.raises(ValueError, match=rf"^--cloud {re.escape(str(path))}: {message}"):
        read_cloud(path)


def test_missing_file_and_folder_and_own_argument_name(tmp_path):
    with pytest.raises(ValueError, match=rf"^--cloud {tmp_path}/none.ply: no such file$"):
        read_cloud(tmp_path / "none.ply")
    (tmp_path / "dir.npy").mkdir()
    with pytest.raises(ValueError, match=r"^--scan .*dir\.npy: not a file$"):
        read_cloud(tmp_path / "dir.npy", argument="--scan")


@pytest.mark.parametrize("image, bits, colour, message", [
    (np.full((12, 16), 200), 8, 0, r"an 8-bit grayscale image: expected a 16-bit single-channel"),
    (np.full((12, 16, 3), 200), 8, 2, r"a colour or palette image \(mode RGB\): expected a 16-bit"),
    (np.full((12, 16, 2), 200), 8, 4, r"a colour or palette image \(mode LA\)"),
    (np.full((12, 16, 3), 900), 16, 2, r"a colour or palette image \(mode RGB\)"),
    (np.zeros((12, 16)), 16, 0, r"the cloud is empty \(0 points\)"),
    (depth_image() * 70, 16, 0,   # depths of 28-63 m: a scale 70x too large
     r"bounding-box diagonal 6\d\.\d\d m, .* \(depth_scale is 0.001 m per unit: check it"),
])
def test_bad_depth_pngs(tmp_path, image, bits, colour, message):
    path = write(tmp_path, "d.png", png_bytes(image, bits, colour))
    with pytest.raises(ValueError, match=rf"^--cloud {re.escape(str(path))}: {message}"):
        read_cloud(path, intrinsics=INTRINSICS)


def test_damaged_depth_png(tmp_path):
    path = write(tmp_path, "d.png", png_bytes(depth_image())[:70])
    with pytest.raises(ValueError, match=rf"^--cloud {path}: unreadable or damaged PNG file"):
        read_cloud(path, intrinsics=INTRINSICS)


BAD_INTRINSICS = {  # case: (the JSON, the message after "--intrinsics PATH: ")
    "missing keys": ({"fx": 1, "cy": 2, "k": 0},
                     r"missing fy, cx \(found: fx, cy, k\): expected fx, fy, cx, cy"),
    "zero focal length": ({**INTRINSICS, "fy": 0}, r"fy = 0: expected a positive number"),
    "negative focal length": ({**INTRINSICS, "fx": -20.0}, r"fx = -20.0: expected a positive"),
    "not a number": ({**INTRINSICS, "cx": "7.5"}, r"cx = '7.5': expected a finite number"),
    "a bool": ({**INTRINSICS, "cy": True}, r"cy = True: expected a finite number"),
    "bad depth scale": ({**INTRINSICS, "depth_scale": -1}, r"depth_scale = -1: expected a posit"),
    "width": ({**INTRINSICS, "width": 640}, r"width = 640, but .*d\.png is 16 x 12 pixels"),
    "height": ({**INTRINSICS, "height": 480}, r"height = 480, but .*d\.png is 16 x 12 pixels"),
    "a list": ([1, 2, 3, 4], r"a JSON list: expected an object with fx, fy, cx, cy"),
}


@pytest.mark.parametrize("case", BAD_INTRINSICS)
def test_bad_intrinsics_name_the_argument_and_file(tmp_path, case):
    content, message = BAD_INTRINSICS[case]
    png = write(tmp_path, "d.png", png_bytes(depth_image()))
    path = write(tmp_path, "k.json", content)
    with pytest.raises(ValueError, match=rf"^--intrinsics {re.escape(str(path))}: {message}"):
        read_cloud(png, intrinsics=path)


def test_intrinsics_files_and_misuse(tmp_path, points):
    png = write(tmp_path, "d.png", png_bytes(depth_image()))
    bad = write(tmp_path, "k.json", b"{fx: 1")
    with pytest.raises(ValueError, match=rf"^--intrinsics {bad}: unreadable JSON \(JSONDecode"):
        read_cloud(png, intrinsics=bad)
    missing = tmp_path / "none.json"
    with pytest.raises(ValueError, match=rf"^--intrinsics {missing}: unreadable JSON \(FileNotF"):
        read_cloud(png, intrinsics=missing)
    with pytest.raises(ValueError, match=rf"^--intrinsics: none given for the depth PNG {png}"):
        read_cloud(png)
    with pytest.raises(ValueError, match=r"^--intrinsics \(mapping\): fx = 0: expected a positive"):
        read_cloud(png, intrinsics={**INTRINSICS, "fx": 0})
    with pytest.raises(ValueError, match=r"^depth_scale: depth_scale = 0: expected a positive"):
        read_cloud(png, intrinsics=INTRINSICS, depth_scale=0)
    np.save(tmp_path / "c.npy", points)
    with pytest.raises(ValueError, match=r"^--intrinsics: given for .*c\.npy, a \.npy file: it "):
        read_cloud(tmp_path / "c.npy", intrinsics=INTRINSICS)
    with pytest.raises(ValueError, match=r"^depth_scale: given for .*c\.npy, a \.npy file: it "):
        read_cloud(tmp_path / "c.npy", depth_scale=0.001)


@pytest.mark.parametrize("pose, message", [
    (np.eye(3), r"expected shape \[4, 4\], got \[3, 3\]"),
    (np.diag([1.0, 2.0, 1.0, 1.0]), r"rotation part is not orthonormal"),
])
def test_bad_camera_pose(tmp_path, points, pose, message):
    np.save(tmp_path / "c.npy", points)
    with pytest.raises(ValueError, match=rf"^camera_pose: {message}"):
        read_cloud(tmp_path / "c.npy", camera_pose=pose)
