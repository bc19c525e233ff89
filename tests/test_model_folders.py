"""Damaged model folders: every failure names the folder or the file.

The folder is the tiny run's export (tests/conftest.py), copied into each test's `tmp_path`
before it is damaged. Loading a folder builds no compiled program: its weights are checked
against the shapes of `jax.eval_shape`.
"""

import json
import re
import shutil

import jax
import numpy as np
import orbax.checkpoint as ocp
import pytest
from fakes import tiny_config

from jaxgrasp.models import (
    CheckpointMismatchError,
    ModelConfig,
    build_model,
    init_variables,
    load_model,
)
from train.checkpoint import CorruptCheckpointError, export_model, read_config

# Damaged weights make orbax fail restores: what those leave is collected and silenced
# (tests/conftest.py: `failed_restores`).
pytestmark = [pytest.mark.usefixtures("failed_restores"),
              pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")]


@pytest.fixture(scope="module")
def exported(tiny_run, tmp_path_factory):
    """The tiny run exported once (read-only)."""
    return export_model(tiny_run.workdir, tmp_path_factory.mktemp("exported") / "model")


@pytest.fixture
def folder(exported, tmp_path):
    """A private copy of the exported model folder, free to damage."""
    out = tmp_path / "model"
    shutil.copytree(exported, out)
    return out


def _save_variables(folder, variables):
    shutil.rmtree(folder / "variables")
    with ocp.StandardCheckpointer() as ckptr:
        ckptr.save((folder / "variables").resolve(), variables)


def _zero(path):
    path.write_bytes(bytes(path.stat().st_size))


def _truncate(path):
    # To its first bytes: cut to half, an export's data files can still hold every byte that a
    # restore reads (seen once in CI: the half-cut folder loaded bit-identical weights).
    path.write_bytes(path.read_bytes()[:8])


DAMAGES = {
    "zeroed manifest.ocdbt": lambda v: _zero(v / "manifest.ocdbt"),
    "truncated data files":
        lambda v: [_truncate(p) for p in (v / "ocdbt.process_0" / "d").iterdir()],
    "deleted ocdbt.process_0": lambda v: shutil.rmtree(v / "ocdbt.process_0"),
}


@pytest.mark.parametrize("damage", DAMAGES)
def test_damaged_variables_name_the_folder_and_how_to_export_it_again(folder, tiny_run, damage):
    DAMAGES[damage](folder / "variables")
    with pytest.raises(CorruptCheckpointError) as err:
        load_model(folder)
    assert not isinstance(err.value, CheckpointMismatchError)
    message = str(err.value)
    assert message.startswith(f"{folder}/variables is damaged")
    # The workdir named by the folder's export.json.
    assert (f"jaxgrasp train --config <the config it was trained with> --workdir "
            f"{tiny_run.workdir} --export {folder}") in message


def test_a_damaged_checkpoint_of_a_workdir_names_the_step(tiny_workdir):
    for step in (tiny_workdir / "checkpoints").iterdir():
        shutil.rmtree(step / "default" / "ocdbt.process_0")
    with pytest.raises(CorruptCheckpointError, match=rf"{tiny_workdir}/checkpoints/\d+ is damaged"):
        load_model(tiny_workdir)


def test_weights_that_are_not_finite_are_refused_naming_the_array(folder):
    _, variables, _, _ = load_model(folder)
    first = jax.tree_util.tree_leaves_with_path(variables)[0][0]
    nan = jax.tree_util.tree_map_with_path(lambda p, x: x * np.nan if p == first else x, variables)
    _save_variables(folder, nan)
    name = re.escape(f"{folder}/variables: {jax.tree_util.keystr(first)}")
    with pytest.raises(CorruptCheckpointError, match=f"{name}: contains NaN or inf"):
        load_model(folder)


def test_weights_of_another_model_name_the_first_array_that_differs(folder):
    config = read_config(folder)
    other = build_model(config.model.replace(head_mlp=(7,)), 100)
    shapes = jax.eval_shape(lambda key: init_variables(other, key), jax.random.PRNGKey(0))
    _save_variables(folder, jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), shapes))
    with pytest.raises(CheckpointMismatchError,
                       match=r"variables does not match config.json: .* has shape"):
        load_model(folder)


BAD_JSON = {
    "not JSON": b'{"names": [',
    "not UTF-8": b"\xff\xfe{}",
    "a list": b"[1, 2]",
    "nested 100,000 deep": b"[" * 100_000 + b"]" * 100_000,
}


@pytest.mark.parametrize("damage", BAD_JSON)
@pytest.mark.parametrize("name", ["config.json", "graph.json"])
def test_a_json_file_that_does_not_read_is_named(folder, name, damage):
    (folder / name).write_bytes(BAD_JSON[damage])
    readers = [load_model] + ([read_config] if name == "config.json" else [])
    for read in readers:
        with pytest.raises(ValueError, match=re.escape(f"{folder / name}: ")):
            read(folder)


@pytest.mark.parametrize("name, keys, message", [
    ("config.json", ("model", "num_points"), r"model: missing key\(s\) \['num_points'\]"),
    ("config.json", ("model",), "no 'model' section"),
    ("graph.json", ("edges",), "missing key 'edges'"),
])
def test_a_json_file_missing_a_key_names_the_file_and_the_key(folder, name, keys, message):
    d = json.loads((folder / name).read_text())
    node = d
    for key in keys[:-1]:
        node = node[key]
    del node[keys[-1]]
    (folder / name).write_text(json.dumps(d))
    with pytest.raises(ValueError, match=f"{re.escape(str(folder / name))}: .*{message}"):
        load_model(folder)


def _entries(value, keys=()):
    """The key path of every entry of a JSON value, containers included."""
    items = (value.items() if isinstance(value, dict)
             else enumerate(value) if isinstance(value, list) else ())
    for key, child in items:
        yield keys + (key,)
        yield from _entries(child, keys + (key,))


def _replaced(d, keys, value):
    """A copy of the JSON value `d` with the entry at the key path `keys` replaced by `value`."""
    d = json.loads(json.dumps(d))
    node = d
    for key in keys[:-1]:
        node = node[key]
    node[keys[-1]] = value
    return d


def test_every_entry_of_a_model_config_of_the_wrong_type_is_a_named_value_error():
    """Each entry of config.json's model section replaced by values of other JSON types: built,
    or a ValueError naming a model field; never a TypeError, KeyError or AttributeError."""
    d = tiny_config().model.to_dict()
    for keys in _entries(d):
        for value in (None, "x", -3, 2.5, [3], [[]], {"a": 1}):
            try:
                ModelConfig.from_dict(_replaced(d, keys, value))
            except ValueError as err:
                assert str(err).startswith("model"), (keys, value, err)
