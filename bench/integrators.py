"""BDF2 against the explicit (symplectic Euler) integrator on the beating heart.

For each integrator, at the heart scene's default stiffness:
- the largest stable dt (no NaN, no divergence error, energy bounded over two beats),
  found by bisection on a log scale;
- ms per step and wall seconds per simulated second at that dt (BDF2 at steps of
  1-20 ms instead, with CG stopped on the residual or on the position test at 1e-4
  and 1e-3 mm, and the cheapest run whose error is <= 0.5 mm picked out);
- the error against a converged reference (BDF2 at h = 0.1 ms): the largest node
  distance over one beat, at every sample of the run that lands on the reference's
  2.5 ms grid (every 2.5-10 ms; the explicit run every 10 ms).

BDF2 runs use the scene's solver (preconditioner ``auto``, cubic warm start) unless
a row says otherwise; the best accurate run is repeated with the previous
engine's solver (block Jacobi, linear warm start) for a same-run ratio.
Memory: the bytes per spring of the model and integrator arrays, and the peak RSS
of a fresh process that builds the heart at ~30k and ~100k nodes and takes a few
steps (``--memory-nodes``).

Prints one JSON object (last line). Slow: a few minutes.

    .venv/bin/python bench/integrators.py [--quick] [--memory-nodes 30000 100000]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np

from heartsteer.config import load_config
from heartsteer.dynamics import State, simulate
from heartsteer.dynamics.integrators import energy, make_integrator
from heartsteer.errors import DivergenceError
from heartsteer.scenes import build_scene

SAMPLE = 0.01  # s: the explicit steps are rounded so that their samples land on this
GRID = 2.5e-3  # s: the reference is kept every GRID; a run is compared wherever its samples hit it
#: BDF2 steps tried, s (each a multiple of GRID or dividing it).
STEPS = (1e-3, 2e-3, 5e-3, 7.5e-3, 1e-2, 2e-2)


def sample_stride(dt: float) -> int:
    """Steps between kept samples: the fewest whose time is a multiple of GRID (so every
    kept sample is compared with the reference), else those closest to SAMPLE."""
    for k in range(1, 2001):
        m = k * dt / GRID
        if abs(m - round(m)) < 1e-6 and round(m) >= 1:
            return k
    return max(1, int(round(SAMPLE / dt)))


def run(scene, integrator, dt, duration, solver=None):
    stride = sample_stride(dt)
    t0 = time.thread_time()
    traj = simulate(scene.model, dt=dt, duration=duration, integrator=integrator,
                    solver=solver or scene.solver, output_every=stride)
    cpu = time.thread_time() - t0
    return traj, cpu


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


def compared_samples(ref, traj):
    idx = np.searchsorted(ref.time, traj.time - 1e-9)
    return np.sum((idx < len(ref.time))
                  & (np.abs(ref.time[np.minimum(idx, len(ref.time) - 1)] - traj.time) < 1e-6))


def error_vs(ref, traj):
    """Largest node distance over the common samples."""
    idx = np.searchsorted(ref.time, traj.time - 1e-9)
    ok = (idx < len(ref.time)) & (np.abs(ref.time[np.minimum(idx, len(ref.time) - 1)] - traj.time) < 1e-6)
    return float(np.max(np.linalg.norm(traj.positions[ok] - ref.positions[idx[ok]], axis=2)))


def measure(scene, ref, integrator, dt, period, solver=None):
    traj, cpu = run(scene, integrator, dt, period, solver)
    steps = len(traj.cg_iterations)
    simulated = steps * dt  # one beat, to the nearest whole step
    opts = solver or scene.solver
    return {"dt_s": dt, "position_tol_mm": opts.position_tol,
            "preconditioner": opts.preconditioner, "extrapolation_order": opts.extrapolation_order,
            "ms_per_step": 1e3 * traj.wall_time_s / steps,
            "wall_s_per_sim_s": traj.wall_time_s / simulated,
            # Thread CPU time of the whole run (set-up and sampling included): the figure
            # to compare when other processes share the machine.
            "cpu_s_per_sim_s": cpu / simulated,
            "error_mm": error_vs(ref, traj),
            "error_samples": int(compared_samples(ref, traj)),
            "cg_iterations_median": float(np.median(traj.cg_iterations)),
            "cg_iterations_max": int(np.max(traj.cg_iterations))}


def _array_bytes(obj) -> int:
    return sum(v.nbytes for v in vars(obj).values() if isinstance(v, np.ndarray))


def peak_rss_mb() -> float:
    """This process's peak resident set, MB: VmHWM (reset by exec, unlike ru_maxrss, which a
    child started by fork inherits from its parent), or ru_maxrss where there is no /proc."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def memory_child(nodes: int) -> dict:
    """Build the heart at about ``nodes`` nodes, take five 1 ms steps; bytes and peak RSS."""
    # Imports and compiled kernels, before any mesh: the interpreter's share of the RSS.
    baseline = peak_rss_mb()
    config = load_config(scene="heart", overrides={"mesh": {"resolution": nodes / 3372}})
    scene = build_scene(config)
    model = scene.model
    integ = make_integrator("bdf2", model, replace(scene.solver, check_inversion_every=0))
    state = State.at_rest(model)
    for _ in range(5):
        integ.step(model, state, state, 1e-3)
    s = model.n_springs
    engine = _array_bytes(model) + _array_bytes(integ) + _array_bytes(integ.ws)
    engine += sum(a.nbytes for a in (state.q, state.v, state.q_prev, state.v_prev)) * 3 // 2
    return {"nodes": model.n_nodes, "springs": s, "engine_bytes_per_spring": engine / s,
            "baseline_rss_mb": baseline,
            "peak_rss_mb": peak_rss_mb(),
            "peak_rss_bytes_per_spring": peak_rss_mb() * 2**20 / s,
            "peak_rss_above_baseline_bytes_per_spring": (peak_rss_mb() - baseline) * 2**20 / s}


