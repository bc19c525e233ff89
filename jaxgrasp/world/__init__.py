"""The synthetic task-grasp world: part-labelled objects, grasps, cameras, rendering, scenes."""

import importlib


def __getattr__(name):  # the judge's names on first use: an eager import would be a module cycle
    if name in ("Judgement", "judge_grasps", "judge_task_labels", "task_labels_judged"):
        return getattr(importlib.import_module("jaxgrasp.world.judge"), name)
    raise AttributeError(f"module 'jaxgrasp.world' has no attribute {name!r}")
