"""The benchmark's per-cloud metrics against independent computations: sklearn's AP, and a
brute-force AP against ground-truth grasps (thresholds, precision and recall recomputed from
pairwise distances), on random inputs with ties, duplicates and empty sets."""

import numpy as np
import pytest
from sklearn.metrics import average_precision_score

from jaxgrasp.world import proposals
from planner.bench.scoring import average_precision, ground_truth_ap


def brute_ground_truth_ap(labels, scores, centres, truth, radius):
    """The definition, one threshold at a time, distances by broadcasting."""
    if len(labels) == 0 or len(truth) == 0 or not (labels == 1).any():
        return 0.0
    d = np.linalg.norm(truth[:, None] - centres[None], axis=-1)        # [T, G]
    total, previous = 0.0, 0.0
    for t in sorted(set(scores.tolist()), reverse=True):
        above = scores >= t
        precision = np.sum(above & (labels == 1)) / np.sum(above)
        reached = (d <= radius) & (above & (labels == 1))[None]
        recall = reached.any(1).mean()
        total += precision * (recall - previous)
        previous = recall
    return total


def _case(rng, g, t, ties):
    labels = rng.choice([-1, 0, 1], g)
    scores = rng.integers(0, 4, g).astype(float) if ties else rng.normal(size=g)
    centres = rng.uniform(0, 0.1, (g, 3))
    truth = rng.uniform(0, 0.1, (t, 3))
    if g > 2:
        centres[1] = centres[0]                          # duplicate candidates
    return labels, scores, centres, truth


@pytest.mark.parametrize("ties", [False, True])
def test_ground_truth_ap_matches_the_brute_force_definition(ties):
    rng = np.random.default_rng(1)
    for _ in range(200):
        labels, scores, centres, truth = _case(rng, int(rng.integers(0, 30)),
                                               int(rng.integers(0, 20)), ties)
        radius = float(rng.choice([0.0, 0.01, 0.03, 1.0]))
        got = ground_truth_ap(labels, scores, centres, truth, radius)
        assert got == pytest.approx(brute_ground_truth_ap(labels, scores, centres, truth, radius),
                                    abs=1e-12)
        assert 0.0 <= got <= 1.0


@pytest.mark.parametrize("ties", [False, True])
def test_both_aps_equal_sklearns_when_the_ground_truths_are_the_positives(ties):
    rng = np.random.default_rng(2)
    for _ in range(200):
        labels, scores, centres, _ = _case(rng, int(rng.integers(1, 40)), 1, ties)
        centres = rng.uniform(0, 1, centres.shape)         # distinct: radius 0 matches only self
        if not (labels == 1).any():
            continue
        want = average_precision_score(labels == 1, scores)
        assert average_precision(labels, scores) == pytest.approx(want, abs=1e-12)
        assert ground_truth_ap(labels, scores, centres, centres[labels == 1], 0.0) == \
            pytest.approx(want, abs=1e-12)


def test_ground_truth_ap_grades_what_the_candidates_reach():
    truth = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], float)
    # Perfectly ranked task-correct candidates near half of the ground truths: AP 0.5, where the
    # candidate-only AP is 1.
    labels, scores = np.array([1, 1, -1]), np.array([0.9, 0.8, 0.1])
    centres = np.array([[0, 0, 0.01], [1, 0, 0.01], [9, 9, 9]])
    assert ground_truth_ap(labels, scores, centres, truth, 0.02) == pytest.approx(0.5)
    assert average_precision(labels, scores) == 1.0
    # Nothing task-correct, no candidate, or no ground truth: 0.
    assert ground_truth_ap(-np.ones(3), scores, centres, truth, 0.02) == 0.0
    assert ground_truth_ap(np.zeros(0), np.zeros(0), np.zeros((0, 3)), truth, 0.02) == 0.0
    assert ground_truth_ap(labels, scores, centres, np.zeros((0, 3)), 0.02) == 0.0
    # A negative ranked first halves the precision at which the truths are reached.
    worse = ground_truth_ap(labels, np.array([0.5, 0.4, 0.9]), centres, truth, 0.02)
    assert worse == pytest.approx(0.25 * 1 / 2 + 0.25 * 2 / 3)


def test_observed_contacts_match_brute_force_distances():
    rng = np.random.default_rng(3)
    points = rng.uniform(0, 0.1, (300, 3))
    contacts = rng.uniform(0, 0.1, (50, 2, 3))
    contacts[:5, 0] = points[:5] + 0.001               # certainly observed
    got = proposals.observed_contacts(contacts, points, tolerance=0.004)
    d = np.linalg.norm(contacts[:, :, None] - points[None, None], axis=-1).min(-1)
    np.testing.assert_array_equal(got, d <= 0.004)
    assert got[:5, 0].all() and got.shape == (50, 2)
    assert not proposals.observed_contacts(contacts, np.zeros((0, 3))).any()
    assert proposals.observed_contacts(np.zeros((0, 2, 3)), points).shape == (0, 2)
