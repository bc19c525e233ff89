"""The demo's PNG: what the planner saw, what it targeted, how it scored the views, where it looked.

Left, a 3D view; right, the same scene from above. The observed cloud is coloured by affordance,
the target cluster C* is ringed in red, candidates are coloured by L_nbv (darker = lower = better),
the chosen view is a red star with its line of sight, the initial view a black square; the points
the planned view added are light grey.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxgrasp.files import write_atomic


def draw_demo(result, path) -> Path:
    """Writes the figure of a `planner.bench.demo.DemoResult` to `path` (PNG, Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = result
    initial = r.initial_pose_world[:3, 3] - r.origin_world
    chosen = r.planned_pose_world[:3, 3] - r.origin_world
    centroid = r.points.mean(0)
    total = r.losses["total"]
    fig = plt.figure(figsize=(14, 6.5))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)

    def layers(ax, dims):
        pick = (lambda a: [a[..., d] for d in dims])
        ax.scatter(*pick(r.obstacles), s=1, c="tan", alpha=0.4, label="obstacles (other objects)")
        ax.scatter(*pick(r.new_points), s=1, c="0.8", alpha=0.5, label="seen from the planned view")
        cloud = ax.scatter(
            *pick(r.points), s=2, c=r.affordance, cmap="magma", label="cloud (affordance)"
        )
        ax.scatter(*pick(r.points[r.target_mask]), s=14, facecolors="none", edgecolors="red",
                   linewidths=0.6, label="target cluster C*")
        views = ax.scatter(*pick(r.candidates), s=18, c=total, cmap="viridis_r", edgecolors="k",
                           linewidths=0.2, label="candidates (L_nbv)")
        ax.scatter(*pick(chosen), s=260, marker="*", c="red", edgecolors="k", label="chosen view")
        ax.scatter(*pick(initial), s=90, marker="s", c="k", label="initial view")
        for eye, style in ((chosen, "r-"), (initial, "k--")):
            ax.plot(*pick(np.stack([eye, centroid])), style, lw=1.2)
        return cloud, views

    cloud, views = layers(ax3, (0, 1, 2))
    ax3.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)", title="object frame (z up)")
    span = np.abs(np.concatenate([r.candidates, initial[None]])).max()
    ax3.set(xlim=(-span, span), ylim=(-span, span), zlim=(-0.2 * span, span))
    ax3.view_init(elev=25, azim=-60)

    layers(ax2, (0, 1))
    ax2.set(xlabel="x (m)", ylabel="y (m)", title="from above", aspect="equal")
    legend = ax2.legend(loc="upper left", fontsize=7, framealpha=0.85)
    for handle in legend.legend_handles:
        handle.set_sizes([30])
    fig.colorbar(cloud, ax=ax3, fraction=0.03, pad=0.08, shrink=0.7, label="affordance z")
    fig.colorbar(views, ax=ax2, fraction=0.04, pad=0.03, label="L_nbv (lower is better)")

    o = r.options
    fig.suptitle(
        f"{o.class_name} / {o.task} (seed {o.seed}, {r.score_source} scores)   "
        f"Affordance-VP's view (star): seen-grasp AP {r.before.ap_gt_both:.3f} -> "
        f"{r.policies['affordance_vp'].ap_gt_both:.3f}, "
        f"task region visible {r.visible_before:.0%} -> {r.visible_after:.0%}"
        + (f"   (Task-NBV's view: {r.policies['task_nbv'].ap_gt_both:.3f}, "
           f"{r.policies['task_nbv'].visible:.0%})" if "task_nbv" in r.policies else ""),
        fontsize=11)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, format="png")  # exactly `path`, even without a .png suffix
    plt.close(fig)
    return path


def yes_no(flag: bool) -> str:
    """'yes' or 'no', as the demo's report and figure print a flag."""
    return "yes" if flag else "no"


def draw_benchmark(results, path) -> Path:
    """Bar chart of `planner.bench.results.BenchmarkResults`: the headline AP (its frontend's,
    `results.headline`) after one and two planned views per pair and policy, with bootstrap 95 %
    intervals (PNG, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from planner.bench.policies import entry

    pairs = list(results.pairs) + ["mean of pairs"]
    names = list(results.stats[f"{results.headline}_n2"])
    name = results.headline_name
    fig, axes = plt.subplots(1, 2, figsize=(15, 5.5))
    width = 0.8 / len(names)
    for ax, n, label in ((axes[0], 2, f"{name} after one planned view"),
                         (axes[1], 3, f"{name} after two planned views")):
        metric = f"{results.headline}_n{n}"
        for j, policy in enumerate(names):
            stats = [results.stats[metric][policy][p] for p in results.pairs]
            # The mean of pairs has no interval: its bar has no error bar.
            mean = np.array([s.mean for s in stats] + [results.mean_of_pairs[metric][policy]])
            err = np.array([[s.mean - s.lo for s in stats] + [0.0],
                            [s.hi - s.mean for s in stats] + [0.0]])
            ax.bar(np.arange(len(pairs)) + (j - len(names) / 2 + 0.5) * width, mean, width,
                   yerr=np.nan_to_num(err), capsize=2, label=entry(policy).title)
        ax.set(xticks=np.arange(len(pairs)), ylabel=label, ylim=(0, 1.25), title=label)
        ax.set_xticklabels(pairs, rotation=20, fontsize=8)
    axes[0].legend(fontsize=7, loc="upper left", ncol=3)
    frontend = results.settings.get("proposals", "network")
    fig.suptitle(f"view-planning benchmark, the {frontend} frontend ({results.headline}; "
                 f"{results.settings.get('episodes', '?')} episodes per pair, "
                 f"{results.settings.get('views', '?')} recorded views; 95 % bootstrap intervals; "
                 "the oracle's view redrawn)")
    fig.tight_layout()
    path = Path(path)
    write_atomic(path, lambda f: fig.savefig(f, dpi=100, format="png"))
    plt.close(fig)
    return path
