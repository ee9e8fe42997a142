"""The registration stage as one call (:func:`register_patient`): the generic heart chosen and
fitted to a patient's contours, its pilot (simulated, backed off until it runs, or given),
the RV apex retries, the patient-tuned pilot and the image targets, with the figures of
``registration.json``.

The steps, in order:

1. **Template.** The scene heart's RV arc apex of ``register.template_rv_arc_apex_deg``
   whose similarity fit meets the RV best (:func:`template_heart`), unless the config fixes
   the shape (a mesh file, ``mesh.rv_arc_apex_deg``).
2. **Fit and pilot.** :func:`~heartsteer.registration.register_mesh`, then the pilot on the
   adapted mesh: simulated for one heartbeat period (:func:`simulate_pilot`); should it
   diverge or squeeze a tetrahedron below ``register.pilot_min_volume_ratio`` of its rest
   volume, the warp is backed off (:func:`~heartsteer.registration.first_stable`: halved
   around the failing node up to ``register.local_backoffs`` times, then scaled down as a
   whole). Should every mesh fail, all of this (and step 3) is done again with the active
   contraction scaled by each of ``register.pilot_contraction_backoffs`` in turn
   (:func:`scaled_contraction`); the tuned pilot starts from the scale that ran. A given pilot
   (:class:`GivenPilot`) must have been simulated on one of the meshes this fit makes
   (:func:`pilot_on_fit`).
3. **RV apex retries.** Should the pilot leave RV contours unreached at some frame, the
   heart is registered again, pilot and all, with the next (lower) RV apex of
   ``register.template_rv_apex_fraction`` (:func:`rv_apex_heights`); the try whose pilot
   misses the fewest RV contours is kept.
4. **Tuned pilot** (``register.tune_pilot``): the pilot's coefficients fitted to the
   contours (:func:`tune_pilot_coefficients`, :mod:`heartsteer.registration.pilot_fit`).
5. **Targets**: :func:`~heartsteer.registration.build_image_targets` of the pilot's surface nodes.

Core code: arrays and meshes in, a :class:`Registration` out. The caller supplies how the
adapted mesh is written and read back (``as_written``, so that every stage simulates the
mesh as later stages read it), progress bars and warnings.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
from numpy.typing import NDArray

from heartsteer.clinical.discs import disc_volumes_ml
from heartsteer.config import deep_merge, validate
from heartsteer.dynamics import simulate
from heartsteer.dynamics.simulate import output_stride
from heartsteer.errors import DivergenceError, InputError, UnstablePilotError
from heartsteer.mesh import Mesh
from heartsteer.registration.compare import compare_frame, summarize_distances
from heartsteer.registration.contours import ContourSet
from heartsteer.registration.fit import (
    FitResult,
    first_stable,
    rank_templates,
    register_mesh,
    smallest_volume_ratio,
    tet_quality,
)
from heartsteer.registration.options import RegisterOptions
from heartsteer.registration.pilot_fit import ContractionMeasure, match_contraction, tune_pilot
from heartsteer.registration.surfaces import contour_surfaces
from heartsteer.registration.targets import ImageTargets, PilotSampler, build_image_targets, simulation_times
from heartsteer.scenes import build_mesh, build_scene, pilot_coefficients, pilot_overrides

_F = NDArray[np.float64]


class _Silent:
    def __call__(self, done: int, total: int) -> None:
        pass

    def close(self) -> None:
        pass


def _no_progress(desc: str, unit: str = "step"):
    return _Silent()


def _no_log(message: str) -> None:
    pass


@dataclass(frozen=True)
class GivenPilot:
    """A pilot simulated beforehand (``heartsteer register --pilot``): its mesh's rest
    positions (n, 3) mm, its samples (time (T,) s, positions and velocities (T, n, 3)) and
    its heartbeat period, s."""

    rest_points: _F
    time: _F
    positions: _F
    velocities: _F
    period: float
    source: str = "the given pilot"


@dataclass(eq=False)
class Registration:
    """What :func:`register_patient` gives: the adapted mesh (as written), the config with the
    pilot's coefficients (tuned or not), the pilot's period, the image targets, the pilot's
    coefficients as a config fragment (``pilot.yaml``) and ``registration.json``'s figures
    from ``mesh`` on (:attr:`summary`; the caller adds where the inputs came from)."""

    mesh: Mesh
    config: dict
    period: float
    targets: ImageTargets
    pilot_yaml: dict
    summary: dict


def shaped_here(config: dict) -> bool:
    """Whether registration may choose the heart's shape: the scene heart, not a mesh file."""
    return config["scene"] == "heart" and not (config.get("mesh") or {}).get("file")


