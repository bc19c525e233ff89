"""The simulated gripper's geometry against jaxgrasp.gripper and the analytic probe segments."""

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

import trimesh  # noqa: E402

from jaxgrasp import gripper as taskgrasp  # noqa: E402
from jaxgrasp.sim import execution, gripper, objects  # noqa: E402
from jaxgrasp.world import grasps  # noqa: E402
from jaxgrasp.world.shapes import PartMesh  # noqa: E402


def _inside(points, box, tol=1e-9):
    centre, half = box
    return (np.abs(points - centre) <= half + tol).all(-1)


def test_boxes_match_control_points_and_opening():
    cp = taskgrasp.CONTROL_POINTS.astype(np.float64)
    wrist, palm, lbase, ltip = cp[0], cp[1], cp[2], cp[3]
    for side in ("finger_left", "finger_right"):
        centre, half = gripper.BOXES[side]
        # Fingers run from the palm's front (the bases' x) to the tips' x.
        np.testing.assert_allclose([centre[0] - half[0], centre[0] + half[0]], [lbase[0], ltip[0]])
    left, right = gripper.BOXES["finger_left"], gripper.BOXES["finger_right"]
    opening = (left[0][1] - left[1][1]) - (right[0][1] + right[1][1])
    assert opening == pytest.approx(taskgrasp.MAX_OPENING)
    p_centre, p_half = gripper.BOXES["palm"]
    assert p_centre[0] + p_half[0] == pytest.approx(palm[0])           # palm face at x = -0.03
    w_centre, w_half = gripper.BOXES["wrist"]
    assert w_centre[0] - w_half[0] == pytest.approx(wrist[0])          # wrist reaches x = -0.10
    # The grasp centre (origin) is midway between the palm and the fingertips.
    assert (palm[0] + ltip[0]) / 2 == pytest.approx(taskgrasp.CENTRE[0])


def test_probe_segments_lie_on_the_open_gripper():
    """Every probe start (the open fingers, palm and wrist) is on or inside a collision box, and
    the palm and wrist segments lie in their boxes end to end."""
    segs = grasps.probe_segments(np.array([0.0, 0.03, 0.08]))           # [G, S, 2, 3]
    boxes = list(gripper.BOXES.values())
    starts = segs[:, :, 0].reshape(-1, 3)
    assert np.any([_inside(starts, b) for b in boxes], axis=0).all()
    fixed = segs[:, -3:].reshape(-1, 3)                                   # palm x2, wrist
    assert (_inside(fixed, gripper.BOXES["palm"]) | _inside(fixed, gripper.BOXES["wrist"])).all()


def test_compiled_geoms_follow_the_boxes_and_the_travel():
    box = trimesh.creation.box([0.02, 0.02, 0.02])
    box.apply_translation([1.0, 0, 0.01])                                 # out of the way
    obj = PartMesh(box, np.zeros(len(box.faces), np.int32), ("body",), "box")
    scene = execution.build_scene(objects.sim_object(obj))
    m = scene.model
    d = mujoco.MjData(m)
    hand = m.jnt_qposadr[m.joint("hand").id]
    d.qpos[hand:hand + 7] = [0, 0, 0.5, 1, 0, 0, 0]
    for travel in (0.0, 0.015):
        d.qpos[m.jnt_qposadr[m.joint("left").id]] = travel
        d.qpos[m.jnt_qposadr[m.joint("right").id]] = travel
        mujoco.mj_forward(m, d)
        for name, (centre, half) in gripper.BOXES.items():
            g = m.geom(name).id
            shift = {"finger_left": -travel, "finger_right": travel}.get(name, 0.0)
            np.testing.assert_allclose(d.geom_xpos[g], centre + [0, shift, 0.5], atol=1e-9)
            np.testing.assert_allclose(m.geom_size[g], half, atol=1e-12)
    assert m.actuator_forcerange[0, 1] == pytest.approx(2 * gripper.GRIP_FORCE)


@pytest.mark.parametrize("bad, match", [
    (np.diag([2.0, 1, 1, 1]), "not a rigid transform"),
    (np.diag([-1.0, 1, 1, 1]), "det R"),
    (np.full((4, 4), np.nan), "NaN"),
    (np.eye(3), r"shape \[G, 4, 4\]"),
])
def test_bad_poses(bad, match):
    with pytest.raises(ValueError, match="poses: .*" + match):
        gripper.check_poses(bad)


def test_bad_widths():
    with pytest.raises(ValueError, match=r"widths: .*\[0, 0.08\].*0.09"):
        gripper.check_widths([0.05, 0.09], 2)
    with pytest.raises(ValueError, match="widths: expected finite"):
        gripper.check_widths([np.nan], 1)
