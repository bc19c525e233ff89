"""Table IV in simulation (`planner.bench.execution`, `planner.bench.executed`) on a tiny build:
the network's executed grasp is the top-scored proposal of the policy's recomputed cloud, n = 3
fuses the policy's three views, the oracle executes on its redrawn view, the mesh frontend
executes the build's stored candidates, reruns and resumes are identical, the tables count the
files, the report colours the outcomes, and bad options are named."""

import numpy as np
import pytest

pytest.importorskip("mujoco")

from jaxgrasp import cli  # noqa: E402
from jaxgrasp.world import episode as world_episode  # noqa: E402
from jaxgrasp.world import scene as world_scene  # noqa: E402
from jaxgrasp.world import shapes  # noqa: E402
from planner.bench import build, executed, execution, outcomes, report, rows  # noqa: E402
from planner.bench.frontend import NetworkFrontend  # noqa: E402
from planner.bench.scoring import OracleScorer, ScoringTask  # noqa: E402

TINY = dict(pairs=("mug:pour",), episodes=1, views=3, oracle=True, image_scale=0.25,
            candidates=8, pool_contacts=600, fixed_grasps=4, cloud_points=256,
            obstacle_points=64, grid_size=8, proposal_count=16)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """A tiny network build, executed by both frontends (top 2)."""
    out = tmp_path_factory.mktemp("exec") / "b"
    build.build_benchmark(out, build.BuildSettings(**TINY), progress=False)
    for frontend in executed.FRONTENDS:
        assert execution.execute_build(out, frontend, top=2, progress=False) == 1
    return out


def _tables(folder):
    bench = outcomes.load_benchmark(folder)
    tables, meta = bench.tables, bench.meta
    return tables, meta, build.settings_of(meta)


def _world(record, origin):
    """The stored [..., 3, 4] object-frame poses back in the world frame."""
    poses = np.array(record, np.float64)
    poses[..., 3] += origin
    return poses


def _network_clouds(tables, meta, ep, s):
    """(keys, clouds) as the network frontend must propose on them, built here from the
    definition: every policy's recorded view sets, sorted, but the oracle's n = 2, which is the
    recorded initial view fused with the oracle's view drawn again, last."""
    initial, choice = int(tables["initial_index"][0]), tables["policy_choice"][0]
    oracle = meta["policies"].index("oracle")
    sets = [(initial,)]
    for p, (first, second) in enumerate(choice.tolist()):
        if p != oracle:
            sets.append(tuple(sorted({initial, first})))
        if second >= 0:
            sets.append(tuple(sorted({initial, first, second})))
    keys = sorted(set(sets))
    views = [[ep.views[i] for i in v] for v in keys]
    again = world_episode.redraw_view(ep, int(choice[oracle, 0]), rows.REDRAW_STREAM)
    views.append([ep.views[initial], rows.calibrate_view(ep, again, s)])
    keys.append("redrawn")
    return keys, [world_scene.fuse(v).target().points for v in views]


def test_network_executes_the_top_scored_proposal_of_the_recomputed_cloud(folder):
    tables, meta, s = _tables(folder)
    _, record = executed.load_executed(folder, "network", 2)
    seed = int(tables["episode_seed"][0])
    ep = rows.make_episode("mug:pour", seed, s)
    initial, choice = int(tables["initial_index"][0]), tables["policy_choice"][0]
    assert int(tables["redraw_view"][0]) == int(choice[meta["policies"].index("oracle"), 0])
    keys, clouds = _network_clouds(tables, meta, ep, s)
    offset = seed + execution.PROPOSAL_SEED_OFFSET
    proposed = NetworkFrontend(None, count=s.proposal_count).propose(clouds, offset)
    scored = OracleScorer().score(clouds, [p.poses for p in proposed],
                                  [p.contacts for p in proposed],
                                  ScoringTask("mug", "pour", ep.region), offset)
    origin = ep.fused([ep.initial]).target().points.mean(0)
    cells = [(p, n, views) for p in (meta["policies"].index("affordance_vp"),)
             for n, views in enumerate([(initial,), tuple(sorted({initial, choice[p, 0]})),
                                        tuple(sorted({initial, *choice[p]}))])]
    cells.append((meta["policies"].index("oracle"), 1, "redrawn"))
    for p, n, views in cells:
        if views != "redrawn":
            assert record["views"][0, p, n][:len(views)].tolist() == list(views)
        k = keys.index(views)
        order = np.argsort(-scored[k].scores, kind="stable")[:2]
        np.testing.assert_allclose(_world(record["poses"][0, p, n], origin),
                                   proposed[k].poses[order, :3], atol=1e-5)
        np.testing.assert_allclose(record["score"][0, p, n], scored[k].scores[order], atol=1e-6)
    assert set(record["outcome"][0].ravel().tolist()) <= {executed.NOT_RUN, -1, 0, 1, 2, 3, 4}
    assert (record["task_success"] <= record["success"]).all()


