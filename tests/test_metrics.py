"""mAP against sklearn on hand-made predictions; E_peak on a hand-made affordance field."""

import numpy as np
import pytest
from sklearn.metrics import average_precision_score

from train import metrics


def test_grouped_map_matches_sklearn_and_skips_groups_without_positives():
    scores = np.array([0.9, 0.1, 0.8, 0.4, 0.3, 0.7, 0.2, 0.6, 0.5])
    labels = np.array([1, 0, 0, 1, 0, 0, 0, 1, 1])
    objs = ["a", "a", "a", "b", "b", "c", "c", "d", "d"]  # 'c' has no positive
    aps = metrics.grouped_ap(scores, labels, objs)
    assert set(aps) == {"a", "b", "d"}
    expect = {g: average_precision_score(labels[np.array(objs) == g], scores[np.array(objs) == g]) for g in "abd"}
    for g in "abd":
        assert aps[g] == pytest.approx(expect[g])
    assert aps["a"] == pytest.approx(1.0)
    assert aps["b"] == pytest.approx(1.0)
    assert metrics.mean_ap(scores, labels, objs) == pytest.approx(np.mean(list(expect.values())))


def test_taskgrasp_map_three_groupings():
    rng = np.random.default_rng(0)
    s = rng.uniform(size=40)
    y = rng.uniform(size=40) < 0.4
    ins = rng.integers(0, 5, 40).astype(str)
    cls = np.char.add("c", (ins.astype(int) // 2).astype(str))
    task = rng.choice(["pour", "cut", "never"], 40)
    y[task == "never"] = False
    out = metrics.taskgrasp_map(s, y, ins, cls, task)
    for name, groups in (("ins", ins), ("cls", cls), ("task", task)):
        ref = [average_precision_score(y[groups == g], s[groups == g]) for g in np.unique(groups) if y[groups == g].any()]
        assert out[f"mAP_{name}"] == pytest.approx(np.mean(ref))
        assert out[f"groups_{name}"] == len(ref)
    assert out["groups_task"] == 2


def test_map_without_any_positive_is_nan():
    assert np.isnan(metrics.mean_ap([0.1, 0.2], [0, 0], ["a", "a"]))


def test_e_peak_hand_made_field():
    # Pair 0: mass 0.5 / 0.5 on (0,0,0) and (1,0,0) -> centroid (0.5,0,0); u = (0.5,0,0.3):
    # error 0.3 over the bbox diagonal of X (a 1 x 1 x 1 cube corner set -> sqrt(3)).
    # Pair 1: all mass on (0,2,0), u = (0,0,0): error 2 / sqrt(3). Pair 2 has no representative point.
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0]], np.float32)
    aff = np.array([[0.5, 0.5, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]], np.float32)
    rep = np.array([[0.5, 0, 0.3], [0, 0, 0], [9, 9, 9]], np.float32)
    cube = np.array([[0, 0, 0], [1, 1, 1], [0.5, 0.5, 0.5], [50, 50, 50]], np.float32)
    mask = np.array([True, True, True, False])
    x = np.stack([cube] * 3)
    m = np.stack([mask] * 3)
    errs = np.asarray(metrics.peak_errors(aff, np.stack([pts] * 3), rep, x, m))
    np.testing.assert_allclose(errs[:2], [0.3 / np.sqrt(3), 2 / np.sqrt(3)], rtol=1e-5)
    e = metrics.e_peak(aff, np.stack([pts] * 3), rep, [True, True, False], x, m)
    assert e == pytest.approx((0.3 + 2) / 2 / np.sqrt(3), rel=1e-5)
