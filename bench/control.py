"""Cost and quality of the locally optimal controller against the adjoint and naive baselines.

Prints a few lines of context and, last, one JSON object. Two cases (issue 4 §6):

* **Fig. 3 single drag**: the first drag of ``configs/scenes/fig3_drag.edits.yaml`` on the
  falling shell, solved by the locally optimal controller, by the adjoint baseline
  (L-BFGS-B on the same window, gradient by the discrete adjoint of the same engine
  step) and by the naive spring. ``locally_optimal_s`` and ``adjoint_s`` are the
  seconds each spends on the window (set-up included, the uncontrolled steps before
  and after excluded; the locally optimal one's with its feedforward second pass, three
  runs of the window, ``lo_feedforward`` saying whether that pass was kept); ``ratio`` is
  their quotient. ``adjoint_iteration_forward_runs``
  is the cost of one L-BFGS-B iteration in forward runs of the window (the engine's
  steps with the optimized forces).
* **Heart, 300 control nodes**: slice-like in-plane targets on 300 surface nodes at six
  frames over a beat; ``overhead_ratio`` is the controlled run's stepping time over the
  pilot's (same model, step and solver; the pilot stored every 10 ms as ``heartsteer
  run`` stores it) with the settings image targets get (``control.image``: one solve per
  step, the diagonal response, samples stored), medians of three runs; ``overhead_ratio_exact`` and
  ``overhead_ratio_predict`` are the general settings with ``step: exact`` / ``predict``.

    .venv/bin/python bench/control.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from heartsteer.config import load_config, read_yaml  # noqa: E402
from heartsteer.control import PilotMotion, control_options, image_target_set, resolve_edits, run_control  # noqa: E402
from heartsteer.control.metrics import pattern_metrics  # noqa: E402
from heartsteer.dynamics import State, make_integrator, simulate  # noqa: E402
from heartsteer.dynamics.simulate import output_stride  # noqa: E402
from heartsteer.errors import DivergenceError  # noqa: E402
from heartsteer.io import edits as edits_io  # noqa: E402
from heartsteer.scenes import build_scene  # noqa: E402

SCENES = REPO / "configs" / "scenes"


def fig3_single_drag() -> dict:
    config = load_config(SCENES / "fig3_drag.yaml")
    scene = build_scene(config)
    model, sim = scene.model, config["simulation"]
    section = read_yaml(SCENES / "fig3_drag.yaml")["control"]
    edit = edits_io.read(SCENES / "fig3_drag.edits.yaml")[0]
    duration = edit["time"] + edit["window"] + 0.01
    traj = simulate(model, dt=sim["dt"], duration=duration, solver=scene.solver)
    pilot = PilotMotion.from_trajectory(traj)
    ts = resolve_edits([edit], pilot, fixed=model.fixed, rest_points=model.rest_points)
    out = {}
    for method in ("locally_optimal", "adjoint", "naive"):
        opts = control_options(dict(section, method=method))
        run_control(model, pilot, ts, opts, solver=scene.solver)        # warm-up (numba, caches)
        best = None
        for _ in range(3 if method != "adjoint" else 1):
            run = run_control(model, pilot, ts, opts, solver=scene.solver)
            if best is None or run.info["group_s"][0] < best.info["group_s"][0]:
                best = run
        out[method] = best
    lo, adj, naive = out["locally_optimal"], out["adjoint"], out["naive"]
    extra = adj.info["adjoint_groups"][0]
    # One forward run of the window with the optimized forces (the engine's steps alone):
    # the unit of the adjoint's cost per iteration. (An uncontrolled free fall is rigid and
    # its CG converges at once, which would make the unit unfairly small.)
    forward_s = extra["forward_run_s"]
    pilot_q = pilot.at_steps(np.arange(model.n_nodes), lo.steps)
    pattern = pattern_metrics(lo.positions, pilot_q, lo.dt, ts.node, np.stack([ts.start, ts.end], 1))
    return {
        "locally_optimal_s": lo.info["group_s"][0],
        "adjoint_s": adj.info["group_s"][0],
        "naive_s": naive.info["group_s"][0],
        "ratio": adj.info["group_s"][0] / lo.info["group_s"][0],
        "lo_final_error_mm": float(lo.error_mm[0]),
        "adjoint_final_error_mm": float(adj.error_mm[0]),
        "naive_final_error_mm": float(naive.error_mm[0]),
        "lo_effort": lo.effort["sum_u2_h"],
        "adjoint_effort": adj.effort["sum_u2_h"],
        "naive_effort": naive.effort["sum_u2_h"],
        "effort_ratio": lo.effort["sum_u2_h"] / adj.effort["sum_u2_h"],
        "lo_max_u": lo.effort["max_u"], "adjoint_max_u": adj.effort["max_u"], "naive_max_u": naive.effort["max_u"],
        "both_inside_D": bool(lo.reached[0] and adj.reached[0]),
        "lo_feedforward": bool(lo.info["refined"]),
        "adjoint_iterations": extra["iterations"],
        "adjoint_evaluations": extra["evaluations"],
        "adjoint_variables": extra["variables"],
        "window_forward_s": forward_s,
        "uncontrolled_window_forward_s": uncontrolled_forward(model, scene, sim, ts),
        "adjoint_iteration_forward_runs": extra["optimize_s"] / max(extra["iterations"], 1) / forward_s,
        "lo_window_forward_runs": lo.info["group_s"][0] / forward_s,
        "lo_step_length_correlation": pattern["step_length_correlation"],
        "lo_jerk_ratio_min_jerk": pattern["jerk_ratio_min_jerk"],
    }


def uncontrolled_forward(model, scene, sim, ts) -> float:
    state = State.at_rest(model)
    integ = make_integrator("bdf2", model, scene.solver)
    for _ in range(int(ts.start[0])):
        integ.step(model, state, state, sim["dt"])
    t0 = time.perf_counter()
    for _ in range(int(ts.end[0] - ts.start[0])):
        integ.step(model, state, state, sim["dt"])
    return time.perf_counter() - t0


#: The heart case's step, s.
HEART_DT = 1e-3


def heart_pilot(scene, duration: float):
    """The heart case's pilot, stored as ``heartsteer run`` stores it: every output_dt
    (10 ms), not every step."""
    every = output_stride(HEART_DT, load_config(scene="heart")["simulation"].get("output_dt"))
    return simulate(scene.model, dt=HEART_DT, duration=duration, solver=scene.solver, output_every=every)


def heart_300_case(duration: float, amplitude: float = 0.5, seed: int = 0):
    """The heart case's (model, pilot trajectory, PilotMotion, TargetSet, scene)."""
    scene = build_scene(load_config(scene="heart", overrides={"simulation": {"duration": duration}}))
    model = scene.model
    traj = heart_pilot(scene, duration)
    pilot = PilotMotion.from_trajectory(traj)
    P, lab = model.rest_points, model.node_labels
    rng = np.random.default_rng(seed)
    zs = np.linspace(30.0, 80.0, 10)                        # ten "slices", long axis +z
    surf = np.flatnonzero(np.isin(lab, [1, 2, 3]) & (np.min(np.abs(P[:, 2, None] - zs[None]), axis=1) < 1.5))
    nodes = rng.choice(surf, 300, replace=False)
    sl = np.argmin(np.abs(P[nodes, 2][:, None] - zs[None]), axis=1)
    frames = np.linspace(0.08, duration - 0.02, 6)
    rows = {k: [] for k in ("node", "time", "target", "normal", "frame", "slice", "weight")}
    for f, t in enumerate(frames):
        q = pilot.at_times(nodes, [t])[0]
        centre = np.array([q[sl == j].mean(axis=0) for j in range(len(zs))])[sl]
        radial = q - centre
        radial[:, 2] = 0.0
        radial /= np.linalg.norm(radial, axis=1, keepdims=True)
        angle = np.arctan2(P[nodes, 1], P[nodes, 0])
        offset = (amplitude * np.sin(angle + P[nodes, 2] / 20.0 + f))[:, None] * radial
        rows["node"] += list(nodes)
        rows["time"] += [t] * 300
        rows["target"] += list(q + offset)
        rows["normal"] += [[0.0, 0.0, 1.0]] * 300
        rows["frame"] += [f] * 300
        rows["slice"] += list(sl)
        rows["weight"] += [1.0] * 300
    ts = image_target_set({k: np.asarray(v) for k, v in rows.items()}, pilot, fixed=model.fixed)
    return model, traj, pilot, ts, scene


