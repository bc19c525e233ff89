"""Training workdirs: checkpoints (orbax), their config, their lock, and exported model folders.

A training workdir holds:
  config.json    the ExperimentConfig (`ExperimentConfig.to_dict`)
  graph.json     the knowledge graph (node names, types, edges), so node indices stay meaningful
  checkpoints/   an orbax CheckpointManager: the latest step and the best one by validation mAP;
                 each step holds the whole TrainState (step, params, batch_stats, opt_state)
  metrics.jsonl  one JSON record per logged step / evaluation
  lock           the pid of the run that owns the workdir (while it runs)
An exported model folder (`export_model`, e.g. the shipped `jaxgrasp/assets/models/small/`) holds
config.json, graph.json and `variables/` (params + batch_stats only); `jaxgrasp.models.load_model`
reads both kinds.

Resume is exact because the data order, augmentation and dropout keys are functions of
(seed, step): restoring the state restores everything. So a resume checks the recorded config
first (`check_resume`) and writes config.json only after the restore worked.
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
import shutil
import warnings
from pathlib import Path

import orbax.checkpoint as ocp
from orbax.checkpoint import checkpoint_managers as ocm

from jaxgrasp.files import process_alive as _alive  # patched by the lock tests
from jaxgrasp.files import read_config_file, read_json, replace_folder, write_text_atomic
from jaxgrasp.models.loading import (
    CHECKPOINTS,
    VARIABLES,
    CheckpointMismatchError,
    CorruptCheckpointError,
    abstract,
    best_step,
    chosen_step,
    graph_to_dict,
    load_model,
)
from train.config import ExperimentConfig

LOCK = "lock"
CORRUPT = "corrupt_checkpoints"


class _NoMetricNotice(logging.Filter):
    """Latest-only saves carry no metric by design; orbax warns about each one."""

    def filter(self, record: logging.LogRecord) -> bool:
        # ... and that a restore's manager is read-only, which it is by design (`restore`).
        message = record.getMessage()
        return "did not provide metrics" not in message and "is read only" not in message


logging.getLogger("absl").addFilter(_NoMetricNotice())


class ConfigChangedError(ValueError):
    """A resume with a config other than the recorded one (exact resume would not hold)."""


class WorkdirLockedError(ValueError):
    """Another live process trains in this workdir."""


# ---------------------------------------------------------------- config.json / graph.json


def write_metadata(directory: str | Path, config: ExperimentConfig, graph) -> None:
    """Writes config.json and graph.json into `directory` (each replaced atomically)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    write_text_atomic(directory / "config.json", config.to_json())
    write_text_atomic(directory / "graph.json", json.dumps(graph_to_dict(graph), indent=1))


def read_config(directory: str | Path) -> ExperimentConfig:
    """The ExperimentConfig of a workdir or model folder (configs written with `train.model`
    too)."""
    return read_config_file(directory, ExperimentConfig.from_dict)


def _config_diff(a: dict, b: dict, prefix: str = "") -> list[str]:
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _config_diff(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k}: checkpoint {va!r} vs config {vb!r}")
    return out


def check_resume(workdir: str | Path, config: ExperimentConfig, graph,
                 allow_config_change: bool = False) -> None:
    """Checks `config` and `graph` against what `workdir` recorded, before anything is written.

    Raises:
      CheckpointMismatchError: another model config or knowledge graph (the weights cannot fit).
      ConfigChangedError: another train / data / augment section, unless `allow_config_change`.
    """
    workdir = Path(workdir)
    if not (workdir / "config.json").is_file() or not has_checkpoints(workdir):
        return  # nothing to resume: a run that stopped before its first checkpoint starts afresh
    saved = read_config(workdir).to_dict()
    ours = config.to_dict()
    diff = _config_diff({"model": saved["model"]}, {"model": ours["model"]})
    if diff:
        raise CheckpointMismatchError(
            f"{workdir}: the checkpoint was written by a different model config:\n  "
            + "\n  ".join(diff))
    graph_path = workdir / "graph.json"
    if (graph_path.is_file()
            and read_json(graph_path) != json.loads(json.dumps(graph_to_dict(graph)))):
        raise CheckpointMismatchError(
            f"{graph_path}: the checkpoint was written with another knowledge graph")
    rest = [d for k in ("train", "data", "augment")
            for d in _config_diff({k: saved[k]}, {k: ours[k]})]
    if rest and not allow_config_change:
        raise ConfigChangedError(
            f"{workdir} was trained with another config (resume would not be exact):\n  "
            + "\n  ".join(rest)
            + "\nuse another --workdir, or pass --allow-config-change to resume anyway")


