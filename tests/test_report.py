"""The HTML report's data (`planner.bench.report`) against the outcome arrays it is read from, the
report arrays of the build (`rows.region_arrays`, `rows.chosen_grasps`), and its bad inputs."""

import json
import re

import numpy as np
import pytest

import planner.bench
from jaxgrasp import cli
from planner.bench import outcomes, policies, report, rows


@pytest.fixture(scope="module")
def built(tiny_benchmark):
    """The tiny benchmark (tests/conftest.py) with two episodes and more candidates than the
    report keeps (`rows.CHOSEN_GRASPS`); read-only."""
    assert rows.CHOSEN_GRASPS < 40
    return tiny_benchmark(episodes=2, candidates=40)


@pytest.fixture(scope="module")
def episodes(built):
    return report.benchmark_episodes(built.tables, built.meta)


def test_build_keeps_the_region_and_the_best_candidates_of_each_first_view(built):
    t = built.tables
    e = np.arange(len(t["pair"]))
    first = t["policy_choice"][:, :, 0]
    kept = t["chosen_grasp_mask"].sum(-1)
    assert np.array_equal(kept, np.minimum(rows.CHOSEN_GRASPS, t["num_candidates"][e[:, None],
                                                                                  first]))
    assert np.array_equal(t["chosen_grasp_mask"], np.arange(rows.CHOSEN_GRASPS) < kept[..., None])
    scores = np.where(t["chosen_grasp_mask"], t["chosen_grasp_scores"], -np.inf)
    assert np.all(np.diff(scores, axis=-1) <= 0)                     # best first
    assert set(np.unique(t["chosen_grasp_labels"])) <= {-1, 0, 1}
    rot = t["chosen_grasp_poses"][..., :3][t["chosen_grasp_mask"]]
    assert np.allclose(rot @ np.swapaxes(rot, -1, -2), np.eye(3), atol=1e-4)
    # Every region point is kept (fewer than Q), so the initial view's share is `visible_initial`.
    count = t["region_mask"].sum(1)
    assert np.all((count > 0) & (count < rows.REGION_POINTS))
    assert np.allclose(t["region_seen_initial"].sum(1) / count, t["visible_initial"], atol=1e-6)
    assert not np.any(t["region_seen_initial"] & ~t["region_mask"])


def test_index_aps_are_the_tables_lookups(built, episodes):
    t, names = built.tables, built.meta["policies"]
    h = outcomes.headline_table(built.meta)
    for e, (entry, record) in enumerate(episodes):
        assert entry["pair"] == "cup:drink" and entry["protocol"] == "paper"
        assert entry["seed"] == t["episode_seed"][e] and entry["initial"] == t["initial_index"][e]
        for p, name in enumerate(names):
            policy = policies.entry(name)
            n2, n3 = entry["ap"][p]
            if policy.needs_view_outcomes:      # the oracle: its redrawn view, no n = 3
                assert n2 == pytest.approx(t[f"{h}_redraw"][e], abs=5e-4) and n3 is None
                continue
            if policy.takes_a_view:
                want = (t[h][e, t["policy_choice"][e, p, 0]], t[f"{h}_step3"][e, p])
            else:
                want = (t[f"{h}_initial"][e],) * 2
            assert (n2, n3) == pytest.approx(want, abs=5e-4)
        assert record["choice"] == t["policy_choice"][e].tolist() and record["names"] == names


