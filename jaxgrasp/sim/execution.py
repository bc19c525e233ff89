"""Executing grasps: one MuJoCo model per object, grasps batched through `mujoco.rollout`.

    obj, sim = objects.world_object("mug", 0)
    scene = build_scene(sim)                               # compiled once per object and physics
    out = execute(scene, pool.poses, allowed=("handle",))  # Outcomes, one entry per grasp

Each grasp is an independent open-loop rollout from its own initial state (a zero solver warm
start included), so the outcomes are bitwise the same for any number of threads and in any
process. The scene is the object on a table plane and the free-floating gripper of
`jaxgrasp.sim.gripper`; options: elliptic friction cones, `impratio`, the implicit-fast
integrator.
"""

from __future__ import annotations

import dataclasses
import os

import mujoco
import numpy as np
from mujoco import rollout

# Module imports, not `from jaxgrasp.sim import ...`: the package re-exports this module.
import jaxgrasp.sim.gripper as gripper
import jaxgrasp.sim.objects as objects
import jaxgrasp.sim.protocol as proto

__all__ = ["GRIPPER_BOXES", "Outcomes", "Scene", "build_scene", "execute"]

#: The gripper's collision boxes, in the order of `Outcomes.collider`.
GRIPPER_BOXES = ("finger_left", "finger_right", "palm", "wrist")

_CONTROL = (mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_XFRC_APPLIED
            | mujoco.mjtState.mjSTATE_MOCAP_POS | mujoco.mjtState.mjSTATE_MOCAP_QUAT)
_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS
#: What the open hand penetrates (`_hand_penetration`).
_OBJECT, _TABLE, _OBSTACLE = range(3)


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """A compiled object-and-gripper model.

    Attributes:
      model: the MjModel.
      sim: the `SimObject` it holds.
      physics: the `jaxgrasp.sim.protocol.Physics` it was built with.
      xml: its MJCF.
      geom_part: [ngeom] int32 part of each geom (-1 for geoms that are no object piece).
      finger_geoms: (left, right) geom ids.
      gripper_geoms: [4] geom ids of `GRIPPER_BOXES`.
      table_geom: the table plane's geom id.
      obstacle_geoms: [O] geom ids of the static obstacles (`build_scene`'s `obstacles`).
    """

    model: mujoco.MjModel
    sim: objects.SimObject
    physics: proto.Physics
    xml: str
    geom_part: np.ndarray
    finger_geoms: tuple
    gripper_geoms: np.ndarray
    table_geom: int
    obstacle_geoms: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, int))
    # What every `execute` on the scene reuses (state layouts, MjData): see `_scratch`.
    _scratch: dict = dataclasses.field(default_factory=dict, repr=False)


@dataclasses.dataclass(frozen=True)
class Outcomes:
    """What happened to G grasps.

    Attributes:
      outcome: [G] int8, `proto.HELD`, `SLIPPED`, `DROPPED`, `COLLISION` or `UNSTABLE`.
      success: [G] bool, outcome == HELD.
      task_success: [G] bool, success and every finger contact on an allowed part.
      penetration: [G] float32, the open hand's deepest penetration at the pose (m).
      collider: [G] int8, the gripper box of that penetration, an index into `GRIPPER_BOXES`
        (-1 where nothing touches).
      collider_table: [G] bool, that penetration is into the table (not the object).
      collider_obstacle: [G] bool, that penetration is into a static obstacle.
      slip: [G] float32, sliding at the grasp centre relative to the hand after closing (m; NaN
        when not simulated).
      slip_angle: [G] float32, rotation relative to the hand after closing (rad; NaN likewise).
      force: [G] float32, sum of the fingers' normal forces on the object at the end (N).
      finger_contact: [G, 2] bool, (left, right) finger touches the object at the end.
      touched_parts: [G] int32 bitmask of the parts the fingers touch at the end (bit p = part p).
    """

    outcome: np.ndarray
    success: np.ndarray
    task_success: np.ndarray
    penetration: np.ndarray
    collider: np.ndarray
    collider_table: np.ndarray
    collider_obstacle: np.ndarray
    slip: np.ndarray
    slip_angle: np.ndarray
    force: np.ndarray
    finger_contact: np.ndarray
    touched_parts: np.ndarray

    def counts(self) -> dict:
        """Outcome name -> number of grasps."""
        return {n: int((self.outcome == i).sum()) for i, n in enumerate(proto.OUTCOME_NAMES)}


