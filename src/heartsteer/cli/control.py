"""``heartsteer control``: steer a pilot run toward dragged or image targets (ARCHITECTURE §8, §11).

    heartsteer control --pilot FILE.h5 (--edits FILE.yaml | --targets FILE.h5) [--config FILE] --out FILE.h5

The model is rebuilt from the pilot's stored config (with ``--config`` over it: its
simulation keys and its ``control:`` section); the controlled run covers the
pilot's time span with the pilot's step. The output holds every step that had a
control force (so ``/control/forces`` replays exactly) plus the pilot's samples,
``/control/targets`` with reached flags and errors, and ``/control_paths/*``
(window start and end step, plane normal, radius of each target).

With ``--targets`` (image targets from registration) the ``control.image`` settings
replace the general ones (gentle pushes, one solve per step, no retries, targets next
to the anchors measured but not steered), and ``--vtk`` exports the pilot's sample
times only, so the controlled series steps with the pilot's.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from heartsteer.cli._common import Progress


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "control", help="run the controlled simulation of a pilot toward edits or image targets",
        description="Localized optimal control of a pilot trajectory (Jeon & Choi).")
    p.add_argument("--pilot", type=Path, required=True, help="pilot trajectory .h5 (heartsteer simulate)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--edits", type=Path, help="edits YAML (dragged targets, predefined poses)")
    src.add_argument("--targets", type=Path, help="image targets .h5 (from registration)")
    p.add_argument("--config", type=Path, help="YAML with a control: section (and simulation overrides)")
    p.add_argument("--method", choices=("locally_optimal", "adjoint", "naive"),
                   help="controller (overrides control.method)")
    p.add_argument("--vtk", type=Path, metavar="DIR",
                   help="also write a ParaView series to DIR (with image targets from a register folder, its "
                        "mesh_ed.vtu adds the AHA segments and strains as point data)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--out", type=Path, required=True, help="controlled trajectory, .h5")
    p.set_defaults(func=run)


def user_sections(path: Path | None) -> tuple[dict, dict, list | None]:
    """(simulation keys, control section, edits or None) of a user's YAML config."""
    from heartsteer.cli._config_file import read_stage_config, section
    from heartsteer.config import SCHEMA

    if path is None:
        return {}, {}, None
    user = read_stage_config(path)
    sim = {k: v for k, v in user.items() if k in SCHEMA["properties"] and k != "scene"}
    return sim, section(user, "control"), user.get("edits")


def load_targets(args_edits, args_targets, edits_inline, pilot, model, options):
    """The TargetSet of an edits file, an image-targets file, or inline edits."""
    from heartsteer.control import image_target_set, resolve_edits
    from heartsteer.errors import InputError
    from heartsteer.io import edits as edits_io

    if args_targets is not None:
        from heartsteer.control.targets import near_nodes

        table = edits_io.read_target_table(args_targets)
        passive = near_nodes(model.rest_points, model.anchor_nodes, options.image.anchor_clearance)
        return image_target_set(table, pilot, fixed=model.fixed, radius=options.radius,
                             window=options.window.image_window, passive=passive)
    if args_edits is not None:
        edits = edits_io.read(args_edits)
    elif edits_inline is not None:
        edits = edits_io.validate_edits(edits_inline, where="config edits")
    else:
        raise InputError("no edits: give --edits FILE (or an edits: list in the config)")
    return resolve_edits(edits, pilot, fixed=model.fixed, rest_points=model.rest_points,
                         radius=options.radius, alpha=options.window.alpha,
                         min_window_steps=options.window.min_steps)


