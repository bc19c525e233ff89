"""Writes the synthetic world as a TaskGrasp folder (docs/spec.md#6), readable by `load_taskgrasp`.

Per object: a procedural instance is placed on the table at a random yaw and offset (the
"original" scan frame, not centred), rendered from `views` cameras, fused on a voxel grid into
`fused_pc_clean.npy`; 25 antipodal grasps are sampled on the mesh; Stage-1 labels come from the
catalog table and Stage-2 labels from the grasps' contact parts. Extra files of ours, which the
reader does not need: `scans/<obj>/part_labels.npy` ([N] int16 part of each cloud point) and
`scans/<obj>/meta.json` (class, shape seed, placement, part names, camera positions), enough to
rebuild the exact mesh (`object_mesh`).
"""

from __future__ import annotations

import json
import os
import pickle

import networkx as nx
import numpy as np
from tqdm import tqdm

from jaxgrasp import validation
from jaxgrasp.data import DEFAULT_GRASPS_PER_OBJECT, DEFAULT_INSTANCES_PER_CLASS
from jaxgrasp.data.taskgrasp import SPLIT_MODES, SPLIT_PARTS, parse_task1_line, parse_task2_line
from jaxgrasp.world import camera, catalog, grasps, scene, shapes

NUM_FOLDS = 4
VAL_FRACTION = 0.10
GRAPH_DIR = os.path.join("knowledge_graph", "kb2_task_wn_noi")


def make_dataset(out_dir: str, instances_per_class: int = DEFAULT_INSTANCES_PER_CLASS,
                 seed: int = 0, progress: bool = True, *, classes=None, views: int = 6,
                 intrinsics: camera.Intrinsics = camera.Intrinsics(), voxel: float = 0.002,
                 max_points: int = 20000, noise: bool = False,
                 grasps_per_object: int = DEFAULT_GRASPS_PER_OBJECT) -> dict:
    """Generates the data set under `out_dir` (the folder that will hold `taskgrasp/`).

    Deterministic for a given seed and arguments. Classes default to every catalog class.

    Args:
      instances_per_class: objects per class.
      views: rendered views fused into each object's cloud.
      intrinsics: the camera; `Intrinsics().scaled(0.25)` makes tiny test sets.
      voxel: fusion voxel size in metres; grown by 25% steps until a cloud has at most
        `max_points` points.
      noise: add VGN-style depth noise to every view.
    Returns:
      sizes: {'objects', 'grasps', 'task1_lines', 'task2_lines', 'synthetic_lines'}.
    """
    for name, value, least in (("instances_per_class", instances_per_class, 1),
                               ("views", views, 1), ("grasps_per_object", grasps_per_object, 1),
                               ("max_points", max_points, 20)):
        validation.check_range(name, value, least, integer=True)
    validation.check_range("voxel", voxel, 0.0, low_open=True)
    names = list(classes) if classes is not None else [c.name for c in catalog.CLASSES]
    cls = [catalog.get_class(n) for n in names]
    tg = os.path.join(out_dir, "taskgrasp")
    os.makedirs(os.path.join(tg, "scans"), exist_ok=True)
    jobs = [(c, k) for c in cls for k in range(instances_per_class)]
    obj_ids = [catalog.object_id(i, c.name) for i, (c, _) in enumerate(jobs)]

    task1, task2 = [], []
    bar = tqdm(jobs, desc="make-dataset", disable=not progress)
    for i, ((c, _), obj) in enumerate(zip(bar, obj_ids)):
        labels = _write_object(tg, obj, c, np.random.default_rng([seed, i]), views, intrinsics,
                               voxel, max_points, noise, grasps_per_object)
        for task in catalog.TASKS:
            label = catalog.task1_label(c.name, task)
            task1.append(f"{obj}-{task}-{label}\n")
            if label in catalog.TASK1_POSITIVE:
                task2 += [f"{obj}-{g}-{task}:{int(y)}\n" for g, y in enumerate(labels[task])]
    _write_lines(os.path.join(tg, "task1_results.txt"), task1)
    # The reference loader drops the file's last line, so the file ends with a blank one.
    _write_lines(os.path.join(tg, "task2_results.txt"), task2 + ["\n"])
    synthetic = [f"{o}-{g}-{t}:-1\n" for line in task1
                 for o, t, lab in [parse_task1_line(line)] if lab not in catalog.TASK1_POSITIVE
                 for g in range(grasps_per_object)]
    _write_metadata(out_dir, cls, obj_ids, jobs)
    _write_splits(tg, synthetic + task2, {o: c.synset for o, (c, _) in zip(obj_ids, jobs)}, seed)
    return {"objects": len(obj_ids), "grasps": len(obj_ids) * grasps_per_object,
            "task1_lines": len(task1), "task2_lines": len(task2), "synthetic_lines": len(synthetic)}


