"""Per-step cost of the BDF2 engine on the generic heart, and its scaling.

Prints one JSON object (last line). Medians over repeated steps; run on an
otherwise idle machine and compare ratios measured in the same run.

    .venv/bin/python bench/step.py [--steps 300] [--sizes 400 1980 3372 10000 30000]

Per step: wall-time median and minimum, and the median thread CPU time (which
is what to read when other processes share the cores). The heart is timed with
three solver settings, interleaved in rounds so that
they see the same machine load:

- ``default``: the scene's solver (preconditioner ``auto``, cubic warm start);
- ``previous``: block Jacobi with the linear warm start (the engine before
  Gauss–Seidel and the higher-order warm start);
- ``sgs``: symmetric block Gauss–Seidel on every step.

``*_over_previous`` are the per-round ratios of medians. ``volume_floor`` times the
heart beating 1.3 times harder (where the floor acts: some tetrahedra go below 0.8 of
their volume) with and without ``material.bulk_ratio`` 1, in rounds of their own, and
``floor_over_plain`` the per-round ratios. Peak RSS (``ru_maxrss``)
is read after each size; it only grows, so each value is an upper bound for
that size.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import time
from collections import Counter
from dataclasses import replace

import numpy as np

from heartsteer.config import deep_merge, load_config
from heartsteer.dynamics import State
from heartsteer.dynamics.integrators import make_integrator
from heartsteer.scenes import build_scene

BASE_NODES = 3372
VARIANTS = {
    "default": {},
    "previous": {"preconditioner": "jacobi", "extrapolation_order": 1},
    "sgs": {"preconditioner": "sgs"},
}


#: The hard-beating heart of the volume-floor rows: config overrides with and without it.
HARD = {"heartbeat": {"gains": {"lv_free_wall": 1.3, "septum": 1.3}}}
FLOOR_VARIANTS = {"plain": {}, "floor": {"material": {"bulk_ratio": 1.0}}}


def heart_scene(resolution: float, overrides: dict | None = None):
    config = load_config(scene="heart", overrides=deep_merge({"mesh": {"resolution": resolution}}, overrides or {}))
    return config, build_scene(config)


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def time_steps(scene, *, dt: float, steps: int, warmup: int, t0: float = 0.0,
               check_inversion: bool = True, solver_changes: dict | None = None):
    """Median wall time per step, with assembly and solve apart, after a warm-up."""
    model = scene.model
    solver = replace(scene.solver, **(solver_changes or {}))
    if not check_inversion:
        solver = replace(solver, check_inversion_every=0)
    integ = make_integrator("bdf2", model, solver)
    state = State.at_rest(model)
    # From rest at t0 (0: end diastole, so the steps cover systole, where the heart
    # moves most and CG works hardest). Starting at rest in mid-systole would jolt it.
    state.t = t0
    per_step, cpu, assemble, solve, iters, used = [], [], [], [], [], Counter()
    for k in range(warmup + steps):
        a0, s0 = integ.timings["assemble"], integ.timings["solve"]
        c = time.thread_time()
        t = time.perf_counter()
        integ.step(model, state, state, dt)
        el = time.perf_counter() - t
        c = time.thread_time() - c
        if k >= warmup:
            per_step.append(el)
            cpu.append(c)
            assemble.append(integ.timings["assemble"] - a0)
            solve.append(integ.timings["solve"] - s0)
            iters.append(integ.last_iterations)
            used[integ.last_preconditioner] += 1
    return {
        "nodes": model.n_nodes,
        "springs": model.n_springs,
        "solver": {"preconditioner": solver.preconditioner,
                   "extrapolation_order": solver.extrapolation_order, "rtol": solver.rtol},
        "steps_per_preconditioner": dict(used),
        "ms_per_step": 1e3 * float(np.median(per_step)),
        "ms_per_step_min": 1e3 * float(np.min(per_step)),
        # CPU time of this thread: what the step costs when another process shares the core.
        "cpu_ms_per_step": 1e3 * float(np.median(cpu)),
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
    ap.add_argument("--rounds", type=int, default=3,
                    help="interleaved rounds of the heart with each solver setting")
    args = ap.parse_args()

    config, scene = heart_scene(1.0)
    rounds = {name: [] for name in VARIANTS}
    for _ in range(args.rounds):
        for name, changes in VARIANTS.items():
            rounds[name].append(time_steps(scene, dt=args.dt, steps=args.steps,
                                           warmup=args.warmup, solver_changes=changes))

    def best(rows):
        # The round with the lowest median: the least disturbed by other load.
        return dict(min(rows, key=lambda r: r["ms_per_step"]),
                    ms_per_step_rounds=[r["ms_per_step"] for r in rows])

    heart = {name: best(rows) for name, rows in rounds.items()}
    ratios = {}
    for name in ("default", "sgs"):
        for key in ("ms_per_step", "cpu_ms_per_step"):
            per_round = [a[key] / b[key] for a, b in zip(rounds[name], rounds["previous"])]
            ratios[f"{name}_over_previous_{key}"] = {"per_round": per_round,
                                                     "median": float(np.median(per_round))}
    hard = {name: heart_scene(1.0, deep_merge(HARD, over))[1] for name, over in FLOOR_VARIANTS.items()}
    floor_rounds = {name: [] for name in hard}
    for _ in range(args.rounds):
        for name, sc in hard.items():
            floor_rounds[name].append(time_steps(sc, dt=args.dt, steps=args.steps, warmup=args.warmup))
    floor = {name: best(rows) for name, rows in floor_rounds.items()}
    for key in ("ms_per_step", "cpu_ms_per_step", "cg_iterations_median"):
        per_round = [a[key] / b[key] for a, b in zip(floor_rounds["floor"], floor_rounds["plain"])]
        ratios[f"floor_over_plain_{key}"] = {"per_round": per_round, "median": float(np.median(per_round))}
    rss_heart = peak_rss_mb()
    scaling = []
    for size in args.sizes:
        _, sc = heart_scene(size / BASE_NODES)
        steps = max(40, int(args.steps * min(1.0, BASE_NODES / size)))
        # Timing only: meshes other than the default one can invert a few elements in
        # systole (a known defect of the generator at other resolutions), which the
        # engine would stop for; the cost per step does not depend on it.
        row = time_steps(sc, dt=args.dt, steps=steps, warmup=10, check_inversion=False)
        row["inversion_check"] = False
        row["peak_rss_mb"] = peak_rss_mb()
        scaling.append(row)
    n = np.log([r["nodes"] for r in scaling])
    t = np.log([r["ms_per_step"] for r in scaling])
    slope = float(np.polyfit(n, t, 1)[0])
    slope_cpu = float(np.polyfit(n, np.log([r["cpu_ms_per_step"] for r in scaling]), 1)[0])
    out = {
        "benchmark": "step",
        "dt_s": args.dt,
        "heart": heart["default"],
        "heart_variants": heart,
        "volume_floor": floor,
        "ratios": ratios,
        "peak_rss_mb_after_heart": rss_heart,
        "scaling": scaling,
        "loglog_slope": slope,
        "loglog_slope_cpu": slope_cpu,
        "goal": {"ms_per_step_max": 1.0, "slope_max": 1.15},
        "goal_met": {"ms_per_step": heart["default"]["ms_per_step"] <= 1.0,
                     "slope": slope <= 1.15},
        "machine": {"python": platform.python_version(),
                    "processor": platform.processor() or platform.machine(),
                    "load_average_1min": round(os.getloadavg()[0], 2)},
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
