"""TaskGrasp reader and the synthetic-world writer."""

import argparse
import itertools
import os
import pickle

import networkx as nx
import numpy as np
import pytest
from taskgrasp_files import NAME2WN, write_file, write_taskgrasp_folder

from jaxgrasp.data import commands, load_taskgrasp, make_dataset, object_mesh, writer
from jaxgrasp.world import camera, catalog

TINY = camera.Intrinsics().scaled(0.25)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("world"))
    sizes = make_dataset(root, instances_per_class=1, seed=0, progress=False, views=2,
                         intrinsics=TINY, grasps_per_object=25)
    return root, sizes


def test_round_trip_sizes_frames_and_labels(tiny):
    root, sizes = tiny
    d = load_taskgrasp(root)
    n = len(catalog.CLASSES)
    assert sizes["objects"] == len(d.objects) == n
    assert len(d.tasks) == len(catalog.TASKS) and "pick up" in d.tasks
    assert len(d.task1) == n * len(catalog.TASKS) == sizes["task1_lines"]
    assert len(d.lines) == sizes["task2_lines"] == 25 * len(d.stage2_pairs)
    assert d.trailing_line == "\n"
    assert len(d.synthetic_lines()) == sizes["synthetic_lines"]
    assert all(s.synthetic and s.label == -1 for s in d.synthetic_lines())
    assert d.classes == [c.synset for c in catalog.CLASSES]
    assert isinstance(d.graph, nx.DiGraph)
    for obj in d.objects:
        name = obj.split("_", 1)[1]
        cls = catalog.get_class(name)
        assert d.object_class[obj] == cls.synset
        assert d.graph.edges[cls.synset, cls.hypernym]["relation"] == "IsA"
        pc = d.cloud(obj)
        assert pc.shape[1] == 6 and 100 < len(pc) and np.abs(pc[:, :3].mean(0)).max() < 1e-5
        assert pc[:, 3:].min() >= 0 and pc[:, 3:].max() <= 255
        raw = np.load(os.path.join(root, "taskgrasp", "scans", obj, "fused_pc_clean.npy"))
        assert np.abs(raw[:, :3].mean(0)).max() > 1e-3  # the written frame is not centred
        fused = np.load(os.path.join(root, "taskgrasp", "scans", obj, "fused_grasps_clean.npy"))
        assert fused.shape == (25, 4, 4) and d.grasp_ids(obj) == list(range(25))
        for g in (0, 24):
            pose = d.grasp_pose(obj, g)
            np.testing.assert_allclose(pose[:3, 3], fused[g, :3, 3] - d.cloud_mean(obj), atol=1e-5)
            np.testing.assert_allclose(pose[:3, :3], fused[g, :3, :3], atol=1e-6)
        assert d.control_points(obj, 0).shape == (6, 3)
    # Stage-2 labels are those of the part table on the rebuilt mesh.
    obj = next(o for o in d.objects if o.endswith("_mug"))
    mesh = object_mesh(root, obj)
    mean = d.cloud_mean(obj)
    poses = np.stack([d.grasp_pose(obj, g) for g in range(25)]).astype(np.float64)
    poses[:, :3, 3] += mean
    centre = mesh.nearest_part(poses[:, :3, 3])
    for task in ("drink", "handover"):
        gids, labels = d.pair_labels(obj, task)
        assert list(gids) == list(range(25))
        ids = [mesh.part_names.index(p) for p in catalog.allowed_parts("mug", task)]
        assert ((labels == 1) <= np.isin(centre, ids)).all()
        rep = d.representative_point(obj, task)
        if (labels == 1).any() and (labels != 1).any():
            assert rep.shape == (3,)


def test_splits_disjoint_and_covering(tiny):
    root, _ = tiny
    d = load_taskgrasp(root)
    everything = sorted((ln.obj, ln.grasp_id, ln.task) for ln in d.training_lines())
    key = {"i": lambda ln: ln.obj, "o": lambda ln: d.object_class[ln.obj], "t": lambda ln: ln.task}
    for mode in "iot":
        tested = []
        for fold in range(4):
            parts = d.split(mode, fold)
            sets = [{(ln.obj, ln.grasp_id, ln.task) for ln in p} for p in parts]
            assert sum(len(s) for s in sets) == sum(len(p) for p in parts)  # no duplicates
            assert not (sets[0] & sets[1] or sets[0] & sets[2] or sets[1] & sets[2])
            assert sorted(sets[0] | sets[1] | sets[2]) == everything
            items = [{key[mode](ln) for ln in p} for p in parts]
            assert not (items[0] & items[2] or items[1] & items[2] or items[0] & items[1])
            tested += sorted(items[2])
            for p in parts:
                for ln in p:
                    assert ln.synthetic == (d.task1[(ln.obj, ln.task)] in ("False", "Weak False"))
        assert len(tested) == len(set(tested))  # each item is held out in exactly one fold


