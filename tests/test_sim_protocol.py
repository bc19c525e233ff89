"""The protocol's schedule and its slip measure against direct computations."""

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from scipy.spatial.transform import Rotation  # noqa: E402

from jaxgrasp.sim import protocol  # noqa: E402


def test_schedule_phases():
    p = protocol.Protocol()
    dt, mass = 0.002, 0.5
    close, total = p.steps(dt)
    assert (close, total) == (100, 600)
    target, lift, force = p.schedule(dt, np.array([0.0, 0.02]), 0.05, mass)
    assert target.shape == (2, total) and lift.shape == (total,) and force.shape == (total, 3)
    ramp = int(round(p.close_ramp_s / dt))
    np.testing.assert_allclose(target[:, ramp:], 0.05)
    np.testing.assert_allclose(target[:, 0], [0.0, 0.02])
    # The hand stays at the pose while closing, then rises 10 cm and stays there.
    assert (lift[:close + 1] == 0).all()
    end_lift = close + int(round(p.lift_s / dt))
    np.testing.assert_allclose(lift[end_lift:], p.lift_height)
    assert (np.diff(lift) >= 0).all()
    weight = mass * protocol.GRAVITY
    # Weightless until closed (the support ramps out at the end of closing) ...
    support = force[:close - int(round(p.release_s / dt)) + 1]
    np.testing.assert_allclose(support, np.broadcast_to([0, 0, weight], support.shape))
    assert (force[close:end_lift] == 0).all()
    # ... then one tug of the object's weight along each of the six directions in turn.
    tugs = force[end_lift + int(round(p.hold_s / dt)):]
    per = int(round(p.tug_s / dt))
    for k, d in enumerate(protocol.TUG_DIRECTIONS):
        window = tugs[k * per:(k + 1) * per]
        np.testing.assert_allclose(window.max(0) - window.min(0), np.abs(d) * weight, atol=1e-9)
        np.testing.assert_allclose(window[per // 2], d * weight, atol=1e-9)


def test_quaternions_match_mujoco():
    rot = Rotation.random(20, random_state=0).as_matrix()
    quat = protocol.matrix_to_quat(rot)
    for r, q in zip(rot, quat):
        ref = np.zeros(4)
        mujoco.mju_mat2Quat(ref, r.reshape(-1))
        np.testing.assert_allclose(q, ref * np.sign(ref[0]), atol=1e-9)
    np.testing.assert_allclose(protocol.quat_to_matrix(quat), rot, atol=1e-9)


def _pose(rot, pos):
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rot, pos
    return m


def test_slip_is_the_motion_relative_to_the_hand():
    rng = np.random.default_rng(0)
    g = 6
    hand0 = [_pose(Rotation.random(random_state=i).as_matrix(), rng.normal(size=3))
             for i in range(g)]
    obj0 = [_pose(Rotation.random(random_state=10 + i).as_matrix(), rng.normal(size=3))
            for i in range(g)]
    # The whole grasp moves rigidly, then the object turns by a known angle about the grasp
    # centre (the hand's origin) and slides by a known offset in the hand frame.
    angle = np.linspace(0.0, 0.5, g)
    offset = rng.normal(size=(g, 3)) * 0.01
    hand1, obj1 = [], []
    for i in range(g):
        carry = _pose(Rotation.random(random_state=20 + i).as_matrix(), rng.normal(size=3))
        turn = _pose(Rotation.from_rotvec(angle[i] * np.array([0, 1.0, 0])).as_matrix(),
                     offset[i])
        h = carry @ hand0[i]
        hand1.append(h)
        obj1.append(h @ turn @ np.linalg.inv(hand0[i]) @ obj0[i])

    def stack(poses):
        pos = np.array([p[:3, 3] for p in poses])
        quat = protocol.matrix_to_quat(np.array([p[:3, :3] for p in poses]))
        return pos, quat

    hp = np.stack([stack(hand0)[0], stack(hand1)[0]], 1)
    hq = np.stack([stack(hand0)[1], stack(hand1)[1]], 1)
    op = np.stack([stack(obj0)[0], stack(obj1)[0]], 1)
    oq = np.stack([stack(obj0)[1], stack(obj1)[1]], 1)
    slide, turned = protocol.slip(hp, hq, op, oq, 0, 1)
    np.testing.assert_allclose(slide, np.linalg.norm(offset, axis=1), atol=1e-9)
    np.testing.assert_allclose(turned, angle, atol=1e-6)