def template_heart(config: dict, contours: ContourSet, options: RegisterOptions,
                  rv_apex_fraction: float | None = None) -> tuple[Mesh, dict]:
    """The generic heart to register, and how it was chosen (for registration.json): the
    config's, or (scene heart, ``mesh.rv_arc_apex_deg`` not set) the candidate of
    ``register.template_rv_arc_apex_deg`` whose similarity fit meets the RV best (the
    fewest RV contours missed, then the smallest distance). ``rv_apex_fraction``: build
    it with that RV apex height."""
    if rv_apex_fraction is not None:
        config = deep_merge(config, {"mesh": {"rv_apex_fraction": float(rv_apex_fraction)}})
    mesh_keys = config.get("mesh") or {}
    height = {"rv_apex_fraction": mesh_keys["rv_apex_fraction"]} if "rv_apex_fraction" in mesh_keys else {}
    candidates = options.template_rv_arc_apex_deg
    if not shaped_here(config) or "rv_arc_apex_deg" in mesh_keys or not candidates:
        return build_mesh(config), {"chosen_by": "config", "rv_arc_apex_deg": mesh_keys.get("rv_arc_apex_deg"),
                                    **height}
    meshes = [build_mesh(deep_merge(config, {"mesh": {"rv_arc_apex_deg": a}})) for a in candidates]
    scores = rank_templates(meshes, contours, options)
    best = min(range(len(meshes)), key=lambda i: (scores[i]["missed"], scores[i]["rv_endo_mm"]))
    return meshes[best], {"chosen_by": "similarity fit of the RV", "rv_arc_apex_deg": candidates[best], **height,
                          "candidates": [{"rv_arc_apex_deg": a, **sc} for a, sc in zip(candidates, scores)]}


def rv_apex_heights(config: dict, options: RegisterOptions, pilot_given: bool) -> list[float | None]:
    """The RV apex heights to try in turn (None: the configured heart as it is): those of
    ``register.template_rv_apex_fraction`` for the scene heart whose ``mesh.rv_apex_fraction``
    the config leaves open, without a given pilot (a given pilot fixes the mesh); the first
    only with one."""
    heights = list(options.template_rv_apex_fraction)
    if not shaped_here(config) or "rv_apex_fraction" in (config.get("mesh") or {}) or not heights:
        return [None]
    return heights[:1] if pilot_given else heights


def pilot_on_fit(given: GivenPilot, fit: FitResult) -> tuple[Mesh, _F, PilotSampler]:
    """(adapted mesh, per-node warp weights, pilot sampler) of a pilot simulated on one of the
    meshes ``fit`` makes (the full warp, or one :func:`first_stable` backed off to); InputError
    if it was simulated on another mesh."""
    rest = np.asarray(given.rest_points, float)
    if rest.shape != fit.mesh.points.shape:
        raise InputError(f"{given.source}: the pilot has {len(rest)} nodes but the adapted mesh has "
                         f"{fit.mesh.n_nodes}")
    weights, _ = fit.warp_of(rest)
    candidate = fit.with_warp(weights)
    off = float(np.abs(rest - candidate.points).max())
    if off > 1e-3:
        raise InputError(f"{given.source}: the pilot was not simulated on this adapted mesh (rest positions differ "
                         f"by up to {off:.3g} mm); simulate it on mesh_ed.vtu or leave --pilot out")
    return candidate, weights, PilotSampler(given.time, given.positions, given.velocities)


