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
:data:`heartsteer.registration.REGISTER_SCHEMA`.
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


def _register_section(path: Path | None) -> dict:
    from heartsteer.config import read_yaml
    from heartsteer.errors import ConfigError

    if path is None:
        return {}
    section = read_yaml(path).get("register") or {}
    if not isinstance(section, dict):
        raise ConfigError(f"{path}: config key register must be a mapping")
    return section


def _shaped_here(config: dict) -> bool:
    """Whether registration may choose the heart's shape: the scene heart, not a mesh file."""
    return config["scene"] == "heart" and not (config.get("mesh") or {}).get("file")


def _generic_heart(config: dict, contours, options, rv_apex_fraction: float | None = None):
    """The generic heart to register, and how it was chosen (for registration.json): the
    config's, or (scene heart, ``mesh.rv_arc_apex_deg`` not set) the candidate of
    ``register.template_rv_arc_apex_deg`` whose similarity fit meets the RV best (the
    fewest RV contours missed, then the smallest distance). ``rv_apex_fraction``: build
    it with that RV apex height."""
    from heartsteer.config import deep_merge
    from heartsteer.registration import rank_templates
    from heartsteer.scenes import build_mesh

    if rv_apex_fraction is not None:
        config = deep_merge(config, {"mesh": {"rv_apex_fraction": float(rv_apex_fraction)}})
    mesh_keys = config.get("mesh") or {}
    height = {"rv_apex_fraction": mesh_keys["rv_apex_fraction"]} if "rv_apex_fraction" in mesh_keys else {}
    candidates = options.template_rv_arc_apex_deg
    if not _shaped_here(config) or "rv_arc_apex_deg" in mesh_keys or not candidates:
        return build_mesh(config), {"chosen_by": "config", "rv_arc_apex_deg": mesh_keys.get("rv_arc_apex_deg"),
                                    **height}
    meshes = [build_mesh(deep_merge(config, {"mesh": {"rv_arc_apex_deg": a}})) for a in candidates]
    scores = rank_templates(meshes, contours, options)
    best = min(range(len(meshes)), key=lambda i: (scores[i]["missed"], scores[i]["rv_endo_mm"]))
    return meshes[best], {"chosen_by": "similarity fit of the RV", "rv_arc_apex_deg": candidates[best], **height,
                          "candidates": [{"rv_arc_apex_deg": a, **sc} for a, sc in zip(candidates, scores)]}


def _rv_apex_heights(config: dict, options, pilot_given: bool) -> list[float | None]:
    """The RV apex heights to try in turn (None: the configured heart as it is): those of
    ``register.template_rv_apex_fraction`` for the scene heart whose ``mesh.rv_apex_fraction``
    the config leaves open, without ``--pilot`` (a given pilot fixes the mesh); the first
    only with it."""
    heights = list(options.template_rv_apex_fraction)
    if not _shaped_here(config) or "rv_apex_fraction" in (config.get("mesh") or {}) or not heights:
        return [None]
    return heights[:1] if pilot_given else heights


def _pilot_from_file(path: Path, fit, config: dict):
    """(adapted mesh, per-node warp weights, pilot sampler, period) of a pilot simulated on one of the
    meshes this fit makes (the full warp, or one :func:`first_stable` backed off to)."""
    import numpy as np

    from heartsteer.errors import InputError
    from heartsteer.io import hdf5
    from heartsteer.registration import PilotSampler

    traj = hdf5.read(path)
    rest = np.asarray(traj.mesh["points"], float)
    if rest.shape != fit.mesh.points.shape:
        raise InputError(f"{path}: the pilot has {len(rest)} nodes but the adapted mesh has {fit.mesh.n_nodes}")
    weights, _ = fit.warp_of(rest)
    candidate = fit.with_warp(weights)
    off = float(np.abs(rest - candidate.points).max())
    if off > 1e-3:
        raise InputError(f"{path}: the pilot was not simulated on this adapted mesh (rest positions differ by "
                         f"up to {off:.3g} mm); simulate it on mesh_ed.vtu or leave --pilot out")
    period = (traj.config.get("heartbeat") or {}).get("period") or config["heartbeat"]["period"]
    return candidate, weights, PilotSampler(traj.time, traj.positions, traj.velocities), float(period)


