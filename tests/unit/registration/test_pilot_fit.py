"""The patient-tuned pilot: a compass search on the pilot's coefficients, against known truth.

The "patient" is the generic heart beating with coefficients the test knows; its
contours are its own surfaces cut by short-axis planes at every frame. Started from the
generic coefficients, the search must bring the pilot close to that patient and its
coefficients toward the known ones.
"""

import numpy as np
import pytest

from heartsteer.config import deep_merge, load_config
from heartsteer.dynamics import simulate
from heartsteer.imaging.stack import SliceContour
from heartsteer.registration import PilotSampler, contour_set, contour_surfaces, register_options, simulation_times
from heartsteer.registration.pilot_fit import (
    GRADIENT_KEY,
    PILOT_COEFFICIENTS,
    ContractionMeasure,
    fit_frames,
    match_contraction,
    tune_pilot,
)
from heartsteer.registration.slicing import SlicePlane, cut_surface
from heartsteer.scenes import build_scene, pilot_coefficients, pilot_overrides

TRUE = {"lv_free_wall": 0.8, "septum": 1.0, "rv_free_wall": 1.2, "apex_to_base": 0.4,
        "systole": 0.32, "relaxation": 0.62, "stiffness_scale": 1.0}
N_FRAMES = 10
_KIND = {"lv_endo": "SAX_LV_ENDOCARDIAL", "lv_epi": "SAX_LV_EPICARDIAL", "rv_endo": "SAX_RV_FREEWALL"}


@pytest.fixture(scope="module")
def setting():
    config = load_config(scene="heart", overrides={"mesh": {"resolution": 0.6}, "simulation": {"dt": 4e-3}})
    mesh = build_scene(config).mesh
    period = float(config["heartbeat"]["period"])

    def run(c):
        scene = build_scene(deep_merge(config, pilot_overrides(c, config)), mesh=mesh)
        traj = simulate(scene.model, dt=4e-3, duration=period, solver=scene.solver, output_every=2)
        return PilotSampler(traj.time, traj.positions, traj.velocities)

    surfaces = contour_surfaces(mesh)
    z = mesh.points[:, 2]
    lv = mesh.points[mesh.node_labels == 1, 2]
    levels = np.linspace(lv.min() + 0.15 * np.ptp(lv), lv.max() - 0.1 * np.ptp(lv), 6)
    planes = [SlicePlane(k + 1, np.array([-80.0, -80.0, h]), np.array([1.0, 0, 0, 0, 1.0, 0]), np.array([1.0, 1.0]))
              for k, h in enumerate(levels[::-1])]
    assert z.min() < levels.min()
    patient = run(TRUE)
    times = simulation_times(N_FRAMES, period=period)
    return config, mesh, run, surfaces, _cut_contours(patient, times, planes, surfaces), times


def _cut_contours(patient, times, planes, surfaces):
    """The patient's closed surface cuts by the planes at each time, as image contours."""
    records = []
    for f, t in enumerate(times):
        X = patient(t)
        for plane in planes:
            for typ, kind in _KIND.items():
                for cut in cut_surface(X, surfaces[typ], plane):
                    if cut.closed and len(cut.points) >= 8:
                        records.append(SliceContour(f, plane.slice_id, kind, cut.points))
    return contour_set(records, planes, n_frames=len(times))


def test_the_search_finds_a_pilot_close_to_a_patient_of_known_coefficients(setting):
    config, mesh, run, surfaces, contours, times = setting
    options = register_options({"pilot_fit_runs": 30, "pilot_fit_frames": 6})
    start = pilot_coefficients(config)
    tuning = tune_pilot(run, start, contours, surfaces, times, options)
    assert tuning.runs <= 30 and tuning.diverged == 0 and tuning.reason == ""
    before, after = tuning.distance_mm["before"], tuning.distance_mm["after"]
    assert before > 0.3  # the generic pilot is visibly off this patient
    assert after < 0.35 * before, tuning.distance_mm
    # toward the truth, in units of each coefficient's first step
    def off(c):
        return np.sqrt(sum(((c[p.name] - TRUE[p.name]) / p.step) ** 2 for p in PILOT_COEFFICIENTS))
    assert off(tuning.coefficients) < 0.35 * off(start), (tuning.coefficients, TRUE)
    # the search's record holds every run, the first being the start, and what it kept
    assert len(tuning.history) == tuning.runs and tuning.history[0]["coefficients"] == start
    kept = [h for h in tuning.history if h["kept"]]
    assert [h["distance_mm"] for h in kept] == sorted((h["distance_mm"] for h in kept), reverse=True)