def simulate_pilot(mesh: Mesh, config: dict, min_volume_ratio: float | None = None, *,
                   progress=None) -> tuple[PilotSampler, float]:
    """The pilot on ``mesh`` for one heartbeat period (at least ``simulation.duration``) and the
    period; raises DivergenceError if it diverges or squeezes a tetrahedron below
    ``min_volume_ratio`` of its rest volume at any stored sample. ``progress(done, total)``."""
    scene = build_scene(config, mesh=mesh)
    sim = config["simulation"]
    period = float(config["heartbeat"]["period"])
    duration = max(float(sim["duration"]), period)
    traj = simulate(scene.model, dt=sim["dt"], duration=duration, integrator=sim["integrator"],
                    solver=scene.solver, output_every=output_stride(sim["dt"], sim.get("output_dt")),
                    progress=progress)
    cells = np.asarray(mesh.cells)
    if min_volume_ratio is not None and cells.ndim == 2 and cells.shape[1] == 4 and len(cells):
        ratio, k, worst = smallest_volume_ratio(traj.positions, mesh.points, cells)
        if ratio < min_volume_ratio:
            raise DivergenceError(f"a tetrahedron squeezed to {ratio:.2f} of its rest volume",
                                  step=int(round((traj.time[k] - traj.time[0]) / sim["dt"])),
                                  time=float(traj.time[k]), node=int(cells[worst, 0]))
    return PilotSampler(traj.time, traj.positions, traj.velocities), period


def _simulate_with_progress(mesh, config, min_volume_ratio, progress_factory):
    progress = progress_factory("register: pilot")
    try:
        return simulate_pilot(mesh, config, min_volume_ratio, progress=progress)
    finally:
        progress.close()


def tune_pilot_coefficients(mesh: Mesh, config: dict, contours: ContourSet, options: RegisterOptions,
                            timing: dict, *, progress_factory=_no_progress):
    """The pilot coefficients fitted to the contours (:mod:`heartsteer.registration.pilot_fit`),
    the tuned config and its pilot at the config's dt: (tuning, config, (pilot, period)); the
    config and pilot are None when the tuned pilot fails at that dt (the generic kept)."""
    period = float(config["heartbeat"]["period"])

    def tuned(c, **simulation):
        cfg = deep_merge(config, pilot_overrides(c, config))
        cfg["simulation"].update(simulation)
        validate(cfg)
        return cfg

    def run_fast(c):
        try:
            return simulate_pilot(mesh, tuned(c, dt=options.pilot_fit_dt), options.pilot_min_volume_ratio)[0]
        except DivergenceError:
            return None

    progress = progress_factory("register: pilot fit", unit="run")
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
            pilot = _simulate_with_progress(mesh, cfg, options.pilot_min_volume_ratio, progress_factory)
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


def scaled_contraction(config: dict, scale: float) -> dict:
    """The heart scene config with its LV free wall, septum and RV free wall gains times ``scale``."""
    coefficients = pilot_coefficients(config)
    for key in ("lv_free_wall", "septum", "rv_free_wall"):
        coefficients[key] *= scale
    return deep_merge(config, pilot_overrides(coefficients, config))