def build_scene(sim: objects.SimObject, physics: proto.Physics = proto.Physics(),
                obstacles=()) -> Scene:
    """Compiles the scene of `sim` under `physics`.

    Args:
      obstacles: static convex pieces [V, 3] in the object's frame, fixed to the table (the
        occluders of a cluttered scene: `objects.placed_pieces`); the hand that starts inside
        one by more than the protocol's `max_penetration` is a collision, as with the object.
    """
    if not isinstance(sim, objects.SimObject):
        raise ValueError(f"sim: expected a SimObject, got {type(sim).__name__}")
    obstacles = tuple(obstacles)
    for field, low, high in (("timestep", 0.0, 0.01), ("friction", 0.0, 10.0),
                             ("torsional", -1e-12, 1.0), ("impratio", 1.0 - 1e-12, 1e3),
                             ("contact_timeconst", 0.0, 1.0)):
        value = getattr(physics, field)
        if not (np.isfinite(value) and low < value <= high):
            raise ValueError(f"physics.{field}: expected a value in ({max(low, 0):g}, {high:g}], "
                             f"got {value}")
    assets, body = objects.object_xml(sim, physics.friction, physics.torsional)
    hand, blocks = gripper.gripper_xml(physics.friction, physics.torsional)
    obstacle_assets, obstacle_geoms = objects.obstacle_xml(obstacles, physics.friction,
                                                           physics.torsional)
    xml = (
        '<mujoco model="grasp"><compiler angle="radian" inertiafromgeom="false"/>'
        f'<option timestep="{physics.timestep:g}" cone="elliptic" impratio="{physics.impratio:g}"'
        ' integrator="implicitfast"/>'
        f'<default><geom solref="{physics.contact_timeconst:g} 1"/></default>'
        f'<asset>{assets}{obstacle_assets}</asset><worldbody>'
        f'<geom name="table" type="plane" size="2 2 0.1" pos="0 0 {physics.table_z:.9g}"'
        f' contype="1" conaffinity="1" friction="{physics.friction:g} 0.005 0.0001"/>'
        f'{obstacle_geoms}{body}{hand}</worldbody>{blocks}</mujoco>')
    model = mujoco.MjModel.from_xml_string(xml)
    obj_body = model.body("object").id
    geom_part = np.full(model.ngeom, -1, np.int32)
    first = model.body_geomadr[obj_body]
    geom_part[first:first + len(sim.pieces)] = sim.piece_part
    fingers = (model.geom("finger_left").id, model.geom("finger_right").id)
    grip = np.array([model.geom(name).id for name in GRIPPER_BOXES])
    blocking = np.array([model.geom(f"obstacle{k}").id for k in range(len(obstacles))], int)
    return Scene(model, sim, physics, xml, geom_part, fingers, grip, model.geom("table").id,
                 blocking)


def _datas(scene: Scene, count: int) -> list:
    """`count` MjData of the scene's model, made once per scene and reused: each rollout starts
    from a full state and a zero warm start, and `_final_contacts` resets its own, so what an
    earlier call left in them changes nothing."""
    datas = scene._scratch.setdefault("datas", [])
    datas.extend(mujoco.MjData(scene.model) for _ in range(count - len(datas)))
    return datas[:count]


def _layout(scene: Scene, spec: int, fields) -> dict:
    """`_indices` of the scene's model, computed once per scene, spec and fields."""
    key = ("layout", int(spec), tuple(fields))
    if key not in scene._scratch:
        scene._scratch[key] = _indices(scene.model, spec, fields)
    return scene._scratch[key]


def _indices(model: mujoco.MjModel, spec: int, fields) -> dict:
    """Where each named MjData field lands in a state vector of `spec`: name -> index array."""
    out = {}
    data = mujoco.MjData(model)
    for name in fields:
        mujoco.mj_resetData(model, data)
        size = 1 if name == "time" else getattr(data, name).size
        # Markers no default value takes (quaternions hold 1, everything else 0).
        marker = 1000.5 + np.arange(size)
        if name == "time":
            data.time = marker[0]
            shape = (1,)
        else:
            shape = getattr(data, name).shape
            getattr(data, name)[...] = marker.reshape(shape)
        vec = np.zeros(mujoco.mj_stateSize(model, spec))
        mujoco.mj_getState(model, data, vec, spec)
        index = np.array([np.flatnonzero(vec == m)[0] for m in marker], np.int64)
        out[name] = index.reshape(shape)
    return out


