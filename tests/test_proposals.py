"""The grasp-proposal network's pure parts against NumPy rebuilds: the pose builder, the heads'
orthonormalisation, Contact-GraspNet's selection, and `propose_grasps` end to end on a tiny
random model (poses rebuilt from its heads), with its bad-input errors and one compile."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from np_reference import np_fps

from jaxgrasp import gripper
from jaxgrasp.models import proposing
from jaxgrasp.models.proposer import (
    CONTACT_DEPTH,
    ProposalNet,
    grasp_poses,
    orthonormal_heads,
    proposal_tiny_config,
)


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def np_pose(c, b, a, w, d=CONTACT_DEPTH):
    """The builder's definition, written out: columns approach, -baseline, their cross product."""
    pose = np.eye(4)
    y = -b
    pose[:3, 0], pose[:3, 1], pose[:3, 2] = a, y, np.cross(a, y)
    pose[:3, 3] = c + w / 2 * b - d * a
    return pose


def random_heads(n, seed):
    rng = np.random.default_rng(seed)
    b = _unit(rng.normal(size=(n, 3)))
    a = rng.normal(size=(n, 3))
    a = _unit(a - np.sum(a * b, -1, keepdims=True) * b)
    c = rng.normal(size=(n, 3)) * 0.1
    w = rng.uniform(0.0, 0.08, n)
    return c, b, a, w


def test_grasp_poses_match_numpy_and_put_contacts_on_the_fingers():
    c, b, a, w = random_heads(50, 0)
    got = np.asarray(grasp_poses(*(jnp.asarray(x, jnp.float32) for x in (c, b, a, w))), np.float64)
    ref = np.stack([np_pose(*args) for args in zip(c, b, a, w)])
    np.testing.assert_allclose(got, ref, atol=2e-6)
    rot = got[:, :3, :3]
    np.testing.assert_allclose(rot @ rot.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rot.shape),
                               atol=1e-5)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-5)
    # In the gripper frame the contact sits on the +y finger at the contact depth, the other
    # contact (contact + width * baseline) on the -y finger.
    inv = np.linalg.inv(got)
    local = lambda p: np.einsum("gij,gj->gi", inv,
                                np.concatenate([p, np.ones((len(p), 1))], 1))[:, :3]
    np.testing.assert_allclose(local(c),
                               np.stack([np.full(50, CONTACT_DEPTH), w / 2, np.zeros(50)], 1),
                               atol=2e-6)
    np.testing.assert_allclose(local(c + w[:, None] * b),
                               np.stack([np.full(50, CONTACT_DEPTH), -w / 2, np.zeros(50)], 1),
                               atol=2e-6)


def test_orthonormal_heads_gram_schmidt_and_degenerate_fallback():
    rng = np.random.default_rng(1)
    rb, ra = rng.normal(size=(20, 3)), rng.normal(size=(20, 3))
    ra[0] = 3.0 * rb[0]                      # parallel: no orthogonal part
    rb[1], ra[1] = [0.0, 0.0, 2.0], [0.0, 0.0, -1.0]   # vertical baseline, parallel approach
    b, a = (np.asarray(x) for x in orthonormal_heads(jnp.asarray(rb), jnp.asarray(ra)))
    ref_b = _unit(rb)
    np.testing.assert_allclose(b, ref_b, atol=1e-6)
    ref_a = _unit(ra[2:] - np.sum(ra[2:] * ref_b[2:], -1, keepdims=True) * ref_b[2:])
    np.testing.assert_allclose(a[2:], ref_a, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(a, axis=-1), 1.0, atol=1e-5)
    np.testing.assert_allclose(np.sum(a * b, -1), 0.0, atol=1e-5)


def np_select(points, scores, mask, count, min_score):
    """Contact-GraspNet's selection from its description: FPS over the confident contacts, the
    rest by descending score (ties: lower index), then all sorted by score."""
    above = mask & (scores >= min_score)
    k1 = min(int(above.sum()), count)
    chosen = list(np_fps(points, count, above)[:k1]) if k1 else []
    rest = [i for i in sorted(np.flatnonzero(mask), key=lambda i: (-scores[i], i))
            if i not in chosen]
    picked = (chosen + rest)[:count]
    return sorted(picked, key=lambda i: -scores[i])


