"""A phantom population: anatomy and acquisition drawn from the ranges a clinic sees (issue #21).

:func:`random_case` turns a seed into a :class:`RandomCase`: a
:class:`~heartsteer.imaging.phantom.PhantomAnatomy` and the keyword arguments of
:func:`~heartsteer.imaging.phantom.make_phantom` that image it. The geometry is derived
from clinical targets drawn first, so the population spans the targets' ranges:

========================  ==============================================================
LV                        EDV 80–250 mL, EF 20–75 %, mid-ventricular wall 6–16 mm; the
                          cavity's radius-to-length ratio grows with the EDV (dilated
                          hearts are rounder); the LV length is solved for the EDV
RV                        EDV 0.6–1.6 × the LV's (``small`` below 0.85, ``dilated`` above
                          1.3), EF 25–65 %; its width is solved for the EDV
beat                      heart rate 50–100 /min, systole 27–45 % of the cycle, longitudinal
                          shortening growing with the EF
prescription              long-axis tilt 0–50° (the angle between the slice normal and the
                          heart's long axis) toward any direction, any roll of the image
                          axes about the normal
stack                     6–16 slices 6–10 mm apart (thickness + gap, gap 0–2 mm), pixels
                          1.0–2.0 mm, field of view 220–320 mm (matrix ≤ 256)
coverage                  ``full`` (60 %): base to apex; ``missing_apex`` (20 %): the last
                          slice 15–30 mm above the apex; ``missing_base`` (20 %): the first
                          slice 14–25 mm below the ventricles' highest point
frames                    ED and ES only (20 %, at their real times, see
                          :func:`~heartsteer.imaging.phantom.ed_es_times`), else 8–30 over
                          the cycle
images                    Rician noise 2–8 % of blood, coil bias 5–40 % peak to peak
breath holds              none (30 %), else each slice's heart displaced in-plane by up to
                          0.5–3 mm (the amplitude drawn per case)
========================  ==============================================================

The slice count follows from the coverage, the spacing and the heart's extent along the
slice normal (the spacing is stretched or shrunk within 6–10 mm when the count would leave
6–16). A draw whose true EDV, EF or stack falls outside the ranges is drawn again from the
same generator, so a seed always gives the same case.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np
from scipy import optimize

from heartsteer.imaging.phantom import (
    PhantomAnatomy,
    _centre_shift,
    _Heart,
    ed_es_times,
    phantom_volumes,
    preset,
    slice_normal,
)

__all__ = ["RANGES", "RandomCase", "random_case"]

#: The ranges a drawn case stays in (validated after each draw). Volumes mL, lengths mm,
#: angles degrees, fractions 0–1.
RANGES = {
    "lv_edv_ml": (80.0, 250.0),
    "lv_ef": (0.20, 0.75),
    "lv_wall_mm": (6.0, 16.0),
    "rv_to_lv_edv": (0.6, 1.6),
    "rv_ef": (0.25, 0.65),
    "heart_rate_bpm": (50.0, 100.0),
    "plane_tilt_deg": (0.0, 50.0),
    "n_slices": (6, 16),
    "slice_spacing_mm": (6.0, 10.0),
    "slice_gap_mm": (0.0, 2.0),
    "pixel_spacing_mm": (1.0, 2.0),
    "field_of_view_mm": (220.0, 320.0),
    "n_frames": (8, 30),  # or 2 (ED and ES only)
    "breath_hold_mm": (0.0, 3.0),
    "noise": (0.02, 0.08),
    "bias": (0.05, 0.40),
}

_MAX_ATTEMPTS = 200
_MAX_MATRIX = 256


@dataclass(frozen=True)
class RandomCase:
    """One drawn phantom.

    Attributes
    ----------
    seed : int
        The seed of the draw (and of the images' noise).
    anatomy : PhantomAnatomy
        Named ``random-<seed>``.
    acquisition : dict
        Keyword arguments of :func:`~heartsteer.imaging.phantom.make_phantom` (JSON values:
        numbers and lists): ``n_slices``, ``n_frames`` or ``frame_times``, ``matrix``,
        ``pixel_spacing``, ``slice_thickness``, ``slice_gap``, ``base_offset``, ``plane_tilt``,
        ``tilt_azimuth``, ``roll``, ``breath_hold_offsets``, ``noise``, ``bias``.
    draw : dict
        What was drawn, in clinical words: ``coverage``, ``lv_edv_ml``, ``lv_ef``, ``rv_edv_ml``,
        ``rv_ef``, ``rv_size``, ``heart_rate_bpm``, ``base_missed_mm`` and ``apex_missed_mm``
        (how far the stack's first / last slice plane lies inside the ventricles' extent along
        the normal; ≤ 0 means covered), ``breath_hold_max_mm``, ``frames`` and ``attempt``
        (draws refused before this one).
    """

    seed: int
    anatomy: PhantomAnatomy
    acquisition: dict
    draw: dict = field(default_factory=dict)

    def record(self) -> dict:
        """The case as JSON values (for ``truth.json``)."""
        return {"seed": self.seed, "draw": self.draw, "acquisition": self.acquisition,
                "anatomy": asdict(self.anatomy)}


def random_case(seed: int) -> RandomCase:
    """Draw a phantom's anatomy and acquisition from ``np.random.default_rng(seed)``.

    Parameters
    ----------
    seed : int
        ≥ 0. The same seed gives the same case, on any machine with the same NumPy.

    Returns
    -------
    RandomCase

    Raises
    ------
    ValueError
        If ``seed`` is not a non-negative integer, or (not seen for any seed tried) no
        valid case comes out of the generator in a bounded number of draws.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng(int(seed))
    reasons = []
    for attempt in range(_MAX_ATTEMPTS):
        try:
            case = _draw(rng, int(seed), attempt)
        except _Refused as e:
            reasons.append(str(e))
            continue
        return case
    raise ValueError(f"seed {seed}: no valid phantom in {_MAX_ATTEMPTS} draws (last: {reasons[-1]})")


class _Refused(Exception):
    """A draw outside the ranges; the next one is taken."""


def _u(rng: np.random.Generator, key: str) -> float:
    lo, hi = RANGES[key]
    return float(rng.uniform(lo, hi))


def _solve(f, lo: float, hi: float, what: str) -> float:
    try:
        return float(optimize.brentq(f, lo, hi, xtol=1e-9))
    except ValueError as e:  # not bracketed: the target is out of the family's reach
        raise _Refused(f"{what}: {e}") from None


def _build(an: PhantomAnatomy) -> _Heart:
    try:
        return _Heart.build(an)
    except ValueError as e:
        raise _Refused(str(e)) from None


def _anatomy(rng: np.random.Generator, seed: int) -> tuple[PhantomAnatomy, dict]:
    base = preset("default")
    edv = _u(rng, "lv_edv_ml")
    ef = _u(rng, "lv_ef")
    wall = _u(rng, "lv_wall_mm")
    lo, hi = RANGES["lv_edv_ml"]
    sphericity = 0.20 + 0.06 * (edv - lo) / (hi - lo) + float(rng.uniform(0.0, 0.10))  # cavity radius / length
    truncation = float(rng.uniform(0.05, 0.30))
    apex_wall = wall * float(rng.uniform(0.5, 0.85))
    ratio = _u(rng, "rv_to_lv_edv")
    rv_ef = _u(rng, "rv_ef")
    rate = _u(rng, "heart_rate_bpm")
    lo_hr, hi_hr = RANGES["heart_rate_bpm"]
    systole = 0.30 + 0.12 * (rate - lo_hr) / (hi_hr - lo_hr) + float(rng.uniform(-0.03, 0.03))
    # the long axis: the default's, turned by up to 15 degrees about a random perpendicular
    axis = np.asarray(base.long_axis, float) / np.linalg.norm(base.long_axis)
    perp = np.cross(axis, rng.normal(size=3))
    perp /= np.linalg.norm(perp)
    turn = math.radians(float(rng.uniform(0.0, 15.0)))
    long_axis = math.cos(turn) * axis + math.sin(turn) * np.cross(perp, axis)
    an = replace(
        base, name=f"random-{seed}", lv_wall=wall, lv_apex_wall=apex_wall, base_truncation=truncation,
        rv_septal_half_angle=float(rng.uniform(50.0, 75.0)), rv_ellipticity=float(rng.uniform(1.1, 1.9)),
        rv_length_fraction=float(rng.uniform(0.7, 0.9)), rv_wall=float(rng.uniform(2.5, 5.5)),
        epicardial_fat=float(rng.uniform(1.0, 5.0)), papillary_radius=float(rng.uniform(2.0, 4.5)),
        long_axis=tuple(float(v) for v in long_axis), rv_direction=float(rng.uniform(5.0, 40.0)),
        lv_center=tuple(float(c + d) for c, d in zip(base.lv_center, rng.uniform(-10.0, 10.0, 3))),
        period=60.0 / rate, systole_fraction=systole, ejection_fraction=ef, rv_ejection_fraction=rv_ef,
        longitudinal_shortening=min(0.3, 0.3 * ef * float(rng.uniform(0.5, 1.0))),
    )

    def lv(length: float) -> PhantomAnatomy:
        return replace(an, lv_length=length, lv_cavity_radius=sphericity * length)

    def edv_of(length: float) -> float:
        return _Heart.lv_cavity_ml(lv(length)) - edv

    length = _solve(edv_of, 45.0, min(190.0, 49.9 / sphericity), f"LV length for EDV {edv:.0f} mL")
    if not 5.0 <= sphericity * length <= 50.0:
        raise _Refused(f"LV cavity radius {sphericity * length:.1f} mm")
    an = lv(length)
    rv_target = ratio * edv

    def rv_of(width: float) -> float:
        return _build(replace(an, rv_width=width)).v_rv0 / 1000.0 - rv_target

    # narrow RVs may have no crescent (make_phantom refuses them): start from the narrowest that has one
    lo, hi = 3.0, 50.0
    if not _try(rv_of, hi):
        raise _Refused("no RV crescent")
    if not _try(rv_of, lo):
        a, b = lo, hi
        for _ in range(20):
            m = 0.5 * (a + b)
            a, b = (a, m) if _try(rv_of, m) else (m, b)
        lo = b
    an = replace(an, rv_width=_solve(rv_of, lo, hi, f"RV width for EDV {rv_target:.0f} mL"))
    draw = {"lv_edv_ml": edv, "lv_ef": ef, "rv_edv_ml": rv_target, "rv_to_lv_edv": ratio, "rv_ef": rv_ef,
            "rv_size": "small" if ratio < 0.85 else "dilated" if ratio > 1.3 else "normal",
            "heart_rate_bpm": rate, "lv_sphericity": sphericity}
    return an, draw


def _try(f, x: float) -> bool:
    try:
        f(x)
    except _Refused:
        return False
    return True


def _extent(heart: _Heart, normal: np.ndarray, centre: np.ndarray) -> tuple[float, float, float]:
    """Over the ED ventricles (LV and RV epicardium below the base), in mm: the lowest and the highest
    ``normal · h``, and the largest in-plane distance from ``centre`` (heart frame)."""
    shape = heart.shape(0.0)
    mu = np.linspace(0.0, math.pi, 181)
    th = np.linspace(0.0, 2 * math.pi, 360, endpoint=False)
    M, T = np.meshgrid(mu, th, indexing="ij")
    unit = np.stack([np.sin(M) * np.cos(T), np.sin(M) * np.sin(T), -np.cos(M)], axis=-1).reshape(-1, 3)
    pts = []
    for ell in (shape.lv_epi, shape.rv_epi):
        p = ell.center + unit * ell.semi
        p[:, 2] = np.minimum(p[:, 2], shape.base_z)  # the truncated part closes on the base plane
        pts.append(p)
    p = np.vstack(pts)
    s = p @ normal
    d = p - centre
    radius = np.sqrt(np.maximum(np.einsum("ij,ij->i", d, d) - (d @ normal) ** 2, 0.0)).max()
    return float(s.min()), float(s.max()), float(radius)


def _acquisition(rng: np.random.Generator, an: PhantomAnatomy, draw: dict) -> dict:
    heart = _build(an)
    tilt = _u(rng, "plane_tilt_deg")
    azimuth = float(rng.uniform(0.0, 360.0))
    roll = float(rng.uniform(0.0, 360.0))
    normal = slice_normal(tilt, azimuth)
    shift = _centre_shift(an)
    # make_phantom centres every slice on the projection of the mid-ventricle (on the axis when untilted)
    s_lo, s_hi, radius = _extent(heart, normal, np.array([0.0, 0.0, heart.L / 2]) + shift)

    spacing = _u(rng, "slice_spacing_mm")
    coverage = str(rng.choice(["full", "full", "full", "missing_apex", "missing_base"]))
    base_margin = float(rng.uniform(14.0, 25.0)) if coverage == "missing_base" else float(rng.uniform(2.0, 8.0))
    # missing the apex: the last plane this far (mm) above it; else within this fraction of a spacing
    apex_gap = float(rng.uniform(15.0, 30.0)) if coverage == "missing_apex" else float(rng.uniform(-0.3, 0.4))
    s_first = s_hi - base_margin
    lo_n, hi_n = RANGES["n_slices"]
    lo_sp, hi_sp = RANGES["slice_spacing_mm"]

    def count(sp: float) -> int:
        if coverage == "missing_apex":  # the last plane at least apex_gap above the apex
            return math.floor((s_first - s_lo - apex_gap) / sp) + 1
        return round((s_first - s_lo) / sp + apex_gap) + 1  # the last plane about at the apex

    n = count(spacing)
    if n > hi_n:
        spacing = min(hi_sp, spacing * (n - 1) / (hi_n - 1))
        n = min(hi_n, count(spacing))
    elif n < lo_n:
        spacing = max(lo_sp, spacing * (n - 1) / (lo_n - 1)) if n > 1 else lo_sp
        n = max(lo_n, count(spacing))
    gap = float(rng.uniform(0.0, min(RANGES["slice_gap_mm"][1], spacing - 5.0)))

    ps = _u(rng, "pixel_spacing_mm")
    fov = max(_u(rng, "field_of_view_mm"), 2 * (radius + 15.0))  # the ventricles and some chest around them
    size = round(fov / ps)
    if size > _MAX_MATRIX:
        raise _Refused(f"a {fov:.0f} mm field of view at {ps:.2f} mm needs a {size} matrix")

    two_frames = bool(rng.uniform() < 0.2)
    n_frames = int(rng.integers(RANGES["n_frames"][0], RANGES["n_frames"][1] + 1))
    amplitude = 0.0 if rng.uniform() < 0.3 else float(rng.uniform(0.5, RANGES["breath_hold_mm"][1]))
    r = amplitude * rng.uniform(0.0, 1.0, n)
    a = rng.uniform(0.0, 2 * math.pi, n)
    offsets = np.column_stack([r * np.cos(a), r * np.sin(a)])

    # the first plane through the axis at z = L - base_offset (shifted as make_phantom centres slices)
    base_offset = heart.L - (s_first - float(normal @ shift)) / normal[2]
    s_last = s_first - (n - 1) * spacing
    if coverage == "full" and s_last - s_lo > 0.6 * spacing:
        coverage = "missing_apex"  # sixteen slices do not reach it
    if coverage == "missing_apex" and s_last - s_lo < 10.0:
        raise _Refused(f"a stack meant to miss the apex ends {s_last - s_lo:.1f} mm above it")
    acq = {
        "n_slices": n, "matrix": [size, size], "pixel_spacing": ps,
        "slice_thickness": spacing - gap, "slice_gap": gap, "base_offset": float(base_offset),
        "plane_tilt": tilt, "tilt_azimuth": azimuth, "roll": roll,
        "breath_hold_offsets": offsets.tolist() if amplitude > 0 else None,
        "noise": _u(rng, "noise"), "bias": _u(rng, "bias"),
    }
    if two_frames:
        acq["frame_times"] = ed_es_times(an).tolist()
    else:
        acq["n_frames"] = n_frames
    draw.update(coverage=coverage, base_missed_mm=base_margin, apex_missed_mm=s_last - s_lo,
                breath_hold_max_mm=float(np.hypot(*offsets.T).max()) if amplitude > 0 else 0.0,
                frames=2 if two_frames else n_frames, field_of_view_mm=size * ps,
                ventricles_along_normal_mm=s_hi - s_lo, ventricles_in_plane_radius_mm=radius)
    return acq


def _check(an: PhantomAnatomy, acq: dict, draw: dict) -> None:
    """Refuse a case whose true figures or stack leave the ranges."""
    # ED and the ES frame only (the frames between lie within them)
    if "frame_times" in acq:
        times, snap = acq["frame_times"], None
    else:
        snap = acq["n_frames"]
        times = [0.0, max(1, round(an.systole_fraction * snap)) * an.period / snap]
    try:
        vols = phantom_volumes(an, np.asarray(times, float), n_frames=snap)
    except ValueError as e:  # the RV's systolic scale out of its bracket
        raise _Refused(f"volumes: {e}") from None
    lv, rv = np.asarray(vols["lv_cavity_ml"]), np.asarray(vols["rv_cavity_ml"])
    es = int(np.argmax(vols["phase"]))
    if not abs(vols["phase"][es] - 1.0) < 1e-9:
        raise _Refused(f"no frame at end-systole (phase {vols['phase'][es]:.6f})")
    figures = {"lv_edv_ml": lv[0], "lv_ef": 1 - lv[es] / lv[0], "rv_ef": 1 - rv[es] / rv[0],
               "rv_to_lv_edv": rv[0] / lv[0]}
    for key, value in figures.items():
        lo, hi = RANGES[key]
        if not lo - 1e-6 <= value <= hi + 1e-6:
            raise _Refused(f"{key} {value:.4g} outside [{lo}, {hi}]")
    checks = {"n_slices": acq["n_slices"], "slice_spacing_mm": acq["slice_thickness"] + acq["slice_gap"],
              "pixel_spacing_mm": acq["pixel_spacing"], "plane_tilt_deg": acq["plane_tilt"]}
    for key, value in checks.items():
        lo, hi = RANGES[key]
        if not lo - 1e-9 <= value <= hi + 1e-9:
            raise _Refused(f"{key} {value:.4g} outside [{lo}, {hi}]")
    draw.update(true_lv_edv_ml=float(lv[0]), true_lv_ef=float(figures["lv_ef"]), true_rv_edv_ml=float(rv[0]),
                true_rv_ef=float(figures["rv_ef"]))


def _draw(rng: np.random.Generator, seed: int, attempt: int) -> RandomCase:
    an, draw = _anatomy(rng, seed)
    acq = _acquisition(rng, an, draw)
    _check(an, acq, draw)
    draw["attempt"] = attempt
    return RandomCase(seed, an, acq, {k: (round(v, 4) if isinstance(v, float) else v) for k, v in draw.items()})