def execute(scene: Scene, poses, widths=None, *, allowed=(),
            protocol: proto.Protocol = proto.Protocol(), threads: int | None = None,
            chunk: int = 128) -> Outcomes:
    """Executes G grasps on the scene's object (resting in its frame, table at `table_z`).

    Args:
      scene: from `build_scene`.
      poses: [G, 4, 4] gripper-to-object rigid transforms (gripper frame of `jaxgrasp.gripper`).
      widths: [G] pre-grasp openings in [0, 0.08] m; None opens fully (0.08 m), which is what
        the analytic collision test of `jaxgrasp.world.grasps` assumes.
      allowed: the task's allowed part names (or indices); empty makes every task_success False.
      protocol: timing and thresholds.
      threads: rollout threads (default: the CPU count); the outcomes do not depend on it.
      chunk: grasps per rollout call (bounds the memory of the state trajectories).

    Raises:
      ValueError: naming the argument, for a pose that is not a finite rigid transform, a width
        outside the opening, or an unknown part.
    """
    poses = gripper.check_poses(poses)
    g = len(poses)
    widths = np.full(g, gripper.MAX_OPENING) if widths is None else gripper.check_widths(widths, g)
    allowed_mask = _part_mask(allowed, scene.sim.part_names)
    threads = (os.cpu_count() or 1) if threads is None else int(threads)
    if threads < 1:
        raise ValueError(f"threads: expected >= 1, got {threads}")

    travel = gripper.opening_travel(widths)
    quat = proto.matrix_to_quat(poses[:, :3, :3])
    datas = _datas(scene, threads + 1)
    datas, final = datas[:threads], datas[threads]
    initial, penetration, collider, into = _start_states(scene, final, poses, quat, travel)
    outcome = np.full(g, proto.COLLISION, np.int8)
    slip = np.full(g, np.nan)
    slip_angle = np.full(g, np.nan)
    force = np.zeros(g)
    finger_contact = np.zeros((g, 2), bool)
    touched = np.zeros(g, np.int32)
    run = np.flatnonzero(penetration <= protocol.max_penetration)
    for start in range(0, len(run), chunk):
        idx = run[start:start + chunk]
        control = _controls(scene, protocol, poses[idx], quat[idx], travel[idx])
        states, _ = rollout.rollout(scene.model, datas, initial[idx], control,
                                    control_spec=_CONTROL,
                                    initial_warmstart=np.zeros((len(idx), scene.model.nv)))
        unstable, s, a = _trajectories(scene, protocol, states, control)
        for j, i in enumerate(idx):
            if unstable[j]:
                outcome[i] = proto.UNSTABLE
                continue
            finger_contact[i], touched[i], force[i] = _final_contacts(scene, final,
                                                                      states[j, -1],
                                                                      control[j, -1])
            slip[i], slip_angle[i] = s[j], a[j]
            if not finger_contact[i].all():
                outcome[i] = proto.DROPPED
            elif s[j] > protocol.max_slip or a[j] > protocol.max_slip_angle:
                outcome[i] = proto.SLIPPED
            else:
                outcome[i] = proto.HELD
    success = outcome == proto.HELD
    on_allowed = (touched & ~allowed_mask) == 0
    return Outcomes(outcome, success, success & on_allowed & (allowed_mask != 0),
                    penetration.astype(np.float32), collider, into == _TABLE,
                    into == _OBSTACLE, slip.astype(np.float32),
                    slip_angle.astype(np.float32), force.astype(np.float32), finger_contact,
                    touched)


def _qpos_address(model: mujoco.MjModel) -> dict:
    return {n: model.jnt_qposadr[model.joint(n).id] for n in ("hand", "left", "right", "object")}


def _start_states(scene: Scene, data: mujoco.MjData, poses, quat, travel):
    """The open hand at each pose: full physics states [G, S] and the hand's penetration [G]
    (m), its box [G] int8 and what it penetrates [G] int8 (`_hand_penetration`)."""
    model = scene.model
    qadr = _qpos_address(model)
    g = len(poses)
    initial = np.zeros((g, mujoco.mj_stateSize(model, _STATE)))
    penetration, collider, table = np.zeros(g), np.full(g, -1, np.int8), np.zeros(g, np.int8)
    for i in range(g):
        mujoco.mj_resetData(model, data)
        data.qpos[qadr["hand"]:qadr["hand"] + 7] = np.r_[poses[i, :3, 3], quat[i]]
        data.qpos[qadr["left"]] = data.qpos[qadr["right"]] = travel[i]
        data.mocap_pos[0], data.mocap_quat[0] = poses[i, :3, 3], quat[i]
        mujoco.mj_forward(model, data)
        penetration[i], collider[i], table[i] = _hand_penetration(scene, data)
        mujoco.mj_getState(model, data, initial[i], _STATE)
    return initial, penetration, collider, table


def _controls(scene: Scene, protocol: proto.Protocol, poses, quat, travel) -> np.ndarray:
    """The open-loop inputs [B, T, C] of B grasps (servo target, mocap pose, tug on the object)."""
    model = scene.model
    target, lift, tug = protocol.schedule(scene.physics.timestep, travel,
                                          gripper.CLOSED_TARGET, scene.sim.mass)
    layout = _layout(scene, _CONTROL, ("ctrl", "xfrc_applied", "mocap_pos", "mocap_quat"))
    control = np.zeros((len(poses), len(lift), mujoco.mj_stateSize(model, _CONTROL)))
    control[:, :, layout["ctrl"][0]] = target
    control[:, :, layout["mocap_pos"][0]] = poses[:, None, :3, 3] + lift[None, :, None] * \
        np.array([0.0, 0.0, 1.0])
    control[:, :, layout["mocap_quat"][0]] = quat[:, None]
    control[:, :, layout["xfrc_applied"][model.body("object").id, :3]] = tug[None]
    return control


