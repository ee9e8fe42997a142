"""A small but real patient results folder (ARCHITECTURE §1) built from the phantom sample.

segment (the phantom's true guide points, passed through) → register → a pilot
simulated on the adapted mesh with the heart scene's keys → a *synthetic* controlled
run: the pilot plus a smooth in-plane push of a few target nodes that brings each
exactly onto its target at the target time, with known forces. The report only reads
files, so a controlled run whose numbers are known by construction tests it better
than a slow real one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[3]
PHANTOM = REPO / "sample_data" / "phantom01"

#: Target frames and rows of the synthetic controlled run.
TARGET_FRAMES = (4, 8)
ROWS_PER_FRAME = 6
PUSH_WIDTH_S = 0.06


def fixture_metrics(patient_id: str, n_slices: int = 8, n_frames: int = 20) -> dict:
    """A metrics.json with the ARCHITECTURE §8 keys and per-frame distances."""
    rng = np.random.default_rng(3)
    per_frame = {}
    for run, scale in (("pilot", 2.0), ("controlled", 1.0)):
        per_frame[run] = {t: {str(s): [None if (s == n_slices and t == "rv_endo") else round(float(v), 3)
                                       for v in scale * (0.5 + rng.random(n_frames))]
                              for s in range(1, n_slices + 1)} for t in ("lv_endo", "lv_epi", "rv_endo")}
    return {
        "patient_id": patient_id,
        "contour_distance_mm": {"pilot": {"lv_endo": 2.0, "lv_epi": 2.25, "rv_endo": 2.5},
                                "controlled": {"lv_endo": 1.0, "lv_epi": 1.25, "rv_endo": 2.75}},
        "contour_distance_mm_per_frame": per_frame,
        "targets": {"count": 12, "reached_fraction": 0.75, "error_mm_median": 0.25, "error_mm_max": 1.5},
        "effort": {"sum_u2_h": 1234.5, "max_u": 67.0},
        "pattern": {"step_length_correlation": 0.95, "jerk_ratio": 1.25, "jerk_ratio_sampled": 1.125},
        "timing_s": {"segment": 1.0, "register": 2.0, "simulate": 3.0, "control": 4.0, "report": 5.0},
    }


def _pilot(mesh_path: Path, out: Path) -> None:
    from heartsteer.config import load_config
    from heartsteer.dynamics import simulate
    from heartsteer.dynamics.simulate import output_stride
    from heartsteer.io import hdf5, meshvtu
    from heartsteer.scenes import build_scene, model_arrays

    config = load_config(None, scene="heart")
    scene = build_scene(config, mesh=meshvtu.read(mesh_path))
    sim = config["simulation"]
    traj = simulate(scene.model, dt=sim["dt"], duration=0.8, integrator=sim["integrator"], solver=scene.solver,
                    output_every=output_stride(sim["dt"], sim.get("output_dt")))
    mesh, springs = model_arrays(scene.model)
    hdf5.write(out, mesh=mesh, springs=springs, time=traj.time, positions=traj.positions,
               velocities=traj.velocities, dt=traj.dt, integrator=traj.integrator,
               wall_time_s=traj.wall_time_s, config=config)


def _controlled(pilot_path: Path, targets_path: Path, out: Path) -> dict:
    """The synthetic controlled run; returns what was built (for the tests' expectations)."""
    from heartsteer.io import edits, hdf5, targets
    from heartsteer.io.tables import TARGET_DTYPE
    from heartsteer.report.data import positions_at

    pilot = hdf5.read(pilot_path)
    table = edits.read_target_table(targets_path)
    frame_times = targets.read_frame_times(targets_path)
    rows = []
    for f in TARGET_FRAMES:
        idx = np.flatnonzero(table["frame"] == f)
        # distinct nodes, spread over the frame's rows
        _, first = np.unique(table["node"][idx], return_index=True)
        rows.extend(idx[np.sort(first)][:: max(1, len(first) // ROWS_PER_FRAME)][:ROWS_PER_FRAME].tolist())
    rows = np.array(rows)
    nodes, times = table["node"][rows], table["time"][rows]
    tgt, normal = table["target"][rows], table["normal"][rows]
    dt = float(pilot.attrs["dt"])
    time = np.round(np.arange(0, int(round(pilot.time[-1] / dt)) + 1) * dt, 9)
    q = positions_at(pilot.time, pilot.positions, time)
    v = positions_at(pilot.time, pilot.velocities, time)
    forces = np.zeros_like(q)
    for c, t, target, n in zip(nodes, times, tgt, normal):
        here = positions_at(pilot.time, pilot.positions[:, [c]], [t])[0, 0]
        shift = target - here
        shift -= (shift @ n) * n / (n @ n)          # in-plane only
        w = np.exp(-0.5 * ((time - t) / PUSH_WIDTH_S) ** 2)
        q[:, c] += w[:, None] * shift
        forces[:, c] += w[:, None] * 10.0 * shift
    reached_q = np.array([positions_at(time, q[:, [c]], [t])[0, 0] for c, t in zip(nodes, times)])
    e = reached_q - tgt
    e -= np.sum(e * normal, axis=1, keepdims=True) * normal / np.sum(normal * normal, axis=1, keepdims=True)
    error = np.linalg.norm(e, axis=1)
    rec = np.zeros(len(rows), TARGET_DTYPE)
    rec["node"], rec["time"], rec["target"] = nodes, times, tgt
    rec["frame"], rec["slice"], rec["weight"] = table["frame"][rows], table["slice"][rows], 1.0
    rec["error_mm"], rec["reached"] = error, error <= 0.5
    sq = np.einsum("tni,tni->tn", forces, forces)
    hdf5.write(out, mesh=pilot.mesh, springs=pilot.springs, time=time, positions=q, velocities=v, dt=dt,
               integrator=pilot.attrs["integrator"], wall_time_s=0.0,
               config={**pilot.config, "control": {"radius": 0.5}},
               control_forces=forces, targets=rec,
               extra={"frames/time": frame_times, "control_paths/normal": normal,
                      "control_paths/radius": np.full(len(rows), 0.5)},
               attrs={"control_sum_u2_h": float(sq.sum() * dt), "control_max_u": float(np.sqrt(sq.max()))})
    return {"nodes": nodes, "times": times, "targets": tgt, "forces_sum": np.linalg.norm(forces, axis=2).sum(axis=0)}


def build_results(root: Path) -> dict:
    """Make ``root`` a results folder; returns facts the tests check against."""
    from heartsteer.cli.main import main

    seg = root / "segment"
    code = main(["segment", "--input", str(PHANTOM / "nifti"), "--format", "nifti", "--method", "guidepoints",
                 "--guidepoints", str(PHANTOM / "truth" / "guidepoints"), "--out", str(seg),
                 "--patient-id", "phantom01", "--quiet"])
    assert code == 0
    code = main(["register", "--contours", str(seg / "guidepoints"), "--out", str(root / "register"), "--quiet"])
    assert code == 0
    _pilot(root / "register" / "mesh_ed.vtu", root / "simulate" / "pilot.h5")
    facts = _controlled(root / "simulate" / "pilot.h5", root / "register" / "targets.h5",
                        root / "control" / "controlled.h5")
    return facts


_FACTS: dict[str, dict] = {}


def session_results(tmp_path_factory) -> tuple[Path, dict]:
    """The session's results folder, built once however many modules ask for it."""
    import pytest

    if not (PHANTOM / "nifti").is_dir():
        pytest.skip(f"{PHANTOM} is absent (make sample-data)")
    root = tmp_path_factory.getbasetemp() / "report-results" / "phantom01"
    key = str(root)
    if key not in _FACTS:
        root.parent.mkdir(parents=True, exist_ok=True)
        _FACTS[key] = build_results(root)
    return root, _FACTS[key]