def test_diverging_pilots_are_never_kept_and_the_result_is_deterministic(setting):
    config, mesh, run, surfaces, contours, times = setting

    def fragile(c):  # a pilot that "diverges" whenever the LV free wall contracts less
        return None if c["lv_free_wall"] < 1.0 else run(c)

    options = register_options({"pilot_fit_runs": 6, "pilot_fit_frames": 3})
    start = pilot_coefficients(config)
    a = tune_pilot(fragile, start, contours, surfaces, times, options)
    b = tune_pilot(fragile, start, contours, surfaces, times, options)
    assert a.coefficients == b.coefficients and a.history == b.history
    assert a.diverged >= 1 and a.coefficients["lv_free_wall"] >= 1.0
    assert all(not h["kept"] for h in a.history if h["distance_mm"] is None)


def test_a_start_that_diverges_keeps_the_start_and_says_why(setting):
    config, mesh, run, surfaces, contours, times = setting
    tuning = tune_pilot(lambda c: None, pilot_coefficients(config), contours, surfaces, times,
                        register_options({"pilot_fit_runs": 4}))
    assert tuning.coefficients == pilot_coefficients(config) and "diverged" in tuning.reason
    assert tuning.runs == 1


def test_fit_frames_spread_over_the_cycle_without_end_diastole(setting):
    contours = setting[4]
    assert fit_frames(contours, ed_frame=0, count=4) == [1, 4, 6, 9]
    assert fit_frames(contours, ed_frame=0, count=20) == list(range(1, N_FRAMES))


def test_pilot_overrides_round_trip():
    config = load_config(scene="heart")
    c = dict(TRUE, stiffness_scale=1.5)
    tuned = deep_merge(config, pilot_overrides(c, config))
    back = pilot_coefficients(tuned)
    assert {k: v for k, v in back.items() if k != "stiffness_scale"} == \
        {k: v for k, v in c.items() if k != "stiffness_scale"}
    assert tuned["material"]["youngs_modulus"] == pytest.approx(1.5 * config["material"]["youngs_modulus"])


# --------------------------------------------------------------------------- contraction match

GAINS_ONLY = {"lv_free_wall": 0.75, "septum": 0.75, "rv_free_wall": 1.25}


@pytest.fixture(scope="module")
def weak_lv_patient(setting):
    """The generic heart with a weaker LV and a stronger RV than the generic beat, cut at
    end-diastole and at its end-systole (a two-frame study)."""
    config, mesh, run, surfaces, _, _ = setting
    truth = {**pilot_coefficients(config), **GAINS_ONLY}
    patient = run(truth)
    period = float(config["heartbeat"]["period"])
    samples = np.linspace(0.0, period, 41)[:-1]
    lv = mesh.points[mesh.node_labels == 1, 2]
    planes = [SlicePlane(k + 1, np.array([-80.0, -80.0, h]), np.array([1.0, 0, 0, 0, 1.0, 0]), np.array([1.0, 1.0]))
              for k, h in enumerate(np.linspace(lv.max() - 0.1 * np.ptp(lv), lv.min() + 0.15 * np.ptp(lv), 6))]
    t_es = float(config["heartbeat"]["systole"]) * period
    return truth, patient, _cut_contours(patient, (0.0, t_es), planes, surfaces), samples


def test_contraction_is_measured_alike_on_the_images_and_on_a_pilot(setting, weak_lv_patient):
    """The patient's own pilot, measured on the sections its contours came from, contracts as
    far as its contours say (to the sampling of its beat)."""
    _, _, _, surfaces, _, _ = setting
    truth, patient, contours, samples = weak_lv_patient
    measure = ContractionMeasure(contours, surfaces, ed_frame=0)
    assert set(measure.images) == {"lv_endo", "rv_endo"}
    own = measure.pilot([patient(t) for t in samples])
    for typ, c in measure.images.items():
        assert 0.15 < c < 0.9
        assert own[typ] == pytest.approx(c, abs=0.01), typ


def test_contraction_match_recovers_the_chambers_gains(setting, weak_lv_patient):
    config, mesh, run, surfaces, _, _ = setting
    truth, _, contours, samples = weak_lv_patient
    measure = ContractionMeasure(contours, surfaces, ed_frame=0)
    start = pilot_coefficients(config)
    tuning = match_contraction(run, start, measure, samples, max_runs=8)
    assert tuning.reason == "" and tuning.diverged == 0 and tuning.runs <= 8
    got = tuning.coefficients
    assert got["lv_free_wall"] == pytest.approx(GAINS_ONLY["lv_free_wall"], abs=0.04), got
    assert got["septum"] == pytest.approx(got["lv_free_wall"])          # scaled together
    assert got["rv_free_wall"] == pytest.approx(GAINS_ONLY["rv_free_wall"], abs=0.06), got
    for k in ("apex_to_base", "systole", "relaxation", "stiffness_scale"):
        assert got[k] == start[k]
    after, images = tuning.distance_mm["after"], tuning.distance_mm["images"]
    before = tuning.distance_mm["before"]
    for typ in images:
        assert abs(after[typ] - images[typ]) < 0.3 * abs(before[typ] - images[typ]), (typ, tuning.distance_mm)