def _simulate_pilot(mesh, config: dict, quiet: bool, min_volume_ratio: float | None = None):
    """The pilot on ``mesh``; raises DivergenceError if it diverges or squeezes a tetrahedron
    below ``min_volume_ratio`` of its rest volume at any stored sample."""
    import numpy as np

    from heartsteer.dynamics import simulate
    from heartsteer.dynamics.simulate import output_stride
    from heartsteer.errors import DivergenceError
    from heartsteer.registration import PilotSampler, smallest_volume_ratio
    from heartsteer.scenes import build_scene

    scene = build_scene(config, mesh=mesh)
    sim = config["simulation"]
    period = float(config["heartbeat"]["period"])
    duration = max(float(sim["duration"]), period)
    progress = Progress("register: pilot", enabled=not quiet)
    try:
        traj = simulate(scene.model, dt=sim["dt"], duration=duration, integrator=sim["integrator"],
                        solver=scene.solver, output_every=output_stride(sim["dt"], sim.get("output_dt")),
                        progress=progress)
    finally:
        progress.close()
    cells = np.asarray(mesh.cells)
    if min_volume_ratio is not None and cells.ndim == 2 and cells.shape[1] == 4 and len(cells):
        ratio, k, worst = smallest_volume_ratio(traj.positions, mesh.points, cells)
        if ratio < min_volume_ratio:
            raise DivergenceError(f"a tetrahedron squeezed to {ratio:.2f} of its rest volume",
                                  step=int(round((traj.time[k] - traj.time[0]) / sim["dt"])),
                                  time=float(traj.time[k]), node=int(cells[worst, 0]))
    return PilotSampler(traj.time, traj.positions, traj.velocities), period


def _image_timing(path: Path | None, n_frames: int) -> dict:
    """``frame_times`` and ``image_period`` for :func:`heartsteer.registration.image_targets` from
    ``--times`` (empty without it: frames spread evenly over the cycle)."""
    from heartsteer.errors import InputError
    from heartsteer.io.cycle import read_cycle

    if path is None:
        return {}
    times, cycle = read_cycle(path)
    if len(times) != n_frames:
        raise InputError(f"{path}: {len(times)} frame times for the contours' {n_frames} frames")
    return {"frame_times": times, "image_period": cycle}


def _tune_pilot(mesh, config: dict, contours, options, quiet: bool, timing: dict):
    """The pilot coefficients fitted to the contours (heartsteer.registration.pilot_fit), the tuned
    config and its pilot at the config's dt; or None when the tuned pilot fails at that dt."""
    import numpy as np

    from heartsteer.clinical.discs import disc_volumes_ml
    from heartsteer.config import deep_merge, validate
    from heartsteer.errors import DivergenceError, InputError
    from heartsteer.registration import contour_surfaces, simulation_times
    from heartsteer.registration.pilot_fit import ContractionMeasure, match_contraction, tune_pilot
    from heartsteer.scenes import pilot_coefficients, pilot_overrides

    period = float(config["heartbeat"]["period"])

    def tuned(c, **simulation):
        cfg = deep_merge(config, pilot_overrides(c, config))
        cfg["simulation"].update(simulation)
        validate(cfg)
        return cfg

    def run_fast(c):
        try:
            return _simulate_pilot(mesh, tuned(c, dt=options.pilot_fit_dt), True, options.pilot_min_volume_ratio)[0]
        except DivergenceError:
            return None

    progress = Progress("register: pilot fit", unit="run", enabled=not quiet)
    try:
        surfaces = contour_surfaces(mesh)
        if options.pilot_fit_method == "contraction":
            measure = ContractionMeasure(contours, surfaces, ed_frame=options.ed_frame,
                                         gradient=options.pilot_fit_gradient)
            tuning = match_contraction(run_fast, pilot_coefficients(config), measure,
                                       np.linspace(0.0, period, 41)[:-1], max_runs=options.pilot_fit_runs,
                                       progress=lambda runs, best: progress(runs, options.pilot_fit_runs))
        else:
            curves = {}
            for typ in ("lv_endo", "rv_endo"):
                if typ in options.target_types:
                    try:
                        curves[typ] = (surfaces[typ], disc_volumes_ml(contours, type=typ)[0])
                    except InputError:
                        pass  # no short-axis contour of the type: distances only
            tuning = tune_pilot(run_fast, pilot_coefficients(config), contours, surfaces,
                                simulation_times(contours.n_frames, period=period, ed_frame=options.ed_frame,
                                                 **timing), options,
                                rest=mesh.points, volume_curves=curves,
                                progress=lambda runs, best: progress(runs, options.pilot_fit_runs))
    finally:
        progress.close()
    # The search ran at pilot_fit_dt: a pilot near the gain where it fails may fail at the config's
    # dt. Then the coefficients go halfway back to the start, up to three times.
    fitted, failures = dict(tuning.coefficients), []
    for k in range(4):
        c = {name: tuning.start[name] + (v - tuning.start[name]) * 0.5**k for name, v in fitted.items()}
        cfg = tuned(c)
        try:
            pilot = _simulate_pilot(mesh, cfg, quiet, options.pilot_min_volume_ratio)
        except DivergenceError as exc:
            failures.append(str(exc))
            continue
        if k:
            tuning.reason = (f"the fitted pilot failed at dt {config['simulation']['dt']:g} s ({failures[0]}); "
                             f"kept {0.5**k:g} of its change from the start")
            tuning.coefficients = c
        return tuning, cfg, pilot
    tuning.reason = f"the tuned pilot failed at dt {config['simulation']['dt']:g} s ({failures[0]}); the generic kept"
    tuning.coefficients = dict(tuning.start)
    return tuning, None, None


