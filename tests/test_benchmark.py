"""`jaxgrasp benchmark build|run` on a tiny oracle-scored benchmark, the outcome-table contract,
and the bad inputs the issue names."""

import json

import numpy as np
import pytest
from fakes import TINY_BENCHMARK

import planner
import planner.bench
from jaxgrasp import cli
from planner.bench import build, outcomes, results
from planner.bench.scoring import average_precision, top_correct

#: Two episodes with the network frontend (its AP the headline).
TINY = {**TINY_BENCHMARK, "episodes": 2, "proposals": "network"}


@pytest.fixture(scope="module")
def benchmark(tiny_benchmark):
    """The tiny benchmark (tests/conftest.py) of `TINY`; read-only but for the results and the
    figure `benchmark run` writes beside its tables."""
    return tiny_benchmark(episodes=2, proposals="network")


@pytest.fixture(scope="module")
def built(benchmark):
    return benchmark.folder


def test_build_returns_the_tables_it_wrote(benchmark):
    bench = outcomes.load_benchmark(benchmark)
    tables, meta = bench.tables, bench.meta
    assert meta == benchmark.meta and set(tables) == set(benchmark.tables)
    for name, array in tables.items():
        np.testing.assert_array_equal(benchmark.tables[name], array)
    again = planner.bench.load_benchmark(benchmark.folder)
    assert again.meta == benchmark.meta


def test_build_writes_the_named_tables_and_they_score_a_planner_by_lookup(built):
    bench = outcomes.load_benchmark(built)
    tables, meta = bench.tables, bench.meta
    assert meta["format_version"] == outcomes.FORMAT_VERSION and meta["pairs"] == ["cup:drink"]
    assert meta["policies"] == list(planner.bench.policies.POLICIES)
    e, r = 2, 3
    assert tables["ap"].shape == (e, r) and tables["top_correct"].dtype == bool
    assert tables["points"].shape == (e, 256, 3) and tables["view_positions"].shape == (e, r, 3)
    assert np.all((tables["ap"] >= 0) & (tables["ap"] <= 1))
    assert np.all(tables["visible_initial"] < 0.3)
    # Seeing more never shows less of the task region.
    assert np.all(tables["visible"] >= tables["visible_initial"][:, None] - 1e-6)
    # The contract: plan_batch on the stored inputs, then a lookup. Its L_nbv over the views not
    # taken yet (all but the initial one) picks the view Affordance-VP recorded, and that view's
    # row of the tables is what the results give Affordance-VP.
    scenes = planner.Scene(tables["points"], tables["affordance"], tables["mask"],
                           tables["obstacles"], tables["obstacle_mask"])
    plans = planner.plan_batch(scenes, tables["view_positions"], planner.PlannerConfig())
    best = np.asarray(plans.best_index)
    assert best.shape == (e,) and np.all((best >= 0) & (best < r))
    total = np.array(plans.losses.total, np.float64)
    np.testing.assert_array_equal(best, total.argmin(1))
    total[np.arange(e), tables["initial_index"]] = np.inf
    planned = total.argmin(1)
    vp = meta["policies"].index("affordance_vp")
    np.testing.assert_array_equal(planned, tables["policy_choice"][:, vp, 0])
    looked_up = tables["ap_net"][np.arange(e), planned]
    np.testing.assert_array_equal(results.per_policy(tables, meta)["ap_net_n2"]["affordance_vp"],
                                  looked_up)
    # The policies' recorded choices: the oracle takes the best unvisited view by the headline
    # AP (against the ground-truth grasps).
    assert np.all((tables["ap_gt"] >= 0) & (tables["ap_gt"] <= 1))
    assert np.all(tables["ap_gt_both"] <= tables["ap_gt"] + 1e-6)
    p = meta["policies"].index("oracle")
    assert outcomes.headline_table(meta) == "ap_net"
    for k in range(e):
        ap = tables["ap_net"][k].astype(np.float64)
        ap[tables["initial_index"][k]] = -np.inf
        assert ap[tables["policy_choice"][k, p, 0]] == ap.max()
    # The oracle's view is the one drawn again.
    np.testing.assert_array_equal(tables["redraw_view"], tables["policy_choice"][:, p, 0])
    count = TINY["proposal_count"]
    assert np.all(tables["num_proposals"] <= count)
    assert np.all(tables["num_proposals_initial"] <= count)
    assert np.all(tables["net_task"] <= tables["net_valid"] + 1e-6)
    assert np.all(tables["policy_choice"][:, meta["policies"].index("initial")] ==
                  tables["initial_index"][:, None])
    # A policy that reads the tabulated outcomes is not asked for a second view.
    assert np.all(tables["policy_choice"][:, p, 1] == -1)
    assert np.all(np.isnan(tables["ap_step3"][:, p]))
    assert np.all(tables["policy_seconds"][:, :p] >= 0)