def test_writer_is_deterministic(tmp_path):
    kw = dict(instances_per_class=1, progress=False, views=1, grasps_per_object=16,
              intrinsics=camera.Intrinsics().scaled(0.15),
              classes=["mug", "knife", "cup", "spoon", "hammer", "bottle"])
    make_dataset(str(tmp_path / "a"), seed=3, **kw)
    make_dataset(str(tmp_path / "b"), seed=3, **kw)
    for rel in ("taskgrasp/task2_results.txt", "taskgrasp/splits_final/o/2/test_split.txt",
                "taskgrasp/scans/001_knife/fused_pc_clean.npy",
                "taskgrasp/scans/001_knife/grasps/7/grasp.npy"):
        with open(tmp_path / "a" / rel, "rb") as fa, open(tmp_path / "b" / rel, "rb") as fb:
            assert fa.read() == fb.read(), rel


def test_hand_written_fixture(tmp_path):
    with pytest.warns(UserWarning, match="task2_results.txt:7"):
        d = load_taskgrasp(write_taskgrasp_folder(str(tmp_path)))
    assert d.objects == ["007_mug", "039_brush"]
    assert d.tasks == ["pick up", "brush", "cut", "drink"]
    assert len(d.lines) == 6 and d.trailing_line.strip() == "039_brush-1-pick up:1"
    assert [ln.label for ln in d.lines] == [1, 0, -1, -2, 1, -1]
    assert [ln.positive for ln in d.lines] == [True, False, False, False, True, False]
    assert d.lines[0].task == "pick up" and d.lines[0].source.endswith("task2_results.txt:1")
    assert d.stage2_pairs == {
        ("039_brush", "pick up"), ("039_brush", "brush"), ("007_mug", "drink")}
    syn = d.synthetic_lines()
    assert len(syn) == 50
    assert {(s.obj, s.task) for s in syn} == {("039_brush", "cut"), ("007_mug", "cut")}
    assert len(d.training_lines()) == 56
    assert d.object_class["039_brush"] == "scrub_brush.n.01"
    for obj in d.objects:
        assert np.abs(d.cloud(obj)[:, :3].mean(0)).max() < 1e-6
        for k in range(2):  # both frames give the same centred pose
            np.testing.assert_allclose(d.grasp_pose(obj, k)[:3, 3], [0.01 * k, 0, 0], atol=1e-6)
    train, val, test = d.split("i", 0)
    assert [len(train), len(val), len(test)] == [3, 1, 2]
    assert [ln.synthetic for ln in train] == [False, False, True]
    assert [ln.synthetic for ln in test] == [False, True]
    ids, labels = d.pair_labels("039_brush", "brush")
    assert list(ids) == [0, 1] and list(labels) == [-1, -2]
    assert d.representative_point("039_brush", "brush") is None  # no positive
    np.testing.assert_allclose(d.representative_point("039_brush", "pick up"), [0, 0, 0], atol=1e-6)


def test_blank_trailing_line_is_dropped_silently(tmp_path):
    d = load_taskgrasp(write_taskgrasp_folder(str(tmp_path), trailing="\n"))
    assert len(d.lines) == 6


