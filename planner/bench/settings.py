"""The settings a benchmark folder is built from (`BuildSettings`, recorded in its meta.json),
their bounds and checks, and the pair sets of `--pairs`.

    s = BuildSettings(protocol='hidden', episodes=10)    # or BuildSettings.quick()
    check_settings(s)                                      # ValueError naming the bad setting

`planner.bench.build` re-exports every name here (`build.BuildSettings`).
"""

from __future__ import annotations

import dataclasses

from jaxgrasp.validation import check_range
from jaxgrasp.world import episode as world_episode
from planner.bench import outcomes

__all__ = ["JUDGES", "MAX_EPISODES", "MAX_SEED", "MAX_VIEWS", "PAIR_SETS", "PAPER_PAIRS",
           "SMALL_PART_PAIRS", "BuildSettings", "check_settings", "parse_pairs"]

PAPER_PAIRS = ("pan:pour", "watering_can:dispense", "brush:brush", "cup:drink")
SMALL_PART_PAIRS = ("mug:pour", "kettle:pour", "knife:cut", "hammer:hammer")
PAIR_SETS = {"paper": PAPER_PAIRS, "small": SMALL_PART_PAIRS,
             "all": PAPER_PAIRS + SMALL_PART_PAIRS}
#: Episodes per pair: `episode_seed` gives distinct seeds to k < 1000 (k is its last 3 digits).
MAX_EPISODES = 1000
#: Recorded views per episode: each is rendered, fused and scored in every episode, and the
#: per-view tables grow with it; 256 is five times the paper's 48 (5000 ran out of memory).
MAX_VIEWS = 256
#: --seed: the tuning sampler's range; every episode seed then fits the tables' int64.
MAX_SEED = 2**32 - 1
#: --judge: what makes a grasp task-correct (`BuildSettings.judge`).
JUDGES = ("mesh", "physics")


@dataclasses.dataclass(frozen=True)
class BuildSettings:
    """What a benchmark folder is built from (all of it recorded in meta.json).

    Attributes:
      pairs: 'class:task' pairs. episodes: per pair. views: R recorded views per episode.
      protocol: 'paper', 'hidden' or 'clutter' (`jaxgrasp.world.episode`).
      noise: the depth views' sensor noise, times VGN's model (0: none).
      seed: every episode seed derives from it (build tuning episodes from another seed than the
        reported ones). checkpoint: model folder (None: the shipped one); oracle: score with
        `OracleScorer` instead of a model (tests, and a model-free upper bound).
      image_scale: of the 640x480 camera.
      proposals: the frontend whose AP is the headline (`outcomes.HEADLINES`): 'network' (the
        proposal network of `proposal_checkpoint`, None: the shipped one, `proposal_count` per
        cloud), or one of the mesh rules that bound it, 'mesh' (one observed contact) and
        'mesh-both' (both); the mesh rules are tabulated in every build, the network only
        with 'network'. proposal_batch: clouds per call of the network (`NetworkFrontend`; 1:
        on the 2-core CPU a batch only pads, and a cloud's proposals depend on it in the last
        bits, so a build records it).
      calibrate: take each noisy view's depth scale from the table (`rows.calibrate_view`).
      judge: what makes a grasp task-correct (label 1), for the pool, the ground truths drawn
        from it and the network's proposals: 'mesh', the mesh judge's parts and validity (the
        pool's analytic labels, `jaxgrasp.world.judge` for proposals); 'physics', those and a
        task success in MuJoCo (`physics.PhysicsJudge`: each label-1 grasp executed; one that
        fails becomes -1; an episode none of whose pool grasps holds is excluded).
      hidden_draws: the scene draws a hidden episode may take to find an initial view that sees
        under 30 % of the task region; an episode without one is excluded (meta.json lists it).
      candidates: grasps anchored at observed contacts per scored cloud (at most);
        both_contacts: anchor at both contacts instead of one; pool_contacts: mesh contacts the
        episode's grasp pool is sampled from; fixed_grasps: the fixed grasps scored on every cloud;
        truth_grasps: the episode's ground-truth task grasps (T, spread over the task region);
        match_radius: how near (m, between grasp centres) a task-correct candidate reaches one.
      cloud_points, obstacle_points: N and M of the planner inputs.
      grid_size, grid_extent, box_margin: the occupancy grid and the target box padding (m).
    """

    pairs: tuple = PAPER_PAIRS + SMALL_PART_PAIRS
    episodes: int = 30
    views: int = 48
    protocol: str = "paper"
    noise: float = 1.0
    seed: int = 0
    checkpoint: str | None = None
    oracle: bool = False
    image_scale: float = 0.4
    proposals: str = "network"
    proposal_checkpoint: str | None = None
    proposal_count: int = 128
    proposal_batch: int = 1
    calibrate: bool = True
    judge: str = "mesh"
    hidden_draws: int = 16
    candidates: int = 128
    both_contacts: bool = False
    pool_contacts: int = 6000
    fixed_grasps: int = 32
    truth_grasps: int = 64
    match_radius: float = 0.02
    cloud_points: int = 2048
    obstacle_points: int = 4096
    grid_size: int = 40
    grid_extent: float = 0.4
    box_margin: float = 0.03

    @staticmethod
    def quick(**kw) -> BuildSettings:
        """The `--quick` variant: 2 episodes per pair, 12 views, 240x180 images."""
        return BuildSettings(**{"episodes": 2, "views": 12, "image_scale": 0.375, **kw})