@pytest.mark.parametrize("case", ["random", "ties", "none_above", "few_valid", "all_above"])
def test_select_proposals_matches_numpy(case):
    rng = np.random.default_rng(hash(case) % 2**32)
    s, count = 40, 12
    points = rng.normal(size=(s, 3)).astype(np.float32)
    scores = rng.random(s).astype(np.float32)
    mask = rng.random(s) < 0.8
    if case == "ties":
        scores = np.round(scores * 4) / 4
        points[5] = points[6]                 # a duplicate point
    if case == "none_above":
        scores *= 0.2
    if case == "few_valid":
        mask[:] = False
        mask[[3, 9, 17]] = True
    if case == "all_above":
        scores = 0.5 + scores / 2
    index, valid = (np.asarray(x) for x in proposing.select_proposals(
        jnp.asarray(points), jnp.asarray(scores), jnp.asarray(mask), count, 0.3))
    ref = np_select(points, scores, mask, count, 0.3)
    assert valid.sum() == len(ref)
    assert not valid[len(ref):].any()
    got = index[valid]
    assert sorted(got.tolist()) == sorted(ref)
    assert len(set(got.tolist())) == len(got)
    np.testing.assert_array_equal(scores[got], scores[np.array(ref, int)])   # same score order


@pytest.fixture(scope="module")
def tiny_model():
    config = proposal_tiny_config()
    model = ProposalNet(config)
    n = config.num_points
    # Eager, as train/proposal_train.py initialises this model (see tests/test_grasp_command.py).
    variables = model.init(jax.random.PRNGKey(0), jnp.zeros((1, n, 3)), jnp.ones((1, n), bool))
    return model, variables


def _object_cloud(n, seed, scale=1.0):
    rng = np.random.default_rng(seed)
    cloud = rng.normal(size=(n, 3)) * [0.04, 0.03, 0.05] + [0.1, -0.2, 0.05]
    return cloud.astype(np.float32) * scale


def test_propose_grasps_poses_are_rebuilt_from_the_heads(tiny_model):
    model, variables = tiny_model
    cloud = _object_cloud(500, 0)
    key = jax.random.PRNGKey(3)
    props = proposing.propose_grasps(model, variables, cloud, count=16, key=key, min_score=0.0)
    cut, cut_mask = proposing.cut_cloud(cloud, model.config.num_points, key)
    assert cut_mask.all() and len({tuple(p) for p in cut}) == len(cut)   # a subset, no repeats
    assert {tuple(p) for p in cut} <= {tuple(p) for p in cloud}
    out = jax.tree.map(lambda x: np.asarray(x[0], np.float64),
                       jax.jit(model.apply)(variables, cut[None], cut_mask[None]))
    heads = [np_pose(out.points[i], _unit(out.baseline[i]), out.approach[i], out.widths[i])
             for i in range(len(out.points))]
    free = np.array([not np_ruled_out(p, cut[cut_mask]) for p in heads])
    probs = 1 / (1 + np.exp(-out.logits)) * free
    ref = np_select(out.points, probs, out.mask.astype(bool), 16, 0.0)
    contacts = np.asarray(props.contacts)
    # each proposal's contact is one predicted point: find it, then rebuild its pose in NumPy
    got = [int(np.argmin(np.linalg.norm(out.points - c, axis=-1))) for c in contacts]
    assert sorted(got) == sorted(ref)
    bins = model.config.width_bins
    centres = (np.arange(bins) + 0.5) * model.config.max_width / bins
    for slot, i in enumerate(got):
        width = centres[np.argmax(out.width_logits[i])]
        np.testing.assert_allclose(np.asarray(props.widths[slot]), width, atol=1e-7)
        np.testing.assert_allclose(np.asarray(props.scores[slot]), probs[i], atol=1e-5)
        b, a = _unit(out.baseline[i]), out.approach[i]
        np.testing.assert_allclose(np.asarray(props.poses[slot]),
                                   np_pose(out.points[i], b, a, width), atol=1e-5)
    assert np.all(np.diff(np.asarray(props.scores)) <= 0)
    np.testing.assert_array_equal(np.asarray(props.mask), True)