def memory(sizes) -> list[dict]:
    rows = []
    for nodes in sizes:
        out = subprocess.run([sys.executable, __file__, "--memory-child", str(nodes)],
                             capture_output=True, text=True, check=True)
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="coarser reference (h = 0.2 ms)")
    ap.add_argument("--memory-nodes", type=int, nargs="*", default=[30000, 100000])
    ap.add_argument("--memory-child", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.memory_child:
        print(json.dumps(memory_child(args.memory_child)))
        return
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
    for dt in STEPS:
        if dt <= bdf2_dt:
            bdf2_rows.append(measure(scene, ref, "bdf2", dt, period))
    # The same with CG stopped on the estimated position error (solver.position_tol).
    loose = replace(scene.solver, position_tol=1e-4)
    loose_rows = [measure(scene, ref, "bdf2", dt, period, loose) for dt in STEPS
                  if 5e-3 <= dt <= bdf2_dt]
    # A looser position test: CG stops once no node's next position is estimated to be off
    # by more than 1 µm, which is still 1/500 of the error budget per beat.
    looser = replace(scene.solver, position_tol=1e-3)
    looser_rows = [measure(scene, ref, "bdf2", dt, period, looser) for dt in STEPS
                   if 5e-3 <= dt <= bdf2_dt]
    accurate = [r for r in bdf2_rows + loose_rows + looser_rows if r["error_mm"] <= 0.5]
    best = min(accurate, key=lambda r: r["wall_s_per_sim_s"]) if accurate else None
    # The previous engine's solver (block Jacobi, linear warm start) at the best run's step
    # and tolerance, in the same run.
    previous_rows = []
    if best:
        previous = replace(scene.solver, position_tol=best["position_tol_mm"],
                           preconditioner="jacobi", extrapolation_order=1)
        previous_rows = [measure(scene, ref, "bdf2", best["dt_s"], period, previous)]
    out = {
        "benchmark": "integrators",
        "nodes": scene.model.n_nodes,
        "springs": scene.model.n_springs,
        "youngs_modulus_pa": config["material"]["youngs_modulus"],
        "reference_dt_s": h_ref,
        "symplectic_euler": explicit,
        "bdf2": {"largest_stable_dt_s": bdf2_dt, "runs": bdf2_rows,
                 "runs_position_tol_1e-4_mm": loose_rows,
                 "runs_position_tol_1e-3_mm": looser_rows,
                 "runs_previous_solver_at_best": previous_rows,
                 "best_accurate": best},
        "ratio_bdf2_to_explicit_wall_per_sim_s":
            (best["wall_s_per_sim_s"] / explicit["wall_s_per_sim_s"]) if best else None,
        "ratio_bdf2_to_explicit_cpu_per_sim_s":
            (best["cpu_s_per_sim_s"] / explicit["cpu_s_per_sim_s"]) if best else None,
        "ratio_best_to_previous_solver":
            (best["wall_s_per_sim_s"] / previous_rows[0]["wall_s_per_sim_s"]) if best else None,
        "ratio_best_to_previous_solver_cpu":
            (best["cpu_s_per_sim_s"] / previous_rows[0]["cpu_s_per_sim_s"]) if best else None,
        "load_average_1min": round(os.getloadavg()[0], 2),
        "memory": memory(args.memory_nodes),
        "goal": {"ratio_max": 0.5, "error_mm_max": 0.5, "bytes_per_spring_max": 1024},
    }
    if best:
        out["goal_met"] = {"ratio": out["ratio_bdf2_to_explicit_wall_per_sim_s"] <= 0.5,
                           "memory": all(r["engine_bytes_per_spring"] <= 1024 for r in out["memory"])}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