def test_n3_fuses_each_policys_three_views_and_the_oracle_has_none(folder):
    tables, meta, _ = _tables(folder)
    initial = int(tables["initial_index"][0])
    for frontend in executed.FRONTENDS:
        _, record = executed.load_executed(folder, frontend, 2)
        for p, (first, second) in enumerate(tables["policy_choice"][0].tolist()):
            got = record["views"][0, p, 2]
            if second < 0:
                assert meta["policies"][p] == "oracle"
                assert (record["outcome"][0, p, 2] == executed.NOT_RUN).all()
                assert (got == -1).all()
            else:
                want = sorted({initial, first, second})
                assert got[:len(want)].tolist() == want and (got[len(want):] == -1).all()
                assert (record["outcome"][0, p, 2] != executed.NOT_RUN).all()


def test_mesh_executes_the_stored_candidates_then_a_fresh_draw_at_n3(folder):
    tables, meta, s = _tables(folder)
    _, record = executed.load_executed(folder, "mesh", 2)
    names = meta["policies"]
    stored = tables["chosen_grasp_poses"][0, :, :2]                          # [P, 2, 3, 4]
    recorded = [p for p, name in enumerate(names) if name != "oracle"]  # the oracle's: redrawn
    np.testing.assert_allclose(record["poses"][0, recorded, 1], stored[recorded], atol=1e-6)
    assert not np.allclose(record["poses"][0, names.index("oracle"), 1],
                           stored[names.index("oracle")], atol=1e-6)
    for p in range(len(names)):
        np.testing.assert_allclose(record["poses"][0, p, 0], stored[names.index("initial")])
    # n = 3: the top of rows.score_views on the three views, from the execution's stream.
    seed = int(tables["episode_seed"][0])
    ep = rows.make_episode("mug:pour", seed, s)
    p = names.index("task_nbv")
    views = sorted({ep.initial, *tables["policy_choice"][0, p].tolist()})
    sets = [{tuple(v[v >= 0].tolist()) for v in record["views"][0, :, n] if (v >= 0).any()}
            for n in range(3)]
    keys = sorted(sets[2] - sets[0] - sets[1])        # the others are the build's stored ones
    candidates = rows.episode_candidates(ep, s,
                                         np.random.default_rng([seed, rows.CANDIDATE_STREAM]))
    scored = rows.score_views(ep, OracleScorer(), candidates,
                              [[ep.views[i] for i in v] for v in keys], s,
                              np.random.default_rng([seed, execution.MESH_STREAM]), seed)
    got = scored[keys.index(tuple(views))]
    best = got.candidates[np.argsort(-got.scores, kind="stable")[:2]]
    origin = ep.fused([ep.initial]).target().points.mean(0)
    np.testing.assert_allclose(_world(record["poses"][0, p, 2], origin),
                               candidates.pool.poses[best, :3], atol=1e-5)


def test_rerun_is_identical_and_a_resume_skips_what_is_done(folder):
    for frontend in executed.FRONTENDS:
        path = executed.episode_file(folder, frontend, 2, 0)
        before, stamp = path.read_bytes(), path.stat().st_mtime_ns
        assert execution.execute_build(folder, frontend, top=2, progress=False) == 0
        assert path.stat().st_mtime_ns == stamp
        path.rename(path.with_suffix(".old"))
        try:
            assert execution.execute_build(folder, frontend, top=2, progress=False) == 1
            assert path.read_bytes() == before
        finally:
            path.with_suffix(".old").unlink()


def test_a_file_of_an_earlier_build_is_named(folder):
    path = executed.episode_file(folder, "network", 2, 0)
    before = path.read_bytes()
    record = executed.read_record(path)
    try:
        np.savez(path, **{**record, "episode_seed": record["episode_seed"] + 1})
        with pytest.raises(ValueError, match="episode00000.npz: executed for another build"):
            execution.execute_build(folder, "network", top=2, progress=False)
        with pytest.raises(ValueError, match="executed for another build"):
            executed.table_iv(folder, top=2)
    finally:
        path.write_bytes(before)


