"""What training reads from a data set (`TaskGraspSource`), loading one, and its train / val arrays.

`jaxgrasp.data.TaskGraspData` (a TaskGrasp-format folder) is the real source; tests use an
in-memory fake (tests/fakes.py). Both implement the protocols below in full, so training code reads
attributes directly, never by `getattr` with a default.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from train import batches
from train.partial_views import training_views


@runtime_checkable
class GraspRecord(Protocol):
    """One labelled (object, grasp, task) line; `positive` is label == 1, `synthetic` a task1
    negative."""

    obj: str
    grasp_id: int
    task: str
    label: int
    positive: bool
    synthetic: bool


@runtime_checkable
class TaskGraspSource(Protocol):
    """A TaskGrasp-format data set as training and evaluation read it.

    Attributes:
      root: the folder it was read from (the fake's is a name).
      objects, tasks, classes: object ids, task names, class synsets.
      name2wn: object id -> class synset as misc.pkl stores it (docs/spec.md#6 groups by it).
      object_class: object id -> class synset.
      stage2_pairs: the (object, task) pairs with Stage-2 labels (task1 True / Weak True).
      graph: the knowledge graph as a networkx.DiGraph.
    """

    root: str
    objects: list
    tasks: list
    classes: list
    name2wn: dict
    stage2_pairs: set
    graph: Any

    @property
    def object_class(self) -> dict: ...

    def split(self, mode: str, fold: int) -> tuple[list, list, list]:
        """(train, val, test) lists of GraspRecord."""

    def cloud(self, obj: str) -> np.ndarray:
        """[M, >=3] cloud of `obj`, centred on its mean (xyz first)."""

    def cloud_mean(self, obj: str) -> np.ndarray:
        """[3] the mean `cloud` was centred on."""

    def grasp_pose(self, obj: str, grasp_id: int) -> np.ndarray:
        """[4, 4] grasp pose in the frame of `cloud(obj)`."""


def check_data_root(root: str | Path) -> Path:
    """Fails early (before any compile) on a missing, empty or wrongly laid-out data folder."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"data root {root} does not exist (make one with "
                                "`jaxgrasp make-dataset`)")
    needed = [
        "taskgrasp/task2_results.txt", "taskgrasp/task1_results.txt", "taskgrasp/misc.pkl",
        "taskgrasp/scans", "taskgrasp/splits_final",
        "knowledge_graph/kb2_task_wn_noi/graph_data.pkl",
    ]
    missing = [p for p in needed if not (root / p).exists()]
    if missing:
        what = "is empty" if not any(root.iterdir()) else "is not a TaskGrasp-format folder"
        raise FileNotFoundError(f"data root {root} {what}: missing {', '.join(missing)} "
                                "(docs/spec.md#6 layout)")
    return root


def graph_of(data: TaskGraspSource):
    """The `jaxgrasp.graph.KnowledgeGraph` of a source's networkx graph."""
    from jaxgrasp.graph import from_networkx

    return from_networkx(data.graph, tasks=data.tasks, classes=data.classes)


def load_data(root: str | Path):
    """(TaskGraspData, KnowledgeGraph) of a data folder, after `check_data_root`."""
    from jaxgrasp.data import load_taskgrasp

    data = load_taskgrasp(check_data_root(root))
    return data, graph_of(data)


def split_arrays(data: TaskGraspSource, graph, config, progress: bool = True):
    """(train, val) as (PairArrays, PairIndex) of the configured split and fold (val None if empty).

    `progress` shows a bar while partial views are rendered (the first run on a data set).

    Raises:
      ValueError: a cloud or grasp pose that is not finite (naming the split, object and pair).
    """
    d, t = config.data, config.train
    train_recs, val_recs, _ = data.split(d.split, d.fold)
    if t.val_pairs:
        pair = lambda r: (r.obj, r.task)
        keep = list(dict.fromkeys(pair(r) for r in val_recs if not r.synthetic))
        keep = set(keep[: t.val_pairs])
        val_recs = [r for r in val_recs if pair(r) in keep]
    common = {"cloud_points": max(d.cloud_points, config.model.num_points), "seed": t.seed}
    views = None
    if d.partial_views:
        objects = dict.fromkeys(r.obj for r in train_recs)
        cache = Path(d.root) / "cache" / "partial_views"
        views = training_views(data, objects, d.partial_views, t.seed, progress=progress,
                               cache_dir=cache)
    build = lambda max_grasps=None: batches.build_pairs(
        data, train_recs, graph, balance_classes=t.balance_classes,
        include_synthetic=d.synthetic_negatives, max_grasps=max_grasps, views=views, **common)
    train = build()
    if train[0].grasps.shape[1] < t.grasps_per_pair:  # pad every pair to the B slots a step draws
        train = build(t.grasps_per_pair)
    val = (batches.build_pairs(data, val_recs, graph, include_synthetic=False, **common)
           if val_recs else None)
    check_finite(*train, f"split {d.split}/{d.fold} train")
    if val is not None:
        check_finite(*val, f"split {d.split}/{d.fold} validation")
    return train, val


def check_finite(arrays, index, what: str) -> None:
    """ValueError naming the objects / pairs of `what` whose cloud points or grasp poses are not
    finite."""
    points_ok = np.isfinite(np.asarray(arrays.clouds)).all(-1) | ~np.asarray(arrays.cloud_mask)
    bad_objects = [index.objects[i] for i in np.flatnonzero(~points_ok.all(1))]
    if bad_objects:
        raise ValueError(f"{what}: the cloud of object(s) {bad_objects[:5]} holds NaN/inf points "
                         f"({len(bad_objects)} object(s) in all)")
    poses_ok = np.isfinite(np.asarray(arrays.grasps)).all((-1, -2)) | ~np.asarray(arrays.grasp_mask)
    bad_pairs = [index.pairs[p] for p in np.flatnonzero(~poses_ok.all(1))]
    if bad_pairs:
        raise ValueError(f"{what}: the grasp poses of pair(s) {bad_pairs[:5]} hold NaN/inf "
                         f"({len(bad_pairs)} pair(s) in all)")
