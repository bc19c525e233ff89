"""Affordance-VP, the paper's affordance-guided next-best-view planner (SPEC section 7)."""

from planner.config import PlannerConfig, sweep_axes
from planner.losses import ViewLosses, min_perp_distance, view_losses
from planner.pipeline import PlanResult, plan, plan_batch
from planner.refine import RefineResult, refine
from planner.target import (
                            dbscan,
                            largest_cluster,
                            masked_percentile,
                            target_region,
                            upsample_affordance,
)
from planner.views import candidate_views, in_field_of_view, look_at

__all__ = [
    "PlanResult", "PlannerConfig", "RefineResult", "ViewLosses", "candidate_views", "dbscan",
    "in_field_of_view", "largest_cluster", "look_at", "masked_percentile", "min_perp_distance",
    "plan", "plan_batch", "refine", "sweep_axes", "target_region", "upsample_affordance",
    "view_losses",
]
