"""Grasp scoring for episodes: the model (GCNGrasp-v2 logits and its affordance field) or an oracle
from the world's part labels, behind one call, plus the metrics of one scored grasp set.

    scorer = ModelScorer(None)                       # the shipped model
    fields = scorer.score(episode, clouds, grasp_poses, seed=0)
    logits, affordance_at = fields[0]                # [G], callable: world points [Q, 3] -> [Q]
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
from scipy.spatial import cKDTree
from sklearn.metrics import average_precision_score

import planner
from jaxgrasp import gripper
from jaxgrasp.models import DEFAULT_MODEL_DIR, ModelInput, load_model
from jaxgrasp.world import catalog


class ModelNotFoundError(FileNotFoundError):
    """No trained model folder where one was looked for."""


def average_precision(labels, scores) -> float:
    """AP of `scores` [G] with label 1 positive (0 and -1 negative). 0 when no grasp is positive
    (the view revealed no task-correct grasp) or there are no grasps."""
    positive = np.asarray(labels) == 1
    if not positive.any():
        return 0.0
    return float(average_precision_score(positive, scores))


def top_correct(labels, scores) -> bool:
    """The top-scored grasp (first on ties) is task-correct; False with no grasps."""
    return bool(len(labels)) and bool(np.asarray(labels)[np.argmax(scores)] == 1)


class ModelScorer:
    """A GCNGrasp-v2 folder, jitted over fixed-size batches of clouds (one compile)."""

    def __init__(self, directory: str | None, batch: int = 8, max_grasps: int = 128):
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
        self.adjacency = self.graph.adjacency()
        self.batch, self.max_grasps = batch, max_grasps
        self._apply = jax.jit(lambda v, b: self.model.apply(v, b, train=False))

    def score(self, episode, clouds, grasp_poses, seed: int):
        """Per cloud [P_i, 3] (world) and its grasps [G_i, 4, 4] (world, G_i <= max_grasps):
        (logits [G_i], affordance_at) with affordance_at(world points [Q, 3]) -> [Q] the model's
        z'' upsampled (`planner.upsample_affordance`). Clouds go `batch` at a time, padded."""
        n, b, g = self.config.num_points, self.batch, self.max_grasps
        synset = catalog.get_class(episode.class_name).synset
        out = []
        for start in range(0, len(clouds), b):
            chunk = list(range(start, min(start + b, len(clouds))))
            points = np.zeros((b, n, 3), np.float32)
            point_mask = np.zeros((b, n), bool)
            poses = np.tile(np.eye(4, dtype=np.float32), (b, g, 1, 1))
            grasp_mask = np.zeros((b, g), bool)
            means = np.zeros((b, 3), np.float32)
            for slot, i in enumerate(chunk):
                cloud = np.asarray(clouds[i], np.float32)
                means[slot] = cloud.mean(0)
                idx = np.random.default_rng([seed, i]).permutation(len(cloud))[:n]
                points[slot, :len(idx)] = cloud[idx] - means[slot]
                point_mask[slot, :len(idx)] = True
                count = len(grasp_poses[i])
                if count > g:
                    raise ValueError(f"grasp_poses[{i}]: {count} grasps, at most {g}")
                poses[slot, :count] = grasp_poses[i]
                poses[slot, :count, :3, 3] -= means[slot]
                grasp_mask[slot, :count] = True
            point_mask[len(chunk):, :] = point_mask[0]
            points[len(chunk):] = points[0]
            index = np.full(b, self.graph.index(synset), np.int32)
            batch = ModelInput(points=points, point_mask=point_mask, class_index=index,
                               task_index=np.full(b, self.graph.index(episode.task), np.int32),
                               grasp_poses=poses, grasp_mask=grasp_mask, adjacency=self.adjacency)
            result = self._apply(self.variables, batch)
            logits, xs, zs = (np.asarray(a) for a in (result.logits, result.affordance_points,
                                                      result.affordance))
            for slot, i in enumerate(chunk):
                out.append((logits[slot, :len(grasp_poses[i])],
                            _upsampled(xs[slot] + means[slot], zs[slot])))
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

    def score(self, episode, clouds, grasp_poses, seed: int, contacts=None):
        """As `ModelScorer.score`; `contacts` [i] -> [G_i, 2, 3] the grasps' contact points
        (default: the grasp centres stand in for both contacts)."""
        tree_region = cKDTree(episode.region)

        def affordance_at(query):
            return np.exp(-tree_region.query(np.asarray(query))[0] / self.sigma).astype(np.float32)

        out = []
        for i, (cloud, poses) in enumerate(zip(clouds, grasp_poses)):
            if len(poses) == 0:
                out.append((np.zeros(0, np.float32), affordance_at))
                continue
            centres = _grasp_centres(poses)
            pair = contacts[i] if contacts is not None else np.stack([centres, centres], 1)
            tree = cKDTree(cloud)
            _, nearest = tree.query(centres)
            d, _ = tree.query(pair.reshape(-1, 3))
            seen = np.exp(-d.reshape(-1, 2).max(1) / self.seen_sigma)
            out.append(((affordance_at(cloud)[nearest] * seen).astype(np.float32), affordance_at))
        return out


def _grasp_centres(poses) -> np.ndarray:
    return np.asarray(gripper.grasp_centres(np.asarray(poses, np.float32)))
