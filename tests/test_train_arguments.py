"""`train.loop.train` refuses a missing or wrong argument at its boundary, naming it, before it
reads data or touches the workdir."""

import pytest
from fakes import tiny_config

from train import loop


@pytest.mark.parametrize("kwargs, message", [
    (dict(config=None), "train: config: expected an ExperimentConfig"),
    (dict(config={"model": {}}), "train: config: expected an ExperimentConfig"),
    (dict(workdir=None), "train: workdir: expected a folder path"),
    (dict(workdir=""), "train: workdir: expected a folder path"),
    (dict(data=object()), "train: data was given without graph"),
    (dict(graph=object()), "train: graph was given without data"),
])
def test_a_missing_or_wrong_argument_is_named(tmp_path, kwargs, message):
    args = dict(config=tiny_config(), workdir=tmp_path / "run", data=None, graph=None)
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        loop.train(args.pop("config"), args.pop("workdir"), **args, progress=False)
    assert not (tmp_path / "run").exists()