def parse_pairs(text: str) -> tuple:
    """'paper' / 'small' / 'all' or 'class:task,class:task' -> checked pairs; ValueError naming
    the bad one."""
    if text in PAIR_SETS:
        return PAIR_SETS[text]
    pairs = tuple(p.strip() for p in text.split(",") if p.strip())
    if not pairs:
        raise ValueError(f"--pairs: expected class:task[,class:task...] or one of "
                         f"{sorted(PAIR_SETS)}, got {text!r}")
    for p in pairs:
        if p.count(":") != 1:
            raise ValueError(f"--pairs: {p!r} is not class:task")
        world_episode.check_pair(*p.split(":"))
    return pairs


def check_settings(s: BuildSettings) -> None:
    """ValueError naming the first setting out of range (by its CLI argument where it has one)
    or a bad pair."""
    check_range("--episodes", s.episodes, 1, MAX_EPISODES, integer=True)
    # a policy needs a view besides the initial
    check_range("--views", s.views, 2, MAX_VIEWS, integer=True)
    check_range("--seed", s.seed, 0, MAX_SEED, integer=True)
    check_range("--noise", s.noise, 0)
    world_episode.check_protocol(s.protocol)
    if s.judge not in JUDGES:
        raise ValueError(f"--judge: expected one of {list(JUDGES)}, got {s.judge!r}")
    if s.proposals not in outcomes.HEADLINES:
        raise ValueError(f"--proposals: expected one of {list(outcomes.HEADLINES)}, got "
                         f"{s.proposals!r}")
    for name in ("candidates", "pool_contacts", "cloud_points", "obstacle_points", "grid_size",
                 "proposal_count", "proposal_batch", "hidden_draws"):
        check_range(f"BuildSettings.{name}", getattr(s, name), 1, integer=True)
    check_range("BuildSettings.fixed_grasps", s.fixed_grasps, 0, integer=True)
    check_range("BuildSettings.truth_grasps", s.truth_grasps, 1, integer=True)
    check_range("BuildSettings.match_radius", s.match_radius, 0, low_open=True)
    for name in ("image_scale", "grid_extent"):
        check_range(f"BuildSettings.{name}", getattr(s, name), 0, low_open=True)
    check_range("BuildSettings.box_margin", s.box_margin, 0)
    for p in s.pairs:
        world_episode.check_pair(*p.split(":"))
    twice = sorted({p for p in s.pairs if s.pairs.count(p) > 1})
    if twice:
        raise ValueError(f"--pairs: {twice[0]} is listed twice")
