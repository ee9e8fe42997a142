"""Per-step cost of the BDF2 engine on the generic heart, and its scaling.

Prints one JSON object (last line). Medians over repeated steps; run on an
otherwise idle machine and compare ratios measured in the same run.

    .venv/bin/python bench/step.py [--steps 300] [--sizes 400 1980 3372 10000 30000]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from dataclasses import replace

import numpy as np

from heartsteer.config import load_config
from heartsteer.dynamics import State
from heartsteer.dynamics.integrators import make_integrator
from heartsteer.scenes import build_scene

BASE_NODES = 3372


def heart_scene(resolution: float):
    config = load_config(scene="heart", overrides={"mesh": {"resolution": resolution}})
    return config, build_scene(config)


def time_steps(scene, *, dt: float, steps: int, warmup: int, t0: float = 0.0,
               check_inversion: bool = True):
    """Median wall time per step, with assembly and solve apart, after a warm-up."""
    model = scene.model
    solver = scene.solver if check_inversion else replace(scene.solver, check_inversion_every=0)
    integ = make_integrator("bdf2", model, solver)
    state = State.at_rest(model)
    # From rest at t0 (0: end diastole, so the steps cover systole, where the heart
    # moves most and CG works hardest). Starting at rest in mid-systole would jolt it.
    state.t = t0
    per_step, assemble, solve, iters = [], [], [], []
    for k in range(warmup + steps):
        a0, s0 = integ.timings["assemble"], integ.timings["solve"]
        t = time.perf_counter()
        integ.step(model, state, state, dt)
        el = time.perf_counter() - t
        if k >= warmup:
            per_step.append(el)
            assemble.append(integ.timings["assemble"] - a0)
            solve.append(integ.timings["solve"] - s0)
            iters.append(integ.last_iterations)
    return {
        "nodes": model.n_nodes,
        "springs": model.n_springs,
        "ms_per_step": 1e3 * float(np.median(per_step)),
        "assemble_ms": 1e3 * float(np.median(assemble)),
        "solve_ms": 1e3 * float(np.median(solve)),
        "cg_iterations_median": float(np.median(iters)),
        "cg_iterations_max": int(np.max(iters)),
        "realtime_factor": float(dt / np.median(per_step)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--warmup", type=int, default=30)
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--sizes", type=int, nargs="+", default=[400, 1980, 3372, 10000, 30000])
    args = ap.parse_args()

    config, scene = heart_scene(1.0)
    heart = time_steps(scene, dt=args.dt, steps=args.steps, warmup=args.warmup)
    scaling = []
    for size in args.sizes:
        _, sc = heart_scene(size / BASE_NODES)
        steps = max(40, int(args.steps * min(1.0, BASE_NODES / size)))
        # Timing only: meshes other than the default one can invert a few elements in
        # systole (a known defect of the generator at other resolutions), which the
        # engine would stop for; the cost per step does not depend on it.
        row = time_steps(sc, dt=args.dt, steps=steps, warmup=10, check_inversion=False)
        row["inversion_check"] = False
        scaling.append(row)
    n = np.log([r["nodes"] for r in scaling])
    t = np.log([r["ms_per_step"] for r in scaling])
    slope = float(np.polyfit(n, t, 1)[0])
    out = {
        "benchmark": "step",
        "dt_s": args.dt,
        "heart": heart,
        "scaling": scaling,
        "loglog_slope": slope,
        "goal": {"ms_per_step_max": 1.0, "slope_max": 1.15},
        "machine": {"python": platform.python_version(), "processor": platform.processor() or platform.machine()},
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