def test_bad_inputs_name_file_and_line(tmp_path):
    root = write_taskgrasp_folder(str(tmp_path), trailing="\n")
    tg = os.path.join(root, "taskgrasp")
    t2 = os.path.join(tg, "task2_results.txt")
    good = open(t2).read()
    write_file(t2, good.replace("039_brush-1-brush:-2", "039_brush-x-brush:-2"))
    with pytest.raises(ValueError, match=r"task2_results.txt:4: malformed"):
        load_taskgrasp(root)
    write_file(t2, good.replace("007_mug-0-drink:1", "007_mug-0-drink:7"))
    with pytest.raises(ValueError, match=r"task2_results.txt:5: malformed"):
        load_taskgrasp(root)
    write_file(t2, good)
    t1 = os.path.join(tg, "task1_results.txt")
    t1_good = open(t1).read()
    write_file(t1, t1_good.replace("Weak True", "Maybe"))
    with pytest.raises(ValueError, match=r"task1_results.txt:2: malformed"):
        load_taskgrasp(root)
    write_file(t1, t1_good)
    os.remove(os.path.join(tg, "misc.pkl"))
    with pytest.raises(ValueError, match=r"misc.pkl: file not found"):
        load_taskgrasp(root)
    write_file(os.path.join(tg, "misc.pkl"), [{}, {}, {}, NAME2WN])
    d = load_taskgrasp(root)
    split = os.path.join(tg, "splits_final", "i", "0")
    write_file(os.path.join(split, "val_split.txt"), "")
    with pytest.raises(ValueError, match=r"val_split.txt: empty split"):
        d.split("i", 0)
    write_file(os.path.join(split, "val_split.txt"), "039_brush-0-brush:-1\n099_cup-0-drink:1\n")
    with pytest.raises(ValueError, match=r"val_split.txt:2: object '099_cup' has no scan"):
        d.split("i", 0)
    with pytest.raises(ValueError, match=r"splits_final/i/1/train_split.txt: file not found"):
        d.split("i", 1)
    with pytest.raises(ValueError, match=r"grasps/5/grasp.npy: file not found"):
        d.grasp_pose("039_brush", 5)
    with pytest.raises(ValueError, match="mode"):
        d.split("x", 0)


def test_split_items_partition():
    folds = writer.split_items([f"o{i}" for i in range(13)], seed=1)
    tests = [x for _, _, te in folds for x in te]
    assert sorted(tests) == sorted(f"o{i}" for i in range(13))
    for tr, va, te in folds:
        assert not (set(tr) & set(va) or set(tr) & set(te) or set(va) & set(te)) and va


def test_make_dataset_command_parses():
    parser = argparse.ArgumentParser()
    commands.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(
        ["make-dataset", "--out", "x", "--instances-per-class", "2", "--seed", "5"])
    assert (args.out, args.instances_per_class, args.seed, args.func) == ("x", 2, 5, commands.run)
    assert args.grasps_per_object == writer.DEFAULT_GRASPS_PER_OBJECT
    args = parser.parse_args(["make-dataset", "--out", "x", "--grasps-per-object", "7"])
    assert args.grasps_per_object == 7


def test_make_dataset_command_passes_the_grasp_count(tmp_path, monkeypatch):
    seen = {}
    monkeypatch.setattr(writer, "make_dataset",
                        lambda out, *a, **kw: seen.update(kw) or {"objects": 0})
    parser = argparse.ArgumentParser()
    commands.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["make-dataset", "--out", str(tmp_path), "--grasps-per-object", "7",
                              "--no-progress"])
    assert args.func(args) == 0 and seen["grasps_per_object"] == 7


def test_grasp_labels_written_match_the_part_table(tiny):
    # Independent of the sampler: a grasp touches one set S of parts (both contacts, the centre);
    # its label for a task must be 1 when S lies within the task's allowed parts, -1 when S misses
    # them and 0 otherwise. So across the tasks of one grasp some S must explain every written
    # label, and S must hold the part nearest to the grasp centre on the rebuilt mesh.
    root, _ = tiny
    d = load_taskgrasp(root)
    labels = {}
    for ln in d.lines:
        labels.setdefault((ln.obj, ln.grasp_id), {})[ln.task] = ln.label
    assert {y for per in labels.values() for y in per.values()} >= {1, -1}
    for obj in d.objects[::3]:
        name = obj.split("_", 1)[1]
        parts = catalog.get_class(name).parts
        mesh = object_mesh(root, obj)
        poses = np.stack([d.grasp_pose(obj, g) for g in range(25)]).astype(np.float64)
        centre_part = mesh.nearest_part(poses[:, :3, 3] + d.cloud_mean(obj))
        for g in range(25):
            per = labels.get((obj, g), {})
            explaining = [set(touched) for size in (1, 2, 3)
                          for touched in itertools.combinations(range(len(parts)), size)
                          if all(_table_label(name, parts, touched, t) == y
                                 for t, y in per.items())]
            assert any(int(centre_part[g]) in t for t in explaining), (obj, g, per)


def _table_label(name, parts, touched, task):
    allowed = {parts.index(p) for p in catalog.allowed_parts(name, task)}
    inside = sum(t in allowed for t in touched)
    return 1 if inside == len(touched) else (-1 if inside == 0 else 0)