def heart_options(step_mode: str):
    """``control.image`` settings for ``image``, else the general ones with that step mode."""
    return control_options().for_image_targets() if step_mode == "image" else control_options({"step": step_mode})


def heart_300(duration: float, step_mode: str, amplitude: float = 0.5, seed: int = 0) -> dict:
    model, traj, pilot, ts, scene = heart_300_case(duration, amplitude, seed)
    # "image": what `heartsteer control --targets` uses (the control.image settings)
    run = run_control(model, pilot, ts, heart_options(step_mode), solver=scene.solver)
    return {"nodes": model.n_nodes, "control_nodes": 300, "targets": len(ts), "pilot_s": traj.wall_time_s,
            "controlled_s": run.wall_time_s, "overhead_ratio": run.wall_time_s / traj.wall_time_s,
            "reached_fraction": float(run.reached.mean()), "error_mm_max": float(run.error_mm.max()),
            "attempts": run.attempts, "pilot_cg_iterations": int(traj.cg_iterations.sum()),
            "controlled_cg_iterations": int(run.cg_iterations.sum()),
            "response_cg_iterations": int(run.response_iterations)}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="a shorter heart run")
    args = parser.parse_args()
    fig3 = fig3_single_drag()
    print(f"Fig. 3 single drag: LO {fig3['locally_optimal_s']:.3f} s, adjoint {fig3['adjoint_s']:.2f} s "
          f"({fig3['adjoint_iterations']} iterations), ratio {fig3['ratio']:.1f}; effort ratio "
          f"{fig3['effort_ratio']:.2f}", file=sys.stderr)
    duration = 0.3 if args.quick else 0.8
    heart = {}
    for mode in ("image", "exact", "predict"):
        try:
            if mode == "image":
                # the headline figure: three runs, medians (the machine is noisy)
                runs = [heart_300(duration, mode) for _ in range(3)]
                heart[mode] = dict(runs[0])
                for key in ("pilot_s", "controlled_s"):
                    heart[mode][key] = float(np.median([r[key] for r in runs]))
                    heart[mode][key + "_runs"] = [round(r[key], 3) for r in runs]
                heart[mode]["overhead_ratio"] = heart[mode]["controlled_s"] / heart[mode]["pilot_s"]
                continue
            heart[mode] = heart_300(duration, mode)
        except DivergenceError as exc:      # report it: the figure is then missing, not made up
            heart[mode] = {"diverged": str(exc), "overhead_ratio": None, "pilot_s": float("nan"),
                           "controlled_s": float("nan"), "reached_fraction": float("nan")}
    for mode, h in heart.items():
        print(f"heart, 300 control nodes, step {mode}: pilot {h['pilot_s']:.2f} s, controlled "
              f"{h['controlled_s']:.2f} s, overhead {h['overhead_ratio']}, reached "
              f"{h['reached_fraction']:.3f} {h.get('diverged', '')}", file=sys.stderr)
    result = dict(fig3)
    result["overhead_ratio"] = heart["image"]["overhead_ratio"]
    result["heart_image"] = heart["image"]
    result["overhead_ratio_exact"] = heart["exact"]["overhead_ratio"]
    result["heart_exact"] = heart["exact"]
    result["heart_predict"] = heart["predict"]
    result["overhead_ratio_predict"] = heart["predict"]["overhead_ratio"]
    result["platform"] = platform.platform()
    print(json.dumps(result))


if __name__ == "__main__":
    main()