def has_checkpoints(workdir: str | Path) -> bool:
    folder = Path(workdir) / CHECKPOINTS
    return folder.is_dir() and any(p.name.isdigit() for p in folder.iterdir())


# ---------------------------------------------------------------- lock


class WorkdirLock:
    """`workdir/lock` for a `with` block: an exclusive `flock` on the file, held while the block
    runs, and the owner's pid written inside (for the message of a run refused).

    The kernel releases the flock when its owner dies, so a dead owner's lock file is simply locked
    again (with a warning naming the dead pid), and of processes taking it over at the same moment
    exactly one gets it. A pid of a live process in a file nobody flocks (a run of a version
    before the flock) still refuses the workdir.
    """

    def __init__(self, workdir: str | Path):
        self.path = Path(workdir) / LOCK
        self._fd: int | None = None

    def __enter__(self) -> WorkdirLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = self._locked_fd()
        owner = _pid_in(os.read(fd, 64))
        if owner is not None and owner != os.getpid() and _alive(owner):
            os.close(fd)
            raise self._in_use(owner)
        if owner is not None and owner != os.getpid():
            warnings.warn(f"{self.path}: taking over the stale lock of process {owner} "
                          "(not running)", stacklevel=2)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        return self

    def _locked_fd(self) -> int:
        """A descriptor of the lock file, flocked; the file it locks is still the one at `path`
        (a releasing owner unlinks the file it held, so a flock on it would lock nothing)."""
        while True:
            # O_NOFOLLOW: never a planted link.
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                owner = _pid_in(os.pread(fd, 64, 0))
                os.close(fd)
                raise self._in_use(owner) from None
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                return fd
            os.close(fd)

    def _in_use(self, owner: int | None) -> WorkdirLockedError:
        # a dead pid: the new owner has the flock but has not written its own pid yet
        who = f"process {owner}" if owner is not None and _alive(owner) else "another process"
        return WorkdirLockedError(f"{self.path.parent} is in use by {who} (its lock file "
                                  f"{self.path}); wait for it, or use another --workdir")

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            self.path.unlink(missing_ok=True)  # while still flocked: nobody else holds this file
            os.close(self._fd)
            self._fd = None


def _pid_in(text: bytes) -> int | None:
    """The pid a lock file holds (None for an empty or garbled one: `kill(0)` would ask about a
    process group, not a process)."""
    try:
        pid = int(text.decode().strip())
    except (UnicodeDecodeError, ValueError):
        return None
    return pid if pid > 0 else None


# ---------------------------------------------------------------- checkpoints