@pytest.mark.parametrize("n, size", [(0, 4), (3, 8), (50, 16), (16, 16)])
def test_subsample_and_pad(n, size):
    from jaxgrasp.data import subsample_and_pad

    pts = np.arange(n * 4, dtype=np.float64).reshape(n, 4)  # distinct rows, 4 columns kept
    out, mask = subsample_and_pad(pts, size, 7)
    keep = min(n, size)
    np.testing.assert_array_equal(mask, np.arange(size) < keep)
    np.testing.assert_array_equal(out[keep:], 0)
    perm = np.random.default_rng(7).permutation(n)[:size]   # the documented draw
    np.testing.assert_array_equal(out[:keep], pts[perm])
    assert out.dtype == np.float32 and len({tuple(r) for r in out[:keep]}) == keep
    with pytest.raises(ValueError, match="size"):
        subsample_and_pad(pts, 0, 7)


# ----------------------------------------------------------------- bad TaskGrasp folders
# Each case damages the hand-written folder (tests/taskgrasp_files.py) and reads it: the error
# names the file (and the line), and a pickle never runs code on the machine that loads it.


@pytest.fixture
def folder(tmp_path):
    """The hand-written TaskGrasp folder (tests/taskgrasp_files.py), written in `tmp_path`."""
    return write_taskgrasp_folder(str(tmp_path), trailing="\n")


def _tg(root, rel):
    return os.path.join(root, "taskgrasp", *rel.split("/"))


MUG_CLOUD = "scans/007_mug/fused_pc_clean.npy"
MUG_GRASPS = "scans/007_mug/fused_grasps_clean.npy"


def _edit(rel, index, value):
    """A damage: taskgrasp/`rel`'s array with `value` at `index`."""
    def damage(root):
        array = np.load(_tg(root, rel))
        array[index] = value
        np.save(_tg(root, rel), array)
    return damage


def _save(rel, array, **kwargs):
    return lambda root: np.save(_tg(root, rel), array, **kwargs)