def test_run_prints_tables_whose_numbers_are_lookups(built, capsys):
    assert cli.main(["benchmark", "run", str(built), "--views-n", "3"]) == 0
    text = capsys.readouterr().out
    bench = outcomes.load_benchmark(built)
    tables, meta = bench.tables, bench.meta
    summary = json.loads((built / "results.json").read_text())["results"]
    p = meta["policies"].index("affordance_vp")
    choice = tables["policy_choice"][:, p, 0]
    want = tables["ap_net"][np.arange(2), choice].mean()
    assert summary["ap_net_n2"]["affordance_vp"]["cup:drink"]["mean"] == pytest.approx(want)
    # The oracle is scored on its view drawn again, never on the draw it picked by.
    for name in ("ap_net", "ap_gt", "ap"):
        assert summary[f"{name}_n2"]["oracle"]["cup:drink"]["mean"] == pytest.approx(
            tables[f"{name}_redraw"].mean())
    assert f"{100 * want:.1f}" in text and "Affordance-VP" in text and "n = 3" in text
    assert text.endswith(f"figure: {built / 'benchmark.png'}\n")
    assert (built / "benchmark.png").stat().st_size > 10_000


def test_run_benchmark_returns_what_the_cli_prints_and_results_json_holds(benchmark, capsys):
    r = planner.bench.run_benchmark(benchmark, figure=False)
    assert r.pairs == ("cup:drink",) and r.policies == tuple(benchmark.meta["policies"])
    # Every statistic is a bootstrap over the episodes' values, looked up in the tables.
    values = results.per_policy(benchmark.tables, benchmark.meta)
    for metric, by_policy in r.stats.items():
        for name, row in by_policy.items():
            v = values[metric][name]
            assert row["cup:drink"].n == np.sum(~np.isnan(v))
            if row["cup:drink"].n:
                assert row["cup:drink"].mean == pytest.approx(np.nanmean(v))
    initial = benchmark.meta["policies"].index("initial")
    assert np.all(values["ap_n2"]["initial"] == benchmark.tables["ap_initial"])
    seconds = benchmark.tables["policy_seconds"][:, initial]
    assert r.seconds["initial"].max == pytest.approx(np.nanmax(seconds))
    saved = json.loads((benchmark.folder / "results.json").read_text())
    assert saved == json.loads(json.dumps(r.to_json()))
    again = results.BenchmarkResults.from_json(saved, benchmark.meta)
    assert json.dumps(again.to_json()) == json.dumps(r.to_json())
    assert again.format(2) == r.format(2)
    assert cli.main(["benchmark", "run", str(benchmark.folder), "--views-n", "2"]) == 0
    assert capsys.readouterr().out.startswith(r.format(2) + "\n")
    with pytest.raises(ValueError, match="views_n: expected 1, 2 or 3"):
        r.format(4)