class _Counted:
    """A proposal model whose `apply` counts the times it runs in Python: under `jit` that is
    once per trace, so the count is the number of compiles of the jitted call around it."""

    def __init__(self, model):
        self.model, self.config, self.traces = model, model.config, 0

    def apply(self, *args, **kwargs):
        self.traces += 1
        return self.model.apply(*args, **kwargs)


def test_propose_grasps_one_compile_for_every_cloud_size_and_vmaps(tiny_model):
    net, variables = tiny_model
    model = _Counted(net)  # a model no call has compiled for yet
    for n in (40, 128, 999):
        props = proposing.propose_grasps(model, variables, _object_cloud(n, n), count=8,
                                         key=jax.random.PRNGKey(n))
        assert props.mask.sum() == 8          # S = 32 predictions fill 8 slots at any size
        assert model.traces == 1              # the first cloud compiled it, no other did
    # the unchecked kernel under vmap equals one call per cloud
    clouds = np.stack([proposing.cut_cloud(_object_cloud(300, s), 128, jax.random.PRNGKey(s))[0]
                       for s in range(2)])
    masks = np.ones((2, 128), bool)

    def kernel(p, m):
        return proposing.propose_unchecked(net, variables, p, m, 8)

    batched = jax.jit(jax.vmap(kernel))(clouds, masks)
    one = jax.jit(kernel)
    for i in range(2):
        np.testing.assert_allclose(np.asarray(batched.poses[i]),
                                   np.asarray(one(clouds[i], masks[i]).poses), atol=1e-5)


def test_opening_widths_are_the_full_opening():
    got = np.asarray(proposing.opening_widths(np.array([0.0, 0.03, 0.08], np.float32)))
    np.testing.assert_array_equal(got, np.float32(gripper.MAX_OPENING))


def np_ruled_out(pose, points, table_z=None):
    """The observed-point check written out for one grasp, point by point, in float64."""
    inv = np.linalg.inv(pose)
    c, th = proposing.CLOUD_CLEARANCE, proposing.FINGER_THICKNESS
    half = proposing.EXECUTION_OPENING / 2
    hits = inside = 0
    for p in points:
        x, y, z = (inv @ np.append(p, 1.0))[:3]
        in_finger = (abs(x) <= 0.03 + c and abs(z) <= 0.01 + c
                     and half - c <= abs(y) <= half + th + c)
        in_palm = -0.04 - c <= x <= -0.03 + c and abs(y) <= half + th + c and abs(z) <= 0.01 + c
        in_wrist = -0.10 <= x < -0.04 and abs(y) <= 0.01 + c and abs(z) <= 0.01 + c
        hits += in_finger or in_palm or in_wrist
        inside += abs(x) <= 0.03 and abs(z) <= 0.01 and abs(y) < half - c
    out = hits > 0 or inside < proposing.MIN_POINTS_BETWEEN
    if table_z is not None:
        corners = [(sx * 0.03, sy * (half + th), sz * 0.01) for sx in (-1, 1) for sy in (-1, 1)
                   for sz in (-1, 1)] + [(-0.10, 0.0, 0.0)]
        out |= min((pose @ np.array([*q, 1.0]))[2] for q in corners) < table_z
    return out


