"""``heartsteer register``: fit the generic heart to a patient's contours and derive image targets.

    heartsteer register --contours DIR [--times SEGMENT.json] [--pilot PILOT.h5] [--config FILE] --out DIR

``--contours`` is a biv-me guide-point folder (``GPFile_NNN.txt`` and
``SliceInfoFile.txt``, e.g. ``segment/guidepoints``). Writes, under ``--out DIR``
(all or nothing: a temporary folder renamed when complete)::

    DIR/mesh_ed.vtu         the patient-adapted end-diastolic rest mesh (heartsteer.io.meshvtu)
    DIR/targets.h5          image targets and /frames/time (heartsteer.io.targets)
    DIR/registration.json   frame, similarity (rotation, scales), fit residuals per surface,
                            mesh quality, the warp fraction written and its ED contour
                            distances, target counts, the pilot's contour distances,
                            the frames' phase alignment with the pilot (targets.phase_alignment),
                            options, seconds per stage, and ``pilot_fit``
    DIR/pilot.yaml          the pilot's coefficients as a config fragment (heartbeat timing and
                            regional gains, Young's modulus): fitted to the contours
                            (``register.tune_pilot``, the default;
                            heartsteer.registration.pilot_fit), else the config's own; give it
                            to ``heartsteer simulate`` after the config

Without ``--pilot`` the pilot is simulated here: the heart scene's config (with the
file's overrides) on the adapted mesh, for one heartbeat period. Should it diverge (a
fitted shape can buckle in the generic beat) or squeeze a tetrahedron below
``register.pilot_min_volume_ratio`` (0.35) of its rest volume, the nonrigid warp is
first halved around the node where it failed (up to ``register.local_backoffs``, 6,
times), then the whole warp is scaled by 0.9, 0.8,
…, 0.25 and finally 0 (the similarity-aligned heart) until the pilot runs
(:func:`heartsteer.registration.first_stable`); ``registration.json`` says how
(``warp_fraction``: the global fraction, ``warp_weights``: the per-node fractions'
smallest and mean value and how many nodes were backed off, ``pilot_attempts``) and
``ed_contour_distance_mm`` measures the mesh written. With ``--pilot``, the pilot must
have been simulated on this adapted mesh (same nodes and rest positions: ``mesh_ed.vtu``
of a run without ``--pilot``, whatever warp that run settled on).
Should the pilot leave RV contours unreached at some frame (an apical slice whose RV
the generic heart's does not reach: that slice gets no RV targets there), the heart is
registered again, pilot and all, with the next (lower) RV apex of
``register.template_rv_apex_fraction`` (0.2, then 0.14 of the LV's apex-to-base length),
and the try whose pilot misses the fewest RV contours is kept (``registration.json`` →
``template.rv_apex_fraction_tried``; ``seconds.rv_apex_retries``).
The config file's ``register:`` section sets the options of
:data:`heartsteer.registration.REGISTER_SCHEMA`. The stage itself is
:func:`heartsteer.registration.pipeline.register_patient`; this module reads, calls and writes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from heartsteer.cli._common import Progress


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "register", help="fit the generic heart to a patient's contours; write mesh_ed.vtu and targets.h5",
        description="Patient frame, similarity and smooth nonrigid fit of the generic heart to the "
                    "end-diastolic contours, then in-plane targets for every frame and slice.")
    p.add_argument("--contours", type=Path, required=True, metavar="DIR",
                   help="guide-point folder (GPFile_NNN.txt and SliceInfoFile.txt)")
    p.add_argument("--times", type=Path, metavar="SEGMENT.json",
                   help="the images' frame times and cycle (segment.json of heartsteer segment); default: "
                        "frames spread evenly over the cycle, which misplaces a study of ED and ES alone")
    p.add_argument("--pilot", type=Path, metavar="PILOT.h5",
                   help="pilot trajectory simulated on the adapted mesh (default: simulate it here)")
    p.add_argument("--config", type=Path, help="YAML config: its register: section, and the heart scene keys")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder (replaced as a whole)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _given_pilot(path: Path, config: dict):
    """The pilot of ``--pilot`` (:class:`heartsteer.registration.pipeline.GivenPilot`)."""
    import numpy as np

    from heartsteer.io import hdf5
    from heartsteer.registration.pipeline import GivenPilot

    traj = hdf5.read(path)
    period = (traj.config.get("heartbeat") or {}).get("period") or config["heartbeat"]["period"]
    return GivenPilot(rest_points=np.asarray(traj.mesh["points"], float), time=traj.time, positions=traj.positions,
                      velocities=traj.velocities, period=float(period), source=str(path))


def _image_timing(path: Path | None, n_frames: int) -> dict:
    """``frame_times`` and ``image_period`` for :func:`heartsteer.registration.build_image_targets` from
    ``--times`` (empty without it: frames spread evenly over the cycle)."""
    from heartsteer.errors import InputError
    from heartsteer.io.cycle import read_cycle

    if path is None:
        return {}
    times, cycle = read_cycle(path)
    if len(times) != n_frames:
        raise InputError(f"{path}: {len(times)} frame times for the contours' {n_frames} frames")
    return {"frame_times": times, "image_period": cycle}


def run(args: argparse.Namespace) -> int:
    import sys
    import time

    from heartsteer.cli._config_file import read_stage_config, section
    from heartsteer.config import load_config
    from heartsteer.errors import InputError
    from heartsteer.io import gpfile, meshvtu, yamlfile
    from heartsteer.io.atomic import atomic_dir
    from heartsteer.io.targets import write_image_targets
    from heartsteer.registration import contour_set, register_options
    from heartsteer.registration.pipeline import register_patient

    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    options = register_options(section(read_stage_config(args.config), "register"))
    config = load_config(args.config, scene="heart")
    folder = args.contours
    if not folder.is_dir():
        raise InputError(f"{folder}: contour folder not found")
    info = folder / "SliceInfoFile.txt"
    if not info.is_file():
        raise InputError(f"{folder}: no SliceInfoFile.txt (the slice geometry)")
    contours = contour_set(gpfile.read_gpfiles(folder), gpfile.read_slice_info(info))
    timing = _image_timing(args.times, contours.n_frames)
    given = _given_pilot(args.pilot, config) if args.pilot is not None else None
    seconds["read"] = time.perf_counter() - t0

    def progress(desc: str, unit: str = "step") -> Progress:
        return Progress(desc, unit=unit, enabled=not args.quiet)

    def log(message: str) -> None:
        print(f"heartsteer register: {message}", file=sys.stderr)

    with atomic_dir(args.out) as tmp:
        def as_written(candidate):  # the mesh as every later stage will read it
            return meshvtu.read(meshvtu.write(tmp / "mesh_ed.vtu", candidate), name="heart")

        result = register_patient(contours, config, options, timing=timing, pilot=given, as_written=as_written,
                                  progress_factory=progress, log=log, seconds=seconds)
        if len(result.targets) == 0:
            raise InputError(f"{folder}: no image target could be derived (the pilot meets no contour)")
        yamlfile.write(tmp / "pilot.yaml", result.pilot_yaml,
                       header="The pilot's coefficients (heartsteer register): give it to heartsteer simulate after "
                              "the config (--config CONFIG --config pilot.yaml).")
        targets = result.targets
        write_image_targets(tmp / "targets.h5", targets.table(), frame_times=targets.frame_times, period=result.period,
                      ed_frame=options.ed_frame)
        summary = {
            "contours": str(folder),
            "pilot": str(args.pilot) if args.pilot is not None else "simulated (heart scene config)",
            "period_s": result.period,
            "n_frames": contours.n_frames,
            "image_cycle": ({"source": "frames spread evenly over the cycle (no --times)"} if not timing else
                            {"source": str(args.times), "frame_times_s": timing["frame_times"].tolist(),
                             "cycle_s": timing["image_period"]}),
            **result.summary,
        }
        summary["seconds"] = {k: round(v, 3) for k, v in seconds.items()}
        (tmp / "registration.json").write_text(json.dumps(summary, indent=2, default=float) + "\n",
                                               encoding="utf-8")
    return 0