def test_table_iv_counts_the_executed_files(folder):
    _, meta, _ = _tables(folder)
    text = executed.table_iv(folder, top=2)
    assert text.count("## Frontend") == 2
    network = text.split("## Frontend mesh")[0]
    _, record = executed.load_executed(folder, "network", 2)
    names = meta["policies"]
    for label, p, n in (("initial view", names.index("initial"), 0),
                        ("affordance_vp", names.index("affordance_vp"), 1),
                        ("task_nbv", names.index("task_nbv"), 2)):
        ok = int(record["task_success"][0, p, n, 0])
        assert f"| {label} | {n + 1} | {ok}/1 | {ok}/1 |" in network
    assert "| oracle | 3 |" not in network and "| oracle | 2 |" in network
    assert executed.table_iv(folder, top=1) == "no executed episodes (top 1)"


def test_the_command_resumes_prints_and_writes_the_tables(folder, capsys):
    assert cli.main(["benchmark", "execute", str(folder), "--top", "2"]) == 0   # all done
    out = capsys.readouterr().out
    path = folder / executed.EXECUTED / "table_iv-top2.md"
    assert path.read_text() == executed.table_iv(folder, top=2) + "\n"
    assert path.read_text() in out and "episode" not in out.split("## Frontend")[0]


def test_the_report_colours_each_executed_grasp_by_its_outcome(folder):
    tables, meta, _ = _tables(folder)
    plain = report.benchmark_episodes(tables, meta)
    assert all("executed" not in rec for _, rec in plain)
    records = report.executed_records(folder, tables)
    rec = records[0]
    _, network = executed.load_executed(folder, "network", 2)
    _, mesh = executed.load_executed(folder, "mesh", 2)
    ran = sum(int((r["outcome"] != executed.NOT_RUN).sum()
                  - (r["outcome"] == executed.NO_GRASP).sum()) for r in (network, mesh))
    assert len(rec["outcome"]) == ran and len(rec["glyph"]) == 18 * ran
    classes = executed.outcome_class(network["outcome"][0], network["task_success"][0],
                                     network["outcome_names"])
    first = rec["frontend"].index("network")
    assert rec["outcome"][first] == classes[rec["policy"][first], rec["n"][first] - 1,
                                            rec["rank"][first] - 1]
    html = report.render_html(report.benchmark_episodes(tables, meta, "", records), "t")
    assert '"outcome_classes"' in html and "task success" in html
    assert '"outcome_classes"' not in report.render_html(plain, "t")


def test_outcome_classes_of_known_codes():
    names = ("held", "slipped", "dropped", "collision", "unstable")
    got = executed.outcome_class([0, 0, 1, 2, 3, 4, -1, -2], [1, 0, 0, 0, 0, 0, 0, 0], names)
    assert got.tolist() == [0, 1, 2, 2, 3, 4, -1, -1]


def test_placement_recovers_the_episode_transform():
    obj = shapes.make_object("knife", 3)
    move = np.eye(4)
    c, s = np.cos(1.1), np.sin(1.1)
    move[:2, :2] = [[c, -s], [s, c]]
    move[:3, 3] = [0.01, -0.02, 0.0]
    np.testing.assert_allclose(execution.placement(obj.transformed(move), obj), move, atol=1e-9)


def test_bad_options_are_named(folder, capsys):
    with pytest.raises(SystemExit):
        cli.main(["benchmark", "execute", str(folder), "--frontend", "lidar"])
    assert "--frontend" in capsys.readouterr().err
    assert cli.main(["benchmark", "execute", str(folder), "--top", "0"]) == 1
    assert "--top: expected a positive number, got 0" in capsys.readouterr().err
    with pytest.raises(ValueError, match="--frontend: expected one of"):
        execution.execute_build(folder, "lidar")
    with pytest.raises(ValueError, match="--top: expected 1 to 32"):
        execution.execute_build(folder, "mesh", top=33)


