"""`--judge physics`: a label-1 grasp must also hold on the task part in MuJoCo. Checked against
`jaxgrasp.sim` called on its own, on a tiny episode's pool, and through a tiny build."""

import json

import numpy as np
import pytest

pytest.importorskip("mujoco")

from fakes import TINY_BENCHMARK  # noqa: E402

from jaxgrasp import sim  # noqa: E402
from jaxgrasp.models.proposing import EXECUTION_OPENING  # noqa: E402
from jaxgrasp.world import catalog  # noqa: E402
from planner.bench import (  # noqa: E402
    build,
    outcomes,
    physics,
    rows,
)
from planner.bench.physics import PhysicsJudge, placement  # noqa: E402


@pytest.fixture(scope="module")
def episode():
    s = build.BuildSettings(**TINY_BENCHMARK)
    pair = s.pairs[0]
    return rows.make_episode(pair, build.episode_seed(s.seed, pair, 0), s), s


def test_physics_labels_are_the_mesh_labels_that_hold_in_simulation(episode):
    ep, s = episode
    mesh = rows.episode_candidates(ep, s, np.random.default_rng(5))
    physics_settings = build.BuildSettings(**{**TINY_BENCHMARK, "judge": "physics"})
    phys = rows.episode_candidates(ep, physics_settings, np.random.default_rng(5))
    np.testing.assert_array_equal(phys.pool.poses, mesh.pool.poses)
    # The simulation on its own: the target where the episode put it, every pool grasp.
    obj, body = sim.world_object(ep.class_name, ep.shape_seed)
    to_object = np.linalg.inv(placement(ep.scene.target, obj))
    to_world = np.linalg.inv(to_object)
    placed = obj.mesh.vertices @ to_world[:3, :3].T + to_world[:3, 3]
    np.testing.assert_allclose(placed, ep.scene.target.mesh.vertices, atol=1e-6)
    out = sim.execute(sim.build_scene(body), to_object @ mesh.pool.poses.astype(np.float64),
                      widths=np.full(len(mesh.pool), EXECUTION_OPENING),
                      allowed=catalog.allowed_parts(ep.class_name, ep.task))
    held = np.asarray(out.task_success, bool)
    want = np.where(mesh.labels == 1, np.where(held, 1, -1), mesh.labels)
    np.testing.assert_array_equal(phys.labels, want)
    assert (mesh.labels == 1).sum() > (phys.labels == 1).sum() > 0      # some fail, some hold
    assert np.all(phys.labels[phys.truth] == 1)
    assert phys.physics is not None and mesh.physics is None


def test_confirmed_executes_only_the_ones(episode):
    ep, _ = episode
    judge = PhysicsJudge(ep)
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, :3, 3] = [5.0, 5.0, 5.0]                   # far from the object: holds nothing
    np.testing.assert_array_equal(judge.confirmed([1, 0, -1], poses), [-1, 0, -1])
    assert judge.holds(np.zeros((0, 4, 4))).shape == (0,)


def test_a_physics_build_records_its_judge_and_confirms_the_proposals(tiny_benchmark, tmp_path):
    s = build.BuildSettings(**{**TINY_BENCHMARK, "judge": "physics", "proposals": "network"})
    benchmark = build.build_benchmark(tmp_path / "b", s, progress=False)
    meta = outcomes.parse_meta(tmp_path / "b" / outcomes.META)
    assert meta["settings"]["judge"] == "physics"
    mesh = tiny_benchmark(proposals="network")
    # Same episode, same pool and proposals: a physics build's ground truths and the network's
    # task-correct proposals are mesh-correct ones that hold; validity is the mesh judge's.
    assert benchmark.tables["num_truth"][0] <= mesh.tables["num_truth"][0]
    assert np.all(benchmark.tables["net_task"] <= mesh.tables["net_task"] + 1e-6)
    assert np.any(benchmark.tables["net_task"] < mesh.tables["net_task"])
    np.testing.assert_array_equal(benchmark.tables["net_valid"], mesh.tables["net_valid"])


def test_an_episode_whose_pool_holds_nothing_is_excluded(monkeypatch, tmp_path):
    monkeypatch.setattr(physics.PhysicsJudge, "holds", lambda self, poses: np.zeros(len(poses),
                                                                                     bool))
    s = build.BuildSettings(**{**TINY_BENCHMARK, "judge": "physics"})
    ep = rows.make_episode(s.pairs[0], build.episode_seed(s.seed, s.pairs[0], 0), s)
    with pytest.raises(physics.NoTaskGraspHolds, match="task-correct grasps of cup:drink holds"):
        rows.episode_candidates(ep, s, np.random.default_rng(0))
    with pytest.raises(ValueError, match="every episode was excluded .*holds in simulation"):
        build.build_benchmark(tmp_path / "b", s, progress=False)
    (record,) = (tmp_path / "b" / "episodes").glob("*.excluded.json")
    assert "holds in simulation" in json.loads(record.read_text())["reason"]


def test_a_bad_judge_is_refused():
    with pytest.raises(ValueError, match="--judge: expected one of"):
        build.check_settings(build.BuildSettings(**{**TINY_BENCHMARK, "judge": "robot"}))
