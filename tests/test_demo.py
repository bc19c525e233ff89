"""`jaxgrasp plan --demo` end to end at a reduced size (oracle affordance, small camera), and its
output checks, made before any work."""

import dataclasses
import re

import numpy as np
import pytest

from jaxgrasp import cli
from planner.bench import demo, report, rows
from planner.bench.demo import DemoOptions, format_report, run_demo


def test_demo_with_oracle_reports_every_policy(tmp_path):
    out = tmp_path / "demo_figure"  # no suffix: the PNG goes to exactly this path
    opts = DemoOptions(class_name="cup", task="drink", seed=1, oracle_affordance=True,
                       out=str(out), num_views=6, image_scale=0.25, candidates=8,
                       cloud_points=256, obstacle_points=256, report=True)
    r = run_demo(opts)
    text = format_report(r)
    assert r.visible_before < 0.3
    assert list(r.policies) == list(demo.DEMO_POLICIES)
    vp = r.policies["affordance_vp"]
    # The planner's argmin over the recorded views it has not taken.
    total = r.losses["total"].copy()
    total[r.episode.initial] = np.inf
    assert vp.index == int(np.argmin(total))
    assert r.ap_after == vp.ap and r.visible_after == pytest.approx(
        r.episode.visible([r.episode.initial, vp.index]))
    for name, v in r.policies.items():
        assert v.index != r.episode.initial and 0 <= v.ap <= 1
        assert 0 <= v.ap_gt_both <= v.ap_gt + 1e-9 <= 1 + 1e-9
        assert 0 <= v.ap_net <= 1 and 0 <= v.net_valid <= 1
        assert r.visible_before <= v.visible <= 1
        assert re.search(rf"^{re.escape(demo.policies.POLICIES[name].title)}\s+{v.index}\s+"
                         rf"{v.ap_net:.3f}\s+{v.net_valid:.2f}\s+{v.ap_gt_both:.3f}\s+"
                         rf"{v.ap_gt:.3f}\s+{v.ap:.3f}", text, re.MULTILINE)
    assert r.before.index == r.episode.initial and r.before.ap == r.ap_before
    assert r.policies["top"].index == 0  # recorded view 0 is straight above
    assert "ORACLE" in text and out.is_file() and out.stat().st_size > 10_000
    assert r.figure == str(out) and f"figure: {out}" in text and list(tmp_path.iterdir()) == [out]
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The HTML report's episode: every policy's chosen view, its AP and its best candidates.
    entry, record = report.demo_episode(r)
    assert record["names"] == list(r.policies) and record["initial"] == r.episode.initial
    for p, (name, v) in enumerate(r.policies.items()):
        assert record["choice"][p] == [v.index, -1]
        assert entry["ap"][p] == [pytest.approx(v.ap_gt_both, abs=5e-4), None]
        assert record["terms"]["ap_gt_both"][v.index] == pytest.approx(v.ap_gt_both, abs=5e-5)
        assert 0 < len(record["grasps"][str(v.index)]["score"]) <= rows.CHOSEN_GRASPS
    assert record["terms"]["total"] == pytest.approx(r.losses["total"].tolist(), abs=5e-4)
    unscored = set(range(len(r.episode.poses))) - {v.index for v in r.policies.values()}
    assert all(record["terms"]["ap"][i] is None for i in unscored)
    html = report.write_report(tmp_path / "demo.html", [(entry, record)], "demo")
    assert html.read_text().count('type="application/json"') == 2
    # A demo run without `report` keeps no row (and no extra Task-NBV compile): said so.
    with pytest.raises(ValueError, match=r"DemoOptions\(report=True\)"):
        report.demo_episode(dataclasses.replace(r, row=None))


def test_cli_without_a_model_says_so_and_returns_2(tmp_path, capsys):
    code = cli.main(["plan", "--demo", "--checkpoint", str(tmp_path / "missing"),
                     "--out", str(tmp_path / "x.png")])
    err = capsys.readouterr().err
    assert code == 2
    assert "no trained model found" in err and "--oracle-affordance" in err
    assert not (tmp_path / "x.png").exists()


def test_out_is_checked_before_the_run(tmp_path, capsys, monkeypatch):
    def never(*a, **k):
        raise AssertionError("the demo ran before its --out was checked")

    monkeypatch.setattr(demo, "run_demo", never)
    folder = tmp_path / "figures"
    folder.mkdir()
    assert cli.main(["plan", "--demo", "--oracle-affordance", "--out", str(folder)]) == 1
    assert "is a folder" in capsys.readouterr().err
    assert list(folder.iterdir()) == [] and not (tmp_path / "figures.png").exists()
    assert cli.main(["plan", "--demo", "--oracle-affordance", "--out", str(tmp_path / "d.png"),
                     "--html", str(folder)]) == 1
    assert f"--html: {folder} is a folder" in capsys.readouterr().err
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    assert cli.main(["plan", "--demo", "--oracle-affordance", "--out",
                     str(blocker / "demo.png")]) == 1
    assert "cannot write" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["figures", "file.txt"]