def _write_lines(path: str, lines) -> None:
    with open(path, "w") as f:
        f.writelines(lines)


def _write_object(tg, obj, cls, rng, views, intr, voxel, max_points, noise, num_grasps) -> dict:
    shape_seed = int(rng.integers(1 << 31))
    yaw, xy = float(rng.uniform(0, 2 * np.pi)), rng.uniform(-0.1, 0.1, 2)
    mesh = scene.place(shapes.make_object(cls.name, shape_seed), yaw, xy)
    sc = scene.Scene((mesh,))
    radius = float(rng.uniform(0.5, 0.65))
    eyes = scene.candidate_eyes(sc.centre, views, radius, (20.0, 70.0))
    observed = [scene.observe(sc, camera.look_at_pose(e, sc.centre), intr,
                              noise_rng=rng if noise else None) for e in eyes]
    cloud = scene.fuse(observed, voxel).target()
    while len(cloud.points) > max_points:
        voxel *= 1.25
        cloud = scene.fuse(observed, voxel).target()
    if len(cloud.points) < 20:
        raise RuntimeError(f"{obj}: only {len(cloud.points)} points observed")
    rgb = _colours(cloud.part, len(cls.parts), rng)
    pc = np.concatenate([cloud.points, rgb], 1).astype(np.float32)
    gs = grasps.sample_grasps(mesh, num_grasps, rng)
    mean = pc[:, :3].mean(0)
    d = os.path.join(tg, "scans", obj)
    os.makedirs(d, exist_ok=True)
    np.save(os.path.join(d, "fused_pc_clean.npy"), pc)
    np.save(os.path.join(d, "fused_grasps_clean.npy"), gs.poses)
    np.save(os.path.join(d, "part_labels.npy"), cloud.part.astype(np.int16))
    for g, pose in enumerate(gs.poses):
        os.makedirs(os.path.join(d, "grasps", str(g)), exist_ok=True)
        centred = pose.copy()
        centred[:3, 3] -= mean
        np.save(os.path.join(d, "grasps", str(g), "grasp.npy"), centred)
    with open(os.path.join(d, "meta.json"), "w") as f:
        json.dump({"class": cls.name, "synset": cls.synset, "shape_seed": shape_seed, "yaw": yaw,
                   "xy": [float(v) for v in xy], "parts": list(cls.parts),
                   "camera_positions": np.round(eyes, 6).tolist()}, f, indent=1)
    return {task: grasps.task_labels(gs, cls.parts, catalog.allowed_parts(cls.name, task))
            for task in catalog.TASKS}


def object_mesh(root: str, obj: str) -> shapes.PartMesh:
    """Rebuilds the exact mesh of a generated object, in the original (written) frame."""
    path = os.path.join(root, "taskgrasp", "scans", obj, "meta.json")
    with open(path) as f:
        meta = json.load(f)
    obj_mesh = shapes.make_object(meta["class"], meta["shape_seed"])
    return scene.place(obj_mesh, meta["yaw"], meta["xy"])


def _colours(part, num_parts, rng) -> np.ndarray:
    palette = np.random.default_rng(int(rng.integers(1 << 31))).uniform(40, 230, (num_parts, 3))
    rgb = palette[np.maximum(part, 0)] + rng.normal(0, 6, (len(part), 3))
    return np.clip(np.round(rgb), 0, 255)


