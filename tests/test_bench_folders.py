"""A benchmark folder under careless or hostile use: `--overwrite` keeps the user's files, temp
files never follow a planted link, and damaged or out-of-range tables, episode files and
meta.json files get an error naming the file (or are built again, saying so)."""

import json
import shutil
import warnings

import numpy as np
import pytest
from fakes import TINY_BENCHMARK as TINY

from jaxgrasp import cli
from planner.bench import build, outcomes, results


@pytest.fixture(scope="module")
def built(tiny_benchmark):
    """The tiny benchmark (tests/conftest.py), one episode; read-only."""
    return tiny_benchmark().folder


@pytest.fixture
def copy(built, tmp_path):
    folder = tmp_path / "copy"
    shutil.copytree(built, folder)
    return folder


@pytest.fixture
def fake(outcome_folder):
    """The synthetic outcome folder (tests/conftest.py: 8 episodes, 6 views); read-only."""
    return outcome_folder


def _users_files(folder):
    (folder / "episodes").mkdir(parents=True, exist_ok=True)
    mine = {folder / "episodes" / "my_video.mp4": b"video", folder / "results.json": b"{}",
            folder / "benchmark.png": b"png", folder / "notes.txt": b"notes"}
    for path, data in mine.items():
        path.write_bytes(data)
    return mine


@pytest.mark.parametrize("meta", [None, "[1, 2]", '{"pairs": []}', "{not json"])
def test_overwrite_refuses_a_folder_that_holds_no_benchmark(tmp_path, capsys, meta):
    folder = tmp_path / "mine"
    mine = _users_files(folder)
    if meta is not None:
        (folder / "meta.json").write_text(meta)
    assert cli.main(["benchmark", "build", "--out", str(folder), "--oracle", "--overwrite"]) == 1
    assert "holds no benchmark" in capsys.readouterr().err
    for path, data in mine.items():
        assert path.read_bytes() == data


def test_overwrite_removes_only_what_a_build_wrote(copy):
    mine = {copy / "episodes" / "my_video.mp4": b"video", copy / "notes.txt": b"notes",
            copy / "episodes" / "cup-drink-000.npz.bak": b"backup"}
    for path, data in mine.items():
        path.write_bytes(data)
    stale = copy / "episodes" / ".cup-drink-007.npz.x1y2.tmp"
    stale.write_bytes(b"half")
    other = build.BuildSettings(**{**TINY, "seed": 4})
    benchmark = build.build_benchmark(copy, other, overwrite=True, progress=False)
    assert benchmark.meta["settings"]["seed"] == 4
    for path, data in mine.items():
        assert path.read_bytes() == data
    assert not stale.exists()
    assert sorted(p.name for p in (copy / "episodes").iterdir()) == sorted(
        ["my_video.mp4", "cup-drink-000.npz.bak", "cup-drink-000.npz"])


def test_temp_files_never_follow_a_planted_link_or_touch_a_users_file(copy, tmp_path):
    victims = {}
    for name in (".write_test", "meta.json.tmp", "outcomes.npz.tmp.npz",
                 "episodes/cup-drink-000.tmp.npz"):
        victim = tmp_path / f"victim-{len(victims)}"
        victim.write_text("precious")
        (copy / name).symlink_to(victim)
        victims[victim] = "precious"
    results_target = tmp_path / "victim-results"
    results_target.write_text("precious")
    (copy / "results.json").unlink(missing_ok=True)
    (copy / "results.json").symlink_to(results_target)
    (copy / "episodes" / "cup-drink-000.npz").unlink()  # rebuilt: an episode is written
    build.build_benchmark(copy, build.BuildSettings(**TINY), progress=False)
    results.run_benchmark(copy, figure=False)
    for victim, text in {**victims, results_target: "precious"}.items():
        assert victim.read_text() == text
    assert not (copy / "results.json").is_symlink()
    assert json.loads((copy / "results.json").read_text())["pairs"] == ["cup:drink"]
    assert not [p for p in copy.rglob("*.tmp") if not p.is_symlink()]


def test_a_users_write_test_file_is_kept(copy):
    (copy / ".write_test").write_text("mine")
    build.build_benchmark(copy, build.BuildSettings(**TINY), progress=False)
    assert (copy / ".write_test").read_text() == "mine"


def _episode(folder):
    return folder / "episodes" / "cup-drink-000.npz"


def _resave(path, change):
    with np.load(path) as data:
        row = {k: data[k] for k in data.files}
    change(row)
    np.savez(path, **row)


@pytest.mark.parametrize("damage, reason", [
    (lambda p: p.write_bytes(p.read_bytes()[:300]), "damaged or not an npz"),
    (lambda p: p.write_bytes(b"not an npz"), "damaged or not an npz"),
    (lambda p: _resave(p, lambda r: r.pop("ap_gt")), "missing array 'ap_gt'"),
    (lambda p: _resave(p, lambda r: r.update(ap=r["ap"][:2])), "axis 1 .R. has size"),
    (lambda p: _resave(p, lambda r: r.update(ap=r["ap"] + 2)), "'ap' must hold values in"),
])
def test_a_damaged_episode_file_is_built_again_saying_why(copy, built, damage, reason):
    damage(_episode(copy))
    with pytest.warns(UserWarning, match=f"building episode cup-drink-000.npz again: .*{reason}"):
        build.build_benchmark(copy, build.BuildSettings(**TINY), progress=False)
    with np.load(_episode(built)) as want, np.load(_episode(copy)) as got:
        np.testing.assert_array_equal(got["ap_gt"], want["ap_gt"])


