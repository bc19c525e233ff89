"""Affordance-VP, the paper's affordance-guided next-best-view planner (SPEC section 7).

The flat public surface is `__all__`; the modules' other public names (`compute_view_losses`,
`plan_scenes`, ...) are unchecked kernels for use inside this package.
"""

from planner.config import COMPILER_OPTIONS, PlannerConfig, sweep_axes, traced_fields
from planner.losses import ViewLosses, view_losses
from planner.occlusion import brute_min_perp_distance, min_perp_distance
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
    "COMPILER_OPTIONS", "PlanResult", "PlannerConfig", "RefineResult", "ViewLosses", "brute_min_perp_distance",
    "candidate_views", "dbscan", "in_field_of_view",
    "largest_cluster", "look_at", "masked_percentile", "min_perp_distance", "plan", "plan_batch", "refine",
    "sweep_axes", "target_region", "traced_fields", "upsample_affordance", "view_losses",
]
