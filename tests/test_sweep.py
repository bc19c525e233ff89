"""`jaxgrasp sweep` against per-setting `plan_batch` calls, its files, and bad input."""

import dataclasses
import json

import numpy as np
import pytest

import planner
from jaxgrasp import cli
from planner.bench import outcomes as outcome_format
from planner.bench import sweep


def _plan_each(outcomes, fields, settings):
    """best_index [K, E] with one plain plan_batch call per setting (no re-weighting shortcut):
    the argmin of its L_nbv over the views but the episode's initial one."""
    a = outcomes.tables
    scenes = planner.Scene(a["points"], a["affordance"], a["mask"], a["obstacles"],
                           a["obstacle_mask"])
    e = np.arange(len(a["pair"]))
    out = []
    for row in settings:
        cfg = planner.PlannerConfig(**{f: float(v) for f, v in zip(fields, row)})
        total = np.array(planner.plan_batch(scenes, a["view_positions"], cfg).losses.total,
                         np.float64)
        total[e, a["initial_index"]] = np.inf
        out.append(np.argmin(np.where(np.isnan(total), np.inf, total), axis=1))
    return np.stack(out)


def test_sweep_equals_one_plan_per_setting(outcome_folder):
    outcomes = outcome_format.load_benchmark(outcome_folder)
    fields, settings = sweep.grid_settings([sweep.parse_grid("w1=0:2:3"),
                                            sweep.parse_grid("percentile=80:95:2"),
                                            sweep.parse_grid("w2=0:0.4:2")])
    assert settings.shape == (12, 3) and fields == ["w1", "percentile", "w2"]
    cfg = planner.PlannerConfig(target_capacity=4)  # forces the overflow-and-retry path
    got = sweep.best_indices(outcomes, fields, settings, cfg, chunk=4)
    np.testing.assert_array_equal(got, _plan_each(outcomes, fields, settings))
    per = sweep.score(outcomes, got, "ap")
    e = np.arange(got.shape[1])
    np.testing.assert_allclose(per[3], outcomes.tables["ap"][e, got[3]])


def test_sweep_command_files_and_table(outcome_folder, tmp_path, capsys):
    out = tmp_path / "s"
    rc = cli.main(["sweep", str(outcome_folder), "--grid", "w1=0:1:3", "--grid", "w2=0:0.5:2",
                   "--objective", "top_correct", "--out", str(out), "--chunk", "3"])
    assert rc == 0
    data = np.load(out / "sweep.npz")
    assert list(data["fields"]) == ["w1", "w2"]
    np.testing.assert_allclose(data["settings"], [[0, 0], [0, .5], [.5, 0], [.5, .5], [1, 0],
                                                  [1, .5]])
    outcomes = outcome_format.load_benchmark(outcome_folder)
    want = _plan_each(outcomes, ["w1", "w2"], data["settings"])
    np.testing.assert_array_equal(data["best_index"], want)
    table = outcomes.tables["top_correct"].astype(float)
    per = table[np.arange(want.shape[1])[None], want]
    np.testing.assert_allclose(data["per_episode"], per)
    np.testing.assert_allclose(data["objective"], per.mean(axis=1))
    assert (out / "heatmap.png").stat().st_size > 1000
    text = capsys.readouterr().out
    assert "pan:pour" in text and "mean [95% CI]" in text


@pytest.mark.parametrize("args,message", [
    (["--grid", "bogus=0:1:3"], "unknown"),
    (["--grid", "view_chunk=1:4:2"], "not a traced field"),
    (["--grid", "view_radius=0.4:0.6:2"], "not a traced field"),
    (["--grid", "w1=0:1:0"], "empty or NaN"),
    (["--grid", "w1=nan:1:3"], "empty or NaN"),
    (["--grid", "w1=-1:1:3"], "PlannerConfig.w1"),
    (["--grid", "w1=0:1"], "START:STOP:COUNT"),
    (["--grid", "percentile=50:150:3"], "PlannerConfig.percentile"),
    (["--grid", "w1=0:1:1000000000000"], "more than the 1000000 settings"),
    (["--grid", "w1=0:1:1001", "--grid", "w2=0:0.5:1000"], "1001 x 1000 = 1001000 settings"),
    (["--top", "-1"], "--top: expected an integer >= 1"),
    (["--top", "0"], "--top"),
    (["--chunk", "0"], "--chunk"),
])
def test_sweep_bad_grid_one_line_exit_1(outcome_folder, tmp_path, capsys, args, message):
    rc = cli.main(["sweep", str(outcome_folder), "--out", str(tmp_path / "s")] + args)
    err = capsys.readouterr().err
    assert rc == 1 and message in err and len(err.strip().splitlines()) == 1


