"""Classes, tasks and the (class, task) table of the synthetic world.

The table plays the role of TaskGrasp's two annotation stages: `task1` says whether a class affords
a task (the four TaskGrasp labels) and, for the affording pairs, `parts` names the parts that a
task-compatible grasp must touch. Regions differ by task on purpose (handover grasps the part the
receiver does not need), so a model has to use the task, not only the object.
"""

from __future__ import annotations

import dataclasses

# TaskGrasp's Stage-1 labels (the format's, `jaxgrasp.labels`); the graph's root synset.
from jaxgrasp.graph import ROOT
from jaxgrasp.labels import TASK1_LABELS, TASK1_POSITIVE

__all__ = [
    "CLASSES",
    "CLASS_BY_NAME",
    "HYPERNYMS",
    "ROOT",
    "TASK1_LABELS",
    "TASK1_POSITIVE",
    "TASKS",
    "ObjectClass",
    "allowed_parts",
    "get_class",
    "object_id",
    "table_markdown",
    "task1_label",
]

#: Hypernym -> its parent. A small pruned WordNet-like hierarchy under the root.
HYPERNYMS = {
    "artifact.n.01": ROOT,
    "container.n.01": "artifact.n.01",
    "cookware.n.01": "artifact.n.01",
    "tool.n.01": "artifact.n.01",
    "utensil.n.01": "artifact.n.01",
}

TASKS = (
    "pour",
    "dispense",
    "brush",
    "drink",
    "handover",
    "cut",
    "stir",
    "scoop",
    "hammer",
    "flip",
    "open",
    "pick up",
)


@dataclasses.dataclass(frozen=True)
class ObjectClass:
    """One object class.

    Attributes:
      name: short name used in object ids ('watering_can' -> '005_watering_can').
      synset: WordNet-like synset, the class node of the knowledge graph.
      conceptnet: ConceptNet-style name (the third element of a graph seed).
      parts: part names; a mesh's `face_part` indexes this tuple.
      hypernym: parent synset in `HYPERNYMS`.
      tasks: task -> (task1 label, allowed parts). Tasks not listed are 'False' with no parts.
    """

    name: str
    synset: str
    conceptnet: str
    parts: tuple[str, ...]
    hypernym: str
    tasks: dict


def _c(name, synset, parts, hypernym, tasks, conceptnet=None):
    return ObjectClass(name, synset, conceptnet or name, tuple(parts), hypernym, tasks)


T, WT, WF = "True", "Weak True", "Weak False"

