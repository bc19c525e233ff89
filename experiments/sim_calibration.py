"""Calibration of the analytic grasp labels against physics.

    python -m experiments.sim_calibration             # ~3 min on 2 cores
    python -m experiments.sim_calibration --classes mug --per-group 16 --settings ref

For each class (instance seed 0) three groups of grasps, `--per-group` of each drawn at random:

- valid: the pool's grasps (`grasps.mesh_candidates`: antipodal at friction 0.4, collision-free
  under the probe segments), as `proposals.make_pool` keeps them;
- collides: antipodal, but the probe segments meet the object or the table;
- slips: collision-free, but the closing line leaves a contact's friction cone (closing directions
  drawn within 60 deg of the inward normal, kept where `friction_cone_ok` fails).

Each group runs under each setting of `SETTINGS`: the reference (friction 1.0, torsional 0.005 m,
timestep 2 ms, density 1000 kg/m^3), then one change each: friction 0.5; timestep 1 ms; 4 ms;
torsional friction 0.02 m; density 400 kg/m^3. Prints and writes, under `--out`: per class and
group the share that holds (success) and the shares of each outcome; per setting, the share of
grasps whose success agrees with the reference setting; which gripper box a valid grasp that
physics calls a collision penetrates; the mesh judge (`jaxgrasp.world.judge`) on all three
groups against physics; and on the valid grasps, the task labels
(`grasps.task_labels`, +1 / -1) against physics' task success (held, every finger contact on an
allowed part), over every affording task.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import time

import mujoco
import numpy as np

from jaxgrasp import sim
from jaxgrasp.world import catalog, grasps, judge

#: name -> (physics, density kg/m^3); the first is the reference.
SETTINGS = {
    "ref": (sim.Physics(), sim.DENSITY),
    "friction_0.5": (sim.Physics(friction=0.5), sim.DENSITY),
    "dt_1ms": (sim.Physics(timestep=0.001), sim.DENSITY),
    "dt_4ms": (sim.Physics(timestep=0.004), sim.DENSITY),
    "torsional_0.02": (sim.Physics(torsional=0.02), sim.DENSITY),
    "density_400": (sim.Physics(), 400.0),
}
GROUPS = ("valid", "collides", "slips")


def grasp_groups(obj, rng, contacts: int, per_group: int):
    """{group: (poses [K, 4, 4], contact parts [K, 2], centre parts [K], widths [K])}."""
    pair_contacts, poses, pair, ok = grasps.mesh_candidates(
        obj, contacts, rng, 4, grasps.FRICTION, 0.0, None)
    p1, n1, _, _ = obj.sample_surface(contacts, rng)
    perp = rng.normal(size=p1.shape)
    perp -= n1 * np.sum(perp * n1, -1, keepdims=True)
    perp /= np.linalg.norm(perp, axis=-1, keepdims=True)
    ang = np.deg2rad(60.0) * np.sqrt(rng.random(len(p1)))[:, None]
    d = -np.cos(ang) * n1 + np.sin(ang) * perp
    (p2, f2), _ = grasps.exit_points(obj, p1 - 1e-4 * n1, d, grasps.MAX_OPENING + 1e-4)
    hit = f2 >= 0
    con = np.stack([p1, p2], 1)[hit]
    nrm = np.stack([n1, obj.mesh.face_normals[np.maximum(f2, 0)]], 1)[hit]
    width = np.linalg.norm(con[:, 1] - con[:, 0], axis=-1)
    bad = ~grasps.friction_cone_ok(con, nrm) & (width > 1e-3) & (width <= grasps.MAX_OPENING)
    slip_poses, slip_pair = grasps.poses_from_contacts(con[bad], rng, 4)
    slip_ok = ~grasps.mesh_collisions(obj, slip_poses, width[bad][slip_pair], 0.0)
    sources = {
        "valid": (poses[ok], pair_contacts[pair[ok]]),
        "collides": (poses[~ok], pair_contacts[pair[~ok]]),
        "slips": (slip_poses[slip_ok], con[bad][slip_pair[slip_ok]]),
    }
    out = {}
    for name, (p, c) in sources.items():
        pick = rng.permutation(len(p))[:per_group]
        if not len(pick):
            out[name] = (p[:0], np.zeros((0, 2), np.int32), np.zeros(0, np.int32), np.zeros(0))
            continue
        parts = obj.nearest_part(c[pick].reshape(-1, 3)).reshape(-1, 2)
        out[name] = (p[pick], parts, obj.nearest_part(p[pick, :3, 3]),
                     np.linalg.norm(c[pick, 0] - c[pick, 1], axis=-1))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--classes", nargs="*", default=[c.name for c in catalog.CLASSES])
    ap.add_argument("--per-group", type=int, default=48)
    ap.add_argument("--contacts", type=int, default=1500)
    ap.add_argument("--settings", nargs="*", default=list(SETTINGS))
    ap.add_argument("--out", default="results/sim")
    args = ap.parse_args()

    load_before, start = os.getloadavg(), time.perf_counter()
    table, agreement, task_rows, decomposition = [], {s: [] for s in args.settings}, [], []
    colliders = {}                      # valid grasps that physics calls a collision: by box
    judged = []                         # the mesh judge against physics, per class
    for name in args.classes:
        obj, body = sim.world_object(name, 0)
        bodies = {d: body if d == sim.DENSITY else sim.world_object(name, 0, density=d)[1]
                  for d in {SETTINGS[s][1] for s in args.settings}}
        decomposition.append({"class": name, "pieces": len(body.pieces),
                              "methods": sorted(set(body.piece_method)),
                              "volume_error": round(body.volume_error, 5),
                              "mass_kg": round(body.mass, 4)})
        groups = grasp_groups(obj, np.random.default_rng(0), args.contacts, args.per_group)
        scenes = {s: sim.build_scene(bodies[SETTINGS[s][1]], SETTINGS[s][0])
                  for s in args.settings}
        cls = catalog.get_class(name)
        ref_success = {}
        for group in GROUPS:
            poses, cparts, centre, _ = groups[group]
            if not len(poses):
                continue
            results = {s: sim.execute(scenes[s], poses) for s in args.settings}
            ref_success[group] = results[args.settings[0]].success
            for s, out in results.items():
                row = {"class": name, "group": group, "setting": s, "n": len(poses),
                       "held": round(float(out.success.mean()), 3)}
                row.update({k: v / len(poses) for k, v in out.counts().items()})
                table.append(row)
                agreement[s].append(out.success == results[args.settings[0]].success)
            if group != "valid":
                continue
            ref = results[args.settings[0]]
            for i in np.flatnonzero(ref.outcome == sim.COLLISION):
                what = sim.execution.GRIPPER_BOXES[ref.collider[i]].split("_")[0]
                what += " in the table" if ref.collider_table[i] else " in the object"
                colliders[what] = colliders.get(what, 0) + 1
            gs = grasps.GraspSet(poses, np.zeros((len(poses), 2, 3)), np.zeros(len(poses)),
                                 cparts, centre)
            for task in catalog.TASKS:
                allowed = catalog.allowed_parts(name, task)
                if not allowed:
                    continue
                labels = grasps.task_labels(gs, cls.parts, allowed)
                mask = sum(1 << cls.parts.index(p) for p in allowed)
                task_ok = ref.success & ((ref.touched_parts & ~mask) == 0)
                for label in (1, -1):
                    sel = labels == label
                    task_rows.append({"class": name, "task": task, "label": label,
                                      "n": int(sel.sum()), "task_success": int(task_ok[sel].sum())})
        # The mesh judge (`jaxgrasp.world.judge`) on all three groups, each grasp judged at its
        # contact distance (as the pool is), against physics' success in the reference setting.
        every = [g for g in GROUPS if len(groups[g][0])]
        poses = np.concatenate([groups[g][0] for g in every])
        widths = np.clip(np.concatenate([groups[g][3] for g in every]), 1e-4, grasps.MAX_OPENING)
        held = np.concatenate([ref_success[g] for g in every])
        verdict = judge.judge_grasps(obj, poses, widths)
        judged.append({"class": name, "n": len(poses),
                       "valid": int(verdict.valid.sum()),
                       "valid_held": int((verdict.valid & held).sum()),
                       "invalid_held": int((~verdict.valid & held).sum())})
        print(f"{name}: done ({time.perf_counter() - start:.0f} s)", flush=True)

    ref = args.settings[0]
    lines = ["| class | group | n | held | " + " | ".join(f"held ({s})" for s in args.settings[1:])
             + " | collision | dropped | slipped | unstable |",
             "|" + " --- |" * (8 + len(args.settings) - 1)]
    for name in args.classes:
        for group in GROUPS:
            rows = {r["setting"]: r for r in table if r["class"] == name and r["group"] == group}
            if not rows:
                continue
            r = rows[ref]
            lines.append(f"| {name} | {group} | {r['n']} | {r['held']:.2f} | "
                         + " | ".join(f"{rows[s]['held']:.2f}" for s in args.settings[1:])
                         + f" | {r['collision']:.2f} | {r['dropped']:.2f} | {r['slipped']:.2f} |"
                           f" {r['unstable']:.2f} |")
    for group in GROUPS:
        rows = [r for r in table if r["group"] == group and r["setting"] == ref]
        n = sum(r["n"] for r in rows)
        held = sum(r["held"] * r["n"] for r in rows) / max(n, 1)
        coll = sum(r["collision"] * r["n"] for r in rows) / max(n, 1)
        lines.append(f"| all | {group} | {n} | {held:.2f} | | | | collision {coll:.2f} | | | |")
    agree = {s: round(float(np.concatenate(v).mean()), 4) for s, v in agreement.items()}
    lines += ["", "mesh judge (`jaxgrasp.world.judge`) against physics, all three groups:", "",
              "| class | n | judged valid | of them held | judged invalid | of them held |",
              "|" + " --- |" * 6]
    for r in judged + [{"class": "all", **{k: sum(j[k] for j in judged)
                                           for k in ("n", "valid", "valid_held",
                                                     "invalid_held")}}]:
        invalid = r["n"] - r["valid"]
        lines.append(f"| {r['class']} | {r['n']} | {r['valid']} | "
                     f"{r['valid_held'] / max(r['valid'], 1):.2f} | {invalid} | "
                     f"{r['invalid_held'] / max(invalid, 1):.2f} |")
    tasks = {}
    for label in (1, -1):
        rows = [r for r in task_rows if r["label"] == label]
        n = sum(r["n"] for r in rows)
        tasks[str(label)] = {"n": n, "task_success": sum(r["task_success"] for r in rows)}
    load_after = os.getloadavg()
    text = "\n".join(lines) + (
        f"\n\nsuccess agreement with `{ref}`: {agree}\n"
        f"valid grasps that physics calls a collision, by the box that penetrates most: "
        f"{dict(sorted(colliders.items()))}\n"
        f"valid grasps, analytic task label +1: {tasks['1']['task_success']} / {tasks['1']['n']}"
        f" task successes; label -1: {tasks['-1']['task_success']} / {tasks['-1']['n']}\n"
        f"load average {load_before[0]:.2f} before, {load_after[0]:.2f} after, "
        f"{os.cpu_count()} cores (shared machine when above 2); "
        f"{time.perf_counter() - start:.0f} s; mujoco {mujoco.__version__}\n")
    print(text)
    folder = pathlib.Path(args.out)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "calibration.md").write_text(text)
    (folder / "calibration.json").write_text(json.dumps({
        "rows": table, "agreement": agree, "valid_colliders": colliders, "judge": judged,
        "task_rows": task_rows, "task_totals": tasks, "decomposition": decomposition,
        "settings": {s: {**SETTINGS[s][0].__dict__, "density": SETTINGS[s][1]}
                     for s in args.settings},
        "load_average_before": load_before, "load_average_after": load_after,
        "seconds": time.perf_counter() - start, "mujoco": mujoco.__version__,
    }, indent=1) + "\n")


if __name__ == "__main__":
    main()
