"""Reader of a TaskGrasp folder (the real data set or ours), docs/spec.md#6.

Quirks handled:
- task names contain spaces ('pick up'): a task2 line `{obj}-{grasp_id}-{task}:{label}` is split at
  the last ':' and then at the first two '-'; a task1 line `{obj}-{task}-{label}` at the first and
  the last '-' (the label may be 'Weak True').
- only label 1 is positive; 0 (unclear), -1 and -2 are negatives; lines keep the written label.
- the last line of task2_results.txt is dropped, as the reference loader does (`trailing_line`
  keeps it; a warning is raised when it looked like a real record).
- object-task pairs labelled False / Weak False in task1 give 25 synthetic negatives (label -1,
  `synthetic=True`) for training; the split files of the reference already contain them.
- clouds are centred on their mean; `grasps/<gid>/grasp.npy` is already in that frame, while
  `fused_grasps_clean.npy` is in the original frame (its translation has the mean subtracted).
A missing or malformed file or line raises a ValueError naming the file (and line number); a split
that is empty or names an object without a scan is an error, never silently dropped. So are text
that is not UTF-8, a truncated or non-numeric `.npy`, NaN/inf in a cloud or pose, a grasp rotation
that is not orthonormal, an object id that is not a plain folder name (`../x`), a task name holding
':' and two task1 lines that label one pair differently.

The pickles are read by `safe_pickle.load`, which refuses any global outside builtin containers,
networkx graphs and NumPy arrays: a data set cannot run code on the machine that loads it.
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from typing import NamedTuple

import numpy as np

from jaxgrasp.data import safe_pickle
from jaxgrasp.labels import GRASP_LABELS, TASK1_LABELS, TASK1_POSITIVE

SYNTHETIC_GRASPS = 25
SPLIT_MODES = ("i", "o", "t")
#: What each split mode holds out (the paper's names).
SPLIT_MODE_NAMES = {"i": "Object Instance Generalization", "o": "Object Class Generalization",
                    "t": "Task Generalization"}
#: The parts of one fold, `splits_final/<mode>/<fold>/<part>_split.txt`.
SPLIT_PARTS = ("train", "val", "test")
#: Tolerance on `R^T R = I` for a grasp rotation (poses are stored as float32).
ORTHONORMAL_TOL = 1e-3


class GraspLine(NamedTuple):
    """One labelled (object, grasp, task) sample.

    `label` is the written integer (1 / 0 / -1 / -2); `positive` is label == 1; `synthetic` marks a
    Stage-1 negative (object-task pair labelled False / Weak False); `source` is 'file:line'.
    """

    obj: str
    grasp_id: int
    task: str
    label: int
    positive: bool
    synthetic: bool = False
    source: str = ""


def parse_task2_line(line: str, source: str = "?") -> GraspLine:
    """Parses `{obj}-{grasp_id}-{task}:{label}`; ValueError naming `source` when malformed."""
    text = line.rstrip("\r\n")
    try:
        desc, label_s = text.rsplit(":", 1)
        obj, gid_s, task = desc.split("-", 2)
        gid, label = int(gid_s), int(label_s)
    except ValueError:
        raise ValueError(f"{source}: malformed grasp line {text!r} "
                         "(expected '{obj}-{grasp_id}-{task}:{label}')") from None
    if not obj or not task.strip() or label not in GRASP_LABELS or gid < 0:
        raise ValueError(f"{source}: malformed grasp line {text!r} (label must be one of "
                         f"{GRASP_LABELS}, grasp id >= 0, non-empty object and task)")
    _check_names(obj, task, text, source)
    return GraspLine(obj, gid, task, label, label == 1, False, source)


def _check_names(obj: str, task: str, text: str, source: str) -> None:
    # Object ids become folder names under scans/: a separator or '..' would read outside the
    # data root. A ':' in a task is a mis-split label ('pour:1').
    if "/" in obj or "\\" in obj or "\0" in obj or obj in (".", ".."):
        raise ValueError(f"{source}: object id {obj!r} in {text!r} is not a plain folder name")
    if ":" in task:
        raise ValueError(f"{source}: task {task!r} in {text!r} contains ':'")


def parse_task1_line(line: str, source: str = "?"):
    """Parses `{obj}-{task}-{label}` -> (obj, task, label); ValueError naming `source`."""
    text = line.rstrip("\r\n")
    parts = text.split("-", 1)
    if len(parts) == 2 and "-" in parts[1]:
        task, label = parts[1].rsplit("-", 1)
        if parts[0] and task.strip() and label in TASK1_LABELS:
            _check_names(parts[0], task, text, source)
            return parts[0], task, label
    raise ValueError(f"{source}: malformed task1 line {text!r} "
                     f"(expected '{{obj}}-{{task}}-{{label}}', label in {TASK1_LABELS})")


def _read_lines(path: str) -> list:
    """The lines of a UTF-8 text file, newlines kept; ValueError naming `path:line` otherwise."""
    if not os.path.isfile(path):
        raise ValueError(f"{path}: file not found")
    with open(path, "rb") as f:
        raw = f.read().splitlines(keepends=True)
    lines = []
    for n, line in enumerate(raw, 1):
        try:
            lines.append(line.decode("utf-8"))
        except UnicodeDecodeError as e:
            raise ValueError(f"{path}:{n}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    return lines


def _load_pickle(path: str):
    if not os.path.isfile(path):
        raise ValueError(f"{path}: file not found")
    try:
        with open(path, "rb") as f:
            return safe_pickle.load(f)
    except Exception as e:  # any unpickling failure, a refused global included, is a bad file
        raise ValueError(f"{path}: cannot unpickle ({type(e).__name__}: {e})") from None


def _load_npy(path: str, kind: str) -> np.ndarray:
    """A finite numeric array from `path` (never unpickled); ValueError naming the file."""
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:  # truncated, not .npy, or an object array
        raise ValueError(f"{path}: cannot read {kind} ({type(e).__name__}: {e})") from None
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise ValueError(f"{path}: expected a numeric {kind}, got dtype {arr.dtype}")
    bad = ~np.isfinite(arr)
    if bad.any():
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{path}: {kind} contains NaN or inf (first at index {first})")
    return arr


def _check_rigid(pose: np.ndarray, where: str) -> None:
    r = pose[:3, :3].astype(np.float64)
    err = float(np.abs(r.T @ r - np.eye(3)).max())
    if err > ORTHONORMAL_TOL or np.linalg.det(r) < 0:
        raise ValueError(f"{where}: grasp rotation is not orthonormal with det +1 "
                         f"(max |R^T R - I| = {err:.3g})")
    if not np.allclose(pose[3], [0, 0, 0, 1], atol=1e-6):
        raise ValueError(f"{where}: last row of the pose must be [0, 0, 0, 1], got {pose[3]}")


@dataclasses.dataclass
class TaskGraspData:
    """A loaded TaskGrasp folder. Clouds and grasps are loaded lazily and cached.

    Attributes:
      root: the folder holding `taskgrasp/`.
      objects: sorted object ids (those named in task1 or task2).
      tasks: tasks in order of first appearance in task1_results.txt.
      classes: class_list.pkl (class synsets).
      name2wn, object_class: object id -> class synset (misc.pkl).
      misc: [wn2name, wn2cn, name2cn, name2wn] as stored.
      graph, seeds: the knowledge graph (networkx DiGraph) and its seeds, or None when absent.
      task1: {(obj, task): 'True' | 'Weak True' | 'False' | 'Weak False'}.
      lines: task2 records kept (trailing line dropped), in file order.
      trailing_line: the dropped last line of task2_results.txt (None for an empty file).
      stage2_pairs: (obj, task) pairs labelled True / Weak True in task1 (the evaluated pairs).
    """

    root: str
    objects: list
    tasks: list
    classes: list
    name2wn: dict
    misc: list
    graph: object
    seeds: list
    task1: dict
    lines: list
    trailing_line: str | None
    stage2_pairs: set
    _cache: dict = dataclasses.field(default_factory=dict, repr=False)

    @property
    def object_class(self) -> dict:
        return self.name2wn

    @property
    def scans_dir(self) -> str:
        return os.path.join(self.root, "taskgrasp", "scans")

    @property
    def task1_negative_pairs(self) -> list:
        """(obj, task) pairs labelled False / Weak False, in task1 order."""
        return [p for p, lab in self.task1.items() if lab not in TASK1_POSITIVE]

    def synthetic_lines(self, num_grasps: int = SYNTHETIC_GRASPS) -> list:
        """The Stage-1 negatives: every grasp id of every False / Weak False pair, label -1."""
        return [GraspLine(o, g, t, -1, False, True, "task1_results.txt")
                for o, t in self.task1_negative_pairs for g in range(num_grasps)]

    def training_lines(self) -> list:
        """`lines` plus `synthetic_lines()` (the reference's training pool)."""
        return self.lines + self.synthetic_lines()

    def has_scan(self, obj: str) -> bool:
        return os.path.isfile(os.path.join(self.scans_dir, obj, "fused_pc_clean.npy"))

    def _raw_cloud(self, obj: str) -> np.ndarray:
        key = ("pc", obj)
        if key not in self._cache:
            path = os.path.join(self.scans_dir, obj, "fused_pc_clean.npy")
            if not os.path.isfile(path):
                raise ValueError(f"{path}: file not found (no scan for object {obj!r})")
            pc = _load_npy(path, "cloud")
            if pc.ndim != 2 or pc.shape[1] != 6 or len(pc) == 0:
                raise ValueError(f"{path}: expected an (N, 6) cloud (x, y, z, r, g, b), got shape "
                                 f"{pc.shape}")
            self._cache[key] = pc.astype(np.float64)
        return self._cache[key]

    def cloud_mean(self, obj: str) -> np.ndarray:
        """[3] mean of the raw cloud (the offset between the original and the centred frame)."""
        return self._raw_cloud(obj)[:, :3].mean(0)

    def cloud(self, obj: str) -> np.ndarray:
        """[N, 6] float32 x, y, z (mean-centred), r, g, b (0-255)."""
        pc = self._raw_cloud(obj).copy()
        pc[:, :3] -= pc[:, :3].mean(0)
        return pc.astype(np.float32)

    def grasp_pose(self, obj: str, grasp_id: int) -> np.ndarray:
        """[4, 4] float32 grasp pose in the centred frame of `cloud(obj)`.

        From `grasps/<gid>/grasp.npy` (already centred) when present, else from
        `fused_grasps_clean.npy` (original frame, mean subtracted).
        """
        path = os.path.join(self.scans_dir, obj, "grasps", str(grasp_id), "grasp.npy")
        if os.path.isfile(path):
            pose = _load_npy(path, "pose")
            if pose.shape != (4, 4):
                raise ValueError(f"{path}: expected a (4, 4) pose, got shape {pose.shape}")
            _check_rigid(pose, path)
            return pose.astype(np.float32)
        fused = self._fused_grasps(obj)
        if fused is None or not 0 <= grasp_id < len(fused):
            raise ValueError(f"{path}: file not found, and fused_grasps_clean.npy of {obj!r} "
                             f"has no grasp {grasp_id}")
        pose = fused[grasp_id].astype(np.float64).copy()
        _check_rigid(pose, f"{os.path.join(self.scans_dir, obj, 'fused_grasps_clean.npy')}"
                           f"[{grasp_id}]")
        pose[:3, 3] -= self.cloud_mean(obj)
        return pose.astype(np.float32)

    def _fused_grasps(self, obj: str):
        key = ("fused", obj)
        if key not in self._cache:
            path = os.path.join(self.scans_dir, obj, "fused_grasps_clean.npy")
            arr = _load_npy(path, "poses") if os.path.isfile(path) else None
            if arr is not None and (arr.ndim != 3 or arr.shape[1:] != (4, 4)):
                raise ValueError(f"{path}: expected (G, 4, 4) poses, got shape {arr.shape}")
            self._cache[key] = arr
        return self._cache[key]

    def grasp_ids(self, obj: str) -> list:
        """Grasp ids with a pose (per-grasp files, else the fused array)."""
        d = os.path.join(self.scans_dir, obj, "grasps")
        if os.path.isdir(d):
            return sorted(int(g) for g in os.listdir(d) if g.isdigit())
        fused = self._fused_grasps(obj)
        return list(range(0 if fused is None else len(fused)))

    def control_points(self, obj: str, grasp_id: int) -> np.ndarray:
        """[6, 3] docs/spec.md#3 control points of a grasp, centred frame."""
        from jaxgrasp import gripper

        return np.asarray(gripper.control_points(self.grasp_pose(obj, grasp_id)))

    def pair_labels(self, obj: str, task: str):
        """Stage-2 grasps of one pair: (grasp ids [B] int, written labels [B] int)."""
        index = self._cache.get("pairs")
        if index is None:
            index = {}
            for ln in self.lines:
                index.setdefault((ln.obj, ln.task), []).append((ln.grasp_id, ln.label))
            self._cache["pairs"] = index
        rows = index.get((obj, task), [])
        return np.array([g for g, _ in rows], np.int64), np.array([y for _, y in rows], np.int64)

    def representative_point(self, obj: str, task: str):
        """docs/spec.md#5 representative point [3] (centred frame) of a pair, None without both a
        positive and a negative grasp. Grasp centres are the pose origins (palm-tip midpoint)."""
        from jaxgrasp.supervision import representative_point

        gids, labels = self.pair_labels(obj, task)
        if not len(gids):
            return None
        centres = np.stack([self.grasp_pose(obj, int(g))[:3, 3] for g in gids]).astype(np.float32)
        u, has_rep = representative_point(centres, (labels == 1).astype(np.float32),
                                          np.ones(len(gids), bool))
        return np.asarray(u) if bool(has_rep) else None

    def split(self, mode: str, fold: int):
        """(train, val, test) lists of GraspLine from splits_final/<mode>/<fold>/*_split.txt.

        Lines of False / Weak False pairs carry `synthetic=True`. ValueError on a missing or empty
        split file, a malformed line (file:line) or an object without a scan.
        """
        if mode not in SPLIT_MODES:
            raise ValueError(f"mode: expected one of {SPLIT_MODES}, got {mode!r}")
        d = os.path.join(self.root, "taskgrasp", "splits_final", mode, str(fold))
        out = []
        for name in SPLIT_PARTS:
            path = os.path.join(d, f"{name}_split.txt")
            recs = []
            for n, line in enumerate(_read_lines(path), 1):
                rec = parse_task2_line(line, f"{path}:{n}")
                if not self.has_scan(rec.obj):
                    scan = os.path.join(self.scans_dir, rec.obj, "fused_pc_clean.npy")
                    raise ValueError(f"{path}:{n}: object {rec.obj!r} has no scan ({scan})")
                if rec.obj not in self.name2wn:
                    misc = os.path.join(self.root, "taskgrasp", "misc.pkl")
                    raise ValueError(f"{path}:{n}: object {rec.obj!r} has no class in {misc}")
                synthetic = self.task1.get((rec.obj, rec.task)) in ("False", "Weak False")
                recs.append(rec._replace(synthetic=synthetic))
            if not recs:
                raise ValueError(f"{path}: empty split")
            out.append(recs)
        return tuple(out)


def load_taskgrasp(root: str) -> TaskGraspData:
    """Loads a TaskGrasp folder; `root` holds `taskgrasp/`, `class_list.pkl`, `knowledge_graph/`."""
    tg = os.path.join(root, "taskgrasp")
    if not os.path.isdir(tg):
        raise ValueError(f"{tg}: folder not found (root must hold taskgrasp/)")
    classes = _load_pickle(os.path.join(root, "class_list.pkl"))
    misc_path = os.path.join(tg, "misc.pkl")
    misc = _load_pickle(misc_path)
    if not (isinstance(misc, (list, tuple)) and len(misc) == 4
            and all(isinstance(m, dict) for m in misc)):
        raise ValueError(f"{misc_path}: expected [wn2name, wn2cn, name2cn, name2wn] dicts")
    name2wn = dict(misc[3])
    graph, seeds = None, None
    graph_path = os.path.join(root, "knowledge_graph", "kb2_task_wn_noi", "graph_data.pkl")
    if os.path.isfile(graph_path):
        loaded = _load_pickle(graph_path)
        if not (isinstance(loaded, (list, tuple)) and len(loaded) == 2):
            raise ValueError(f"{graph_path}: expected [networkx.DiGraph, seeds]")
        graph, seeds = loaded[0], list(loaded[1])

    t1_path = os.path.join(tg, "task1_results.txt")
    task1, tasks, first_line = {}, [], {}
    for n, line in enumerate(_read_lines(t1_path), 1):
        if not line.strip():
            raise ValueError(f"{t1_path}:{n}: blank line")
        obj, task, label = parse_task1_line(line, f"{t1_path}:{n}")
        if task1.get((obj, task), label) != label:
            raise ValueError(f"{t1_path}:{n}: ({obj!r}, {task!r}) labelled {label!r}, but "
                             f"{task1[(obj, task)]!r} on line {first_line[(obj, task)]}")
        first_line.setdefault((obj, task), n)
        task1[(obj, task)] = label
        if task not in tasks:
            tasks.append(task)

    t2_path = os.path.join(tg, "task2_results.txt")
    raw = _read_lines(t2_path)
    trailing = raw[-1] if raw else None
    lines = [parse_task2_line(line, f"{t2_path}:{n}") for n, line in enumerate(raw[:-1], 1)]
    if trailing is not None and trailing.strip():
        try:
            parse_task2_line(trailing)
            warnings.warn(f"{t2_path}:{len(raw)}: last line {trailing.strip()!r} is a valid record "
                          "but is dropped, as by the reference loader", stacklevel=2)
        except ValueError:
            pass
    if not task1:
        raise ValueError(f"{t1_path}: no records")
    if not lines:
        raise ValueError(f"{t2_path}: no records (the last line is always dropped)")
    objects = sorted({o for o, _ in task1} | {ln.obj for ln in lines})
    missing = [o for o in objects if o not in name2wn]
    if missing:
        raise ValueError(f"{misc_path}: name2wn has no class for objects {missing[:5]}")
    stage2 = {p for p, lab in task1.items() if lab in TASK1_POSITIVE}
    return TaskGraspData(root, objects, tasks, list(classes), name2wn, list(misc), graph, seeds,
                         task1, lines, trailing, stage2)
