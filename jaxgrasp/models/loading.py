"""Model construction and inference loading: a model folder or training workdir -> (model, variables).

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
import json
from pathlib import Path
from typing import Any

import jax

from jaxgrasp.graph import KnowledgeGraph
from jaxgrasp.models.config import ModelConfig
from jaxgrasp.models.types import dummy_input
from jaxgrasp.models.v1 import GCNGraspV1
from jaxgrasp.models.v2 import GCNGraspV2

DEFAULT_MODEL_DIR = Path(__file__).resolve().parent.parent / "assets" / "models" / "small"
CHECKPOINTS = "checkpoints"
VARIABLES = "variables"


class CheckpointMismatchError(ValueError):
    """The weights on disk do not fit the configured model (or the training state)."""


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
    model = dict(config["model"])
    legacy = config.get("train", {}).get("model")
    if "arch" not in model and legacy is not None:
        model["arch"] = legacy
    return model


def read_model_config(directory: str | Path) -> ModelConfig:
    """The `ModelConfig` of a model folder or workdir (its config.json)."""
    path = Path(directory) / "config.json"
    if not path.is_file():
        raise FileNotFoundError(f"{directory}: no config.json (not a jaxgrasp model or workdir)")
    try:
        return ModelConfig.from_dict(model_section(json.loads(path.read_text())))
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path}: not a readable model config: {err}") from err


def graph_to_dict(graph: KnowledgeGraph) -> dict:
    """{'names', 'types', 'edges'} of a knowledge graph (JSON-ready)."""
    return {"names": list(graph.names), "types": list(graph.types), "edges": graph.edges.tolist()}


def graph_from_dict(d: dict) -> KnowledgeGraph:
    return KnowledgeGraph(tuple(d["names"]), tuple(d["types"]), d["edges"])


def read_graph(directory: str | Path) -> KnowledgeGraph:
    path = Path(directory) / "graph.json"
    if not path.is_file():
        raise FileNotFoundError(f"{directory}: no graph.json")
    return graph_from_dict(json.loads(path.read_text()))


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
    """`variables` restored without a target, checked against the model's (tree and shapes)."""
    got = {k: variables.get(k, {}) for k in ("params", "batch_stats")}
    if jax.tree.structure(got) != jax.tree.structure(template):
        raise CheckpointMismatchError(f"{where} does not match config.json: other parameters")
    for (path, a), b in zip(jax.tree_util.tree_leaves_with_path(template), jax.tree.leaves(got)):
        if a.shape != b.shape:
            raise CheckpointMismatchError(
                f"{where} does not match config.json: {jax.tree_util.keystr(path)} has shape "
                f"{b.shape}, the config gives {a.shape}")
    return got


def _workdir_variables(directory: Path, template: dict) -> dict:
    import orbax.checkpoint as ocp

    options = ocp.CheckpointManagerOptions(read_only=True, create=False)
    with ocp.CheckpointManager((directory / CHECKPOINTS).absolute(), options=options) as manager:
        step = chosen_step(manager)
        if step is None:
            raise FileNotFoundError(f"{directory}: neither {VARIABLES}/ nor a checkpoint")
        restored = manager.restore(step, args=ocp.args.StandardRestore())
    return check_variables(dict(restored), template, f"{directory}/{CHECKPOINTS}/{step}")


def load_model(directory: str | Path | None = None) -> tuple[Any, dict, ModelConfig, KnowledgeGraph]:
    """Loads a model folder (or a training workdir) for inference.

    Args:
      directory: an exported model folder (config.json, graph.json, variables/) or a training
        workdir (its best checkpoint, else the latest). Default: the shipped `small` model.

    Returns:
      (model, variables, config, graph): call `model.apply(variables, ModelInput(...), train=False)`;
      `config` is the `ModelConfig` (`config.arch` says v1 / v2); node indices come from
      `graph.index(name)`.

    Raises:
      FileNotFoundError: the folder is not a model folder; CheckpointMismatchError: its weights do
      not fit its config.
    """
    directory = Path(directory) if directory is not None else DEFAULT_MODEL_DIR
    config = read_model_config(directory)
    graph = read_graph(directory)
    model = build_model(config, graph.num_nodes)
    template = init_variables(model, jax.random.PRNGKey(0))
    if not (directory / VARIABLES).is_dir():
        return model, _workdir_variables(directory, template), config, graph
    import orbax.checkpoint as ocp

    try:
        with ocp.StandardCheckpointer() as ckptr:
            variables = ckptr.restore((directory / VARIABLES).resolve(), abstract(template))
    except (ValueError, KeyError, TypeError) as err:
        raise CheckpointMismatchError(f"{directory}/{VARIABLES} does not match config.json: {err}") from err
    return model, dict(variables), config, graph