def test_bootstrap_interval_brackets_the_mean_and_is_degenerate_for_constants():
    rng = np.random.default_rng(0)
    stat = results.bootstrap_interval([0.0, 1.0, 1.0, 0.5, np.nan], rng)
    assert stat.n == 4 and stat.mean == pytest.approx(0.625)
    assert 0 <= stat.lo <= stat.mean <= stat.hi <= 1
    const = results.bootstrap_interval([0.3] * 5, rng)
    assert const.lo == pytest.approx(0.3) and const.hi == pytest.approx(0.3)
    assert results.bootstrap_interval([np.nan], rng).n == 0
    values = np.random.default_rng(0).random(200)
    mean, lo, hi, n = results.bootstrap_interval(values)
    assert lo < mean < hi and mean == pytest.approx(values.mean()) and n == 200
    sem = values.std(ddof=1) / np.sqrt(len(values))
    assert hi - lo == pytest.approx(2 * 1.96 * sem, rel=0.15)  # normal approximation
    # A seed gives the same draws as a fresh generator of it.
    assert results.bootstrap_interval([0.1, 0.9, 0.4], 7) == results.bootstrap_interval(
        [0.1, 0.9, 0.4], np.random.default_rng(7))


def test_metrics_of_empty_and_positive_free_grasp_sets():
    assert average_precision(np.zeros(0), np.zeros(0)) == 0.0
    assert average_precision(np.array([-1, 0]), np.array([0.3, 0.2])) == 0.0
    assert average_precision(np.array([1, -1, 1]), np.array([0.9, 0.5, 0.1])) == pytest.approx(
        (1 + 2 / 3) / 2)
    assert not top_correct(np.zeros(0), np.zeros(0))
    assert top_correct(np.array([-1, 1]), np.array([0.1, 0.7]))


def test_an_outcome_file_missing_an_array_is_named(built, tmp_path):
    copy = tmp_path / "c"
    copy.mkdir()
    (copy / "meta.json").write_text((built / "meta.json").read_text())
    with np.load(built / "outcomes.npz") as data:
        kept = {k: data[k] for k in data.files if k != "top_correct_fixed"}
    np.savez(copy / "outcomes.npz", **kept)
    with pytest.raises(ValueError, match="missing array 'top_correct_fixed'"):
        outcomes.load_benchmark(copy)
    kept["top_correct_fixed"] = np.zeros((2, 4), bool)
    np.savez(copy / "outcomes.npz", **kept)
    with pytest.raises(ValueError, match="'top_correct_fixed' axis 1 .R. has size 4, expected 3"):
        outcomes.load_benchmark(copy)
    meta = json.loads((built / "meta.json").read_text())
    (copy / "meta.json").write_text(json.dumps({**meta, "format_version": 1}))
    with pytest.raises(ValueError, match=f"format_version 1, expected {outcomes.FORMAT_VERSION} "
                                         ".an earlier benchmark"):
        outcomes.load_benchmark(copy)
    (copy / "meta.json").unlink()
    assert cli.main(["benchmark", "run", str(copy)]) == 1


def test_a_folder_of_another_benchmark_is_refused_unless_overwrite(built, tmp_path, capsys):
    before = (built / "outcomes.npz").read_bytes()
    args = ["benchmark", "build", "--out", str(built), "--pairs", "cup:drink", "--episodes", "1",
            "--views", "3", "--oracle"]
    assert cli.main(args) == 1
    assert "holds another benchmark" in capsys.readouterr().err
    assert (built / "outcomes.npz").read_bytes() == before
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    assert cli.main(["benchmark", "build", "--out", str(other), "--oracle"]) == 1
    assert "holds no benchmark" in capsys.readouterr().err
    assert (other / "notes.txt").read_text() == "mine"