def test_the_index_shows_the_headline_of_the_frontend_on_random_tables():
    from outcome_tables import random_tables

    t, meta = random_tables(counts=(2, 1), views=5, seed=3)
    pairs = report.benchmark_episodes(t, meta)
    names = meta["policies"]
    for e, (entry, record) in enumerate(pairs):
        for p, name in enumerate(names):
            policy = policies.entry(name)
            if policy.needs_view_outcomes:
                want = [t["ap_net_redraw"][e], None]
            elif policy.takes_a_view:
                want = [t["ap_net"][e, t["policy_choice"][e, p, 0]], t["ap_net_step3"][e, p]]
            else:
                want = [t["ap_net_initial"][e]] * 2
            assert entry["ap"][p] == [None if w is None else round(float(w), 3) for w in want]
        assert record["terms"]["ap_net"] == [round(float(v), 4) for v in t["ap_net"][e]]
    html = report.render_html(pairs, "random", headline="ap_net")
    index = json.loads(re.search(r'id="index-data">(.*?)</script>', html, re.S)[1])
    assert index["headline"] == "ap_net" and index["terms"][0]["key"] == "ap_net"
    assert index["terms"][0]["label"].endswith("(headline)")
    assert [t["key"] for t in index["terms"]][1:] == [k for k in report.VIEW_TERMS if k != "ap_net"]


def test_scene_record_is_the_episode_arrays(built, episodes):
    t = built.tables
    for e, (_, rec) in enumerate(episodes):
        mm = lambda a: np.rint(np.asarray(a, np.float64) * 1000).astype(int)
        assert rec["views"] == mm(t["view_positions"][e]).reshape(-1).tolist()
        cloud = np.reshape(rec["cloud"], (-1, 3))
        valid = mm(t["points"][e][t["mask"][e]])
        assert len(cloud) == min(report.DISPLAY_POINTS, len(valid)) == rec["cloud_points"]
        assert {tuple(p) for p in cloud} <= {tuple(p) for p in valid}
        region = np.reshape(rec["region"], (-1, 3))
        assert np.array_equal(region, mm(t["region_points"][e][t["region_mask"][e]]))
        assert rec["terms"]["ap_gt_both"] == pytest.approx(t["ap_gt_both"][e], abs=5e-5)
        assert rec["terms"]["rear"] == pytest.approx(t["task_gains"][e, 0], abs=5e-5)
        assert set(rec["grasps"]) == {str(v) for v in t["policy_choice"][e, :, 0]}
        for p, view in enumerate(t["policy_choice"][e, :, 0]):
            g, keep = rec["grasps"][str(view)], t["chosen_grasp_mask"][e, p]
            assert g["label"] == t["chosen_grasp_labels"][e, p][keep].tolist()
            assert len(g["glyph"]) == 18 * keep.sum()


def test_recomputed_losses_give_affordance_vps_choice(built, episodes):
    # The report's L_nbv (the planner on the stored inputs) picks what the build's policy picked.
    p = built.meta["policies"].index("affordance_vp")
    for e, (_, rec) in enumerate(episodes):
        total = np.array([np.inf if v is None else v for v in rec["terms"]["total"]])
        total[rec["initial"]] = np.inf
        assert int(np.argmin(total)) == built.tables["policy_choice"][e, p, 0]
        assert 0 < sum(rec["target"])


def test_grasp_glyphs_close_on_the_contacts():
    rotation = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])   # approach +y, closing -x
    poses = np.concatenate([rotation, [[0.1], [0.2], [0.3]]], 1)[None]
    glyph = report.grasp_glyphs(poses, np.array([0.04]))[0]
    tips = glyph[[0, 3]]
    assert np.linalg.norm(tips[0] - tips[1]) == pytest.approx(0.04)
    assert tips.mean(0) == pytest.approx([0.1, 0.23, 0.3])         # 3 cm along the approach
    assert glyph[5] == pytest.approx([0.1, 0.14, 0.3])              # the wrist behind the palm


