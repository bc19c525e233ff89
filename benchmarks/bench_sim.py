"""Grasp-execution throughput: executed grasps per second on each class's object.

    nice -n 10 .venv/bin/python benchmarks/bench_sim.py           # all classes, 1 and 2 threads
    .venv/bin/python benchmarks/bench_sim.py --classes mug pan --grasps 64 --threads 2

For each class: instance seed 0, its pool (`proposals.make_pool`, `--contacts` contacts), a
random `--grasps` of the pool, executed with `jaxgrasp.sim.execute` (default protocol: 600 steps of
2 ms). "executed/s" counts the grasps that were simulated (those the start-pose check calls a
collision cost one forward pass and are not counted) over the wall time of the whole `execute`
call. `--timestep 0.004` halves the steps (97 % of the outcomes agree with 2 ms in
experiments/sim_calibration.py). Writes JSON beside the table
with the load average (from `os.getloadavg`) before and after, so a shared machine shows.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import time

import mujoco
import numpy as np

from jaxgrasp import sim
from jaxgrasp.world import catalog, proposals


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--classes", nargs="*", default=[c.name for c in catalog.CLASSES])
    ap.add_argument("--grasps", type=int, default=96)
    ap.add_argument("--contacts", type=int, default=1500)
    ap.add_argument("--threads", type=int, nargs="*", default=[1, 2])
    ap.add_argument("--timestep", type=float, default=sim.Physics().timestep,
                    help="physics timestep (s); the protocol's duration stays 1.2 s")
    ap.add_argument("--out", default="results/sim/bench_sim.json")
    args = ap.parse_args()

    load_before = os.getloadavg()
    protocol = sim.Protocol()
    physics = sim.Physics(timestep=args.timestep)
    steps = protocol.steps(physics.timestep)[1]
    rows, totals = [], {t: [0, 0.0] for t in args.threads}
    for name in args.classes:
        obj, body = sim.world_object(name, 0)
        pool = proposals.make_pool(obj, np.random.default_rng(0), contacts=args.contacts)
        pick = np.random.default_rng(1).permutation(len(pool))[:args.grasps]
        start = time.perf_counter()
        scene = sim.build_scene(body, physics)
        compile_s = time.perf_counter() - start
        row = {"class": name, "pieces": len(body.pieces), "grasps": len(pick),
               "compile_s": round(compile_s, 3)}
        for threads in args.threads:
            start = time.perf_counter()
            out = sim.execute(scene, pool.poses[pick], threads=threads)
            wall = time.perf_counter() - start
            executed = int((out.outcome != sim.COLLISION).sum())
            row[f"executed_per_s_{threads}t"] = round(executed / wall, 1)
            row["executed"] = executed
            totals[threads][0] += executed
            totals[threads][1] += wall
        rows.append(row)
        print(row, flush=True)

    summary = {t: round(n / s, 1) for t, (n, s) in totals.items()}
    header = ["class", "pieces", "grasps", "executed"] + [f"executed/s ({t} thr)"
                                                          for t in args.threads]
    print("\n| " + " | ".join(header) + " |\n|" + " --- |" * len(header))
    for r in rows:
        cells = [r["class"], r["pieces"], r["grasps"], r["executed"]] + \
            [r[f"executed_per_s_{t}t"] for t in args.threads]
        print("| " + " | ".join(str(c) for c in cells) + " |")
    print("| all | | | " + str(totals[args.threads[0]][0]) + " | "
          + " | ".join(str(summary[t]) for t in args.threads) + " |")
    load_after = os.getloadavg()
    print(f"\n{steps} steps per grasp; load average before {load_before[0]:.2f}, after "
          f"{load_after[0]:.2f} on {os.cpu_count()} cores; mujoco {mujoco.__version__}")
    path = pathlib.Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({
        "rows": rows, "executed_per_s": summary, "steps_per_grasp": steps,
        "load_average_before": load_before, "load_average_after": load_after,
        "cores": os.cpu_count(), "machine": platform.processor() or platform.machine(),
        "mujoco": mujoco.__version__, "protocol": protocol.__dict__, "physics": physics.__dict__,
    }, indent=1) + "\n")


if __name__ == "__main__":
    main()