def test_resume_and_overwrite(built, tmp_path):
    out = tmp_path / "r"
    s = build.BuildSettings(**{**TINY, "episodes": 1})
    build.build_benchmark(out, s, progress=False)
    episode_file = next((out / "episodes").iterdir())
    stamp = episode_file.stat().st_mtime_ns
    build.build_benchmark(out, s, progress=False)  # same settings: resumes, nothing recomputed
    assert episode_file.stat().st_mtime_ns == stamp
    # An episode saved by an earlier format (an array missing) or truncated is built again.
    with np.load(episode_file) as data:
        row = {k: data[k] for k in data.files if k != "ap_gt"}
    np.savez(episode_file, **row)
    with pytest.warns(UserWarning, match="missing array 'ap_gt'"):
        build.build_benchmark(out, s, progress=False)
    with np.load(episode_file) as data:
        assert "ap_gt" in data.files
    episode_file.write_bytes(b"not an npz")
    with pytest.warns(UserWarning, match="not an npz file .no zip archive"):
        build.build_benchmark(out, s, progress=False)
    assert "ap_gt" in np.load(episode_file).files
    t = build.BuildSettings(**{**TINY, "episodes": 1, "seed": 5})
    build.build_benchmark(out, t, overwrite=True, progress=False)
    assert outcomes.load_benchmark(out).meta["settings"]["seed"] == 5


@pytest.mark.parametrize("args, message", [
    (["--pairs", "teapot:pour"], "unknown class 'teapot'"),
    (["--pairs", "cup:juggle"], "unknown task 'juggle'"),
    (["--pairs", "hammer:drink"], "does not afford"),
    (["--pairs", "cup"], "'cup' is not class:task"),
    (["--views", "1"], "--views: expected an integer in [2, 256], got 1"),
    (["--episodes", "0"], "--episodes: expected an integer in [1, 1000], got 0"),
    (["--seed", "-1"], "--seed: expected an integer in [0, 4294967295], got -1"),
    (["--pairs", "cup:drink,cup:drink"], "--pairs: cup:drink is listed twice"),
    (["--noise", "-0.5"], "--noise: expected a number >= 0, got -0.5"),
    (["--shard", "3/2"], "--shard K: expected an integer in [1, 2], got 3"),
    (["--shard", "two"], "--shard: expected K/N"),
    (["--workers", "0"], "--workers: expected an integer in [1, "),
])
def test_bad_build_arguments_are_named_and_write_nothing(tmp_path, capsys, args, message):
    out = tmp_path / "x"
    assert cli.main(["benchmark", "build", "--out", str(out), "--oracle"] + args) == 1
    assert message in capsys.readouterr().err
    assert not out.exists()


def _same_tables(a, b):
    """Every array of two outcome folders equal, but the decision times (wall clock)."""
    bench = outcomes.load_benchmark(a)
    ta, ma = bench.tables, bench.meta
    bench = outcomes.load_benchmark(b)
    tb, mb = bench.tables, bench.meta
    assert ma == mb
    for name in outcomes.ARRAYS:
        if name != "policy_seconds":
            np.testing.assert_array_equal(ta[name], tb[name], err_msg=name)


def test_workers_and_merged_shards_build_what_one_process_builds(benchmark, tmp_path):
    s = planner.bench.BuildSettings(**TINY)
    build.build_benchmark(tmp_path / "w", s, progress=False, workers=2)
    _same_tables(benchmark.folder, tmp_path / "w")
    parts = [tmp_path / f"part{k}" for k in (1, 2)]
    for k, part in enumerate(parts, 1):
        shard = build.build_benchmark(part, s, progress=False, shard=(k, 2))
        assert len(shard.tables["pair"]) == 1 and shard.meta["shard"] == [k, 2]
    with pytest.raises(ValueError, match=r"expected shards 1..2 of 2 once each"):
        build.merge_shards(tmp_path / "bad", parts[:1])
    merged = build.merge_shards(tmp_path / "m", parts[::-1])
    _same_tables(benchmark.folder, merged.folder)
    other = build.build_benchmark(tmp_path / "o", build.BuildSettings(**{**TINY, "seed": 3}),
                                  progress=False, shard=(2, 2))
    with pytest.raises(ValueError, match="other settings"):
        build.merge_shards(tmp_path / "bad2", [parts[0], other.folder])
