"""`train.data`: the real TaskGrasp reader and the tests' fake implement the same source
protocol."""

import dataclasses
import inspect

import numpy as np
import pytest
from fakes import FakeTaskGrasp, Line

from jaxgrasp.data.taskgrasp import GraspLine, TaskGraspData
from train.data import GraspRecord, TaskGraspSource, check_finite

PROTOCOLS = [(TaskGraspSource, TaskGraspData, FakeTaskGrasp), (GraspRecord, GraspLine, Line)]


def _members(protocol) -> dict:
    """name -> 'data' or the method's parameter names, of a Protocol class."""
    out = {name: "data" for name in protocol.__annotations__}
    for name, value in vars(protocol).items():
        if isinstance(value, property):
            out[name] = "data"
        elif inspect.isfunction(value) and not name.startswith("_"):
            out[name] = list(inspect.signature(value).parameters)
    return out


def _class_members(cls) -> dict:
    out = {}
    if cls is FakeTaskGrasp:  # its attributes are set in __init__
        out |= {name: "data" for name in vars(FakeTaskGrasp())}
    if dataclasses.is_dataclass(cls):
        out |= {f.name: "data" for f in dataclasses.fields(cls)}
    out |= {name: "data" for name in getattr(cls, "_fields", ())}  # NamedTuple
    out |= {name: "data" for name in getattr(cls, "__annotations__", {})}
    for name, value in inspect.getmembers(cls):
        if isinstance(value, property):
            out[name] = "data"
        elif inspect.isfunction(value) and not name.startswith("_"):
            out[name] = list(inspect.signature(value).parameters)
    return out


@pytest.mark.parametrize("protocol, real, fake", PROTOCOLS, ids=["source", "record"])
def test_real_and_fake_implement_the_whole_protocol(protocol, real, fake):
    wanted = _members(protocol)
    assert len(wanted) >= 6
    for cls in (real, fake):
        have = _class_members(cls)
        for name, kind in wanted.items():
            assert name in have, f"{cls.__name__} lacks {name}"
            assert (kind == "data") == (have[name] == "data"), \
                f"{cls.__name__}.{name}: attribute vs method"
            if kind != "data":
                assert have[name] == kind, \
                    f"{cls.__name__}.{name}{tuple(have[name])} vs {tuple(kind)}"


def test_fake_instances_pass_the_runtime_check():
    data = FakeTaskGrasp()
    assert isinstance(data, TaskGraspSource)
    assert all(isinstance(r, GraspRecord) for r in data.split("i", 0)[0])


def test_check_finite_names_the_objects_and_pairs():
    import types

    clouds = np.zeros((3, 4, 3), np.float32)
    mask = np.ones((3, 4), bool)
    clouds[1, 2, 0] = np.nan
    clouds[2, 3, 1] = np.inf
    mask[2, 3] = False  # a padded point may hold anything
    grasps = np.tile(np.eye(4, dtype=np.float32), (2, 2, 1, 1))
    arrays = types.SimpleNamespace(clouds=clouds, cloud_mask=mask, grasps=grasps,
                                   grasp_mask=np.ones((2, 2), bool))
    index = types.SimpleNamespace(objects=("a", "b", "c"), pairs=(("a", "pour"), ("c", "cut")))
    with pytest.raises(ValueError, match=r"val: the cloud of object\(s\) \['b'\]"):
        check_finite(arrays, index, "val")
    clouds[1, 2, 0] = 0
    grasps[1, 0, 0, 3] = np.nan
    with pytest.raises(ValueError, match=r"grasp poses of pair\(s\) \[\('c', 'cut'\)\]"):
        check_finite(arrays, index, "val")
    arrays.grasp_mask[1, 0] = False
    check_finite(arrays, index, "val")