CLASSES = (
    _c("pan", "pan.n.01", ["body", "handle"], "cookware.n.01", {
        "pour": (T, ["handle"]), "flip": (WT, ["handle"]), "handover": (T, ["body"]),
        "pick up": (T, ["handle"]), "stir": (WF, []), "scoop": (WF, [])}),
    _c("mug", "mug.n.04", ["body", "handle"], "container.n.01", {
        "drink": (T, ["handle"]), "pour": (T, ["handle"]), "handover": (T, ["body"]),
        "pick up": (WT, ["body", "handle"]), "stir": (WF, []), "scoop": (WF, [])}),
    _c("cup", "cup.n.01", ["body", "rim"], "container.n.01", {
        "drink": (T, ["body"]), "pour": (T, ["body"]), "handover": (T, ["rim"]),
        "pick up": (T, ["body", "rim"]), "scoop": (WF, [])}),
    _c("brush", "scrub_brush.n.01", ["handle", "head", "bristles"], "tool.n.01", {
        "brush": (T, ["handle"]), "handover": (T, ["head"]), "pick up": (T, ["handle", "head"]),
        "stir": (WF, [])}),
    _c("watering_can", "watering_can.n.01", ["body", "spout", "handle"], "container.n.01", {
        "dispense": (T, ["handle"]), "pour": (WT, ["handle"]), "handover": (T, ["body"]),
        "pick up": (T, ["handle", "body"]), "drink": (WF, [])}),
    _c("knife", "knife.n.01", ["blade", "handle"], "utensil.n.01", {
        "cut": (T, ["handle"]), "handover": (T, ["blade"]), "pick up": (T, ["handle"]),
        "stir": (WF, []), "scoop": (WF, [])}),
    _c("spatula", "spatula.n.02", ["blade", "handle"], "utensil.n.01", {
        "flip": (T, ["handle"]), "scoop": (WT, ["handle"]), "stir": (WT, ["handle"]),
        "handover": (T, ["blade"]), "pick up": (T, ["handle"]), "cut": (WF, [])}),
    _c("hammer", "hammer.n.02", ["head", "handle"], "tool.n.01", {
        "hammer": (T, ["handle"]), "handover": (T, ["head"]), "pick up": (T, ["handle", "head"]),
        "open": (WF, [])}),
    _c("bottle", "bottle.n.01", ["body", "neck", "cap"], "container.n.01", {
        "pour": (T, ["body"]), "open": (T, ["cap"]), "drink": (WT, ["body"]),
        "handover": (T, ["neck"]), "pick up": (T, ["body", "neck"]), "dispense": (WF, [])}),
    _c("kettle", "kettle.n.01", ["body", "lid", "spout", "handle"], "cookware.n.01", {
        "pour": (T, ["handle"]), "dispense": (WT, ["handle"]), "handover": (T, ["lid"]),
        "pick up": (T, ["handle"]), "drink": (WF, [])}),
    _c("screwdriver", "screwdriver.n.01", ["handle", "shaft"], "tool.n.01", {
        "open": (WT, ["handle"]), "handover": (T, ["shaft"]), "pick up": (T, ["handle"]),
        "stir": (WF, []), "cut": (WF, [])}),
    _c("spoon", "spoon.n.01", ["bowl", "handle"], "utensil.n.01", {
        "stir": (T, ["handle"]), "scoop": (T, ["handle"]), "handover": (T, ["bowl"]),
        "pick up": (T, ["handle"]), "drink": (WF, []), "cut": (WF, [])}),
    _c("ladle", "ladle.n.01", ["bowl", "handle"], "utensil.n.01", {
        "scoop": (T, ["handle"]), "pour": (T, ["handle"]), "stir": (WT, ["handle"]),
        "handover": (T, ["bowl"]), "pick up": (T, ["handle"]), "dispense": (WF, [])}),
)

CLASS_BY_NAME = {c.name: c for c in CLASSES}


def get_class(name: str) -> ObjectClass:
    """The class called `name` ('mug'); KeyError listing the known names otherwise."""
    try:
        return CLASS_BY_NAME[name]
    except KeyError:
        raise KeyError(f"unknown object class {name!r}; known: {sorted(CLASS_BY_NAME)}") from None


def task1_label(class_name: str, task: str) -> str:
    """TaskGrasp Stage-1 label of (class, task): 'True', 'Weak True', 'False' or 'Weak False'."""
    if task not in TASKS:
        raise KeyError(f"unknown task {task!r}; known: {list(TASKS)}")
    return get_class(class_name).tasks.get(task, ("False", []))[0]


def allowed_parts(class_name: str, task: str) -> tuple[str, ...]:
    """Parts a task-compatible grasp must touch; empty when the class does not afford the task."""
    if task not in TASKS:
        raise KeyError(f"unknown task {task!r}; known: {list(TASKS)}")
    label, parts = get_class(class_name).tasks.get(task, ("False", []))
    return tuple(parts) if label in TASK1_POSITIVE else ()


def object_id(index: int, class_name: str) -> str:
    """TaskGrasp-style object id: `object_id(13, 'mug') == '013_mug'`."""
    get_class(class_name)
    return f"{index:03d}_{class_name}"


def table_markdown() -> str:
    """The class/task/part table as Markdown (affording pairs only; 'WF' = Weak False)."""
    rows = ["| class | synset | parts | task: label -> grasp parts |", "| --- | --- | --- | --- |"]
    for c in CLASSES:
        cells = []
        for task in TASKS:
            if task in c.tasks:
                label, parts = c.tasks[task]
                cells.append(f"{task}: {label}" + (f" -> {'+'.join(parts)}" if parts else ""))
        rows.append(f"| {c.name} | {c.synset} | {', '.join(c.parts)} | {'; '.join(cells)} |")
    return "\n".join(rows)