def _trajectories(scene: Scene, protocol: proto.Protocol, states, control):
    """From state trajectories [B, T, S]: unstable [B] bool, slip [B] (m), slip angle [B] (rad).

    Unstable: a non-finite state, a reset (MuJoCo restarts the clock), the object faster than
    `protocol.max_speed`, or the hand 5 cm from its mocap target."""
    model, dt = scene.model, scene.physics.timestep
    index = _layout(scene, _STATE, ("time", "qpos", "qvel"))
    layout = _layout(scene, _CONTROL, ("mocap_pos",))
    qadr = _qpos_address(model)
    qpos = states[..., index["qpos"]]
    hand = qpos[..., qadr["hand"]:qadr["hand"] + 7]
    obj = qpos[..., qadr["object"]:qadr["object"] + 7]
    time = states[..., index["time"][0]]
    dof = model.jnt_dofadr[model.joint("object").id]
    speed = np.linalg.norm(states[..., index["qvel"][dof:dof + 3]], axis=-1)
    torn = np.linalg.norm(hand[..., :3] - control[..., layout["mocap_pos"][0]], axis=-1)
    unstable = (~np.isfinite(states).all((1, 2))
                | (np.abs(np.diff(time, axis=1) - dt) > 1e-9).any(1)
                | (np.nan_to_num(speed, nan=np.inf) > protocol.max_speed).any(1)
                | (np.nan_to_num(torn, nan=np.inf) > 0.05).any(1))
    close, total = protocol.steps(dt)
    s, a = proto.slip(hand[..., :3], hand[..., 3:], obj[..., :3], obj[..., 3:], close - 1,
                      total - 1)
    return unstable, s, a


def _final_contacts(scene: Scene, data: mujoco.MjData, state, control):
    """`_finger_contacts` at a final state [S] under its last inputs [C], computed in `data`
    (reset first, so it is as a fresh MjData)."""
    mujoco.mj_resetData(scene.model, data)
    mujoco.mj_setState(scene.model, data, state, _STATE)
    mujoco.mj_setState(scene.model, data, control, _CONTROL)
    mujoco.mj_forward(scene.model, data)
    return _finger_contacts(scene, data)


def _part_mask(allowed, part_names) -> int:
    mask = 0
    for p in allowed:
        if isinstance(p, str):
            if p not in part_names:
                raise ValueError(f"allowed: unknown part {p!r}; parts: {list(part_names)}")
            p = part_names.index(p)
        elif not 0 <= int(p) < len(part_names):
            raise ValueError(f"allowed: part index {p} outside [0, {len(part_names)})")
        mask |= 1 << int(p)
    return mask


def _hand_penetration(scene: Scene, data: mujoco.MjData):
    """(deepest penetration (m) of a gripper box into the object, the table or an obstacle, 0
    if none; that box's index in `GRIPPER_BOXES`, -1 if none; what it penetrates: `_OBJECT`,
    `_TABLE` or `_OBSTACLE`)."""
    n = data.ncon
    geom = data.contact.geom[:n]
    box = np.full(n, -1)
    for k, gid in enumerate(scene.gripper_geoms):
        box[(geom == gid).any(1)] = k
    if not (box >= 0).any():
        return 0.0, -1, _OBJECT
    depth = np.where(box >= 0, -data.contact.dist[:n], -np.inf)
    worst = int(np.argmax(depth))
    into = _TABLE if (geom[worst] == scene.table_geom).any() else \
        _OBSTACLE if np.isin(geom[worst], scene.obstacle_geoms).any() else _OBJECT
    return float(max(0.0, depth[worst])), int(box[worst]), into


def _finger_contacts(scene: Scene, data: mujoco.MjData):
    """((left, right) touch the object [2] bool, touched-part bitmask, sum of normal forces)."""
    n = data.ncon
    touch = np.zeros(2, bool)
    if n == 0:
        return touch, 0, 0.0
    geom = data.contact.geom[:n]
    part = np.maximum(scene.geom_part[geom[:, 0]], scene.geom_part[geom[:, 1]])
    address = data.contact.efc_address[:n]
    normal = np.where(address >= 0, data.efc_force[np.maximum(address, 0)], 0.0)
    mask, force = 0, 0.0
    for side, finger in enumerate(scene.finger_geoms):
        mine = (geom == finger).any(1) & (part >= 0)
        touch[side] = mine.any()
        for p in np.unique(part[mine]):
            mask |= 1 << int(p)
        force += float(normal[mine].sum())
    return touch, mask, force
