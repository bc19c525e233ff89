"""Test support: a tiny in-memory TaskGrasp-like data set (no files), the shared tiny config and
the settings of the tiny benchmark.

`FakeTaskGrasp` implements `train.data.TaskGraspSource` in full (tests/test_train_data.py checks it
against the real `TaskGraspData`). Objects are boxes elongated along x; the grasp at x > 0 is right
for task 'pour' and the one at x < 0 for 'cut', so a model can learn both from the geometry and the
task.
"""

from __future__ import annotations

import contextlib
import dataclasses

import networkx as nx
import numpy as np


@dataclasses.dataclass(frozen=True)
class Line:
    obj: str
    grasp_id: int
    task: str
    label: int
    synthetic: bool = False

    @property
    def positive(self) -> bool:
        return self.label == 1


class FakeTaskGrasp:
    """A `TaskGraspSource`: 2 classes x `instances_per_class` objects, `grasps` grasps each."""

    def __init__(self, instances_per_class: int = 2, grasps: int = 10, seed: int = 0):
        rng = np.random.default_rng(seed)
        self.root = "<fake>"
        self.classes = ["mug.n.01", "knife.n.01"]
        self.tasks = ["pour", "cut"]
        self.objects, self._object_class, self._clouds, self._grasps = [], {}, {}, {}
        for ci, cls in enumerate(self.classes):
            for k in range(instances_per_class):
                obj = f"{ci * 10 + k:03d}_{cls.split('.')[0]}"
                self.objects.append(obj)
                self._object_class[obj] = cls
                half = np.array([0.12, 0.03 + 0.01 * ci, 0.02])
                pts = rng.uniform(-1, 1, size=(600, 3)) * half
                self._clouds[obj] = np.concatenate([pts, rng.uniform(0, 255, (600, 3))],
                                                   1).astype(np.float32)
                poses = np.tile(np.eye(4, dtype=np.float32), (grasps, 1, 1))
                poses[:, 0, 3] = np.linspace(-0.1, 0.1, grasps)
                poses[:, 2, 3] = 0.03
                self._grasps[obj] = poses
        self.name2wn = dict(self._object_class)
        self.stage2_pairs = {(o, t) for o in self.objects for t in self.tasks}
        self.lines = []
        for obj in self.objects:
            for t in self.tasks:
                for g in range(grasps):
                    x = self._grasps[obj][g, 0, 3]
                    pos = x > 0 if t == "pour" else x < 0
                    self.lines.append(Line(obj, g, t, 1 if pos else -1))
        self.graph = nx.DiGraph()
        for cls in self.classes:
            self.graph.add_edge(cls, "artifact.n.01")
            for t in self.tasks:
                self.graph.add_edge(cls, t)
        self.graph.add_edge("artifact.n.01", "entity.n.01")

    @property
    def object_class(self):
        return dict(self._object_class)

    def cloud(self, obj):
        return self._clouds[obj]

    def cloud_mean(self, obj):
        return np.zeros(3, np.float32)  # the clouds are made centred

    def grasp_pose(self, obj, grasp_id):
        return self._grasps[obj][grasp_id]

    def split(self, mode, fold):
        """(train, val, test): the even objects train, the odd ones are val and test."""
        test_objs = {o for i, o in enumerate(self.objects) if i % 2 == 1}
        train = [r for r in self.lines if r.obj not in test_objs]
        test = [r for r in self.lines if r.obj in test_objs]
        return train, test, test


#: The steps of `tiny_config`: enough for the training loss to fall well clear of its start.
TINY_STEPS = 100


def tiny_config():
    """ci_tiny with the settings every training test uses.

    One config for all of them: `TrainConfig` is static in the jitted train step, so a second
    config would compile the step again.
    """
    from train.config import apply_overrides, load_config

    return apply_overrides(
        load_config("configs/ci_tiny.py"),
        [f"train.steps={TINY_STEPS}", "train.eval_every=1000", "train.checkpoint_every=10",
         "train.log_every=10", "augment.enabled=false"],
    )


#: The tiny oracle-scored benchmark of the harness tests (`tiny_benchmark` in tests/conftest.py
#: builds it): one pair, one episode of 3 recorded views at a quarter of the camera's size,
#: 256-point clouds. Every tiny build of the suite shares these array shapes, so that the
#: policies and the frontend compile once per process.
TINY_BENCHMARK = dict(pairs=("cup:drink",), episodes=1, views=3, oracle=True, image_scale=0.25,
                      proposals="mesh", proposal_count=16, candidates=8, pool_contacts=600,
                      fixed_grasps=4, cloud_points=256, obstacle_points=64, grid_size=8)


#: jax.monitoring's event of one trace of a jitted function (each new signature is traced once;
#: a cached call is not).
TRACE_EVENT = "/jax/core/compile/jaxpr_trace_duration"


@contextlib.contextmanager
def count_traces():
    """A list that gains one entry per JAX trace while the block runs (any jitted function's,
    through `jax.monitoring`, JAX's public event API): empty after a block of cached calls."""
    import jax

    seen = []

    def listener(event, duration, **kwargs):
        if event == TRACE_EVENT:
            seen.append(event)

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield seen
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