def test_contraction_match_stops_short_of_a_gain_that_fails(setting, weak_lv_patient):
    """A pilot that fails above an RV gain of 1.1 (as a real mesh fails past its stability limit)
    is never kept: the search settles below that gain, deterministically."""
    config, mesh, run, surfaces, _, _ = setting
    _, _, contours, samples = weak_lv_patient
    measure = ContractionMeasure(contours, surfaces, ed_frame=0)

    def fragile(c):
        return None if c["rv_free_wall"] > 1.1 else run(c)

    start = pilot_coefficients(config)
    a = match_contraction(fragile, start, measure, samples, max_runs=8)
    b = match_contraction(fragile, start, measure, samples, max_runs=8)
    assert a.coefficients == b.coefficients and a.history == b.history
    assert a.diverged >= 1 and 1.0 < a.coefficients["rv_free_wall"] <= 1.1
    assert a.coefficients["lv_free_wall"] == pytest.approx(GAINS_ONLY["lv_free_wall"], abs=0.04)


class _CoupledChambers:
    """A stand-in measure whose 'pilot' is its gains: the LV contracts in proportion to its gain,
    and the RV faster than its own gain but also less as the LV (through the septum) weakens, as
    a sample phantom's generic beat did (LV gain 1 -> 0.90 took the RV's contraction 0.36 ->
    0.29, and RV gain 1 -> 1.24 then took it to 0.45)."""

    images = {"lv_endo": 0.45, "rv_endo": 0.3616}

    def pilot(self, positions):
        g_lv, g_rv = positions[0]
        return {"lv_endo": 0.495 * g_lv, "rv_endo": 0.3606 * g_rv**2 - 0.76 * (1.0 - g_lv)}


def test_contraction_match_goes_on_when_matching_one_chamber_unmatches_the_other():
    """The RV starts matched and the LV does not: scaling the LV down first matches it and
    unmatches the RV, which the next steps then mend: the first RV step overshoots, the secant
    after it lands (the search used to stop at the first step that matched worse, and keep the
    generic gains)."""
    start = {"lv_free_wall": 1.0, "septum": 1.0, "rv_free_wall": 1.0, "apex_to_base": 0.0, "systole": 0.35,
             "relaxation": 0.6, "stiffness_scale": 1.0}

    def run(c):
        return lambda t: np.array([c["lv_free_wall"], c["rv_free_wall"]])

    tuning = match_contraction(run, start, _CoupledChambers(), [0.0, 0.1], max_runs=8)
    got, goal = tuning.distance_mm["after"], _CoupledChambers.images
    for typ in goal:
        assert got[typ] == pytest.approx(goal[typ], abs=0.01), tuning.history
    assert tuning.coefficients["lv_free_wall"] == pytest.approx(0.45 / 0.495, abs=0.02)
    assert tuning.coefficients["rv_free_wall"] > 1.05                # the RV made up for the septum


class _SteepRV:
    """A stand-in whose RV contraction rises steeply just above its gain of 1 and then levels off
    (phantom02's RV: 0.29 at gain 1, 0.43 at 1.10, 0.45 at 1.24); the LV is matched."""

    images = {"lv_endo": 0.495, "rv_endo": 0.3615}

    def pilot(self, positions):
        g_lv, g_rv = positions[0]
        rv = 0.2914 + (0.16 * (1.0 - np.exp(-(g_rv - 1.0) / 0.05)) if g_rv >= 1.0 else -0.3 * (1.0 - g_rv))
        return {"lv_endo": 0.495 * g_lv, "rv_endo": float(rv)}


def test_contraction_match_keeps_inside_the_bracket_once_it_has_one():
    """Past the steep rise a secant through the last two runs points far below it; once runs lie
    on both sides of the goal the next gain is interpolated between them, and the search lands."""
    start = {"lv_free_wall": 1.0, "septum": 1.0, "rv_free_wall": 1.0, "apex_to_base": 0.0, "systole": 0.35,
             "relaxation": 0.6, "stiffness_scale": 1.0}

    def run(c):
        return lambda t: np.array([c["lv_free_wall"], c["rv_free_wall"]])

    tuning = match_contraction(run, start, _SteepRV(), [0.0, 0.1], max_runs=8)
    assert tuning.distance_mm["after"]["rv_endo"] == pytest.approx(0.3615, abs=0.01), tuning.history
    assert 1.0 < tuning.coefficients["rv_free_wall"] < 1.1
    assert tuning.coefficients["lv_free_wall"] == 1.0


