"""Model construction and inference loading: a model folder or training workdir ->
(model, variables).

A model folder (`train.checkpoint.export_model`, e.g. the shipped `jaxgrasp/assets/models/small/`)
holds config.json (the experiment config; only its `model` section matters here), graph.json (the
knowledge graph, so that node indices stay meaningful) and `variables/` (params + batch_stats). A
training workdir holds config.json, graph.json and `checkpoints/` (orbax steps of the whole
training state); its best step (by validation mAP), else its latest, is loaded. Nothing here needs
the training code: the optimiser state of a checkpoint is read and dropped. orbax is imported
only when a folder is read, so that `jaxgrasp.models` works without it.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import jax

from jaxgrasp.files import read_config_file, read_folder_json, read_json
from jaxgrasp.graph import KnowledgeGraph
from jaxgrasp.models.config import ModelConfig
from jaxgrasp.models.types import dummy_input
from jaxgrasp.models.v1 import GCNGraspV1
from jaxgrasp.models.v2 import GCNGraspV2
from jaxgrasp.validation import check_finite

DEFAULT_MODEL_DIR = Path(__file__).resolve().parent.parent / "assets" / "models" / "small"
CHECKPOINTS = "checkpoints"
VARIABLES = "variables"


class CheckpointMismatchError(ValueError):
    """The weights on disk do not fit the configured model (or the training state)."""


class CorruptCheckpointError(ValueError):
    """Weights on disk that do not read (truncated, missing or damaged files) or are not finite."""


def build_model(config: ModelConfig, num_nodes: int):
    """GCNGraspV2 or GCNGraspV1 (`config.arch`) over a knowledge graph of `num_nodes` nodes."""
    cls = {"v2": GCNGraspV2, "v1": GCNGraspV1}[config.arch]
    return cls(config, num_nodes=num_nodes)


def init_variables(model, key: jax.Array) -> dict:
    """{'params', 'batch_stats'} of `model` (built by `build_model`), initialised from `key`."""
    variables = _init(model, key, dummy_input(model.config.num_points, model.num_nodes))
    return {"params": variables["params"], "batch_stats": variables.get("batch_stats", {})}


@functools.partial(jax.jit, static_argnums=0)
def _init(model, key, batch):
    # jitted once per model (flax modules compare by their fields): loading a folder twice, or
    # resuming a run, does not compile the initialisation again
    return model.init(key, batch, train=False)


def model_section(config: dict) -> dict:
    """The `model` section of a config.json dict, with `arch` filled in.

    Folders written before the architecture moved into `ModelConfig` name it `train.model`.
    """
    if "model" not in config:
        raise ValueError("config.json has no 'model' section")
    if not isinstance(config["model"], dict):
        raise ValueError(f"model: expected an object, got {config['model']!r:.100}")
    model = dict(config["model"])
    train = config.get("train")
    legacy = train.get("model") if isinstance(train, dict) else None
    if "arch" not in model and legacy is not None:
        model["arch"] = legacy
    return model


def read_model_config(directory: str | Path) -> ModelConfig:
    """The `ModelConfig` of a model folder or workdir (the `model` section of its config.json)."""
    return read_config_file(directory, lambda c: ModelConfig.from_dict(model_section(c)),
                            "model config")


def graph_to_dict(graph: KnowledgeGraph) -> dict:
    """{'names', 'types', 'edges'} of a knowledge graph (JSON-ready)."""
    return {"names": list(graph.names), "types": list(graph.types), "edges": graph.edges.tolist()}


def graph_from_dict(d: dict) -> KnowledgeGraph:
    """Inverse of `graph_to_dict`.

    Raises:
      ValueError: a key missing, or not a list of the expected entries, naming it.
    """
    for key, kind in (("names", str), ("types", str), ("edges", list)):
        if key not in d:
            raise ValueError(f"missing key {key!r} (expected 'names', 'types' and 'edges')")
        if not isinstance(d[key], list) or not all(isinstance(v, kind) for v in d[key]):
            raise ValueError(f"{key}: expected a list of {kind.__name__}s, got {d[key]!r:.100}")
    if not all(len(e) == 2 and all(isinstance(i, int) for i in e) for e in d["edges"]):
        raise ValueError("edges: expected [i, j] pairs of node indices")
    return KnowledgeGraph(tuple(d["names"]), tuple(d["types"]), d["edges"])


def read_graph(directory: str | Path) -> KnowledgeGraph:
    """The knowledge graph of a model folder or workdir (its graph.json).

    Raises:
      FileNotFoundError: no graph.json; ValueError: one that does not hold a graph, naming it.
    """
    return read_folder_json(directory, "graph.json", graph_from_dict, "knowledge graph")


def abstract(tree):
    """ShapeDtypeStructs of a pytree (the target of a restore)."""
    import orbax.checkpoint as ocp

    return jax.tree.map(ocp.utils.to_shape_dtype_struct, tree)


def best_step(manager) -> int | None:
    """The kept step with the highest validation mAP (None when none was evaluated)."""
    scored = []
    for s in manager.all_steps():
        m = manager.metrics(s)
        if m and "val_mAP" in m:
            scored.append((m["val_mAP"], s))
    return max(scored)[1] if scored else None


def chosen_step(manager) -> int | None:
    """The step a workdir is loaded from: the best one, else the latest (None without any)."""
    step = best_step(manager)
    return manager.latest_step() if step is None else step


def check_variables(variables: dict, template: dict, where: str) -> dict:
    """`variables` as restored, checked against the model's `template` (arrays or
    ShapeDtypeStructs): the same tree and shapes, and finite values.

    Raises:
      CheckpointMismatchError: other parameters or shapes (another config), naming the first;
      CorruptCheckpointError: a NaN or inf, naming the array.
    """
    got = {k: variables.get(k, {}) for k in ("params", "batch_stats")}
    if jax.tree.structure(got) != jax.tree.structure(template):
        raise CheckpointMismatchError(f"{where} does not match config.json: other parameters")
    for (path, a), b in zip(jax.tree_util.tree_leaves_with_path(template), jax.tree.leaves(got)):
        if a.shape != b.shape:
            raise CheckpointMismatchError(
                f"{where} does not match config.json: {jax.tree_util.keystr(path)} has shape "
                f"{b.shape}, the config gives {a.shape}")
        try:
            check_finite(f"{where}: {jax.tree_util.keystr(path)}", b)
        except ValueError as err:
            raise CorruptCheckpointError(f"{err} (damaged files, or the weights of a run that "
                                         "diverged)") from None
    return got


def _reexport_hint(directory: Path) -> str:
    """How to write a model folder again: from the workdir its export.json names, if readable."""
    try:
        source = read_json(directory / "export.json").get("source")
    except (OSError, ValueError):
        source = None
    workdir = source if isinstance(source, str) else "<its training workdir>"
    return (f"re-export it from its training workdir: jaxgrasp train --config <the config it was "
            f"trained with> --workdir {workdir} --export {directory} (a finished run only exports)")


def _folder_variables(directory: Path, template: dict) -> dict:
    """The `variables/` of a model folder, restored against `template` and checked."""
    import orbax.checkpoint as ocp

    path, where = (directory / VARIABLES).resolve(), f"{directory}/{VARIABLES}"
    with ocp.StandardCheckpointer() as ckptr:
        try:
            restored = ckptr.restore(path, abstract(template))
        except Exception as err:  # noqa: BLE001 - TensorStore raises bare Exceptions for bad files
            raise _restore_failure(ckptr, path, template, where, _reexport_hint(directory)) from err
    return check_variables(dict(restored), template, where)


def _restore_failure(ckptr, path: Path, template: dict, where: str, hint: str) -> ValueError:
    """Why a restore against the model's shapes failed: files that read without a target but hold
    other shapes are another model's; files that do not read at all are damaged."""
    try:
        found = ckptr.restore(path)
    except Exception:  # noqa: BLE001 - as above
        return CorruptCheckpointError(f"{where} is damaged (truncated, missing or unreadable "
                                      f"files); {hint}")
    try:
        check_variables(dict(found), template, where)
    except ValueError as err:
        return err
    return CorruptCheckpointError(f"{where} does not restore into the model of config.json; {hint}")