def run(args: argparse.Namespace) -> int:
    import sys
    import time
    from types import SimpleNamespace

    import numpy as np

    from heartsteer.config import load_config
    from heartsteer.errors import InputError
    from heartsteer.io import gpfile, meshvtu
    from heartsteer.io._atomic import atomic_dir
    from heartsteer.io.targets import write_targets
    from heartsteer.registration import (compare_frame, contour_set, contour_surfaces, first_stable,
                                         image_targets, register_mesh, register_options, summarize_distances,
                                         tet_quality)

    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    options = register_options(_register_section(args.config))
    config = load_config(args.config, scene="heart")
    folder = args.contours
    if not folder.is_dir():
        raise InputError(f"{folder}: contour folder not found")
    info = folder / "SliceInfoFile.txt"
    if not info.is_file():
        raise InputError(f"{folder}: no SliceInfoFile.txt (the slice geometry)")
    contours = contour_set(gpfile.read_gpfiles(folder), gpfile.read_slice_info(info))
    timing = _image_timing(args.times, contours.n_frames)
    seconds["read"] = time.perf_counter() - t0

    with atomic_dir(args.out) as tmp:
        def written(candidate):  # the mesh as every later stage will read it
            return meshvtu.read(meshvtu.write(tmp / "mesh_ed.vtu", candidate), name="heart")

        def run_pilot(candidate):
            mesh = written(candidate)
            return mesh, _simulate_pilot(mesh, config, args.quiet, options.pilot_min_volume_ratio)

        def warn(failed, exc, following):
            print(f"heartsteer register: the pilot diverged on the adapted mesh with {failed} "
                  f"({exc}); trying {following}", file=sys.stderr)

        def register_with(height):
            """The generic heart with this RV apex height, fitted, its pilot and its targets."""
            t = time.perf_counter()
            generic, template = _generic_heart(config, contours, options, height)
            spent = {"template": time.perf_counter() - t}
            fit = register_mesh(generic, contours, options)
            spent.update({f"fit_{k}": v for k, v in fit.seconds.items()})
            t1 = time.perf_counter()
            if args.pilot is not None:
                candidate, weights, pilot, period = _pilot_from_file(args.pilot, fit, config)
                mesh, attempts = written(candidate), []
            else:
                mesh, (pilot, period), weights, attempts = first_stable(fit, run_pilot, on_retry=warn,
                                                                        local_tries=options.local_backoffs)
            spent["pilot"] = time.perf_counter() - t1
            t2 = time.perf_counter()
            targets = image_targets(pilot, contour_surfaces(mesh), contours, period=period, options=options,
                                    fixed=mesh.fixed, **timing)
            spent["targets"] = time.perf_counter() - t2
            rv = targets.pilot_distances.get("rv_endo", {})
            score = (int(rv.get("missed", 0)), float(rv.get("symmetric_mm", np.inf)))
            return SimpleNamespace(generic=generic, template=template, fit=fit, mesh=mesh, weights=weights,
                                   attempts=attempts, period=period, targets=targets, seconds=spent, score=score)

        # While the pilot leaves RV contours unreached in some frame (their slice gets no
        # targets there), the next, lower RV apex is tried; the try missing the fewest is kept.
        heights = _rv_apex_heights(config, options, args.pilot is not None)
        tries, best = [], None
        for i, height in enumerate(heights):
            attempt = register_with(height)
            tries.append(attempt)
            if best is None or attempt.score < best.score:
                best = attempt
            if attempt.score[0] == 0:
                break
            if i + 1 < len(heights):
                print(f"heartsteer register: the pilot leaves {attempt.score[0]} RV contours unreached with the "
                      f"RV apex at {height:g} of the LV's length; trying {heights[i + 1]:g}", file=sys.stderr)
        if best is not tries[-1]:
            written(best.mesh)
        generic, template, fit, mesh, targets, period = (best.generic, best.template, best.fit, best.mesh,
                                                          best.targets, best.period)
        weights, attempts = best.weights, best.attempts
        seconds.update(best.seconds)
        if len(tries) > 1:
            seconds["rv_apex_retries"] = sum(sum(t.seconds.values()) for t in tries if t is not best)
        if heights != [None]:
            template["rv_apex_fraction_tried"] = [
                {"rv_apex_fraction": h, "pilot_rv_endo_missed": t.score[0], "pilot_rv_endo_mm": t.score[1]}
                for h, t in zip(heights, tries)]
        tuning = None
        generic_pilot_mm = targets.pilot_distances
        if options.tune_pilot and args.pilot is None:
            t3 = time.perf_counter()
            tuning, tuned_config, tuned_pilot = _tune_pilot(mesh, config, contours, options, args.quiet, timing)
            if tuned_config is not None:
                pilot, period = tuned_pilot
                targets = image_targets(pilot, contour_surfaces(mesh), contours, period=period, options=options,
                                        fixed=mesh.fixed, **timing)
                config = tuned_config
            seconds["pilot_fit"] = time.perf_counter() - t3
        from heartsteer.io import yamlfile
        from heartsteer.scenes import pilot_coefficients, pilot_overrides

        yamlfile.write(tmp / "pilot.yaml", pilot_overrides(pilot_coefficients(config), config),
                   header="The pilot's coefficients (heartsteer register): give it to heartsteer simulate after the "
                          "config (--config CONFIG --config pilot.yaml).")
        final = summarize_distances(compare_frame(mesh.points, contour_surfaces(mesh), contours, options.ed_frame))
        written_quality = tet_quality(generic.points, mesh.points, mesh.cells)
        if len(targets) == 0:
            raise InputError(f"{folder}: no image target could be derived (the pilot meets no contour)")
        write_targets(tmp / "targets.h5", targets.table(), frame_times=targets.frame_times, period=period,
                      ed_frame=options.ed_frame)
        summary = {
            "contours": str(folder),
            "pilot": str(args.pilot) if args.pilot is not None else "simulated (heart scene config)",
            "period_s": period,
            "n_frames": contours.n_frames,
            "image_cycle": ({"source": "frames spread evenly over the cycle (no --times)"} if not timing else
                            {"source": str(args.times), "frame_times_s": timing["frame_times"].tolist(),
                             "cycle_s": timing["image_period"]}),
            "mesh": {"nodes": mesh.n_nodes, "tetrahedra": int(len(mesh.cells))},
            "warp_fraction": float(np.max(weights)),
            "warp_weights": {"min": float(np.min(weights)), "mean": float(np.mean(weights)),
                             "nodes_backed_off": int(np.sum(weights < np.max(weights)))},
            "template": template,
            "pilot_attempts": attempts,
            "pilot_fit": ({"enabled": False} if tuning is None else
                          {"enabled": True, **tuning.summary(),
                           "pilot_contour_distance_mm": {
                               "generic": {k: v.get("symmetric_mm") for k, v in generic_pilot_mm.items()},
                               "tuned": {k: v.get("symmetric_mm") for k, v in targets.pilot_distances.items()}}}),
            "ed_contour_distance_mm": final,
            "mesh_quality": written_quality,
            **fit.summary(),
            "targets": targets.summary(),
            "options": options.to_dict(),
        }
        summary["seconds"] = {k: round(v, 3) for k, v in seconds.items()}
        (tmp / "registration.json").write_text(json.dumps(summary, indent=2, default=float) + "\n",
                                               encoding="utf-8")
    return 0