def knowledge_graph(classes, obj_ids, obj_classes):
    """TaskGrasp-style graph: nodes are synsets, hypernyms, the root and tasks; edges
    class -> hypernym -> ... -> root ('IsA') and class -> task ('UsedForTask', task1 True /
    Weak True). Seeds are (object id, synset, ConceptNet name)."""
    g = nx.DiGraph()
    g.add_node(catalog.ROOT)
    for child, parent in catalog.HYPERNYMS.items():
        g.add_edge(child, parent, relation="IsA")
    for task in catalog.TASKS:
        g.add_node(task)
    for c in classes:
        g.add_edge(c.synset, c.hypernym, relation="IsA")
        for task, (label, _) in c.tasks.items():
            if label in catalog.TASK1_POSITIVE:
                g.add_edge(c.synset, task, relation="UsedForTask")
    seeds = [(o, c.synset, c.conceptnet) for o, c in zip(obj_ids, obj_classes)]
    return g, seeds


def _write_metadata(out_dir, cls, obj_ids, jobs) -> None:
    obj_cls = [c for c, _ in jobs]
    with open(os.path.join(out_dir, "class_list.pkl"), "wb") as f:
        pickle.dump([c.synset for c in cls], f)
    graph, seeds = knowledge_graph(cls, obj_ids, obj_cls)
    os.makedirs(os.path.join(out_dir, GRAPH_DIR), exist_ok=True)
    with open(os.path.join(out_dir, GRAPH_DIR, "graph_data.pkl"), "wb") as f:
        pickle.dump([graph, seeds], f)
    wn2name = {c.synset: c.name for c in cls}
    wn2cn = {c.synset: c.conceptnet for c in cls}
    name2cn = {o: c.conceptnet for o, c in zip(obj_ids, obj_cls)}
    name2wn = {o: c.synset for o, c in zip(obj_ids, obj_cls)}
    with open(os.path.join(out_dir, "taskgrasp", "misc.pkl"), "wb") as f:
        pickle.dump([wn2name, wn2cn, name2cn, name2wn], f)


def split_items(items, seed: int, folds: int = NUM_FOLDS, val_fraction: float = VAL_FRACTION):
    """Cross-validation over held-out items: fold k tests the k-th quarter of the shuffled items
    (the last fold takes the remainder); val is `val_fraction` of the others (at least one).

    Returns:
      [(train, val, test)] per fold, each a sorted list of items.
    """
    items = sorted(set(items))
    if len(items) < folds + 2:
        raise ValueError(f"need at least {folds + 2} items for {folds} folds, got {len(items)}")
    rng = np.random.default_rng(seed)
    order = [items[i] for i in rng.permutation(len(items))]
    per = len(items) // folds
    out = []
    for k in range(folds):
        test = order[k * per:] if k == folds - 1 else order[k * per:(k + 1) * per]
        rest = [x for x in order if x not in test]
        rest = [rest[i] for i in rng.permutation(len(rest))]
        n_val = max(1, int(round(val_fraction * len(rest))))
        out.append((sorted(rest[n_val:]), sorted(rest[:n_val]), sorted(test)))
    return out


def _write_splits(tg, lines, name2wn, seed) -> None:
    parsed = []
    for line in lines:
        rec = parse_task2_line(line)
        parsed.append({"i": rec.obj, "o": name2wn[rec.obj], "t": rec.task})
    for mode_i, mode in enumerate(SPLIT_MODES):
        folds = split_items([p[mode] for p in parsed], seed * 31 + mode_i)
        for k, (train, val, test) in enumerate(folds):
            d = os.path.join(tg, "splits_final", mode, str(k))
            os.makedirs(d, exist_ok=True)
            for name, items in zip(SPLIT_PARTS, (train, val, test), strict=True):
                keep = set(items)
                _write_lines(os.path.join(d, f"{name}_split.txt"),
                             [ln for ln, p in zip(lines, parsed) if p[mode] in keep])
                _write_lines(os.path.join(d, f"{name}_{mode}.txt"), [f"{x}\n" for x in items])
