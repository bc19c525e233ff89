"""mAP against sklearn on hand-made predictions; E_peak on a hand-made affordance field."""

import numpy as np
import pytest
from np_reference import np_average_precision
from sklearn.metrics import average_precision_score

from train import metrics


def test_grouped_map_matches_sklearn_and_skips_groups_without_positives():
    scores = np.array([0.9, 0.1, 0.8, 0.4, 0.3, 0.7, 0.2, 0.6, 0.5])
    labels = np.array([1, 0, 0, 1, 0, 0, 0, 1, 1])
    objs = ["a", "a", "a", "b", "b", "c", "c", "d", "d"]  # 'c' has no positive
    aps = metrics.grouped_ap(scores, labels, objs)
    assert set(aps) == {"a", "b", "d"}
    expect = {g: average_precision_score(labels[np.array(objs) == g], scores[np.array(objs) == g])
              for g in "abd"}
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
        ref = [average_precision_score(y[groups == g], s[groups == g]) for g in np.unique(groups)
               if y[groups == g].any()]
        assert out[f"mAP_{name}"] == pytest.approx(np.mean(ref))
        assert out[f"groups_{name}"] == len(ref)
    assert out["groups_task"] == 2


def test_map_without_any_positive_is_nan():
    assert np.isnan(metrics.mean_ap([0.1, 0.2], [0, 0], ["a", "a"]))


def test_e_peak_hand_made_field():
    # Pair 0: mass 0.5 / 0.5 on (0,0,0) and (1,0,0) -> centroid (0.5,0,0); u = (0.5,0,0.3):
    # error 0.3 over the bbox diagonal of X (a 1 x 1 x 1 cube corner set -> sqrt(3)).
    # Pair 1: all mass on (0,2,0), u = (0,0,0): error 2 / sqrt(3). Pair 2 has no representative
    # point.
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


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pair_table_against_a_numpy_ap_with_ties_and_base_rates(seed):
    rng = np.random.default_rng(seed)
    n = 120
    scores = np.round(rng.uniform(size=n), 1)  # many ties
    labels = rng.uniform(size=n) < 0.3
    classes = rng.choice(["mug", "knife"], n)
    tasks = rng.choice(["pour", "cut", "none"], n)
    labels[tasks == "none"] = False  # a pair without positives is skipped
    table = metrics.pair_table(scores, labels, classes, tasks)
    assert all(k.endswith(("/pour", "/cut")) for k in table)
    for key, row in table.items():
        c, t = key.split("/")
        sel = (classes == c) & (tasks == t)
        ap = np_average_precision(labels[sel], scores[sel])
        base = labels[sel].mean()
        assert row["AP"] == pytest.approx(ap, abs=1e-12)
        assert row["base"] == pytest.approx(base)
        assert row["lift"] == pytest.approx((ap - base) / (1 - base))
        assert row["samples"] == sel.sum()


def test_pair_table_perfect_and_reversed_rankings():
    labels = np.array([1, 1, 0, 0, 0])
    scores = np.array([0.9, 0.8, 0.3, 0.2, 0.1])
    perfect = metrics.pair_table(scores, labels, ["a"] * 5, ["t"] * 5)["a/t"]
    assert perfect["AP"] == pytest.approx(1.0) and perfect["lift"] == pytest.approx(1.0)
    worst = metrics.pair_table(-scores, labels, ["a"] * 5, ["t"] * 5)["a/t"]
    assert worst["AP"] == pytest.approx(np_average_precision(labels, -scores)) and worst["lift"] < 0


def test_low_lift_pairs_sets_all_positive_pairs_apart():
    # a/t: perfect (lift 1); b/t: reversed (lift < 0.3); c/t: every grasp positive (lift NaN).
    labels = np.array([1, 0, 0, 1, 0, 0, 1, 1, 1])
    scores = np.array([0.9, 0.1, 0.2, 0.1, 0.9, 0.8, 0.5, 0.5, 0.2])
    classes = ["a"] * 3 + ["b"] * 3 + ["c"] * 3
    table = metrics.pair_table(scores, labels, classes, ["t"] * 9)
    assert np.isnan(table["c/t"]["lift"]) and table["c/t"]["AP"] == pytest.approx(1.0)
    low, untestable = metrics.low_lift_pairs(table, 0.3)
    assert low == ["b/t"] and untestable == ["c/t"]
    assert metrics.low_lift_pairs(table, -1.0)[0] == []