def register_patient(contours: ContourSet, config: dict, options: RegisterOptions, *,
                     timing: dict | None = None, pilot: GivenPilot | None = None,
                     as_written: Callable[[Mesh], Mesh] = lambda mesh: mesh,
                     progress_factory=_no_progress, log: Callable[[str], None] = _no_log,
                     seconds: dict | None = None) -> Registration:
    """Register the generic heart of ``config`` (the heart scene's, with its overrides) to
    ``contours`` and derive the image targets (the steps of this module's docstring).

    Parameters
    ----------
    timing : dict, optional
        ``frame_times`` (s, one per frame) and ``image_period`` (s) of the images, for
        :func:`~heartsteer.registration.build_image_targets`; empty or None: frames spread evenly
        over the cycle.
    pilot : GivenPilot, optional
        A pilot simulated beforehand on the adapted mesh (none is simulated here, the
        tuned pilot is skipped).
    as_written : callable
        ``as_written(mesh) -> mesh``: the adapted mesh written where later stages read it,
        and read back (so the pilot runs on exactly those numbers).
    progress_factory : callable
        ``progress_factory(description, unit="step")`` → a progress callable with ``close()``.
    log : callable
        ``log(message)``: the retries' warnings.
    seconds : dict, optional
        Filled with the wall seconds of each stage.

    Returns
    -------
    Registration
        Its ``targets`` may be empty (the pilot meets no contour): the caller decides.

    Raises
    ------
    InputError
        If a given pilot was simulated on another mesh.
    UnstablePilotError
        If no adapted mesh's pilot runs (not even the similarity-aligned heart's), with any
        of the contraction scales tried.
    """
    timing = dict(timing or {})
    seconds = {} if seconds is None else seconds

    written: list[Mesh] = []    # the mesh on disk now (each try writes its candidates)

    def write(candidate):
        written[:] = [as_written(candidate)]
        return written[0]

    def run_pilot(candidate, cfg):
        mesh = write(candidate)
        return mesh, _simulate_with_progress(mesh, cfg, options.pilot_min_volume_ratio, progress_factory)

    def warn(failed, exc, following):
        log(f"the pilot diverged on the adapted mesh with {failed} ({exc}); trying {following}")

    # RV apex height -> (generic heart, how it was chosen, its fit, seconds choosing it): the
    # contraction scale changes the beat, not the mesh, so a weaker beat reuses the fit
    fitted: dict = {}

    def register_with(height, cfg):
        """The generic heart of ``cfg`` with this RV apex height, fitted, its pilot and its targets."""
        if height not in fitted:
            t = time.perf_counter()
            generic, template = template_heart(cfg, contours, options, height)
            chosen_s = time.perf_counter() - t
            fitted[height] = (generic, template, register_mesh(generic, contours, options), chosen_s)
        generic, template, fit, chosen_s = fitted[height]
        spent = {"template": chosen_s, **{f"fit_{k}": v for k, v in fit.seconds.items()}}
        t1 = time.perf_counter()
        if pilot is not None:
            candidate, weights, sampler = pilot_on_fit(pilot, fit)
            mesh, attempts, period = write(candidate), [], float(pilot.period)
        else:
            mesh, (sampler, period), weights, attempts = first_stable(
                fit, lambda candidate: run_pilot(candidate, cfg), on_retry=warn, local_tries=options.local_backoffs)
        spent["pilot"] = time.perf_counter() - t1
        t2 = time.perf_counter()
        targets = build_image_targets(sampler, contour_surfaces(mesh), contours, period=period, options=options,
                                fixed=mesh.fixed, **timing)
        spent["targets"] = time.perf_counter() - t2
        rv = targets.pilot_distances.get("rv_endo", {})
        score = (int(rv.get("missed", 0)), float(rv.get("symmetric_mm", np.inf)))
        return SimpleNamespace(generic=generic, template=template, fit=fit, mesh=mesh, weights=weights,
                               attempts=attempts, period=period, targets=targets, seconds=spent, score=score,
                               height=height)

    # While the pilot leaves RV contours unreached in some frame (their slice gets no
    # targets there), the next, lower RV apex is tried; the try missing the fewest is kept.
    heights = rv_apex_heights(config, options, pilot is not None)
    failed_heights: dict = {}     # RV apex height -> why its pilot ran on no adapted mesh

    def register_all(cfg):
        """The tries of each RV apex height in turn and the best. A lower height whose pilot
        diverges on every adapted mesh ends the search, keeping the best that ran (the first
        height's failure is the round's: UnstablePilotError)."""
        tries, best = [], None
        for i, height in enumerate(heights):
            try:
                attempt = register_with(height, cfg)
            except UnstablePilotError as exc:
                if best is None:
                    raise
                failed_heights[height] = str(exc)
                log(f"the pilot diverged on every adapted mesh with the RV apex at {height:g} of the LV's length "
                    f"({exc}); keeping {best.height:g}")
                break
            tries.append(attempt)
            if best is None or attempt.score < best.score:
                best = attempt
            if attempt.score[0] == 0:
                break
            if i + 1 < len(heights):
                log(f"the pilot leaves {attempt.score[0]} RV contours unreached with the RV apex at {height:g} of "
                    f"the LV's length; trying {heights[i + 1]:g}")
        return tries, best

    # Should no adapted mesh's pilot run with the config's contraction, weaker ones are tried.
    scales = [1.0] + ([float(f) for f in options.pilot_contraction_backoffs] if pilot is None else [])
    failed_rounds = []
    for i, scale in enumerate(scales):
        cfg = config if scale == 1.0 else scaled_contraction(config, scale)
        try:
            tries, best = register_all(cfg)
            config = cfg
            break
        except UnstablePilotError as exc:
            failed_rounds.append({"pilot_contraction_scale": scale, "error": str(exc)})
            if i + 1 == len(scales):
                if len(scales) == 1:
                    raise
                raise UnstablePilotError(f"{exc} (with the active contraction at "
                                         f"{', '.join(f'{f:g}' for f in scales)} of the config's)") from None
            log(f"the pilot diverged on every adapted mesh with the active contraction at {scale:g} of the "
                f"config's; trying {scales[i + 1]:g}")
    if written[0] is not best.mesh:    # a later try wrote its own candidate over the one kept
        as_written(best.mesh)
    generic, template, fit, mesh, targets, period = (best.generic, best.template, best.fit, best.mesh,
                                                      best.targets, best.period)
    weights, attempts = best.weights, best.attempts
    seconds.update(best.seconds)
    if len(tries) > 1:
        seconds["rv_apex_retries"] = sum(sum(t.seconds.values()) for t in tries if t is not best)
    if heights != [None]:
        template["rv_apex_fraction_tried"] = [
            {"rv_apex_fraction": t.height, "pilot_rv_endo_missed": t.score[0], "pilot_rv_endo_mm": t.score[1]}
            for t in tries] + [{"rv_apex_fraction": h, "error": why} for h, why in failed_heights.items()]
    tuning = None
    generic_pilot_mm = targets.pilot_distances
    if options.tune_pilot and pilot is None:
        t3 = time.perf_counter()
        tuning, tuned_config, tuned_pilot = tune_pilot_coefficients(mesh, config, contours, options, timing,
                                                                    progress_factory=progress_factory)
        if tuned_config is not None:
            sampler, period = tuned_pilot
            targets = build_image_targets(sampler, contour_surfaces(mesh), contours, period=period, options=options,
                                    fixed=mesh.fixed, **timing)
            config = tuned_config
        seconds["pilot_fit"] = time.perf_counter() - t3
    pilot_yaml = pilot_overrides(pilot_coefficients(config), config)
    final = summarize_distances(compare_frame(mesh.points, contour_surfaces(mesh), contours, options.ed_frame))
    written_quality = tet_quality(generic.points, mesh.points, mesh.cells)
    summary = {
        "mesh": {"nodes": mesh.n_nodes, "tetrahedra": int(len(mesh.cells))},
        "warp_fraction": float(np.max(weights)),
        "warp_weights": {"min": float(np.min(weights)), "mean": float(np.mean(weights)),
                         "nodes_backed_off": int(np.sum(weights < np.max(weights)))},
        "template": template,
        "pilot_attempts": attempts,
        "pilot_contraction_scale": scale,
        "pilot_contraction_failed": failed_rounds,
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
    return Registration(mesh=mesh, config=config, period=period, targets=targets, pilot_yaml=pilot_yaml,
                        summary=summary)