def write_controlled(out: Path, model, run, config: dict, *, t0: float, frame_times=None) -> Path:
    """Write a :class:`~heartsteer.control.ControlledRun` as a trajectory file (§6)."""
    import json

    import numpy as np

    from heartsteer.io import hdf5
    from heartsteer.scenes import model_arrays

    mesh, springs = model_arrays(model)
    ts = run.targets
    extra = {"cg_iterations": run.cg_iterations, "steps": run.steps,
             "control_paths/start": ts.start, "control_paths/end": ts.end,
             "control_paths/normal": ts.normal, "control_paths/radius": ts.radius,
             "control_paths/source": ts.source,
             "control_track/nodes": run.track_nodes, "control_track/steps": run.track_steps,
             "control_track/positions": run.track_positions}
    if frame_times is not None:
        extra["frames/time"] = np.asarray(frame_times, float)
    # which windows fell back from their planned control, by first step (JSON: {"241": "uncontrolled"})
    fallbacks = {str(start): label for start, label in run.info.get("fallbacks", {}).items()}
    attrs = {"control_method": run.method, "control_attempts": np.asarray(run.attempts, np.int64),
             "control_sum_u2_h": float(run.effort["sum_u2_h"]), "control_max_u": float(run.effort["max_u"]),
             "control_response_iterations": int(run.response_iterations),
             "control_redone_with_margin": np.asarray(run.info.get("redone_with_margin", []), np.int64),
             "control_fallbacks_json": json.dumps(fallbacks),
             # how the stretch after the last window ran when running it uncontrolled collapsed
             "control_tail_json": json.dumps(run.info.get("tail") or {})}
    return hdf5.write(out, mesh=mesh, springs=springs, time=run.time, positions=run.positions,
                      velocities=run.velocities, dt=run.dt, integrator=run.integrator,
                      wall_time_s=run.wall_time_s, config=config, control_forces=run.forces,
                      targets=run.target_table(t0), extra=extra, attrs=attrs)


def run(args: argparse.Namespace) -> int:
    from heartsteer.config import deep_merge, validate
    from heartsteer.control import PilotMotion, control_options, run_control
    from heartsteer.errors import InputError
    from heartsteer.io import hdf5
    from heartsteer.scenes import build_scene

    traj = hdf5.read(args.pilot)
    config = traj.config
    if not config.get("scene"):
        raise InputError(f"{args.pilot}: the pilot file holds no config to rebuild its model from")
    sim, control, inline = user_sections(args.config)
    config = deep_merge({k: v for k, v in config.items() if k not in ("control", "edits")}, sim)
    validate(config)
    if args.method:
        control = deep_merge(control, {"method": args.method})
    options = control_options(control)
    section = options.section  # as configured: the image settings below are applied, not written over it
    scene = build_scene(config)
    model = scene.model
    if model.n_nodes != traj.positions.shape[1]:
        raise InputError(f"{args.pilot}: the pilot has {traj.positions.shape[1]} nodes but its config "
                         f"rebuilds a model of {model.n_nodes}")
    pilot = PilotMotion.from_trajectory(traj)
    if args.targets is not None:
        options = options.for_image_targets()
    targets = load_targets(args.edits, args.targets, inline, pilot, model, options)
    progress = Progress(f"control {model.name}", enabled=not args.quiet)
    try:
        result = run_control(model, pilot, targets, options,
                             integrator=str(traj.attrs.get("integrator", config["simulation"]["integrator"])),
                             solver=scene.solver, progress=progress)
    finally:
        progress.close()
    frame_times = None
    if args.targets is not None:
        from heartsteer.io.targets import read_frame_times

        frame_times = read_frame_times(args.targets)
    write_controlled(args.out, model, result, {**config, "control": section}, t0=pilot.t0,
                     frame_times=frame_times)
    if args.vtk is not None:
        from heartsteer.cli.export import export_trajectory

        heart_mesh = args.targets.parent / "mesh_ed.vtu" if args.targets is not None else None
        export_trajectory(args.out, args.vtk, pilot=args.pilot, at_pilot_samples=True,
                          heart_mesh=heart_mesh if heart_mesh is not None and heart_mesh.is_file() else None)
    reached = int(result.reached.sum())
    print(f"{args.out}: {reached}/{len(result.reached)} targets reached")
    return 0
