"""Checkpoints (orbax) and self-describing model folders.

A training workdir holds:
  config.json    the ExperimentConfig (`ExperimentConfig.to_dict`)
  graph.json     the knowledge graph (node names, types, edges), so node indices stay meaningful
  checkpoints/   an orbax CheckpointManager: the latest step and the best one by validation mAP;
                 each step holds the whole TrainState (step, params, batch_stats, opt_state)
  metrics.jsonl  one JSON record per logged step / evaluation
An exported model folder (`export_model`, e.g. the shipped `jaxgrasp/assets/models/small/`) holds
config.json, graph.json and `variables/` (params + batch_stats only).

Resume is exact because the data order, augmentation and dropout keys are functions of
(seed, step): restoring the state restores everything.
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path
from typing import Any

import jax
import orbax.checkpoint as ocp
from orbax.checkpoint import checkpoint_managers as ocm

from train.config import ExperimentConfig

DEFAULT_MODEL_DIR = Path(__file__).resolve().parent.parent / "jaxgrasp" / "assets" / "models" / "small"


class _NoMetricNotice(logging.Filter):
    """Latest-only saves carry no metric by design; orbax warns about each one."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "did not provide metrics" not in record.getMessage()


logging.getLogger("absl").addFilter(_NoMetricNotice())


class CheckpointMismatchError(ValueError):
    """The checkpoint on disk does not fit the configured model / optimizer."""


def write_metadata(directory: str | Path, config: ExperimentConfig, graph) -> None:
    """Writes config.json and graph.json into `directory`."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "config.json").write_text(config.to_json())
    (directory / "graph.json").write_text(json.dumps(graph_to_dict(graph), indent=1))


def graph_to_dict(graph) -> dict:
    """{'names', 'types', 'edges'} of a `jaxgrasp.graph.KnowledgeGraph` (JSON-ready)."""
    return {"names": list(graph.names), "types": list(graph.types), "edges": graph.edges.tolist()}


def graph_from_dict(d: dict):
    from jaxgrasp.graph import KnowledgeGraph

    return KnowledgeGraph(tuple(d["names"]), tuple(d["types"]), d["edges"])


def read_config(directory: str | Path) -> ExperimentConfig:
    path = Path(directory) / "config.json"
    if not path.is_file():
        raise FileNotFoundError(f"{directory}: no config.json (not a jaxgrasp model or workdir)")
    return ExperimentConfig.from_dict(json.loads(path.read_text()))


def _config_diff(a: dict, b: dict, prefix: str = "") -> list[str]:
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _config_diff(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k}: checkpoint {va!r} vs config {vb!r}")
    return out


def abstract(tree):
    """ShapeDtypeStructs of a pytree (the target for a restore)."""
    return jax.tree.map(ocp.utils.to_shape_dtype_struct, tree)


class Checkpoints:
    """The latest and the best (max `val_mAP`) TrainState of a run.

    Args:
      workdir: the run's folder; checkpoints go to `workdir/checkpoints`.
      config: written to config.json on first use; on resume, the saved model section must match.
    """

    def __init__(self, workdir: str | Path, config: ExperimentConfig):
        self.workdir = Path(workdir).absolute()  # orbax refuses relative paths
        self.config = config
        policy = ocm.AnyPreservationPolicy(
            [ocm.LatestN(n=1), ocm.BestN(get_metric_fn=lambda m: m["val_mAP"], n=1, keep_checkpoints_without_metrics=False)]
        )
        # best_fn only makes orbax write the metrics to disk (so that BestN survives a restart);
        # what is kept is the preservation policy's business.
        options = ocp.CheckpointManagerOptions(
            preservation_policy=policy, best_fn=lambda m: m["val_mAP"], best_mode="max",
            enable_async_checkpointing=False, create=True,
        )
        self.manager = ocp.CheckpointManager(self.workdir / "checkpoints", options=options)

    def save(self, step: int, state, val_map: float | None = None) -> None:
        metrics = None if val_map is None else {"val_mAP": float(val_map)}
        self.manager.save(step, args=ocp.args.StandardSave(state), metrics=metrics, force=True)

    def latest_step(self) -> int | None:
        return self.manager.latest_step()

    def best_step(self) -> int | None:
        """The kept step with the highest validation mAP (None when none was evaluated)."""
        scored = []
        for s in self.manager.all_steps():
            m = self.manager.metrics(s)
            if m and "val_mAP" in m:
                scored.append((m["val_mAP"], s))
        return max(scored)[1] if scored else None

    def check_config(self) -> None:
        """Raises CheckpointMismatchError when config.json's model/optimizer differs from ours."""
        path = self.workdir / "config.json"
        if not path.is_file():
            return
        saved = json.loads(path.read_text())
        ours = self.config.to_dict()
        keys = ("model",)
        diff = [d for k in keys for d in _config_diff({k: saved.get(k, {})}, {k: ours[k]})]
        if diff:
            raise CheckpointMismatchError(
                f"{self.workdir}: the checkpoint was written by a different model config:\n  "
                + "\n  ".join(diff)
            )

    def restore(self, target_state, step: int | None = None):
        """Restores `step` (default latest) against the structure and shapes of `target_state`."""
        step = self.latest_step() if step is None else step
        if step is None:
            return None
        try:
            return self.manager.restore(step, args=ocp.args.StandardRestore(abstract(target_state)))
        except (ValueError, KeyError, TypeError) as err:
            raise CheckpointMismatchError(
                f"{self.workdir}/checkpoints/{step} does not match the configured model / optimizer "
                f"state (was it trained with another config?): {err}"
            ) from err

    def close(self) -> None:
        self.manager.close()