def _truncate(rel):
    def damage(root):
        with open(_tg(root, rel), "rb") as f:
            data = f.read()
        with open(_tg(root, rel), "wb") as f:
            f.write(data[: len(data) // 2])
    return damage


def _append(rel, text: bytes):
    def damage(root):
        with open(_tg(root, rel), "ab") as f:
            f.write(text)
    return damage


def _prepend(rel, line: str):
    def damage(root):
        with open(_tg(root, rel)) as f:
            lines = f.readlines()
        with open(_tg(root, rel), "w") as f:
            f.writelines([line] + lines)
    return damage


def _pan_without_a_class(root):
    """A scanned object '050_pan' in split i/0 that misc.pkl gives no class."""
    os.makedirs(_tg(root, "scans/050_pan"))
    np.save(_tg(root, "scans/050_pan/fused_pc_clean.npy"), np.zeros((5, 6)))
    _append("splits_final/i/0/val_split.txt", b"050_pan-0-pour:1\n")(root)


def _load(root):
    return load_taskgrasp(root)


def _cloud(obj):
    return lambda root: load_taskgrasp(root).cloud(obj)


def _pose(obj, grasp):
    return lambda root: load_taskgrasp(root).grasp_pose(obj, grasp)


STRETCHED = np.diag([1.5, 1.5, 1.5, 1.0])  # a grasp rotation that is not orthonormal

BAD_FOLDERS = [
    pytest.param(_edit(MUG_CLOUD, (3, 1), np.nan), _cloud("007_mug"),
                 r"007_mug/fused_pc_clean.npy: cloud contains NaN or inf", id="nan-cloud"),
    pytest.param(_edit(MUG_CLOUD, (3, 1), np.inf), _cloud("007_mug"),
                 r"007_mug/fused_pc_clean.npy: cloud contains NaN or inf", id="inf-cloud"),
    pytest.param(_edit("scans/039_brush/grasps/1/grasp.npy", (0, 3), np.nan),
                 _pose("039_brush", 1), r"039_brush/grasps/1/grasp.npy: pose contains NaN",
                 id="nan-pose"),
    pytest.param(_append("task1_results.txt", b"007_mug-pour-\xff\xfeTrue\n"), _load,
                 r"task1_results.txt:6: not UTF-8", id="non-utf8-line"),
    pytest.param(_truncate(MUG_CLOUD), _cloud("007_mug"),
                 r"007_mug/fused_pc_clean.npy: cannot read cloud", id="truncated-npy"),
    pytest.param(_save(MUG_GRASPS, np.array([object(), object()], dtype=object),
                       allow_pickle=True), _pose("007_mug", 0),
                 r"007_mug/fused_grasps_clean.npy: cannot read poses", id="object-dtype-npy"),
    pytest.param(_pan_without_a_class, lambda root: load_taskgrasp(root).split("i", 0),
                 r"val_split.txt:2: object '050_pan' has no class in .*misc",
                 id="split-object-missing-from-misc"),
    pytest.param(_prepend("task2_results.txt", "../../etc-0-pick up:1\n"), _load,
                 "task2_results.txt:1: object id .* is not a plain folder name",
                 id="object-id-with-dots"),
    pytest.param(_prepend("task1_results.txt", "a/b-pick up-True\n"), _load,
                 "task1_results.txt:1: object id .* is not a plain folder name",
                 id="object-id-with-slash"),
    pytest.param(_prepend("task1_results.txt", "007_mug-pour:1-True\n"), _load,
                 "task1_results.txt:1: task 'pour:1'", id="colon-in-task1-task"),
    pytest.param(_prepend("task2_results.txt", "007_mug-0-pour:1:1\n"), _load,
                 "task2_results.txt:1: task 'pour:1'", id="colon-in-task2-task"),
    pytest.param(_append("task1_results.txt", b"007_mug-pick up-True\n007_mug-drink-False\n"),
                 _load, r"task1_results.txt:7: \('007_mug', 'drink'\) labelled 'False', but "
                        r"'True' on line 4", id="contradicting-task1-lines"),
    pytest.param(_save(MUG_CLOUD, np.zeros((10, 7))), _cloud("007_mug"),
                 r"fused_pc_clean.npy: expected an \(N, 6\) cloud", id="seven-column-cloud"),
    pytest.param(_save(MUG_GRASPS, np.stack([STRETCHED, np.eye(4)])), _pose("007_mug", 0),
                 r"fused_grasps_clean.npy\[0\]: grasp rotation is not orthonormal",
                 id="stretched-fused-grasp"),
    pytest.param(_save("scans/039_brush/grasps/0/grasp.npy", STRETCHED), _pose("039_brush", 0),
                 r"grasps/0/grasp.npy: grasp rotation is not orthonormal",
                 id="stretched-grasp-file"),
]


@pytest.mark.parametrize("damage, read, message", BAD_FOLDERS)
def test_a_damaged_folder_is_refused_naming_the_file(folder, damage, read, message):
    damage(folder)
    with pytest.raises(ValueError, match=message):
        read(folder)


def test_identical_duplicate_task1_lines_are_fine(folder):
    _append("task1_results.txt", b"007_mug-drink-True\n")(folder)
    assert load_taskgrasp(folder).task1[("007_mug", "drink")] == "True"


class _Payload:
    """Unpickling this calls os.mkdir(marker): what a `__reduce__` payload would do."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return os.mkdir, (self.marker,)


@pytest.mark.parametrize("rel", ["class_list.pkl", "taskgrasp/misc.pkl",
                                 "knowledge_graph/kb2_task_wn_noi/graph_data.pkl"])
def test_pickled_payload_does_not_run(folder, tmp_path, rel):
    marker = str(tmp_path / "payload_ran")
    with open(os.path.join(folder, rel), "wb") as f:
        pickle.dump([_Payload(marker)], f)
    with pytest.raises(ValueError, match=f"{os.path.basename(rel)}.*refused global posix.mkdir"):
        load_taskgrasp(folder)
    assert not os.path.exists(marker)


def test_pickles_with_numpy_and_networkx_views_still_load(folder):
    g = nx.DiGraph()
    g.add_edge("scrub_brush.n.01", "pick up", relation="UsedForTask")
    _ = g.nodes, g.adj, g.succ, g.pred, g.edges  # cached views that pickles carry
    write_file(os.path.join(folder, "knowledge_graph", "kb2_task_wn_noi", "graph_data.pkl"),
               [g, [("039_brush", "scrub_brush.n.01", np.array([1.0, 2.0]))]])
    d = load_taskgrasp(folder)
    assert list(d.graph.edges) == [("scrub_brush.n.01", "pick up")]
    np.testing.assert_array_equal(d.seeds[0][2], [1.0, 2.0])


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