def test_cloud_collisions_match_a_point_by_point_check():
    rng = np.random.default_rng(5)
    c, b, a, w = random_heads(40, 5)
    poses = np.asarray(grasp_poses(*(jnp.asarray(x, jnp.float32) for x in (c * 0.3, b, a, w))),
                       np.float64)
    points = rng.normal(size=(300, 3)) * 0.05
    # constructed cases: points between the fingers only (free), one more in a finger (ruled
    # out), two between (too few), a point on a finger's outer face plus the clearance (a tie
    # at the bound: ruled out, <= on both sides)
    eye = np.eye(4)
    between = np.array([[0.0, 0.0, 0.0], [0.01, 0.01, 0.0], [-0.01, -0.02, 0.005]])
    finger = np.array([[0.0, 0.045, 0.0]])
    edge = np.array([[0.0, 0.04 + 0.01 + proposing.CLOUD_CLEARANCE, 0.0]])
    cases = [(eye, between, False), (eye, np.concatenate([between, finger]), True),
             (eye, between[:2], True), (eye, np.concatenate([between, edge]), True)]
    for pose, pts, expected in cases:
        got = np.asarray(proposing.cloud_collisions(jnp.asarray(pose[None], jnp.float32),
                                                    jnp.asarray(pts, jnp.float32),
                                                    jnp.ones(len(pts), bool)))
        assert got[0] == expected == np_ruled_out(pose, pts)
    mask = rng.random(300) < 0.7
    for table_z in (None, 0.0):
        got = np.asarray(proposing.cloud_collisions(jnp.asarray(poses, jnp.float32),
                                                    jnp.asarray(points, jnp.float32),
                                                    jnp.asarray(mask), table_z))
        ref = np.array([np_ruled_out(p, points[mask], table_z) for p in poses])
        np.testing.assert_array_equal(got, ref)


@pytest.mark.parametrize("cloud, kwargs, message", [
    (np.zeros((0, 3), np.float32), {}, r"cloud: 0 valid points, too sparse"),
    (np.full((100, 3), np.nan, np.float32), {}, r"cloud: 100 of 100 points are NaN"),
    (_object_cloud(200, 1, scale=1000.0), {}, r"cloud: the cloud is .* m across.*millimetres"),
    (_object_cloud(10, 1), {}, r"cloud: 10 valid points, too sparse"),
    (np.zeros((100, 2), np.float32), {}, r"cloud: expected shape \[\*, 3\]"),
    (_object_cloud(100, 1), {"count": 0}, r"count"),
    (_object_cloud(100, 1), {"count": 33}, r"count"),
    (_object_cloud(100, 1), {"mask": np.ones(99, bool)}, r"mask: expected shape \[100\]"),
    (_object_cloud(100, 1), {"mask": np.zeros(100, bool)}, r"cloud: 0 valid points"),
    (_object_cloud(100, 1), {"min_score": 2.0}, r"min_score"),
])
def test_propose_grasps_bad_input_names_the_argument(tiny_model, cloud, kwargs, message):
    model, variables = tiny_model
    with pytest.raises(ValueError, match=message):
        proposing.propose_grasps(model, variables, cloud, key=jax.random.PRNGKey(0),
                                 **{"count": 8, **kwargs})


def test_the_shipped_proposal_model_loads_and_proposes_on_the_world():
    from jaxgrasp.models import load_proposal_model
    from jaxgrasp.models.proposer import proposal_small_config
    from jaxgrasp.world import scene as world_scene
    from jaxgrasp.world import shapes

    net, variables, config = load_proposal_model()
    assert config == proposal_small_config()
    rng = np.random.default_rng(0)
    scene = world_scene.make_scene(shapes.make_object("cup", 12345), rng)
    view = world_scene.observe(scene, world_scene.candidate_poses(scene, 8)[3])
    cloud = view.points[view.object_index == 0]
    props = proposing.propose_grasps(net, variables, cloud, count=16, key=jax.random.PRNGKey(0),
                                     table_z=0.0)
    assert props.mask.all() and np.isfinite(np.asarray(props.poses)).all()
    # the proposals' contacts are observed points, and their poses rigid
    tree_d = np.min(np.linalg.norm(cloud[None] - np.asarray(props.contacts)[:, None], axis=-1),
                    axis=1)
    assert tree_d.max() < 1e-6
    rot = np.asarray(props.poses)[:, :3, :3].astype(np.float64)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-4)