def _gains_run(fails):
    """A stand-in pilot that is its gains (for :class:`_CoupledChambers`), None where ``fails``."""
    def run(c):
        return None if fails(c) else (lambda t: np.array([c["lv_free_wall"], c["rv_free_wall"]]))
    return run


_START = {"lv_free_wall": 1.0, "septum": 1.0, "rv_free_wall": 1.0, "apex_to_base": 0.0, "systole": 0.35,
          "relaxation": 0.6, "stiffness_scale": 1.0}


def test_contraction_match_stops_rather_than_run_a_failed_pilot_again():
    """The LV must weaken to 0.91 to match, but its pilot fails below an LV gain of 0.95. A
    failure caps only the gains it raised, so the search comes back to the run that just
    failed, to the bit: it stops there, keeping its best stable run, instead of making that
    run until its runs run out (as a population case spent most of its pilot runs). The
    result is the one a larger budget gives."""
    run = _gains_run(lambda c: c["lv_free_wall"] < 0.95)
    tuning = match_contraction(run, _START, _CoupledChambers(), [0.0, 0.1], max_runs=12)
    tried = [tuple(sorted(h["coefficients"].items())) for h in tuning.history]
    assert len(set(tried)) == len(tried), tuning.history
    assert tuning.runs < 12 and tuning.diverged >= 1
    assert tuning.coefficients["lv_free_wall"] >= 0.95
    longer = match_contraction(run, _START, _CoupledChambers(), [0.0, 0.1], max_runs=40)
    assert longer.coefficients == tuning.coefficients and longer.history == tuning.history


# --------------------------------------------------------------------------- thickening gradient

BASE_HEAVY = {"apex_to_base": 0.8}


@pytest.fixture(scope="module")
def base_heavy_patient(setting):
    """The generic heart whose base contracts more than its apex (``apex_to_base`` 0.8), cut at
    end-diastole and at its end-systole."""
    config, mesh, run, surfaces, _, _ = setting
    truth = {**pilot_coefficients(config), **BASE_HEAVY}
    patient = run(truth)
    period = float(config["heartbeat"]["period"])
    lv = mesh.points[mesh.node_labels == 1, 2]
    planes = [SlicePlane(k + 1, np.array([-80.0, -80.0, h]), np.array([1.0, 0, 0, 0, 1.0, 0]), np.array([1.0, 1.0]))
              for k, h in enumerate(np.linspace(lv.max() - 0.1 * np.ptp(lv), lv.min() + 0.15 * np.ptp(lv), 6))]
    t_es = float(config["heartbeat"]["systole"]) * period
    return truth, patient, _cut_contours(patient, (0.0, t_es), planes, surfaces), np.linspace(0.0, period, 41)[:-1]


def test_the_thickening_gradient_is_measured_alike_and_follows_apex_to_base(setting, base_heavy_patient):
    """The basal sections of a base-heavy beat thicken more than the apical ones; its own pilot,
    measured on the same planes, gives the images' figure, and the generic beat a smaller one."""
    config, _, run, surfaces, _, _ = setting
    truth, patient, contours, samples = base_heavy_patient
    measure = ContractionMeasure(contours, surfaces, ed_frame=0, gradient=True)
    goal = measure.images[GRADIENT_KEY]
    own = measure.pilot([patient(t) for t in samples])[GRADIENT_KEY]
    generic = measure.pilot([run(pilot_coefficients(config))(t) for t in samples])[GRADIENT_KEY]
    print("gradient images", round(goal, 4), "own", round(own, 4), "generic", round(generic, 4))
    assert own == pytest.approx(goal, abs=0.01)
    assert goal > generic + 0.05
    assert GRADIENT_KEY not in ContractionMeasure(contours, surfaces, ed_frame=0).images   # off by default


def test_contraction_match_recovers_the_apex_to_base_gradient(setting, base_heavy_patient):
    config, _, run, surfaces, _, _ = setting
    truth, _, contours, samples = base_heavy_patient
    measure = ContractionMeasure(contours, surfaces, ed_frame=0, gradient=True)
    from heartsteer.errors import DivergenceError

    def stable(c):          # as heartsteer register runs its pilots: a failed one is None
        try:
            return run(c)
        except DivergenceError:
            return None

    start = pilot_coefficients(config)
    tuning = match_contraction(stable, start, measure, samples, max_runs=10)
    got, images = tuning.distance_mm["after"], tuning.distance_mm["images"]
    print(tuning.coefficients, tuning.distance_mm)
    assert tuning.runs <= 10
    assert abs(got[GRADIENT_KEY] - images[GRADIENT_KEY]) <= 0.02, tuning.distance_mm
    assert tuning.coefficients["apex_to_base"] == pytest.approx(BASE_HEAVY["apex_to_base"], abs=0.2)
    for typ in ("lv_endo", "rv_endo"):
        assert got[typ] == pytest.approx(images[typ], abs=0.02), typ