def _workdir_variables(directory: Path, template: dict) -> dict:
    import orbax.checkpoint as ocp

    options = ocp.CheckpointManagerOptions(read_only=True, create=False)
    with ocp.CheckpointManager((directory / CHECKPOINTS).absolute(), options=options) as manager:
        step = chosen_step(manager)
        if step is None:
            raise FileNotFoundError(f"{directory}: neither {VARIABLES}/ nor a checkpoint")
        where = f"{directory}/{CHECKPOINTS}/{step}"
        try:
            restored = manager.restore(step, args=ocp.args.StandardRestore())
        except Exception as err:  # noqa: BLE001 - TensorStore raises bare Exceptions for bad files
            raise CorruptCheckpointError(
                f"{where} is damaged (truncated, missing or unreadable files); move it aside to "
                "load the workdir's other kept step") from err
    return check_variables(dict(restored), template, where)


def load_model(
        directory: str | Path | None = None) -> tuple[Any, dict, ModelConfig, KnowledgeGraph]:
    """Loads a model folder (or a training workdir) for inference.

    Args:
      directory: an exported model folder (config.json, graph.json, variables/) or a training
        workdir (its best checkpoint, else the latest). Default: the shipped `small` model.

    Returns:
      (model, variables, config, graph): call
      `model.apply(variables, ModelInput(...), train=False)`; `config` is the `ModelConfig`
      (`config.arch` says v1 / v2); node indices come from `graph.index(name)`.

    Raises:
      FileNotFoundError: the folder is not a model folder; ValueError: a JSON file of it that does
      not read (naming it); CheckpointMismatchError: its weights do not fit its config;
      CorruptCheckpointError: its weights do not read (damaged files) or are not finite.
    """
    directory = Path(directory) if directory is not None else DEFAULT_MODEL_DIR
    config = read_model_config(directory)
    graph = read_graph(directory)
    model = build_model(config, graph.num_nodes)
    # shapes only: nothing is computed (or compiled) to know what the weights must look like
    template = jax.eval_shape(lambda key: init_variables(model, key), jax.random.PRNGKey(0))
    if not (directory / VARIABLES).is_dir():
        return model, _workdir_variables(directory, template), config, graph
    return model, _folder_variables(directory, template), config, graph
