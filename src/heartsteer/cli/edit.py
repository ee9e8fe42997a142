"""``heartsteer edit``: pilot and controlled run of any scene with dragged targets, in one go.

    heartsteer edit --scene S --edits FILE.yaml --out FILE.h5 [--config FILE] [--pilot-out FILE.h5]

``S`` is a built-in scene (``thin_shell``, ``skirt``, ``heart``) or a scene YAML
(e.g. ``configs/scenes/fig3_drag.yaml``) whose ``control:`` section configures the
controller; ``--config`` goes over it. The edits come from ``--edits`` or, if it is
not given, from the scene file's ``edits:`` list.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from heartsteer.cli._common import Progress, positive


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "edit", help="simulate a scene and steer it toward dragged targets (pilot + controlled)",
        description="Run the pilot of a scene, then the controlled run toward the edits.")
    p.add_argument("--scene", required=True, help="thin_shell | skirt | heart, or a scene YAML file")
    p.add_argument("--edits", type=Path, help="edits YAML (default: the scene file's edits:)")
    p.add_argument("--config", type=Path, help="YAML over the scene (simulation keys, control:)")
    p.add_argument("--method", choices=("locally_optimal", "adjoint", "naive"))
    p.add_argument("--duration", type=float, help="simulated time, s")
    p.add_argument("--dt", type=float, help="time step, s")
    p.add_argument("--pilot-out", type=Path, help="also write the pilot trajectory here")
    p.add_argument("--vtk", type=Path, metavar="DIR", help="also write a ParaView series to DIR")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--out", type=Path, required=True, help="controlled trajectory, .h5")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from heartsteer.cli.control import load_targets, user_sections, write_controlled
    from heartsteer.config import SCENES, deep_merge, load_config, read_yaml
    from heartsteer.control import PilotMotion, control_options, run_control
    from heartsteer.dynamics import simulate
    from heartsteer.dynamics.simulate import output_stride
    from heartsteer.errors import InputError
    from heartsteer.io import hdf5
    from heartsteer.scenes import build_scene, model_arrays

    scene_file = None
    if args.scene in SCENES:
        scene_name = args.scene
    else:
        scene_file = Path(args.scene)
        if not scene_file.is_file():
            raise InputError(f"--scene {args.scene}: not a built-in scene ({', '.join(SCENES[:3])}) "
                             "and no such file")
        scene_name = read_yaml(scene_file).get("scene")
    overrides: dict = {"simulation": {}}
    for key, value in (("dt", args.dt), ("duration", args.duration)):
        if value is not None:
            overrides["simulation"][key] = positive(f"--{key}", value)
    sim_user, control_user, edits_user = user_sections(args.config)
    config = load_config(scene_file, scene=scene_name, overrides=deep_merge(sim_user, overrides))
    _, control_scene, edits_scene = user_sections(scene_file)
    control = deep_merge(control_scene, control_user)
    if args.method:
        control = deep_merge(control, {"method": args.method})
    options = control_options(control)
    inline = edits_user if edits_user is not None else edits_scene
    if args.edits is None and inline is None:
        # before the pilot runs: it may take minutes
        beside = None if scene_file is None else scene_file.with_name(scene_file.stem + ".edits.yaml")
        hint = f" ({beside} is beside the scene)" if beside is not None and beside.is_file() else ""
        raise InputError(f"no edits: give --edits FILE{hint}, or an edits: list in the scene or --config file")
    scene = build_scene(config)
    model, sim = scene.model, config["simulation"]
    progress = Progress(f"pilot {model.name}", enabled=not args.quiet)
    try:
        traj = simulate(model, dt=sim["dt"], duration=sim["duration"], integrator=sim["integrator"],
                        solver=scene.solver, output_every=1, progress=progress)
    finally:
        progress.close()
    if args.pilot_out is not None:
        keep = slice(None, None, output_stride(sim["dt"], sim.get("output_dt")))
        idx = list(range(len(traj.time)))[keep]
        if idx[-1] != len(traj.time) - 1:
            idx.append(len(traj.time) - 1)
        mesh, springs = model_arrays(model)
        hdf5.write(args.pilot_out, mesh=mesh, springs=springs, time=traj.time[idx],
                   positions=traj.positions[idx], velocities=traj.velocities[idx], dt=traj.dt,
                   integrator=traj.integrator, wall_time_s=traj.wall_time_s, config=config,
                   extra={"cg_iterations": traj.cg_iterations})
    pilot = PilotMotion.from_trajectory(traj)
    targets = load_targets(args.edits, None, inline, pilot, model, options)
    progress = Progress(f"control {model.name}", enabled=not args.quiet)
    try:
        result = run_control(model, pilot, targets, options, integrator=sim["integrator"],
                             solver=scene.solver, progress=progress)
    finally:
        progress.close()
    write_controlled(args.out, model, result, {**config, "control": options.section}, t0=pilot.t0)
    if args.vtk is not None:
        from heartsteer.cli.export import export_trajectory

        export_trajectory(args.out, args.vtk, pilot=args.pilot_out)
    print(f"{args.out}: {int(result.reached.sum())}/{len(result.reached)} targets reached "
          f"(pilot {traj.wall_time_s:.2f} s, controlled {result.wall_time_s:.2f} s)")
    return 0