def test_html_is_one_file_that_embeds_every_episode(built, episodes, tmp_path):
    path = report.write_benchmark_report(built, tmp_path / "r.html")
    text = path.read_text()
    assert "default-src 'none'" in text                      # the page may fetch nothing
    assert not re.search(r"<(script|img|link|iframe)[^>]+(src|href)=", text)
    blocks = dict(re.findall(r'<script type="application/json" id="([\w-]+)">(.*?)</script>',
                             text, re.S))
    index = json.loads(blocks["index-data"])
    assert [p["name"] for p in index["policies"]] == built.meta["policies"]
    assert len(index["episodes"]) == len(episodes)
    for i, (entry, rec) in enumerate(episodes):
        assert index["episodes"][i]["ap"] == entry["ap"]
        assert json.loads(blocks[f"episode-{i}"]) == rec


def test_json_blocks_cannot_end_their_script():
    from outcome_tables import random_tables

    t, meta = random_tables(counts=(2, 1), views=5, seed=3)
    name = "</script><!--x:task0"
    meta = {**meta, "pairs": [name] + meta["pairs"][1:]}
    html = report.render_html(report.benchmark_episodes(t, meta), "</script>", headline="ap_net")
    blocks = dict(re.findall(r'<script type="application/json" id="([\w-]+)">(.*?)</script>',
                             html, re.S))
    assert len(blocks) == html.count('<script type="application/json"') == 1 + len(t["pair"])
    assert not any("<" in text for text in blocks.values())
    pairs = [e["pair"] for e in json.loads(blocks["index-data"])["episodes"]]
    assert sorted(pairs) == sorted([name, name, "class1:task1"])   # the name is kept, as data


def test_an_earlier_folder_or_one_without_the_report_arrays_says_rebuild(built, tmp_path):
    copy = tmp_path / "old"
    copy.mkdir()
    tables = dict(built.tables)
    del tables["region_points"]
    np.savez(copy / outcomes.OUTCOMES, **tables)
    (copy / outcomes.META).write_text(json.dumps(built.meta))
    with pytest.raises(ValueError, match="missing array 'region_points'.*rebuild the folder"):
        report.write_benchmark_report(copy)
    (copy / outcomes.META).write_text(json.dumps({**built.meta, "format_version": 3}))
    with pytest.raises(ValueError, match=f"format_version 3, expected {outcomes.FORMAT_VERSION} "
                                         ".an earlier benchmark: rebuild it"):
        report.write_benchmark_report(copy)
    assert not (copy / report.REPORT_FILE).exists()


def test_html_path_that_is_a_folder_is_refused_before_any_work(built, tmp_path, capsys,
                                                                  monkeypatch):
    def never(*a, **k):
        raise AssertionError("the benchmark ran before --html was checked")

    monkeypatch.setattr(planner.bench.results, "run_benchmark", never)
    folder = tmp_path / "out"
    folder.mkdir()
    assert cli.main(["benchmark", "run", str(built.folder), "--html", str(folder)]) == 1
    assert "--html: " in capsys.readouterr().err and list(folder.iterdir()) == []
    with pytest.raises(ValueError, match="--html: .* is a folder; give the file to write"):
        report.write_report(folder, [], "t")
    with pytest.raises(ValueError, match="report: no episode"):
        report.render_html([], "t")


def test_a_folder_name_that_is_no_utf8_is_reported(built, tmp_path):
    """The command line, in its own process: a byte 0xff in DIR reaches the lock's note, the
    printed paths (as the byte) and the report's title (as U+FFFD), with no error."""
    import os
    import shutil
    import subprocess
    import sys

    folder = os.fsencode(str(tmp_path)) + b"/bench\xff"
    shutil.copytree(built, os.fsdecode(folder), ignore=shutil.ignore_patterns("episodes"))
    done = subprocess.run([sys.executable, "-m", "jaxgrasp.cli", "benchmark", "run", folder,
                           "--html"], capture_output=True, timeout=600)
    assert done.returncode == 0, done.stderr.decode(errors="replace")[-2000:]
    assert b"report: " + folder + b"/report.html" in done.stdout
    html = (tmp_path / os.fsdecode(b"bench\xff") / report.REPORT_FILE).read_text()
    assert "benchmark bench\ufffd" in html
