"""Where the controlled heart run's time goes beyond the pilot's (issue 4 §6, ``overhead_ratio``).

The case is ``bench/control.py``'s heart with 300 control nodes and the settings image
targets get (``control.image``). Prints a few lines of context and, last, one JSON object:

* ``pilot_s``, ``controlled_s``, ``overhead_ratio``: as ``bench/control.py`` measures them
  (medians of ``--runs`` uninstrumented runs).
* ``parts_s``: seconds of the controlled run in the volume guard (``guard``), the
  candidate search (``choose``), the response's set-up (``response_setup``: the diagonal
  blocks' Neumann series, or the geodesic colouring and the probe solves when it falls
  back to them) and the engine's CG (``cg``, the pilot's beside it as ``pilot_cg``;
  ``cg`` includes any probe solves, which ``response_setup`` counts too), from one run
  timed part by part (the timers add a little).
* ``cg_iterations``: the pilot's and the controlled run's, and the controlled run's mean
  per step by steps since the last path start (``by_phase``: its ringing after a path
  opens costs more than the steady part).
* ``warm_start_error_um``: how far the CG's start is from the step's solution, in
  position (``a |Δv_solution - Δv_start|``, µm), by graph distance from the control
  nodes (``control``, ``ring1``, ``ring2``, ``ring3``, ``farther``): the median over
  steps of the largest over those nodes, for the pilot and the controlled run; the CG
  stops once every node's estimated error is below ``position_tol_um``. ``ring_sizes``:
  how many nodes are at each graph distance (0 = the control nodes, 4 = farther).
* ``cg_if_exact_start``: the controlled run's CG iterations per step when each step is
  solved again with the exact solution as the start at the control nodes (``control``)
  and at them and their 1-ring (``control_and_ring1``): what a perfect response model
  could save at most (the rest of the mesh's start is the engine's extrapolation).

    .venv/bin/python bench/control_overhead.py [--runs 3]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from contextlib import ExitStack, contextmanager
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
sys.path.insert(0, str(REPO / "bench"))

from control import HEART_DT, heart_300_case, heart_options, heart_pilot  # noqa: E402

from heartsteer.control import _response, _stepper, run_control  # noqa: E402
from heartsteer.control import locally_optimal as lo  # noqa: E402
from heartsteer.control.guards import VolumeGuard  # noqa: E402
from heartsteer.dynamics import integrators  # noqa: E402

DURATION = 0.8


@contextmanager
def patched(owner, name: str, make):
    """``owner.name`` replaced by ``make(original)`` within the block, then put back."""
    original = getattr(owner, name)
    setattr(owner, name, make(original))
    try:
        yield
    finally:
        setattr(owner, name, original)


@contextmanager
def timers(targets: dict[str, tuple[object, str]]):
    """Yields {key: seconds spent in ``owner.name``} for each ``targets[key] = (owner, name)``,
    filled in while the block runs."""
    seconds = {key: 0.0 for key in targets}

    def timing(key):
        def make(original):
            def timed(*args, **kwargs):
                t0 = time.perf_counter()
                try:
                    return original(*args, **kwargs)
                finally:
                    seconds[key] += time.perf_counter() - t0
            return timed
        return make

    with ExitStack() as stack:
        for key, (owner, name) in targets.items():
            stack.enter_context(patched(owner, name, timing(key)))
        yield seconds


def rings(model, nodes, depth: int = 3) -> np.ndarray:
    """Graph distance (springs) of every node from ``nodes``, capped at ``depth + 1``."""
    level = np.full(model.n_nodes, depth + 1)
    level[nodes] = 0
    index = model.spring_index
    for r in range(1, depth + 1):
        front = level == r - 1
        touched = np.unique(index[front[index[:, 0]] | front[index[:, 1]]].ravel())
        touched = touched[level[touched] > r]
        level[touched] = r
    return level


def pilot_run(case):
    return heart_pilot(case[4], DURATION)


def controlled_run(case):
    model, _, pilot, ts, scene = case
    return run_control(model, pilot, ts, heart_options("image"), solver=scene.solver)


def warm_start_errors(case, level) -> dict:
    """Median over steps of the largest warm-start error (µm) per ring, pilot and controlled."""
    solves = []

    def make(original):
        def recorded(self, b, x, *args, **kwargs):
            start = x.copy()
            out = original(self, b, x, *args, **kwargs)
            if b is self.system.rhs:                      # the engine's own step (not a probe solve)
                solves.append(np.linalg.norm(x - start, axis=1))
            return out
        return recorded

    names = {0: "control", 1: "ring1", 2: "ring2", 3: "ring3", 4: "farther"}
    a_um = 2.0 * HEART_DT / 3.0 * 1e3              # BDF2's a, times mm -> µm
    out = {}
    with patched(integrators.BDF2, "solve_jacobi", make):
        for label, run in (("pilot", pilot_run), ("controlled", controlled_run)):
            solves.clear()
            run(case)
            err = np.array(solves[5:]) * a_um
            out[label] = {names[r]: round(float(np.median(err[:, level == r].max(axis=1))), 4)
                          for r in names if np.any(level == r)}
    return out


def cg_if_exact_start(case, control_nodes, ring1_and_control) -> dict:
    """Mean CG iterations per controlled step as run, and when solved again from the exact
    solution at the control nodes (and their 1-ring); the run itself goes on as it was."""
    counts = {"as_run": [], "control": [], "control_and_ring1": []}

    def make(original):
        def step(self, state, dt, forces=None, *, warm_nodes=None, warm_dv=None, in_place=False):
            if forces is None or warm_nodes is None:
                return original(self, state, dt, forces, warm_nodes=warm_nodes, warm_dv=warm_dv, in_place=in_place)
            order = self.integ.extrapolation_order
            solved = original(self, state.copy(), dt, forces, warm_nodes=warm_nodes, warm_dv=warm_dv)
            counts["as_run"].append(self.integ.last_iterations)
            exact = solved.v - state.v
            for key, nodes in (("control", control_nodes), ("control_and_ring1", ring1_and_control)):
                self.integ.extrapolation_order = order
                original(self, state.copy(), dt, forces, warm_nodes=nodes, warm_dv=exact[nodes])
                counts[key].append(self.integ.last_iterations)
            self.integ.extrapolation_order = order
            return original(self, state, dt, forces, warm_nodes=warm_nodes, warm_dv=warm_dv, in_place=in_place)
        return step

    with patched(_stepper.ResponseStepper, "step", make):
        controlled_run(case)
    return {k: round(float(np.mean(v)), 3) for k, v in counts.items()}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=3, help="uninstrumented runs for the medians")
    args = parser.parse_args()
    case = heart_300_case(DURATION)
    model, _, _, ts, _ = case
    control_nodes = np.unique(ts.node)
    level = rings(model, control_nodes)
    controlled_run(case)                                       # warm-up (numba, caches)
    pilots, controls = [], []
    for _ in range(args.runs):
        pilots.append(pilot_run(case))
        controls.append(controlled_run(case))
    pilot_s = float(np.median([p.wall_time_s for p in pilots]))
    controlled_s = float(np.median([c.wall_time_s for c in controls]))
    run, traj = controls[0], pilots[0]

    with timers({"cg": (integrators.BDF2, "solve_jacobi")}) as t_pilot:
        pilot_run(case)
    with timers({"guard": (VolumeGuard, "check"), "choose": (lo.LocallyOptimal, "choose"),
                 "response_setup_colouring": (_response.CoupledResponse, "__init__"),
                 "response_setup_probe": (_response.CoupledResponse, "probe"),
                 "cg": (integrators.BDF2, "solve_jacobi")}) as t_control:
        timed = controlled_run(case)
    parts = {k: round(v, 4) for k, v in t_control.items()}
    parts["response_setup"] = round(parts.pop("response_setup_colouring") + parts.pop("response_setup_probe"), 4)
    parts["pilot_cg"] = round(t_pilot["cg"], 4)
    parts["timed_run_s"] = round(timed.wall_time_s, 4)

    starts = np.unique(ts.start)
    steps = np.arange(len(run.cg_iterations))
    since = steps - starts[np.clip(np.searchsorted(starts, steps, side="right") - 1, 0, None)]
    phases = [(0, 10), (10, 20), (20, 40), (40, 10**9)]
    by_phase = {f"{lo_}-{hi if hi < 10**9 else 'end'}":
                round(float(run.cg_iterations[(since >= lo_) & (since < hi)].mean()), 3) for lo_, hi in phases}

    result = {
        "nodes": model.n_nodes, "control_nodes": int(len(control_nodes)), "runs": args.runs,
        "pilot_s": pilot_s, "controlled_s": controlled_s, "overhead_ratio": controlled_s / pilot_s,
        "parts_s": parts,
        "cg_iterations": {"pilot": int(traj.cg_iterations.sum()), "controlled": int(run.cg_iterations.sum()),
                          "response_probe": int(run.response_iterations),
                          "pilot_per_step": round(float(traj.cg_iterations.mean()), 3),
                          "controlled_per_step": round(float(run.cg_iterations.mean()), 3), "by_phase": by_phase},
        "position_tol_um": float(case[4].solver.position_tol) * 1e3,
        "warm_start_error_um": warm_start_errors(case, level),
        "cg_if_exact_start": cg_if_exact_start(case, control_nodes, np.flatnonzero(level <= 1)),
        "ring_sizes": {str(r): int(np.sum(level == r)) for r in range(5)},
        "platform": platform.platform(),
    }
    print(f"heart, 300 control nodes: pilot {pilot_s:.3f} s, controlled {controlled_s:.3f} s, "
          f"overhead {result['overhead_ratio']:.2f}; CG {result['cg_iterations']['controlled_per_step']} "
          f"against {result['cg_iterations']['pilot_per_step']} a step", file=sys.stderr)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
