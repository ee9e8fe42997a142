"""BDF2 against the explicit (symplectic Euler) integrator on the beating heart.

For each integrator, at the heart scene's default stiffness:
- the largest stable dt (no NaN, no divergence error, energy bounded over two beats),
  found by bisection on a log scale;
- ms per step and wall seconds per simulated second at that dt (BDF2 also at the
  largest dt whose error is <= 0.5 mm);
- the error against a converged reference (BDF2 at h = 0.1 ms): the largest node
  distance over one beat, sampled every 10 ms.

Prints one JSON object (last line). Slow: a few minutes.

    .venv/bin/python bench/integrators.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np

from heartsteer.config import load_config
from heartsteer.dynamics import simulate
from heartsteer.dynamics.integrators import energy
from heartsteer.errors import DivergenceError
from heartsteer.scenes import build_scene

SAMPLE = 0.01  # s between compared samples


def run(scene, integrator, dt, duration, solver=None):
    stride = max(1, int(round(SAMPLE / dt)))
    t0 = time.perf_counter()
    traj = simulate(scene.model, dt=dt, duration=duration, integrator=integrator,
                    solver=solver or scene.solver, output_every=stride)
    wall = time.perf_counter() - t0
    return traj, wall


def stable(scene, integrator, dt, period):
    """Two beats without divergence and with bounded energy."""
    try:
        traj, _ = run(scene, integrator, dt, 2 * period)
    except DivergenceError:
        return False
    if not np.all(np.isfinite(traj.positions)):
        return False
    e = np.array([energy(scene.model, q, v, t)["total"]
                  for q, v, t in zip(traj.positions, traj.velocities, traj.time)])
    # Bounded: the second beat's energy peak stays within 2x of the first beat's.
    half = len(e) // 2
    return bool(np.max(np.abs(e[half:])) <= 2.0 * np.max(np.abs(e[:half])) + 1e-9)


def largest_stable_dt(scene, integrator, lo, hi, period, iters=6):
    """Bisection (log scale) between a stable ``lo`` and ``hi``; the steps are multiples
    of 10 µs so that samples line up with the reference."""
    if not stable(scene, integrator, lo, period):
        raise RuntimeError(f"{integrator} is unstable even at dt={lo}")
    if stable(scene, integrator, hi, period):
        return hi
    for _ in range(iters):
        mid = float(np.sqrt(lo * hi))
        mid = max(1e-5, round(mid / 1e-5) * 1e-5)
        if mid in (lo, hi):
            break
        if stable(scene, integrator, mid, period):
            lo = mid
        else:
            hi = mid
    # Samples every SAMPLE s must land on steps: round down to SAMPLE / k.
    return SAMPLE / int(np.ceil(SAMPLE / lo - 1e-9))


def error_vs(ref, traj):
    """Largest node distance over the common samples."""
    idx = np.searchsorted(ref.time, traj.time - 1e-9)
    ok = (idx < len(ref.time)) & (np.abs(ref.time[np.minimum(idx, len(ref.time) - 1)] - traj.time) < 1e-6)
    return float(np.max(np.linalg.norm(traj.positions[ok] - ref.positions[idx[ok]], axis=2)))


def measure(scene, ref, integrator, dt, period, solver=None):
    traj, wall = run(scene, integrator, dt, period, solver)
    steps = len(traj.cg_iterations)
    return {"dt_s": dt, "position_tol_mm": (solver or scene.solver).position_tol,
            "ms_per_step": 1e3 * traj.wall_time_s / steps,
            "wall_s_per_sim_s": traj.wall_time_s / period,
            "error_mm": error_vs(ref, traj),
            "cg_iterations_median": float(np.median(traj.cg_iterations)),
            "cg_iterations_max": int(np.max(traj.cg_iterations))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="coarser reference (h = 0.2 ms)")
    args = ap.parse_args()
    config = load_config(scene="heart")
    scene = build_scene(config)
    period = config["heartbeat"]["period"]
    h_ref = 2e-4 if args.quick else 1e-4
    ref, _ = run(scene, "bdf2", h_ref, period)

    explicit_dt = largest_stable_dt(scene, "symplectic_euler", 2e-5, 2e-3, period)
    explicit = measure(scene, ref, "symplectic_euler", explicit_dt, period)
    explicit["largest_stable_dt_s"] = explicit_dt

    bdf2_dt = largest_stable_dt(scene, "bdf2", 1e-3, 4e-2, period, iters=5)
    bdf2_rows = []
    for dt in (1e-3, 2e-3, 5e-3, 1e-2, 2e-2):
        if dt <= bdf2_dt:
            bdf2_rows.append(measure(scene, ref, "bdf2", dt, period))
    # The same with CG stopped on the estimated position error (solver.position_tol).
    loose = replace(scene.solver, position_tol=1e-4)
    loose_rows = [measure(scene, ref, "bdf2", dt, period, loose) for dt in (5e-3, 1e-2, 2e-2)
                  if dt <= bdf2_dt]
    accurate = [r for r in bdf2_rows + loose_rows if r["error_mm"] <= 0.5]
    best = min(accurate, key=lambda r: r["wall_s_per_sim_s"]) if accurate else None
    out = {
        "benchmark": "integrators",
        "nodes": scene.model.n_nodes,
        "springs": scene.model.n_springs,
        "youngs_modulus_pa": config["material"]["youngs_modulus"],
        "reference_dt_s": h_ref,
        "symplectic_euler": explicit,
        "bdf2": {"largest_stable_dt_s": bdf2_dt, "runs": bdf2_rows,
                 "runs_position_tol_1e-4_mm": loose_rows, "best_accurate": best},
        "ratio_bdf2_to_explicit_wall_per_sim_s":
            (best["wall_s_per_sim_s"] / explicit["wall_s_per_sim_s"]) if best else None,
        "goal": {"ratio_max": 0.5, "error_mm_max": 0.5},
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
