"""Grasp scoring for the benchmark: the model (GCNGrasp-v2 logits and its affordance field) or an
oracle from the world's part labels, behind one signature, plus the metrics of one scored grasp set.

    scorer = ModelScorer(None)                       # the shipped model; or OracleScorer()
    scored = scorer.score(clouds, poses, contacts, ScoringTask(class_name, task, region), seed=0)
    scored[0].scores, scored[0].affordance_at        # [G], callable: world points [Q, 3] -> [Q]

Two APs of one scored cloud. `average_precision` ranks the cloud's own candidates (sklearn's AP:
how well the scores order what the view offers). `ground_truth_ap` scores the same ranked
candidates against the episode's ground-truth task grasps, hidden ones included, as a detector is
scored against its ground truths (the paper computes "the AP of predictions against ground
truths"): precision is the share of task-correct candidates among those above a score threshold,
recall the share of ground-truth grasps that such a task-correct candidate reaches (grasp centres
within `radius`). A view that shows a fifth of the task part caps it near 0.2, however well the
model ranks, so it grades what a view reveals, where the candidate-only AP is nearly binary (1 as
soon as one task-correct candidate exists and the model ranks it first).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

import planner
from jaxgrasp import gripper
from jaxgrasp.models import DEFAULT_MODEL_DIR, load_model, score_grasps
from jaxgrasp.world import catalog


class ModelNotFoundError(FileNotFoundError):
    """No trained model folder where one was looked for."""


class ScoringTask(NamedTuple):
    """What clouds are scored for.

    Attributes:
      class_name: the target's catalog class; task: the task.
      region: [K, 3] world points of the whole task region, hidden parts included: ground truth
        that only the model-free `OracleScorer` reads.
    """

    class_name: str
    task: str
    region: np.ndarray


class ScoredCloud(NamedTuple):
    """A scorer's output for one cloud.

    Attributes:
      scores: [G] float32 grasp scores (higher: more likely task-correct).
      affordance_at: world points [Q, 3] -> [Q] float32 affordance.
    """

    scores: np.ndarray
    affordance_at: Callable[[np.ndarray], np.ndarray]


def average_precision(labels, scores) -> float:
    """AP of `scores` [G] with label 1 positive (0 and -1 negative), as sklearn's
    `average_precision_score` computes it (tied scores enter together). 0 when no grasp is
    positive (the view revealed no task-correct grasp) or there are no grasps."""
    positive = np.asarray(labels).reshape(-1) == 1
    scores = np.asarray(scores, np.float64).reshape(-1)
    if not positive.any():
        return 0.0
    own = scores[positive]
    return _stepped_ap(scores, own, own, len(own))


def _stepped_ap(scores, positive_scores, reached, total: int) -> float:
    """sum over the distinct `scores` t, highest first, of precision(t) * (recall(t) -
    recall(previous t)): precision the share of `positive_scores` among `scores` >= t, recall the
    share of `total` whose `reached` score is >= t."""
    thresholds = np.unique(scores)[::-1]

    def at_least(values):
        return len(values) - np.searchsorted(np.sort(values), thresholds, side="left")

    recall = at_least(reached) / total
    return float(np.sum(at_least(positive_scores) / at_least(scores)
                        * np.diff(recall, prepend=0.0)))


def ground_truth_ap(labels, scores, centres, truth_centres, radius: float) -> float:
    """AP of scored candidates against ground-truth grasps: the area under precision over recall,
    stepped at the distinct scores from the highest down.

    At a threshold t, precision(t) is the share of label-1 candidates among those scoring >= t and
    recall(t) the share of the T ground-truth grasps whose centre lies within `radius` of the
    centre of a label-1 candidate scoring >= t. AP = sum over thresholds of
    precision(t) * (recall(t) - recall(t_previous)), so candidates of tied score enter together,
    as in sklearn's `average_precision_score`, which this equals when the ground truths are the
    label-1 candidates themselves (and radius 0).

    Args:
      labels: [G] (1 task-correct; 0, -1 not). scores: [G]. centres: [G, 3] candidate centres.
      truth_centres: [T, 3] ground-truth grasp centres. radius: metres, >= 0.
    Returns:
      AP in [0, 1]; 0 without candidates or ground truths.
    """
    labels = np.asarray(labels).reshape(-1)
    scores = np.asarray(scores, np.float64).reshape(-1)
    truth = np.asarray(truth_centres, np.float64).reshape(-1, 3)
    if len(labels) == 0 or len(truth) == 0:
        return 0.0
    positive = labels == 1
    if not positive.any():
        return 0.0
    # Each ground truth is reached at the highest score of a task-correct candidate near it.
    near = cKDTree(np.asarray(centres, np.float64).reshape(-1, 3)[positive]).query_ball_point(
        truth, radius)
    own = scores[positive]
    reached = np.array([own[n].max() if n else -np.inf for n in near])
    return _stepped_ap(scores, own, reached, len(truth))


def top_correct(labels, scores) -> bool:
    """The top-scored grasp (first on ties) is task-correct; False with no grasps."""
    return bool(len(labels)) and bool(np.asarray(labels)[np.argmax(scores)] == 1)


class ModelScorer:
    """A GCNGrasp-v2 folder behind `jaxgrasp.models.score_grasps` (model calls on blocks of
    `cloud_chunk` clouds x `grasp_chunk` grasps: one compile)."""

    def __init__(self, directory: str | None, cloud_chunk: int = 8, grasp_chunk: int = 128):
        path = Path(directory) if directory else DEFAULT_MODEL_DIR
        if not (path / "config.json").is_file():
            raise ModelNotFoundError(
                f"no trained model found at {path} (a model folder holds config.json, graph.json "
                "and variables/). Train and export one with `jaxgrasp train --config "
                "configs/small.py --export jaxgrasp/assets/models/small`, point --checkpoint at "
                "one, or use the oracle (`jaxgrasp plan --demo --oracle-affordance`).")
        self.path = path
        self.model, self.variables, self.config, self.graph = load_model(path)
        if self.config.arch != "v2":
            raise ValueError(f"{path}: the planner needs GCNGrasp-v2's affordance, got model "
                             f"{self.config.arch!r}")
        self.cloud_chunk, self.grasp_chunk = cloud_chunk, grasp_chunk

    def score(self, clouds, poses, contacts, task: ScoringTask, seed: int) -> list[ScoredCloud]:
        """Per cloud [P_i, 3] (world) and its grasps [G_i, 4, 4] (world): the model's logits and
        its z'' upsampled (`planner.upsample_affordance`). Each cloud is scored in the frame of
        its mean and subsampled with the generator (seed, i). `contacts` and `task.region` are
        not read: the model sees only the clouds."""
        means = [np.asarray(c, np.float32).mean(0) for c in clouds]
        centred = [np.asarray(c, np.float32) - m for c, m in zip(clouds, means)]
        shifted = [_translated(p, -m) for p, m in zip(poses, means)]
        scored = score_grasps(self.model, self.variables, self.graph, centred, shifted,
                              catalog.get_class(task.class_name).synset, task.task, seed=seed,
                              cloud_chunk=self.cloud_chunk, grasp_chunk=self.grasp_chunk)
        return [ScoredCloud(s.logits, _upsampled(s.affordance_points + m, s.affordance))
                for s, m in zip(scored, means)]


def _translated(poses, offset) -> np.ndarray:
    """[G, 4, 4] poses moved by `offset` [3]."""
    out = np.array(poses, np.float32).reshape(-1, 4, 4)
    out[:, :3, 3] += offset
    return out


def _upsampled(field_points, field_values):
    return lambda query: np.asarray(planner.upsample_affordance(
        np.asarray(query, np.float32), field_points, field_values))


class OracleScorer:
    """Scores from the ground truth (no model): affordance exp(-d / sigma), d the distance to the
    full task region (hidden parts included); a grasp's score is that affordance at its centre's
    nearest observed point times exp(-d_c / seen_sigma), d_c the distance of its farther contact
    from the observed points (a grasp on contacts nobody has seen is not trusted)."""

    def __init__(self, sigma: float = 0.03, seen_sigma: float = 0.01):
        self.sigma, self.seen_sigma = sigma, seen_sigma

    def score(self, clouds, poses, contacts, task: ScoringTask, seed: int) -> list[ScoredCloud]:
        """As `ModelScorer.score`; `contacts` [i] -> [G_i, 2, 3] the grasps' contact points, and
        `task.region` the truth. `seed` is not read: the oracle draws nothing."""
        tree_region = cKDTree(task.region)

        def affordance_at(query):
            return np.exp(-tree_region.query(np.asarray(query))[0] / self.sigma).astype(np.float32)

        out = []
        for cloud, grasps, pair in zip(clouds, poses, contacts):
            if len(grasps) == 0:
                out.append(ScoredCloud(np.zeros(0, np.float32), affordance_at))
                continue
            tree = cKDTree(cloud)
            _, nearest = tree.query(_grasp_centres(grasps))
            d, _ = tree.query(np.asarray(pair).reshape(-1, 3))
            seen = np.exp(-d.reshape(-1, 2).max(1) / self.seen_sigma)
            out.append(ScoredCloud((affordance_at(cloud)[nearest] * seen).astype(np.float32),
                                   affordance_at))
        return out


def _grasp_centres(poses) -> np.ndarray:
    return np.asarray(gripper.grasp_centres(np.asarray(poses, np.float32)))
