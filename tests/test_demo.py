"""`jaxgrasp plan --demo` end to end at a reduced size (oracle affordance, 160x120 camera)."""

import re

import numpy as np
from sklearn.metrics import average_precision_score

from jaxgrasp import cli
from planner.demo import DemoOptions, format_report, run_demo


def test_demo_with_oracle_reveals_the_task_region(tmp_path):
    out = tmp_path / "demo.png"
    opts = DemoOptions(seed=0, oracle_affordance=True, out=str(out), num_grasps=16, num_views=16,
                       image_scale=0.25, cloud_points=512, obstacle_points=512, baselines=True)
    r = run_demo(opts)
    text = format_report(r)

    printed = re.search(r"^AP\s+([\d.]+)\s+([\d.]+)$", text, re.MULTILINE)
    positive = r.labels == 1
    assert 0 < positive.sum() < len(r.labels)
    assert float(printed[1]) == round(average_precision_score(positive, r.scores_before), 4)
    assert float(printed[2]) == round(average_precision_score(positive, r.scores_after), 4)
    assert r.top_correct_after == bool(positive[np.argmax(r.scores_after)])
    assert r.best_index == int(np.argmin(r.losses["total"]))
    assert r.visible_before < 0.3
    assert r.visible_after > r.visible_before
    assert "ORACLE" in text and set(r.latency) >= {"render", "plan compile", "plan", "re-render"}
    assert r.target_mask.any() and not r.target_overflow
    assert out.is_file() and out.stat().st_size > 10_000
    # Baseline policies: the top view looks straight down, each sees at least what the first did.
    assert set(r.baselines) == {"random", "top"}
    top = r.baselines["top"].pose_world
    np.testing.assert_allclose(top[:3, 2], [0, 0, -1], atol=1e-5)
    np.testing.assert_allclose(top[:3, 3] - r.origin_world, r.points.mean(0) + [0, 0, 0.5], atol=1e-4)
    for b in r.baselines.values():
        assert r.visible_before <= b.visible <= 1 and 0 < b.ap <= 1
        assert f"{b.ap:10.4f}" in text


def test_cli_without_a_model_says_so_and_returns_2(tmp_path, capsys):
    code = cli.main(["plan", "--demo", "--checkpoint", str(tmp_path / "missing"),
                     "--out", str(tmp_path / "x.png")])
    err = capsys.readouterr().err
    assert code == 2
    assert "no trained model found" in err and "--oracle-affordance" in err
    assert not (tmp_path / "x.png").exists()
