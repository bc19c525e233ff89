"""Test support: a TaskGrasp data folder written by hand, file by file, for the reader tests and
their bad-input cases (tests/test_data.py).

`write_taskgrasp_folder(root)` writes two objects: 039_brush (per-grasp pose files, a cloud
centred away from the origin) and 007_mug (only the fused pose array), six stage-2 labels, the
task-1 labels, the knowledge graph, misc.pkl's object -> WordNet map (`NAME2WN`) and split i/0.
"""

import os
import pickle

import networkx as nx
import numpy as np

NAME2WN = {"039_brush": "scrub_brush.n.01", "007_mug": "mug.n.04"}


def write_file(path, obj) -> None:
    """Writes `obj` to `path` (its folders made): `.npy` with np.save, `.pkl` pickled, else text."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    if path.endswith(".npy"):
        np.save(path, obj)
    elif path.endswith(".pkl"):
        with open(path, "wb") as f:
            pickle.dump(obj, f)
    else:
        with open(path, "w") as f:
            f.write(obj)


def _pose(x):
    p = np.eye(4)
    p[:3, 3] = x
    return p


def write_taskgrasp_folder(root: str, trailing: str = "039_brush-1-pick up:1\n") -> str:
    """Writes the folder under `root` and returns `root`.

    `trailing` is task2_results.txt's last line, which the reader drops as the reference loader
    does: the default is a valid record (dropped with a warning), "\\n" a blank line (silently).
    """
    tg = os.path.join(root, "taskgrasp")
    write_file(os.path.join(root, "class_list.pkl"), ["scrub_brush.n.01", "mug.n.04"])
    g = nx.DiGraph()
    g.add_edge("scrub_brush.n.01", "tool.n.01", relation="IsA")
    g.add_edge("scrub_brush.n.01", "pick up", relation="UsedForTask")
    write_file(os.path.join(root, "knowledge_graph", "kb2_task_wn_noi", "graph_data.pkl"),
               [g, [("039_brush", "scrub_brush.n.01", "brush")]])
    write_file(os.path.join(tg, "misc.pkl"), [{}, {}, {}, NAME2WN])
    write_file(os.path.join(tg, "task1_results.txt"),
               "039_brush-pick up-True\n039_brush-brush-Weak True\n039_brush-cut-False\n"
               "007_mug-drink-True\n007_mug-cut-Weak False\n")
    write_file(os.path.join(tg, "task2_results.txt"),
               "039_brush-0-pick up:1\n039_brush-1-pick up:0\n039_brush-0-brush:-1\n"
               "039_brush-1-brush:-2\n007_mug-0-drink:1\n007_mug-1-drink:-1\n" + trailing)
    rng = np.random.default_rng(0)
    for obj, offset in (("039_brush", [1.0, 2.0, 0.5]), ("007_mug", [-0.3, 0.1, 0.2])):
        xyz = rng.normal(size=(50, 3)) * 0.02 + offset
        pc = np.concatenate([xyz, rng.integers(0, 256, (50, 3))], 1)
        d = os.path.join(tg, "scans", obj)
        write_file(os.path.join(d, "fused_pc_clean.npy"), pc)
        mean = pc[:, :3].mean(0)
        fused = np.stack([_pose(mean + [0.01 * k, 0, 0]) for k in range(2)])
        write_file(os.path.join(d, "fused_grasps_clean.npy"), fused)
        if obj == "039_brush":
            for k in range(2):
                write_file(os.path.join(d, "grasps", str(k), "grasp.npy"), _pose([0.01 * k, 0, 0]))
    split = os.path.join(tg, "splits_final", "i", "0")
    write_file(os.path.join(split, "train_split.txt"),
               "039_brush-0-pick up:1\n039_brush-1-pick up:0\n039_brush-3-cut:-1\n")
    write_file(os.path.join(split, "val_split.txt"), "039_brush-0-brush:-1\n")
    write_file(os.path.join(split, "test_split.txt"), "007_mug-0-drink:1\n007_mug-4-cut:-1\n")
    return root
