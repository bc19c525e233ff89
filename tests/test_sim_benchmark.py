"""Table IV in simulation (planner.bench.execution) on the shipped paper-protocol build."""

import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

from jaxgrasp.world import shapes  # noqa: E402
from planner.bench import execution, outcomes  # noqa: E402

BUILD = Path(__file__).resolve().parents[1] / "results" / "benchmark_paper"


def test_placement_recovers_the_episode_transform():
    obj = shapes.make_object("knife", 3)
    move = np.eye(4)
    c, s = np.cos(1.1), np.sin(1.1)
    move[:2, :2] = [[c, -s], [s, c]]
    move[:3, 3] = [0.01, -0.02, 0.0]
    np.testing.assert_allclose(execution._placement(obj.transformed(move), obj), move, atol=1e-9)


def test_execute_resumes_and_tabulates(tmp_path):
    if not (BUILD / outcomes.OUTCOMES).exists():
        pytest.skip("no shipped paper build")
    for name in (outcomes.OUTCOMES, outcomes.META):
        shutil.copy(BUILD / name, tmp_path / name)
    tables, meta = outcomes.load_outcomes(tmp_path)
    firsts = execution._episodes(tables, 1)                 # the first episode of each pair
    p = len(meta["policies"])
    (tmp_path / execution.EXECUTED).mkdir()
    dummy = {"outcome": np.zeros((p, 1), np.int8), "success": np.ones((p, 1), bool),
             "task_success": np.zeros((p, 1), bool), "slip": np.zeros((p, 1), np.float32),
             "slip_angle": np.zeros((p, 1), np.float32), "force": np.zeros((p, 1), np.float32)}
    for e in firsts[:-1]:                                    # as if killed before the last one
        np.savez(execution._episode_file(tmp_path, e, 1), **dummy)
    assert execution.execute_build(tmp_path, top=1, limit=1, progress=False) == 1
    index, executed = execution.load_executed(tmp_path)
    assert index.tolist() == firsts
    last = {k: v[-1] for k, v in executed.items()}
    assert last["outcome"].shape == (p, 1)
    assert set(last["outcome"].ravel().tolist()) <= {-1, 0, 1, 2, 3, 4}
    assert (last["task_success"] <= last["success"]).all()
    assert execution.execute_build(tmp_path, top=1, limit=1, progress=False) == 0
    text = execution.table_iv(tmp_path)
    assert f"| initial | {'0/1 | ' * (len(meta['pairs']) - 1)}" in text
    with pytest.raises(ValueError, match="top: "):
        execution.execute_build(tmp_path, top=0)