class Checkpoints:
    """The latest and the best (max `val_mAP`) TrainState of a run, in `workdir/checkpoints`."""

    def __init__(self, workdir: str | Path):
        self.workdir = Path(workdir).absolute()  # orbax refuses relative paths
        self.manager = self._open()

    def _open(self) -> ocp.CheckpointManager:
        policy = ocm.AnyPreservationPolicy(
            [ocm.LatestN(n=1), ocm.BestN(get_metric_fn=lambda m: m["val_mAP"], n=1,
                                         keep_checkpoints_without_metrics=False)]
        )
        # best_fn only makes orbax write the metrics to disk (so that BestN survives a restart);
        # what is kept is the preservation policy's business.
        options = ocp.CheckpointManagerOptions(
            preservation_policy=policy, best_fn=lambda m: m["val_mAP"], best_mode="max",
            enable_async_checkpointing=False, create=True,
        )
        return ocp.CheckpointManager(self.workdir / CHECKPOINTS, options=options)

    def save(self, step: int, state, val_map: float | None = None) -> None:
        metrics = None if val_map is None else {"val_mAP": float(val_map)}
        self.manager.save(step, args=ocp.args.StandardSave(state), metrics=metrics, force=True)

    def latest_step(self) -> int | None:
        return self.manager.latest_step()

    def best_step(self) -> int | None:
        """The kept step with the highest validation mAP (None when none was evaluated)."""
        return best_step(self.manager)

    def restore(self, target_state, step: int | None = None):
        """Restores `step` (default latest) against the structure and shapes of `target_state`.

        Raises:
          CorruptCheckpointError: the step's files cannot be read; CheckpointMismatchError: they
          can, but hold another state.
        """
        step = self.latest_step() if step is None else step
        if step is None:
            return None
        # A step saved with metrics (an evaluation) holds two items, which the writing manager
        # (it knows `best_fn`) refuses to restore without a Composite; a read-only manager
        # restores its state item as it does any other step.
        options = ocp.CheckpointManagerOptions(read_only=True, create=False)
        with ocp.CheckpointManager(self.workdir / CHECKPOINTS, options=options) as reader:
            try:
                return reader.restore(step, args=ocp.args.StandardRestore(abstract(target_state)))
            except Exception as err:  # noqa: BLE001 - TensorStore raises bare Exceptions for bad files
                where = f"{self.workdir}/{CHECKPOINTS}/{step}"
                try:
                    reader.restore(step, args=ocp.args.StandardRestore())
                except Exception:  # noqa: BLE001 - as above
                    raise CorruptCheckpointError(f"{where} is unreadable (truncated or damaged): "
                                                 f"{str(err)[:300]}") from err
                raise CheckpointMismatchError(
                    f"{where} does not match the configured model / optimizer state "
                    f"(was it trained with another config?): {err}") from err

    def restore_intact(self, target_state):
        """The newest step that can be read (None without checkpoints), newer unreadable steps
        moved to `workdir/corrupt_checkpoints/` with a warning naming them."""
        bad = []
        for step in sorted(self.manager.all_steps(), reverse=True):
            try:
                state = self.restore(target_state, step)
            except CorruptCheckpointError as err:
                bad.append((step, err))
                continue
            if bad:
                self._set_aside(bad, step)
            return state
        if bad:
            raise bad[0][1]
        return None

    def _set_aside(self, bad: list, good: int) -> None:
        self.manager.close()
        (self.workdir / CORRUPT).mkdir(exist_ok=True)
        for step, err in bad:
            dest = self.workdir / CORRUPT / str(step)
            shutil.rmtree(dest, ignore_errors=True)
            (self.workdir / CHECKPOINTS / str(step)).rename(dest)
            warnings.warn(f"checkpoint step {step} is unreadable ({err}); resuming from step "
                          f"{good}, the bad step is moved to {dest}", stacklevel=3)
        self.manager = self._open()

    def close(self) -> None:
        self.manager.close()


# ---------------------------------------------------------------- model folders


def load_run(directory: str | Path):
    """`jaxgrasp.models.load_model`, with the folder's whole ExperimentConfig as the config."""
    model, variables, _, graph = load_model(directory)
    return model, variables, read_config(directory), graph


def is_model_folder(directory: str | Path) -> bool:
    d = Path(directory)
    return ((d / "config.json").is_file() and (d / "graph.json").is_file()
            and (d / VARIABLES).is_dir())


def check_export_target(out_dir: str | Path) -> Path:
    """`out_dir` if an export may write there: absent, empty, or a model folder (to be replaced).

    Raises:
      ValueError: a file, or a non-empty folder that is not a model folder.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"--export {out_dir}: is a file, expected a folder")
    if out_dir.is_dir() and any(out_dir.iterdir()) and not is_model_folder(out_dir):
        raise ValueError(f"--export {out_dir}: the folder holds files and is not a model folder "
                         "(config.json, graph.json, variables/); refusing to replace it")
    return out_dir


def export_model(workdir: str | Path, out_dir: str | Path) -> Path:
    """Writes config.json, graph.json and the best (else latest) weights of `workdir` to `out_dir`.

    An existing model folder at `out_dir` is replaced: the new one is written beside it and renamed
    into place, so a failure leaves the old one intact.

    Raises:
      ValueError: `out_dir` is a file, or a non-empty folder that is not a model folder.
    """
    workdir, out_dir = Path(workdir), check_export_target(out_dir)
    _, variables, _, _ = load_model(workdir)
    step = _exported_step(workdir)

    def fill(folder: Path) -> None:
        for name in ("config.json", "graph.json"):
            shutil.copy(workdir / name, folder / name)
        with ocp.StandardCheckpointer() as ckptr:
            ckptr.save((folder / VARIABLES).resolve(), variables)
        (folder / "export.json").write_text(json.dumps({"source": str(workdir), "step": step}))

    return replace_folder(out_dir, fill)


def _exported_step(workdir: Path) -> int:
    ckpts = Checkpoints(workdir)
    step = chosen_step(ckpts.manager)
    ckpts.close()
    return int(step)
