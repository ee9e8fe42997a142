"""``heartsteer simulate``: run a scene or a mesh and write its HDF5 trajectory."""

from __future__ import annotations

import argparse
from pathlib import Path

from heartsteer.cli._common import Progress, positive


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "simulate", help="simulate a scene or mesh (pilot run) and write an HDF5 trajectory",
        description="Simulate a built-in scene or any mesh file with the mass-spring engine.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--scene", choices=("thin_shell", "skirt", "heart"), help="built-in scene")
    src.add_argument("--mesh", type=Path, help="mesh file (VTU, VTK, OBJ, STL, ...) instead of a scene")
    p.add_argument("--config", type=Path, action="append",
                   help="YAML config (keys of configs/scenes/*.yaml); given again, each file goes over the one "
                        "before (e.g. --config config.yaml --config register/pilot.yaml, the patient-tuned pilot)")
    p.add_argument("--duration", type=float, help="simulated time, s (overrides the config)")
    p.add_argument("--dt", type=float, help="time step, s (overrides the config)")
    p.add_argument("--integrator", choices=("bdf2", "backward_euler", "symplectic_euler"))
    p.add_argument("--output-dt", type=float, help="interval between stored samples, s")
    p.add_argument("--vtk", type=Path, metavar="DIR", help="also write a ParaView series to DIR")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--out", type=Path, required=True, help="output trajectory, .h5")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from heartsteer.config import load_config
    from heartsteer.dynamics import simulate
    from heartsteer.dynamics.simulate import output_stride
    from heartsteer.io import hdf5
    from heartsteer.io.meshvtu import is_heart_mesh
    from heartsteer.scenes import build_scene, model_arrays

    overrides: dict = {"simulation": {}}
    scene_name = args.scene
    if args.mesh is not None:
        overrides["mesh"] = {"file": str(args.mesh)}
        # A heart from `heartsteer register` beats as the heart scene, on its own shape.
        scene_name = "heart" if is_heart_mesh(args.mesh) else "mesh"
    for key, value in (("dt", args.dt), ("duration", args.duration), ("output_dt", args.output_dt)):
        if value is not None:
            overrides["simulation"][key] = positive(f"--{key.replace('_', '-')}", value)
    if args.integrator:
        overrides["simulation"]["integrator"] = args.integrator
    config = load_config(args.config, scene=scene_name, overrides=overrides)
    scene = build_scene(config)
    sim = config["simulation"]
    progress = Progress(f"simulate {scene.model.name}", enabled=not args.quiet)
    try:
        traj = simulate(scene.model, dt=sim["dt"], duration=sim["duration"],
                        integrator=sim["integrator"], solver=scene.solver,
                        output_every=output_stride(sim["dt"], sim.get("output_dt")),
                        progress=progress)
    finally:
        progress.close()
    mesh, springs = model_arrays(scene.model)
    hdf5.write(args.out, mesh=mesh, springs=springs, time=traj.time, positions=traj.positions,
               velocities=traj.velocities, dt=traj.dt, integrator=traj.integrator,
               wall_time_s=traj.wall_time_s, config=config,
               extra={"cg_iterations": traj.cg_iterations})
    if args.vtk is not None:
        from heartsteer.cli.export import export_trajectory

        export_trajectory(args.out, args.vtk)
    return 0