def export_model(workdir: str | Path, out_dir: str | Path, state_template, step: int | None = None) -> Path:
    """Writes config.json, graph.json and the best (else latest) weights of `workdir` to `out_dir`.

    Args:
      state_template: a TrainState of the run's config (for the abstract restore target).
    """
    workdir, out_dir = Path(workdir), Path(out_dir)
    config = read_config(workdir)
    ckpts = Checkpoints(workdir, config)
    step = step if step is not None else (ckpts.best_step() or ckpts.latest_step())
    if step is None:
        raise FileNotFoundError(f"{workdir}: no checkpoint to export")
    state = ckpts.restore(state_template, step)
    ckpts.close()
    if out_dir.exists():
        shutil.rmtree(out_dir)
    out_dir.mkdir(parents=True)
    for name in ("config.json", "graph.json"):
        shutil.copy(workdir / name, out_dir / name)
    variables = {"params": state["params"], "batch_stats": state["batch_stats"]}
    with ocp.StandardCheckpointer() as ckptr:
        ckptr.save((out_dir / "variables").resolve(), variables)
    (out_dir / "export.json").write_text(json.dumps({"source": str(workdir), "step": int(step)}))
    return out_dir


def load_model(directory: str | Path | None = None) -> tuple[Any, dict, ExperimentConfig, Any]:
    """Loads a model folder for inference.

    Args:
      directory: an exported model folder (config.json, graph.json, variables/) or a training
        workdir (its best checkpoint, else the latest). Default: the shipped `small` model.

    Returns:
      (model, variables, config, graph): call `model.apply(variables, ModelInput(...), train=False)`;
      node indices come from `graph.index(name)`.

    Raises:
      FileNotFoundError: the folder is not a model folder; CheckpointMismatchError: its weights do
      not fit its config.
    """
    from train.loop import build_model, init_variables

    directory = Path(directory) if directory is not None else DEFAULT_MODEL_DIR
    config = read_config(directory)
    graph_path = directory / "graph.json"
    if not graph_path.is_file():
        raise FileNotFoundError(f"{directory}: no graph.json")
    graph = graph_from_dict(json.loads(graph_path.read_text()))
    model = build_model(config, graph)
    template = init_variables(model, config, graph, jax.random.PRNGKey(0))
    if (directory / "variables").is_dir():
        try:
            with ocp.StandardCheckpointer() as ckptr:
                variables = ckptr.restore((directory / "variables").resolve(), abstract(template))
        except (ValueError, KeyError, TypeError) as err:
            raise CheckpointMismatchError(f"{directory}/variables does not match config.json: {err}") from err
        return model, dict(variables), config, graph
    from train.loop import init_state

    ckpts = Checkpoints(directory, config)
    step = ckpts.best_step() or ckpts.latest_step()
    if step is None:
        raise FileNotFoundError(f"{directory}: neither variables/ nor a checkpoint")
    state = ckpts.restore(init_state(model, config, graph, jax.random.PRNGKey(0)), step)
    ckpts.close()
    return model, {"params": state["params"], "batch_stats": state["batch_stats"]}, config, graph