def test_a_damaged_episode_in_a_merge_part_is_named(copy, tmp_path):
    part = build.build_benchmark(tmp_path / "p", build.BuildSettings(**TINY), progress=False,
                                 shard=(1, 1)).folder
    _episode(part).write_bytes(b"junk")
    with pytest.raises(ValueError, match=r"cup-drink-000.npz: .*damaged or not an npz.*rerun"):
        build.merge_shards(tmp_path / "m", [part])


def _rewrite(folder, change):
    path = folder / "outcomes.npz"
    with np.load(path) as data:
        tables = {k: data[k] for k in data.files}
    change(tables)
    np.savez(path, **tables)


def _set(name, index, value):
    def change(tables):
        tables[name] = tables[name].copy()
        tables[name][index] = value
    return change


@pytest.mark.parametrize("change, message", [
    (_set("policy_choice", (0, 0, 0), -1), r"'policy_choice \(first view\)' holds indices -1"),
    (_set("policy_choice", (0, 0, 1), 6),
     r"'policy_choice \(second view\)' holds .*expected -1..5"),
    (_set("initial_index", 0, 9), r"'initial_index' holds indices 0..9, expected 0..5"),
    (_set("ap", (0, 0), 1.5), r"'ap' must hold values in \[0.0, 1.0\], got values .*1.5"),
    (_set("ap_gt_both", (1, 2), np.nan), r"'ap_gt_both' must hold .* and NaN"),
    (_set("visible", (0, 0), -0.1), r"'visible' must hold values in \[0.0, 1.0\]"),
    (_set("ap_step3", (0, 0), 2.0), r"'ap_step3' must hold values in \[0.0, 1.0\], or NaN"),
    (_set("task_gains", (0, 0, 0), np.inf), r"'task_gains' must hold values >= 0.0.* and inf"),
    (_set("points", (0, 0, 0), np.inf), r"'points' holds NaN or inf"),
    (_set("num_positive", (0, 0), 999), r"'num_positive' exceeds 'num_candidates'"),
    (_set("num_truth", 0, 0), r"'num_truth' must hold counts >= 1"),
    (_set("pair", 0, 2), r"'pair' holds indices .*expected 0..1"),
    (lambda t: t.update(ap=t["ap"].astype(object)), r"holds object arrays"),
    (_set("region_points", (0, 0, 0), np.nan), r"'region_points' holds NaN or inf"),
    (_set("chosen_grasp_labels", (0, 0, 0), 7), r"'chosen_grasp_labels' must hold task labels"),
])
def test_out_of_range_tables_are_refused_naming_the_array(fake, tmp_path, change, message):
    folder = tmp_path / "f"
    shutil.copytree(fake, folder)
    _rewrite(folder, change)
    with pytest.raises(ValueError, match=message):
        outcomes.load_benchmark(folder)


def test_nan_where_no_second_view_was_taken_is_fine(fake):
    tables = outcomes.load_benchmark(fake).tables
    assert np.isnan(tables["ap_step3"]).all()


def _no_episodes(tables):
    for name in list(tables):
        tables[name] = tables[name][:0]


@pytest.mark.parametrize("damage, message", [
    (lambda f: (f / "outcomes.npz").write_bytes((f / "outcomes.npz").read_bytes()[:500]),
     r"outcomes.npz: damaged or not an npz file .*rerun `jaxgrasp benchmark build`"),
    (lambda f: (f / "outcomes.npz").write_text("hello"), r"outcomes.npz: damaged or not an npz"),
    (lambda f: _rewrite(f, _no_episodes), r"outcomes.npz: holds no episode \(E = 0\)"),
    (lambda f: (f / "meta.json").write_text("[1, 2]"), r"meta.json: expected a JSON object"),
    (lambda f: (f / "meta.json").write_bytes(b'{"a": "\xff\xfe"}'), r"meta.json: not UTF-8"),
    (lambda f: (f / "meta.json").write_text("[" * 100_000), r"meta.json: JSON nested too deep"),
    (lambda f: _edit_meta(f, lambda m: m.pop("settings")), r"meta.json: missing object 'settings'"),
    (lambda f: _edit_meta(f, lambda m: m.update(pairs=[7])),
     r"meta.json: 'pairs' must be a list of 'class:task' strings, got \[7\]"),
    (lambda f: _edit_meta(f, lambda m: m.update(policies="oracle")),
     r"meta.json: 'policies' must be a list of policy names"),
])
def test_damaged_folders_give_errors_naming_the_file(fake, tmp_path, capsys, damage, message):
    folder = tmp_path / "f"
    shutil.copytree(fake, folder)
    damage(folder)
    with pytest.raises(ValueError, match=message):
        outcomes.load_benchmark(folder)
    assert cli.main(["benchmark", "run", str(folder)]) == 1
    assert str(folder) in capsys.readouterr().err


def _edit_meta(folder, change):
    meta = json.loads((folder / "meta.json").read_text())
    change(meta)
    (folder / "meta.json").write_text(json.dumps(meta))


def test_a_resume_on_a_damaged_meta_json_is_refused_not_replaced(copy, capsys):
    (copy / "meta.json").write_text("[" * 100_000)
    before = (copy / "outcomes.npz").read_bytes()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert cli.main(["benchmark", "build", "--out", str(copy), "--oracle", "--overwrite"]) == 1
    assert "nested too deep" in capsys.readouterr().err
    assert (copy / "outcomes.npz").read_bytes() == before
