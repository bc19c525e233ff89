"""The benchmark's learned frontend: the batched proposals are `propose_grasps`' own, the judge's
verdict is `jaxgrasp.world.judge`'s, and a hidden build excludes the episodes it cannot hide,
lists them, resumes without redrawing them and merges them."""

import functools
import json

import jax
import numpy as np
import pytest
from fakes import TINY_BENCHMARK

from jaxgrasp.models import load_proposal_model, propose_grasps
from jaxgrasp.world import catalog, judge
from planner.bench import build, outcomes, rows
from planner.bench.frontend import NetworkFrontend, judge_proposed

#: The tiny benchmark (its array shapes) on two pairs of the hidden protocol, network proposals.
TINY = {**TINY_BENCHMARK, "pairs": ("mug:pour", "knife:cut"), "protocol": "hidden",
        "hidden_draws": 2, "proposals": "network"}


@pytest.fixture(scope="module")
def episode():
    s = build.BuildSettings(**TINY)
    return rows.make_episode("mug:pour", build.episode_seed(0, "mug:pour", 0), s)


def test_batched_proposals_are_propose_grasps_of_each_cloud(episode):
    frontend = NetworkFrontend(None, count=16, batch=2)
    clouds = [episode.fused([i]).target().points for i in range(3)]
    clouds.append(clouds[0][:5])                    # too sparse: no proposal
    got = frontend.propose(clouds, seed=11)
    assert len(got) == 4 and len(got[3].poses) == 0
    model, variables, _ = load_proposal_model()
    for i, cloud in enumerate(clouds[:3]):
        want = propose_grasps(model, variables, cloud, count=16, table_z=0.0,
                              key=jax.random.fold_in(jax.random.PRNGKey(11), i))
        keep = np.asarray(want.mask)
        np.testing.assert_allclose(got[i].poses, np.asarray(want.poses)[keep], atol=1e-5)
        np.testing.assert_allclose(got[i].scores, np.asarray(want.scores)[keep], atol=1e-6)
        contact = np.asarray(want.contacts)[keep]
        np.testing.assert_allclose(got[i].contacts[:, 0], contact, atol=1e-6)
        # The other finger's point: the width along the baseline (gripper -y).
        other = contact - np.asarray(want.widths)[keep, None] * np.asarray(want.poses)[keep, :3, 1]
        np.testing.assert_allclose(got[i].contacts[:, 1], other, atol=1e-6)


def test_judged_proposals_are_the_judges_labels(episode):
    frontend = NetworkFrontend(None, count=16)
    proposed = frontend.propose([episode.fused([episode.initial]).target().points], seed=3)[0]
    allowed = catalog.allowed_parts("mug", "pour")
    got = judge_proposed(proposed, episode.scene.target, allowed)
    verdict = judge.judge_grasps(episode.scene.target, proposed.poses,
                                 np.full(len(proposed.poses), 0.08), table_z=0.0)
    np.testing.assert_array_equal(got.valid, verdict.valid)
    np.testing.assert_array_equal(got.labels, judge.task_labels_judged(
        verdict, episode.scene.target.part_names, allowed))
    assert np.all(got.labels[~got.valid] == -1)


def test_a_hidden_build_lists_what_it_excludes_and_resumes_and_merges_it(tmp_path):
    s = build.BuildSettings(**TINY)
    folder = build.build_benchmark(tmp_path / "b", s, progress=False)
    bench = outcomes.load_benchmark(folder)
    tables, meta = bench.tables, bench.meta
    excluded = meta["excluded"]
    assert [(x["pair"], x["episode"]) for x in excluded] == [("knife:cut", 0)]
    assert "2 scene draws of knife" in excluded[0]["reason"]
    assert excluded[0]["seed"] == build.episode_seed(0, "knife:cut", 0)
    assert list(tables["pair"]) == [0]                     # only mug:pour's episode
    assert np.all(tables["visible_initial"] < 0.3)
    record = build.excluded_path(tmp_path / "b", "knife:cut", 0)
    assert json.loads(record.read_text())["pair"] == "knife:cut"
    # A resumed build takes the record as done (it would otherwise redraw the knife).
    stamp = record.stat().st_mtime_ns
    build.build_benchmark(tmp_path / "b", s, progress=False)
    assert record.stat().st_mtime_ns == stamp
    # Shards carry their exclusions into the merge.
    for k in (1, 2):
        build.build_benchmark(tmp_path / f"p{k}", s, progress=False, shard=(k, 2))
    merged = build.merge_shards(tmp_path / "m", [tmp_path / "p1", tmp_path / "p2"])
    assert merged.meta["excluded"] == excluded
    np.testing.assert_array_equal(merged.tables["ap_net"], tables["ap_net"])


def test_the_build_writes_and_prints_its_instrument_checks(tmp_path, capsys, monkeypatch):
    from jaxgrasp import cli
    from planner.bench import instrument

    # The command line's build at the tiny benchmark's sizes (it has no options for them).
    sizes = {k: TINY_BENCHMARK[k] for k in ("image_scale", "candidates", "pool_contacts",
                                            "fixed_grasps", "cloud_points", "obstacle_points",
                                            "grid_size")}
    monkeypatch.setattr(build, "BuildSettings", functools.partial(build.BuildSettings, **sizes))
    out = tmp_path / "c"
    args = ["benchmark", "build", "--out", str(out), "--pairs", "mug:pour", "--episodes", "1",
            "--views", "3", "--oracle", "--proposals", "mesh"]
    assert cli.main(args) == 0
    text = capsys.readouterr().out
    written = (out / instrument.INSTRUMENT_FILE).read_text()
    bench = outcomes.load_benchmark(out)
    tables, meta = bench.tables, bench.meta
    assert written == instrument.instrument_checks(tables, meta).format() + "\n"
    assert written in text and meta["settings"]["proposals"] == "mesh"
    assert all(meta["settings"][k] == v for k, v in sizes.items())
