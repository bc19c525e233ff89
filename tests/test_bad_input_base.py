"""Bad input to the base layer: each case fails loudly, naming the argument or the file
(and line), and a data set never runs code on the machine that loads it."""

import os
import pickle

import numpy as np
import pytest
from taskgrasp_files import write_file, write_taskgrasp_folder

from jaxgrasp import ops
from jaxgrasp.data import load_taskgrasp, make_dataset


@pytest.fixture
def root(tmp_path):
    """The hand-written TaskGrasp folder (tests/taskgrasp_files.py), written in `tmp_path`."""
    return write_taskgrasp_folder(str(tmp_path), trailing="\n")


def _tg(root, *rel):
    return os.path.join(root, "taskgrasp", *rel)


def _append(path, text):
    with open(path, "a") as f:
        f.write(text)


class _Payload:
    """Unpickling this calls os.mkdir(marker): what a `__reduce__` payload would do."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return os.mkdir, (self.marker,)


@pytest.mark.parametrize("rel", ["class_list.pkl", "taskgrasp/misc.pkl",
                                 "knowledge_graph/kb2_task_wn_noi/graph_data.pkl"])
def test_pickled_payload_does_not_run(root, tmp_path, rel):
    marker = str(tmp_path / "payload_ran")
    with open(os.path.join(root, rel), "wb") as f:
        pickle.dump([_Payload(marker)], f)
    with pytest.raises(ValueError, match=f"{os.path.basename(rel)}.*refused global posix.mkdir"):
        load_taskgrasp(root)
    assert not os.path.exists(marker)


def test_pickles_with_numpy_and_networkx_views_stillload_taskgrasp(root):
    import networkx as nx

    g = nx.DiGraph()
    g.add_edge("scrub_brush.n.01", "pick up", relation="UsedForTask")
    _ = g.nodes, g.adj, g.succ, g.pred, g.edges  # cached views that pickles carry
    write_file(os.path.join(root, "knowledge_graph", "kb2_task_wn_noi", "graph_data.pkl"),
               [g, [("039_brush", "scrub_brush.n.01", np.array([1.0, 2.0]))]])
    d = load_taskgrasp(root)
    assert list(d.graph.edges) == [("scrub_brush.n.01", "pick up")]
    np.testing.assert_array_equal(d.seeds[0][2], [1.0, 2.0])


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_cloud_names_the_file(root, bad):
    path = _tg(root, "scans", "007_mug", "fused_pc_clean.npy")
    pc = np.load(path)
    pc[3, 1] = bad
    np.save(path, pc)
    with pytest.raises(ValueError, match=r"007_mug/fused_pc_clean.npy: cloud contains NaN or inf"):
        load_taskgrasp(root).cloud("007_mug")


def test_non_finite_pose_names_the_file(root):
    path = _tg(root, "scans", "039_brush", "grasps", "1", "grasp.npy")
    pose = np.load(path)
    pose[0, 3] = np.nan
    np.save(path, pose)
    with pytest.raises(ValueError, match=r"039_brush/grasps/1/grasp.npy: pose contains NaN"):
        load_taskgrasp(root).grasp_pose("039_brush", 1)


def test_non_utf8_text_names_file_and_line(root):
    with open(_tg(root, "task1_results.txt"), "ab") as f:
        f.write(b"007_mug-pour-\xff\xfeTrue\n")
    with pytest.raises(ValueError, match=r"task1_results.txt:6: not UTF-8"):
        load_taskgrasp(root)


def test_truncated_npy_names_the_file(root):
    path = _tg(root, "scans", "007_mug", "fused_pc_clean.npy")
    with open(path, "rb") as f:
        data = f.read()
    with open(path, "wb") as f:
        f.write(data[: len(data) // 2])
    with pytest.raises(ValueError, match=r"007_mug/fused_pc_clean.npy: cannot read cloud"):
        load_taskgrasp(root).cloud("007_mug")


def test_object_dtype_npy_names_the_file(root):
    path = _tg(root, "scans", "007_mug", "fused_grasps_clean.npy")
    np.save(path, np.array([object(), object()], dtype=object), allow_pickle=True)
    with pytest.raises(ValueError, match=r"007_mug/fused_grasps_clean.npy: cannot read poses"):
        load_taskgrasp(root).grasp_pose("007_mug", 0)


def test_split_object_missing_from_misc_names_split_and_misc(root):
    os.makedirs(_tg(root, "scans", "050_pan"))
    np.save(_tg(root, "scans", "050_pan", "fused_pc_clean.npy"), np.zeros((5, 6)))
    _append(_tg(root, "splits_final", "i", "0", "val_split.txt"), "050_pan-0-pour:1\n")
    with pytest.raises(ValueError, match=r"val_split.txt:2: object '050_pan' has no class in .*misc"):
        load_taskgrasp(root).split("i", 0)


def _prepend(path, line: str) -> None:
    with open(path) as f:
        lines = f.readlines()
    with open(path, "w") as f:
        f.writelines([line] + lines)


@pytest.mark.parametrize("line, file", [("../../etc-0-pick up:1\n", "task2_results.txt"),
                                        ("a/b-pick up-True\n", "task1_results.txt")])
def test_object_ids_with_path_separators_are_refused(root, line, file):
    _prepend(_tg(root, file), line)
    with pytest.raises(ValueError, match=f"{file}:1: object id .* is not a plain folder name"):
        load_taskgrasp(root)


@pytest.mark.parametrize("line, file", [("007_mug-pour:1-True\n", "task1_results.txt"),
                                        ("007_mug-0-pour:1:1\n", "task2_results.txt")])
def test_colon_in_task_is_refused(root, line, file):
    _prepend(_tg(root, file), line)
    with pytest.raises(ValueError, match=f"{file}:1: task 'pour:1'"):
        load_taskgrasp(root)


def test_contradicting_task1_lines_are_refused(root):
    _append(_tg(root, "task1_results.txt"), "007_mug-pick up-True\n007_mug-drink-False\n")
    with pytest.raises(ValueError, match=r"task1_results.txt:7: \('007_mug', 'drink'\) labelled "
                                         r"'False', but 'True' on line 4"):
        load_taskgrasp(root)


def test_identical_duplicate_task1_lines_are_fine(root):
    _append(_tg(root, "task1_results.txt"), "007_mug-drink-True\n")
    assert load_taskgrasp(root).task1[("007_mug", "drink")] == "True"


def test_seven_column_cloud_is_refused(root):
    path = _tg(root, "scans", "007_mug", "fused_pc_clean.npy")
    np.save(path, np.zeros((10, 7)))
    with pytest.raises(ValueError, match=r"fused_pc_clean.npy: expected an \(N, 6\) cloud"):
        load_taskgrasp(root).cloud("007_mug")


@pytest.mark.parametrize("fused", [False, True])
def test_non_orthonormal_grasp_rotation_is_refused(root, fused):
    obj = "007_mug" if fused else "039_brush"
    pose = np.eye(4)
    pose[:3, :3] *= 1.5
    if fused:
        path = _tg(root, "scans", obj, "fused_grasps_clean.npy")
        np.save(path, np.stack([pose, np.eye(4)]))
        match = r"fused_grasps_clean.npy\[0\]: grasp rotation is not orthonormal"
    else:
        path = _tg(root, "scans", obj, "grasps", "0", "grasp.npy")
        np.save(path, pose)
        match = r"grasps/0/grasp.npy: grasp rotation is not orthonormal"
    with pytest.raises(ValueError, match=match):
        load_taskgrasp(root).grasp_pose(obj, 0)


@pytest.mark.parametrize("arg, value", [("views", 0), ("grasps_per_object", 0),
                                        ("instances_per_class", 0), ("voxel", 0.0)])
def test_make_dataset_validates_sizes_before_writing(tmp_path, arg, value):
    out = tmp_path / "out"
    with pytest.raises(ValueError, match=f"^{arg}: expected"):
        make_dataset(str(out), progress=False, classes=["mug"], **{arg: value})
    assert not out.exists()


def test_make_dataset_command_reports_bad_views(tmp_path, capsys):
    from jaxgrasp import cli

    assert cli.main(["make-dataset", "--out", str(tmp_path / "x"), "--views", "0"]) == 1
    assert "views: expected an integer >= 1, got 0" in capsys.readouterr().err


def test_fps_without_mask_checks_the_count():
    pts = np.random.default_rng(0).normal(size=(64, 3)).astype(np.float32)
    with pytest.raises(ValueError, match=r"points: holds 64 point\(s\); need at least 100"):
        ops.farthest_point_sampling(pts, 100)


@pytest.mark.parametrize("call", [
    lambda p: ops.farthest_point_sampling(p, 1),
    lambda p: ops.ball_query(p, np.zeros((2, 3), np.float32), 0.1, 4),
    lambda p: ops.knn(np.zeros((2, 3), np.float32), p, 1),
    lambda p: ops.three_nn_interpolate(np.zeros((2, 3), np.float32), p, np.zeros((0, 2))),
])
def test_ops_on_an_empty_cloud_name_the_argument(call):
    with pytest.raises(ValueError, match=r"^(points: holds 0 point|k: 1 is larger)"):
        call(np.zeros((0, 3), np.float32))