@pytest.mark.browser
def test_the_report_draws_the_executed_grasps_without_errors(folder):
    import os
    import shutil

    sync_api = pytest.importorskip("playwright.sync_api", reason="Playwright is not installed")
    chromium = os.environ.get("JAXGRASP_CHROMIUM") or next(
        filter(None, map(shutil.which, ("chromium", "chromium-browser"))), None)
    if chromium is None:
        pytest.skip("no chromium binary (apt-get install chromium)")
    path = report.write_benchmark_report(folder, folder.parent / "executed.html")
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium)
        page = browser.new_page()
        errors = []
        page.on("pageerror", lambda err: errors.append(str(err)))
        page.on("console", lambda m: m.type == "error" and errors.append(m.text))
        page.goto(path.resolve().as_uri())
        page.wait_for_function("window.reportReady !== undefined", timeout=60_000)
        names = page.evaluate("document.getElementById('report-scene').data.map(t => t.name)")
        colours = page.evaluate("document.getElementById('report-scene').data"
                                ".filter(t => (t.name || '').startsWith('executed'))"
                                ".map(t => t.line.color)")
        browser.close()
    assert errors == []
    assert any(n.startswith("executed (affordance_vp): ") for n in names)
    assert set(colours) <= {colour for _, colour in executed.OUTCOME_CLASSES} and colours


def test_a_clutter_episode_executes_among_its_occluders_in_the_targets_frame():
    from jaxgrasp import sim
    from jaxgrasp.world import camera

    ep = world_episode.make_episode("mug", "pour", 3, protocol="clutter", num_views=8,
                                    intr=camera.Intrinsics().scaled(0.1), min_target_pixels=200)
    obj, _ = sim.world_object("mug", ep.shape_seed)
    to_world = execution.placement(ep.scene.target, obj)
    pieces = execution.obstacle_pieces(ep, np.linalg.inv(to_world))
    want = [p for placed in ep.scene.occluders for p in sim.placed_pieces(placed)]
    assert len(ep.scene.occluders) >= 2 and len(pieces) == len(want)
    for got, world in zip(pieces, want):
        np.testing.assert_allclose(got @ to_world[:3, :3].T + to_world[:3, 3], world, atol=1e-9)
    alone = world_episode.make_episode("mug", "pour", 3, num_views=8,
                                       intr=camera.Intrinsics().scaled(0.1),
                                       min_target_pixels=200)
    assert execution.obstacle_pieces(alone, np.eye(4)) == []


def test_folder_digest_names_the_bytes_and_paths_not_the_place(tmp_path):
    import hashlib
    import shutil

    from jaxgrasp.files import folder_digest

    a = tmp_path / "a"
    (a / "sub").mkdir(parents=True)
    (a / "x.bin").write_bytes(b"\x00\x01")
    (a / "sub" / "y.txt").write_text("y")
    want = hashlib.sha256(b"sub/y.txt\0y" + b"x.bin\0\x00\x01").hexdigest()[:16]
    assert folder_digest(a) == want
    shutil.copytree(a, tmp_path / "b")
    assert folder_digest(tmp_path / "b") == want
    (tmp_path / "b" / "x.bin").write_bytes(b"\x00\x02")
    assert folder_digest(tmp_path / "b") != want
    (tmp_path / "b" / "x.bin").rename(tmp_path / "b" / "z.bin")
    assert folder_digest(tmp_path / "b") != want
    with pytest.raises(FileNotFoundError, match="not a folder"):
        folder_digest(tmp_path / "missing")
    # Only the names included: another file beside them changes nothing.
    only_sub = folder_digest(a, include=("sub",))
    assert only_sub == hashlib.sha256(b"sub/y.txt\0y").hexdigest()[:16]
    (a / "README.md").write_text("notes")
    assert folder_digest(a, include=("sub",)) == only_sub


def test_a_build_of_another_proposal_model_is_not_executed_with_this_one(folder, tmp_path):
    import json
    import shutil

    from jaxgrasp.files import folder_digest
    from jaxgrasp.models.proposing import DEFAULT_PROPOSAL_DIR

    meta = outcomes.load_benchmark(folder).meta
    assert meta["model"]["proposals_digest"] == folder_digest(
        DEFAULT_PROPOSAL_DIR, include=("config.json", "variables"))
    other = tmp_path / "other"
    shutil.copytree(folder, other, ignore=shutil.ignore_patterns("executed"))
    meta["model"]["proposals_digest"] = "0" * 16
    (other / outcomes.META).write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"other: built with the proposal model of digest 0{16}, "
                                         r"but the one at .* is [0-9a-f]{16}; rebuild"):
        execution.execute_build(other, "network", progress=False)
    # The mesh frontend does not read the network.
    assert execution.execute_build(other, "mesh", progress=False) == 1