def test_sweep_refuses_other_benchmark_versions_and_missing_arrays(outcome_folder, tmp_path,
                                                                    capsys):
    other = tmp_path / "other"
    other.mkdir()
    meta = json.loads((outcome_folder / "meta.json").read_text())
    (other / "meta.json").write_text(json.dumps(dict(meta, format_version=1)))
    (other / "outcomes.npz").write_bytes((outcome_folder / "outcomes.npz").read_bytes())
    assert cli.main(["sweep", str(other)]) == 1
    want = f"format_version 1, expected {outcome_format.FORMAT_VERSION} (an earlier benchmark"
    assert want in capsys.readouterr().err
    (other / "meta.json").write_text(json.dumps(meta))
    arrays = dict(np.load(outcome_folder / "outcomes.npz"))
    del arrays["obstacles"]
    np.savez(other / "outcomes.npz", **arrays)
    assert cli.main(["sweep", str(other)]) == 1
    assert "missing array 'obstacles'" in capsys.readouterr().err
    assert cli.main(["sweep", str(tmp_path / "absent")]) == 1
    assert "not found" in capsys.readouterr().err


def test_sweep_results_do_not_depend_on_the_chunk(outcome_folder):
    outcomes = outcome_format.load_benchmark(outcome_folder)
    fields, settings = sweep.grid_settings([sweep.parse_grid("w1=0:1:3"),
                                            sweep.parse_grid("w2=0:0.5:2")])
    # A chunk far beyond the table's 8 episodes used to be padded to its size (GiB of memory).
    one = sweep.best_indices(outcomes, fields, settings, chunk=1)
    np.testing.assert_array_equal(sweep.best_indices(outcomes, fields, settings, chunk=10**6), one)


def test_chunk_size_caps_at_the_episodes_and_the_call_memory():
    assert sweep.chunk_size(10**6, 2, 1, 1000) == 2
    assert sweep.chunk_size(10**6, 2, 4, 1000) == 4                    # a multiple of the devices
    assert sweep.chunk_size(64, 10**4, 1, sweep.CALL_BYTES // 5) == 5
    assert sweep.chunk_size(64, 10**4, 2, 2 * sweep.CALL_BYTES) == 2   # one episode a device
    assert sweep.chunk_size(8, 10**4, 1, 1000) == 8
    # The 2-episode table that ran out of memory at --chunk 200000: a few MiB an episode.
    assert sweep.episode_bytes(64, 32, 6, None, 1, 2) < 2**20


@pytest.mark.parametrize("command", ["sweep", "tune"])
def test_sweep_and_tune_refuse_an_out_file_before_writing(outcome_folder, tmp_path, capsys,
                                                          command):
    (tmp_path / "file").write_text("mine")
    for out in (tmp_path / "file", tmp_path / "file" / "sub"):
        assert cli.main([command, str(outcome_folder), "--out", str(out)]) == 1
        err = capsys.readouterr().err
        assert f"--out {out}: {tmp_path / 'file'} exists and is not a folder" in err, err
    assert (tmp_path / "file").read_text() == "mine" and len(list(tmp_path.iterdir())) == 1


@pytest.mark.parametrize("proposals, headline", [(None, "ap_net"), ("network", "ap_net"),
                                                 ("mesh", "ap_gt"), ("mesh-both", "ap_gt_both")])
def test_the_default_objective_is_the_folders_headline(outcome_folder, proposals, headline):
    read = outcome_format.load_benchmark(outcome_folder)
    settings = {k: v for k, v in read.meta["settings"].items() if k != "proposals"}
    if proposals is not None:
        settings["proposals"] = proposals
    outcomes = dataclasses.replace(read, meta={**read.meta, "settings": settings})
    assert sweep.objective_table(outcomes) == headline
    best = np.random.default_rng(0).integers(0, 6, (3, len(read.instance)))
    e = np.arange(best.shape[1])
    np.testing.assert_array_equal(sweep.score(outcomes, best),
                                  outcomes.tables[headline][e[None], best].astype(np.float64))
    assert sweep.objective_table(outcomes, "top_correct") == "top_correct"


def test_the_network_objective_of_a_folder_without_the_network_is_refused(outcome_folder):
    read = outcome_format.load_benchmark(outcome_folder)
    arrays = {**read.tables, "ap_net": np.full_like(read.tables["ap_net"], np.nan)}
    with pytest.raises(ValueError, match="--objective ap_net: .* NaN throughout"):
        sweep.objective_table(dataclasses.replace(read, tables=arrays))
    with pytest.raises(ValueError, match="--objective 'visible': expected one of ap_net"):
        sweep.objective_table(read, "visible")
