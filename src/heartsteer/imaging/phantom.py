"""Synthetic cine MRI patients with known ground truth (pure arrays, no file I/O).

The anatomy is analytic. In the *heart frame* (ARCHITECTURE §3: epicardial
apex at the origin, +z along the long axis toward the base, +x toward the RV):

- LV: a prolate ellipsoidal shell truncated by the base plane ``z = L``, which
  lies ``base_truncation`` of the semi-long axis above the equator. Endo- and
  epicardium share their centre; their semi-axes are chosen so that at
  mid-ventricle (``z = L/2``) the cavity radius and wall thickness are the
  configured ones, and the apex wall is ``lv_apex_wall`` thick.
- RV: a body of revolution (an ellipsoid centred on the base plane, offset
  toward +x) minus the LV: in each short-axis section a crescent whose maximal
  width at mid-ventricle is ``rv_width`` and which covers the septum over
  ±``rv_septal_half_angle``; a free wall of ``rv_wall`` mm around it.
- Two papillary muscles in the LV cavity (labelled cavity, as in cine analysis),
  epicardial fat in the interventricular grooves and the AV groove, atria,
  aortic root and pulmonary trunk above the base.

The beat is a phase ``φ(t)`` in [0, 1] (0 at end-diastole t = 0, 1 at
end-systole): systole by a half cosine, rapid filling, diastasis, atrial kick.
At phase φ the heart is scaled about the apex: longitudinally by
``λ = 1 - shortening·φ`` (the base descends, the apex stays), radially so
that the LV cavity volume is ``V_ED (1 - EF·φ)`` exactly; the epicardium keeps
the myocardial volume (incompressible wall, which gives the wall thickening)
unless ``wall_thickening`` is set; the RV is scaled radially so that its
volume is ``V_ED (1 - EF_RV·φ)``.

Images mimic bSSFP cine: bright blood, dark myocardium, bright fat, dark lungs,
grey liver and chest wall muscle, subcutaneous fat, spine and descending
aorta; partial volume (2 × 2 in-plane samples per pixel and three samples
across the slice thickness), a Gaussian point-spread, a smooth coil bias and
Rician noise from a fixed seed. Labels (ACDC codes) are the tissue at each
pixel centre on the slice plane; true contours are the exact intersections
of the surfaces with the slice plane, so they lie on the label boundaries.

Slice planes are perpendicular to the long axis, or tilted from it by up to
60° toward any direction; their orientation in the patient follows the scanner
convention seen in the real study: row direction ``X = unit(e_P × n)``, column
direction ``Y = n × X``, with ``n`` the slice normal pointing toward the base,
optionally rolled about ``n``. Slice ids are 1 … n from base to apex.

Acquisition as a clinic has it (:func:`make_phantom`): frames at given times
(a study of end-diastole and end-systole only, :func:`ed_es_times`), and
breath-hold misregistration: the heart displaced in-plane in each slice while
the slice geometry stays the prescribed one. The returned contours and labels
are then the *image truth*; :func:`anatomical_contours` gives the sections of
the one heart. :mod:`heartsteer.imaging.phantom_random` draws a population of
such patients.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage, optimize

from heartsteer.imaging.contours import resample_closed, resample_open
from heartsteer.imaging.stack import Slice, SliceContour, SliceStack

__all__ = ["PRESETS", "PhantomAnatomy", "anatomical_contours", "ed_es_times", "make_phantom", "phantom_indices",
           "phantom_phase", "phantom_volumes", "preset", "slice_normal"]

# ACDC label codes
BACKGROUND, RV_CAVITY, LV_MYOCARDIUM, LV_CAVITY = 0, 1, 2, 3


@dataclass(frozen=True)
class PhantomAnatomy:
    """Parameters of a synthetic patient. Lengths in mm (before ``scale``), times in s.

    Attributes
    ----------
    name : str
        Preset name, for records.
    scale : float
        Multiplies every heart length below (body size stays).
    lv_length : float
        Epicardial apex to base plane at end-diastole.
    lv_cavity_radius : float
        LV cavity radius at mid-ventricle, end-diastole.
    lv_wall : float
        LV wall thickness at mid-ventricle, end-diastole.
    lv_apex_wall : float
        LV wall thickness at the apex.
    base_truncation : float
        Height of the base plane above the LV ellipsoid's equator, as a
        fraction of its semi-long axis (0 = truncated at the equator).
    rv_width : float
        Largest RV cavity width (free wall to septum) at mid-ventricle, ED.
    rv_septal_half_angle : float
        Degrees: the RV covers the LV epicardium over ± this angle from +x at mid-ventricle.
    rv_ellipticity : float
        Ratio of the RV section's semi-axis along y (its horns, antero-posterior)
        to the one along x; > 1 makes the RV wrap around the LV as a crescent.
    rv_length_fraction : float
        RV semi-long axis as a fraction of ``lv_length`` (RV apex above the LV apex); > 0.55.
    rv_wall : float
        RV free wall thickness.
    epicardial_fat : float
        Thickness of the epicardial fat in the grooves.
    papillary_radius : float
        Radius of the two papillary muscles (0 for none).
    long_axis : tuple of 3 floats
        Direction from base to apex in patient coordinates (LPS); normalized.
    rv_direction : float
        Degrees: the LV→RV direction is the image's leftward axis (−X) turned
        by this angle toward the image's top (−Y, anterior).
    lv_center : tuple of 3 floats
        Patient position (LPS, mm) of the LV axis at mid-ventricle, ED.
    period : float
        Cardiac cycle, s.
    systole_fraction : float
        End-systole as a fraction of the cycle (snapped to the nearest frame).
    ejection_fraction : float
        LV ejection fraction (cavity volume, papillary muscles included).
    rv_ejection_fraction : float
        RV ejection fraction.
    longitudinal_shortening : float
        Fractional shortening of the apex–base distance at end-systole.
    wall_thickening : float or None
        Fractional thickening of the mid-ventricular LV wall at end-systole;
        None derives it from an incompressible myocardium.
    """

    name: str = "default"
    scale: float = 1.0
    lv_length: float = 90.0
    lv_cavity_radius: float = 24.0
    lv_wall: float = 10.0
    lv_apex_wall: float = 8.0
    base_truncation: float = 0.15
    rv_width: float = 20.0
    rv_septal_half_angle: float = 65.0
    rv_ellipticity: float = 1.4
    rv_length_fraction: float = 0.8
    rv_wall: float = 4.0
    epicardial_fat: float = 3.0
    papillary_radius: float = 3.5
    long_axis: tuple[float, float, float] = (0.4792, -0.6194, -0.6219)
    rv_direction: float = 20.0
    lv_center: tuple[float, float, float] = (25.0, -20.0, -35.0)
    period: float = 0.9
    systole_fraction: float = 0.35
    ejection_fraction: float = 0.58
    rv_ejection_fraction: float = 0.52
    longitudinal_shortening: float = 0.15
    wall_thickening: float | None = None

    def __post_init__(self) -> None:
        def need(ok: bool, what: str, value: object) -> None:
            if not ok:
                raise ValueError(f"PhantomAnatomy.{what} = {value!r} is out of range")

        need(0.3 <= self.scale <= 3.0, "scale", self.scale)
        need(30 <= self.lv_length <= 200, "lv_length", self.lv_length)
        need(5 <= self.lv_cavity_radius <= 50, "lv_cavity_radius", self.lv_cavity_radius)
        need(2 <= self.lv_wall <= 25, "lv_wall", self.lv_wall)
        need(1 <= self.lv_apex_wall <= 25, "lv_apex_wall", self.lv_apex_wall)
        need(0.0 <= self.base_truncation <= 0.6, "base_truncation", self.base_truncation)
        need(3 <= self.rv_width <= 50, "rv_width", self.rv_width)
        need(20 <= self.rv_septal_half_angle <= 120, "rv_septal_half_angle", self.rv_septal_half_angle)
        need(0.7 <= self.rv_ellipticity <= 2.5, "rv_ellipticity", self.rv_ellipticity)
        need(0.55 < self.rv_length_fraction <= 1.2, "rv_length_fraction", self.rv_length_fraction)
        need(1 <= self.rv_wall <= 10, "rv_wall", self.rv_wall)
        need(0 <= self.epicardial_fat <= 10, "epicardial_fat", self.epicardial_fat)
        need(0 <= self.papillary_radius <= 8, "papillary_radius", self.papillary_radius)
        need(0.2 <= self.period <= 3.0, "period", self.period)
        need(0.15 <= self.systole_fraction <= 0.6, "systole_fraction", self.systole_fraction)
        need(0.05 <= self.ejection_fraction <= 0.85, "ejection_fraction", self.ejection_fraction)
        need(0.05 <= self.rv_ejection_fraction <= 0.85, "rv_ejection_fraction", self.rv_ejection_fraction)
        need(0.0 <= self.longitudinal_shortening <= 0.35, "longitudinal_shortening", self.longitudinal_shortening)
        need(self.wall_thickening is None or 0 <= self.wall_thickening <= 1.5, "wall_thickening", self.wall_thickening)
        a = np.asarray(self.long_axis, float)
        need(a.shape == (3,) and np.all(np.isfinite(a)) and np.linalg.norm(a) > 0, "long_axis", self.long_axis)
        c = np.asarray(self.lv_center, float)
        need(c.shape == (3,) and np.all(np.isfinite(c)), "lv_center", self.lv_center)
        need(self.lv_apex_wall < self.lv_length * 0.5, "lv_apex_wall", self.lv_apex_wall)


#: Named anatomies. ``default``: a generic adult heart. ``variant``: larger
#: (scale 1.1), rounder LV with a thicker wall, wider RV, lower EF, faster beat,
#: a differently oriented long axis.
PRESETS: dict[str, PhantomAnatomy] = {
    "default": PhantomAnatomy(),
    "variant": PhantomAnatomy(
        name="variant",
        scale=1.1,
        lv_length=84.0,
        lv_cavity_radius=23.0,
        lv_wall=11.0,
        lv_apex_wall=7.0,
        base_truncation=0.05,
        rv_width=23.0,
        rv_septal_half_angle=58.0,
        rv_ellipticity=1.6,
        rv_length_fraction=0.75,
        rv_wall=4.5,
        long_axis=(0.55, -0.45, -0.70),
        rv_direction=30.0,
        lv_center=(30.0, -10.0, -20.0),
        period=0.8,
        systole_fraction=0.38,
        ejection_fraction=0.55,
        rv_ejection_fraction=0.50,
        longitudinal_shortening=0.12,
    ),
}


def preset(name: str) -> PhantomAnatomy:
    """The anatomy of a named preset (see :data:`PRESETS`)."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown phantom preset {name!r}; known: {', '.join(PRESETS)}") from None


# ---------------------------------------------------------------- geometry


@dataclass(frozen=True)
class _Ellipsoid:
    """Axis-aligned ellipsoid in the heart frame."""

    center: NDArray[np.float64]
    semi: NDArray[np.float64]

    def value(self, h: NDArray[np.float64]) -> NDArray[np.float64]:
        """< 0 inside, 0 on the surface."""
        d = (h - self.center) / self.semi
        return np.einsum("...i,...i->...", d, d) - 1.0


def _cap_volume(a: float, c: float, zc: float, zb: float) -> float:
    """Volume of the ellipsoid (a, a, c) centred at z = zc, below the plane z = zb."""
    lo, hi = zc - c, min(zb, zc + c)
    if hi <= lo:
        return 0.0
    return math.pi * a * a * ((hi - lo) - ((hi - zc) ** 3 - (lo - zc) ** 3) / (3 * c * c))


@dataclass(frozen=True)
class _Shape:
    """The heart at one phase, in the heart frame (mm)."""

    lv_endo: _Ellipsoid
    lv_epi: _Ellipsoid
    rv_endo: _Ellipsoid
    rv_epi: _Ellipsoid
    base_z: float
    papillary: list[tuple[NDArray[np.float64], float, float, float]]  # (xy centre, radius, z_lo, z_hi)
    fat_envelope: tuple[_Ellipsoid, _Ellipsoid]
    fat_angles: tuple[float, ...]  # heart-frame angles (rad) of the grooves
    atria: list[tuple[_Ellipsoid, _Ellipsoid]]  # (wall, blood)


@dataclass(frozen=True)
class _Heart:
    """ED geometry derived from an anatomy, and its shape at any phase."""

    anatomy: PhantomAnatomy
    L: float
    zc: float
    a_epi: float
    c_epi: float
    a_endo: float
    c_endo: float
    rv_cx: float
    rv_a: float
    rv_b: float
    rv_c: float
    rv_wall: float
    v_cav0: float
    v_myo0: float
    v_epi0: float
    v_rv0: float
    r_endo_mid: float
    r_epi_mid: float
    septal_half_angle: float

    @staticmethod
    def lv_geometry(an: PhantomAnatomy) -> tuple[float, ...]:
        """(L, zc, c_epi, a_epi, c_endo, a_endo, r_endo, r_epi) of the ED LV, mm."""
        s = an.scale
        L = an.lv_length * s
        c_epi = L / (1 + an.base_truncation)
        zc = c_epi
        z_mid = L / 2
        r_endo = an.lv_cavity_radius * s
        r_epi = (an.lv_cavity_radius + an.lv_wall) * s
        a_epi = r_epi / math.sqrt(1 - ((zc - z_mid) / c_epi) ** 2)
        c_endo = c_epi - an.lv_apex_wall * s
        a_endo = r_endo / math.sqrt(1 - ((zc - z_mid) / c_endo) ** 2)
        return L, zc, c_epi, a_epi, c_endo, a_endo, r_endo, r_epi

    @staticmethod
    def lv_cavity_ml(an: PhantomAnatomy) -> float:
        """The ED LV cavity volume (mL), without building the RV."""
        L, zc, _, _, c_endo, a_endo, _, _ = _Heart.lv_geometry(an)
        return _cap_volume(a_endo, c_endo, zc, L) / 1000

    @classmethod
    def build(cls, an: PhantomAnatomy) -> _Heart:
        s = an.scale
        L, zc, c_epi, a_epi, c_endo, a_endo, r_endo, r_epi = cls.lv_geometry(an)
        z_mid = L / 2
        # RV: at mid-ventricle an ellipse (semi-axes a, e·a) through the insertion
        # points (angle ±α on the LV epicardium) reaching r_epi + width on the +x axis
        w = an.rv_width * s
        alpha = math.radians(an.rv_septal_half_angle)
        e = an.rv_ellipticity
        ins_x, ins_y = r_epi * math.cos(alpha), r_epi * math.sin(alpha)
        cx = ((r_epi + w) ** 2 - ins_x**2 - ins_y**2 / e**2) / (2 * (r_epi + w - ins_x))
        a_mid = r_epi + w - cx
        if a_mid <= 0 or cx <= -r_epi:
            raise ValueError(
                f"PhantomAnatomy: rv_width {an.rv_width}, rv_septal_half_angle {an.rv_septal_half_angle} and "
                f"rv_ellipticity {e} give no RV crescent"
            )
        rv_c = an.rv_length_fraction * an.lv_length * s
        g_mid = math.sqrt(1 - ((z_mid - L) / rv_c) ** 2)
        rv_a = a_mid / g_mid
        v_cav0 = _cap_volume(a_endo, c_endo, zc, L)
        v_epi0 = _cap_volume(a_epi, c_epi, zc, L)
        h = cls(an, L, zc, a_epi, c_epi, a_endo, c_endo, cx, rv_a, e * rv_a, rv_c, an.rv_wall * s,
                v_cav0, v_epi0 - v_cav0, v_epi0, 0.0, r_endo, r_epi, alpha)
        return replace(h, v_rv0=h._rv_volume(1.0, 1.0, 1.0))

    # -- volumes
    def _rv_volume(self, rho_rv: float, rho_e: float, lam: float, n_z: int = 240, n_theta: int = 360) -> float:
        """RV cavity volume (mm³): the RV ellipsoid outside the LV epicardium, below the base.

        Each section is an ellipse minus a disc; its area is integrated in polar
        coordinates about the ellipse centre.
        """
        base = lam * self.L
        lo = base - lam * self.rv_c
        z = lo + (np.arange(n_z) + 0.5) * (base - lo) / n_z
        g = np.sqrt(np.clip(1 - ((z - base) / (lam * self.rv_c)) ** 2, 0, None))
        ax, ay = rho_rv * self.rv_a * g, rho_rv * self.rv_b * g
        r_lv = rho_e * self.a_epi * np.sqrt(np.clip(1 - ((z - lam * self.zc) / (lam * self.c_epi)) ** 2, 0, None))
        th = (np.arange(n_theta) + 0.5) * (2 * np.pi / n_theta)
        ct, st = np.cos(th), np.sin(th)
        with np.errstate(divide="ignore", invalid="ignore"):
            r_e = 1.0 / np.sqrt((ct[None, :] / ax[:, None]) ** 2 + (st[None, :] / ay[:, None]) ** 2)
        r_e = np.nan_to_num(r_e)
        ox = rho_rv * self.rv_cx  # ray origin (ellipse centre); LV centre at 0
        od = ox * ct[None, :]  # O · d
        disc = od**2 - (ox**2 - r_lv[:, None] ** 2)
        root = np.sqrt(np.clip(disc, 0, None))
        t1 = np.clip(-od - root, 0, r_e)
        t2 = np.clip(-od + root, 0, r_e)
        removed = np.where(disc > 0, t2**2 - t1**2, 0.0)
        area = 0.5 * (r_e**2 - removed).sum(axis=1) * (2 * np.pi / n_theta)
        return float(area.sum() * (base - lo) / n_z)

    def scales(self, phi: float) -> tuple[float, float, float, float]:
        """(λ, ρ_endo, ρ_epi, ρ_rv) at phase φ."""
        an = self.anatomy
        lam = 1 - an.longitudinal_shortening * phi
        v_cav = self.v_cav0 * (1 - an.ejection_fraction * phi)
        rho_i = math.sqrt(v_cav / (self.v_cav0 * lam))
        if an.wall_thickening is None:
            rho_e = math.sqrt((v_cav + self.v_myo0) / (self.v_epi0 * lam))
        else:
            wall = (self.r_epi_mid - self.r_endo_mid) * (1 + an.wall_thickening * phi)
            rho_e = (rho_i * self.r_endo_mid + wall) / self.r_epi_mid
        target = self.v_rv0 * (1 - an.rv_ejection_fraction * phi)
        if phi == 0.0 and lam == 1.0 and rho_e == 1.0:
            return lam, rho_i, rho_e, 1.0
        rho_rv = optimize.brentq(lambda r: self._rv_volume(r, rho_e, lam) - target, 0.2, 2.5, xtol=1e-10)
        return lam, rho_i, rho_e, float(rho_rv)

    def volumes(self, phi: float) -> tuple[float, float, float]:
        """(LV cavity, LV myocardium, RV cavity) volumes in mL at phase φ."""
        lam, rho_i, rho_e, rho_rv = self.scales(phi)
        v_cav = self.v_cav0 * rho_i**2 * lam
        v_epi = self.v_epi0 * rho_e**2 * lam
        return v_cav / 1000, (v_epi - v_cav) / 1000, self._rv_volume(rho_rv, rho_e, lam) / 1000

    def mid_wall(self, phi: float) -> float:
        """LV wall thickness (mm) at the mid-ventricular level (which moves with the wall) at phase φ."""
        _, rho_i, rho_e, _ = self.scales(phi)
        return rho_e * self.r_epi_mid - rho_i * self.r_endo_mid

    def shape(self, phi: float) -> _Shape:
        lam, rho_i, rho_e, rho_rv = self.scales(phi)
        s = self.anatomy.scale
        L = self.L
        lv_endo = _Ellipsoid(np.array([0, 0, lam * self.zc]), np.array([rho_i * self.a_endo] * 2 + [lam * self.c_endo]))
        lv_epi = _Ellipsoid(np.array([0, 0, lam * self.zc]), np.array([rho_e * self.a_epi] * 2 + [lam * self.c_epi]))
        rv_center = np.array([rho_rv * self.rv_cx, 0, lam * L])
        rv_endo = _Ellipsoid(rv_center, np.array([rho_rv * self.rv_a, rho_rv * self.rv_b, lam * self.rv_c]))
        t = self.rv_wall
        rv_epi = _Ellipsoid(rv_center, np.array([rho_rv * self.rv_a + t, rho_rv * self.rv_b + t, lam * self.rv_c + t]))
        pap = []
        if self.anatomy.papillary_radius > 0:
            d = 0.62 * rho_i * self.r_endo_mid
            for ang in (math.radians(180 - 50), math.radians(180 + 50)):
                pap.append((np.array([d * math.cos(ang), d * math.sin(ang)]), self.anatomy.papillary_radius * s,
                            lam * 0.22 * L, lam * 0.62 * L))
        f = self.anatomy.epicardial_fat * s
        fat = (
            _Ellipsoid(lv_epi.center, lv_epi.semi + f),
            _Ellipsoid(rv_epi.center, rv_epi.semi + f),
        )
        grooves = (self.septal_half_angle, -self.septal_half_angle)
        atria = []  # they ride on the base: centres given above the base plane
        for centre, semi in (
            ((-8, -20, 24), (24, 20, 22)),  # left atrium (posterior: -y)
            ((42, -12, 20), (20, 18, 22)),  # right atrium
            ((0, 14, 14), (13, 13, 18)),  # aortic root (anterior: +y)
            ((30, 32, 12), (13, 13, 20)),  # pulmonary trunk
        ):
            c = np.array(centre, float) * s + np.array([0.0, 0.0, lam * L])
            semi = np.array(semi, float) * s
            atria.append((_Ellipsoid(c, semi + 2.0 * s), _Ellipsoid(c, semi)))
        return _Shape(lv_endo, lv_epi, rv_endo, rv_epi, lam * L, pap, fat, grooves, atria)


def phantom_phase(anatomy: PhantomAnatomy, t: NDArray[np.float64] | float, *, n_frames: int | None = None):
    """Contraction phase φ(t) in [0, 1]: 0 at end-diastole (t = 0), 1 at end-systole.

    Parameters
    ----------
    anatomy : PhantomAnatomy
    t : float or ndarray, s
        Time after the R wave (taken modulo the period).
    n_frames : int, optional
        Snap end-systole to the nearest of ``n_frames`` evenly spaced frames.

    Returns
    -------
    float or ndarray
    """
    u = np.mod(np.asarray(t, float) / anatomy.period, 1.0)
    u_es = anatomy.systole_fraction
    if n_frames:
        u_es = max(1, round(u_es * n_frames)) / n_frames
    u_r = u_es + 0.3 * (1 - u_es)
    u_a = 0.85 if u_r < 0.8 else 0.5 * (u_r + 1)
    phi_d, phi_a = 0.22, 0.16
    out = np.where(
        u <= u_es,
        0.5 * (1 - np.cos(np.pi * u / u_es)),
        np.where(
            u <= u_r,
            phi_d + (1 - phi_d) * 0.5 * (1 + np.cos(np.pi * (u - u_es) / (u_r - u_es))),
            np.where(
                u <= u_a,
                phi_d + (phi_a - phi_d) * (u - u_r) / (u_a - u_r),
                phi_a * 0.5 * (1 + np.cos(np.pi * (u - u_a) / (1 - u_a))),
            ),
        ),
    )
    return float(out) if np.ndim(out) == 0 else out


def phantom_volumes(anatomy: PhantomAnatomy, times: NDArray[np.float64], *, n_frames: int | None = None) -> dict:
    """Exact LV and RV cavity volumes of the analytic heart.

    Parameters
    ----------
    anatomy : PhantomAnatomy
    times : ndarray of shape (T,), s
    n_frames : int, optional
        As in :func:`phantom_phase`.

    Returns
    -------
    dict
        ``lv_cavity_ml``, ``lv_myocardium_ml``, ``rv_cavity_ml`` (lists of T
        floats), ``phase`` (φ per time).
    """
    heart = _Heart.build(anatomy)
    phases = np.atleast_1d(phantom_phase(anatomy, np.asarray(times, float), n_frames=n_frames))
    vols = np.array([heart.volumes(float(p)) for p in phases])
    return {
        "lv_cavity_ml": vols[:, 0].tolist(),
        "lv_myocardium_ml": vols[:, 1].tolist(),
        "rv_cavity_ml": vols[:, 2].tolist(),
        "phase": phases.tolist(),
    }


# ---------------------------------------------------------------- placement


def _unit(v) -> NDArray[np.float64]:
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _scanner_axes(normal: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Row and column directions of a plane, as a scanner orients an oblique short axis."""
    x = np.cross([0.0, 1.0, 0.0], normal)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross([0.0, 0.0, 1.0], normal)
    x = _unit(x)
    if x[0] < 0:
        x = -x
    return x, np.cross(normal, x)


@dataclass(frozen=True)
class _Placement:
    """Heart frame → patient: p = origin + R @ h."""

    origin: NDArray[np.float64]
    R: NDArray[np.float64]  # columns: heart x, y, z in patient coordinates

    def to_heart(self, p: NDArray[np.float64]) -> NDArray[np.float64]:
        return (p - self.origin) @ self.R

    def to_patient(self, h: NDArray[np.float64]) -> NDArray[np.float64]:
        return h @ self.R.T + self.origin


def _placement(an: PhantomAnatomy, heart: _Heart) -> _Placement:
    apex_dir = _unit(an.long_axis)
    z_h = -apex_dir
    x_img, y_img = _scanner_axes(z_h)
    b = math.radians(an.rv_direction)
    x_h = _unit(-math.cos(b) * x_img - math.sin(b) * y_img)
    y_h = np.cross(z_h, x_h)
    R = np.column_stack([x_h, y_h, z_h])
    origin = np.asarray(an.lv_center, float) + apex_dir * (heart.L / 2)
    return _Placement(origin, R)


# ---------------------------------------------------------------- body (static, patient frame)

_INTENSITY = {
    "air": 0.0, "lung": 0.05, "subcutaneous_fat": 0.85, "muscle": 0.22, "soft_tissue": 0.30,
    "liver": 0.36, "bone": 0.32, "csf": 0.85, "aorta": 0.90, "blood": 1.0, "atrial_blood": 0.95,
    "myocardium": 0.20, "fat": 0.85,
}


def _body_intensity(p: NDArray[np.float64], an: PhantomAnatomy) -> NDArray[np.float64]:
    c = np.asarray(an.lv_center, float)
    bx, by = c[0] - 35.0, c[1] + 45.0
    x, y, z = p[..., 0] - bx, p[..., 1] - by, p[..., 2] - c[2]
    out = np.zeros(p.shape[:-1])

    def ellipse(ax: float, ay: float) -> NDArray[np.bool_]:
        return (x / ax) ** 2 + (y / ay) ** 2 <= 1

    out[ellipse(165, 115)] = _INTENSITY["subcutaneous_fat"]
    out[ellipse(153, 103)] = _INTENSITY["muscle"]
    inner = ellipse(143, 93)
    out[inner] = _INTENSITY["soft_tissue"]
    for cx, sx, sy in ((95.0, 62.0, 85.0), (-90.0, 70.0, 90.0)):
        lung = inner & (((x - cx) / sx) ** 2 + ((y + 5) / sy) ** 2 + ((z - 30) / 130) ** 2 <= 1)
        out[lung] = _INTENSITY["lung"]
    liver = inner & (((x + 45) / 115) ** 2 + ((y + 10) / 95) ** 2 + ((z + 95) / 75) ** 2 <= 1)
    out[liver] = _INTENSITY["liver"]
    out[(x**2 + (y - 70) ** 2) <= 20**2] = _INTENSITY["bone"]
    out[(x**2 + (y - 98) ** 2) <= 7**2] = _INTENSITY["csf"]
    out[((x - 25) ** 2 + (y - 45) ** 2) <= 11**2] = _INTENSITY["aorta"]
    return out


def _inside(ell: _Ellipsoid, hx: NDArray, hy: NDArray, hz: NDArray) -> NDArray[np.bool_]:
    cx, cy, cz = (float(v) for v in ell.center)
    ax, ay, az = (float(v) for v in ell.semi)
    return ((hx - cx) / ax) ** 2 + ((hy - cy) / ay) ** 2 + ((hz - cz) / az) ** 2 <= 1.0


def _paint_heart(base: NDArray, hx: NDArray, hy: NDArray, hz: NDArray, theta: NDArray, shape: _Shape) -> NDArray:
    """Intensity of points (given as heart-frame coordinate arrays) where the heart is; ``base`` elsewhere."""
    out = base.copy()
    below = hz <= shape.base_z
    in_lv_epi = _inside(shape.lv_epi, hx, hy, hz)
    in_rv_epi = _inside(shape.rv_epi, hx, hy, hz)
    heart = (in_lv_epi | in_rv_epi) & below
    # epicardial fat: the interventricular grooves and the AV groove
    env = _inside(shape.fat_envelope[0], hx, hy, hz) | _inside(shape.fat_envelope[1], hx, hy, hz)
    groove = np.zeros(hx.shape, bool)
    for a in shape.fat_angles:
        groove |= np.cos(theta - a) > math.cos(math.radians(22))
    av = (hz > shape.base_z - 10) & (hz <= shape.base_z + 4)
    out[env & ~heart & (groove | av) & (hz <= shape.base_z + 4)] = _INTENSITY["fat"]
    near_base = hz > shape.base_z - 30
    if np.any(near_base):
        idx = np.flatnonzero(near_base)
        bx, by, bz = hx[idx], hy[idx], hz[idx]
        sub = out[idx]
        for wall, blood in shape.atria:
            sub[_inside(wall, bx, by, bz)] = _INTENSITY["myocardium"]
            sub[_inside(blood, bx, by, bz)] = _INTENSITY["atrial_blood"]
        out[idx] = sub
    out[in_rv_epi & below] = _INTENSITY["myocardium"]
    out[_inside(shape.rv_endo, hx, hy, hz) & below] = _INTENSITY["blood"]
    out[in_lv_epi & below] = _INTENSITY["myocardium"]
    in_endo = _inside(shape.lv_endo, hx, hy, hz) & below
    out[in_endo] = _INTENSITY["blood"]
    for xy, r, z0, z1 in shape.papillary:
        pm = in_endo & ((hx - xy[0]) ** 2 + (hy - xy[1]) ** 2 <= r * r) & (hz >= z0) & (hz <= z1)
        out[pm] = _INTENSITY["myocardium"]
    return out


def _labels(h: NDArray[np.float64], shape: _Shape) -> NDArray[np.uint8]:
    below = h[..., 2] <= shape.base_z
    lab = np.zeros(h.shape[:-1], np.uint8)
    in_epi = (shape.lv_epi.value(h) <= 0) & below
    lab[(shape.rv_endo.value(h) <= 0) & below & ~in_epi] = RV_CAVITY
    lab[in_epi] = LV_MYOCARDIUM
    lab[(shape.lv_endo.value(h) <= 0) & below] = LV_CAVITY
    return lab


# ---------------------------------------------------------------- contours


def _section(ell: _Ellipsoid, o: NDArray, ex: NDArray, ey: NDArray) -> tuple[NDArray, float] | None:
    """Centre (u, v) of the ellipse cut from an ellipsoid by the plane o + u ex + v ey, or None."""
    D = 1.0 / ell.semi
    a, b, c = ex * D, ey * D, (o - ell.center) * D
    M = np.array([[a @ a, a @ b], [a @ b, b @ b]])
    uv = np.linalg.solve(M, -np.array([a @ c, b @ c]))
    q = c + uv[0] * a + uv[1] * b
    return (uv, float(q @ q)) if q @ q < 1 else None


def _ray_ellipse(ell: _Ellipsoid, o: NDArray, ex: NDArray, ey: NDArray, uv0: NDArray, theta: NDArray) -> NDArray:
    """Points (n, 2) in plane coordinates where rays from uv0 at angles theta leave the ellipsoid."""
    D = 1.0 / ell.semi
    d = np.outer(np.cos(theta), ex) + np.outer(np.sin(theta), ey)  # (n, 3) heart frame
    p0 = o + uv0[0] * ex + uv0[1] * ey
    dd = d * D
    c0 = (p0 - ell.center) * D
    A = np.einsum("ij,ij->i", dd, dd)
    B = 2 * dd @ c0
    C = c0 @ c0 - 1
    r = (-B + np.sqrt(np.maximum(B * B - 4 * A * C, 0))) / (2 * A)
    return uv0 + r[:, None] * np.column_stack([np.cos(theta), np.sin(theta)])


def _runs(mask: NDArray[np.bool_]) -> list[NDArray[np.intp]]:
    """Index runs of True in a circular mask, each in order."""
    n = len(mask)
    if mask.all():
        return [np.arange(n)]
    if not mask.any():
        return []
    start = int(np.flatnonzero(~mask)[0])
    order = (np.arange(n) + start) % n
    m = mask[order]
    runs, cur = [], []
    for i, ok in zip(order, m):
        if ok:
            cur.append(i)
        elif cur:
            runs.append(np.array(cur))
            cur = []
    if cur:
        runs.append(np.array(cur))
    return runs


def _plane_contours(shape: _Shape, o: NDArray, ex: NDArray, ey: NDArray, spacing: float,
                    n_theta: int = 2880) -> dict[str, list[NDArray]]:
    """Contours (plane coordinates u, v in mm) of one slice plane at one phase."""
    theta = np.arange(n_theta) * (2 * np.pi / n_theta)
    out: dict[str, list[NDArray]] = {}

    def to_h(uv: NDArray) -> NDArray:
        return o + uv[:, :1] * ex + uv[:, 1:2] * ey

    def curve(ell: _Ellipsoid):
        sec = _section(ell, o, ex, ey)
        if sec is None:
            return None
        return _ray_ellipse(ell, o, ex, ey, sec[0], theta), sec[0]

    def refine(ell: _Ellipsoid, uv0: NDArray, i_in: int, i_out: int, f) -> NDArray:
        """Crossing between a kept and a dropped sample, by bisection on the angle."""
        a, b = theta[i_in], theta[i_out]
        if abs(b - a) > np.pi:
            b += 2 * np.pi if b < a else -2 * np.pi
        for _ in range(30):
            m = 0.5 * (a + b)
            pm = _ray_ellipse(ell, o, ex, ey, uv0, np.array([m]))
            if f(to_h(pm))[0]:
                a = m
            else:
                b = m
        return _ray_ellipse(ell, o, ex, ey, uv0, np.array([0.5 * (a + b)]))[0]

    def arcs(ell: _Ellipsoid, keep, kind: str) -> None:
        got = curve(ell)
        if got is None:
            return
        uv, uv0 = got
        mask = keep(to_h(uv))
        for run in _runs(mask):
            if len(run) == len(mask):
                pts = resample_closed(uv, spacing, product_first=True)
            else:
                n = len(mask)
                first = refine(ell, uv0, run[0], (run[0] - 1) % n, keep)
                last = refine(ell, uv0, run[-1], (run[-1] + 1) % n, keep)
                poly = np.vstack([first, uv[run], last])
                if np.linalg.norm(np.diff(poly, axis=0), axis=1).sum() < spacing:
                    continue
                pts = resample_open(poly, spacing)
            if len(pts) >= 2:
                out.setdefault(kind, []).append(pts)

    def below(h: NDArray) -> NDArray[np.bool_]:
        return h[:, 2] <= shape.base_z

    arcs(shape.lv_endo, below, "SAX_LV_ENDOCARDIAL")
    arcs(shape.lv_epi, below, "SAX_LV_EPICARDIAL")
    arcs(shape.rv_endo, lambda h: below(h) & (shape.lv_epi.value(h) > 0), "SAX_RV_FREEWALL")
    arcs(shape.lv_epi, lambda h: below(h) & (shape.rv_endo.value(h) < 0), "SAX_RV_SEPTUM")
    arcs(shape.rv_epi, lambda h: below(h) & (shape.lv_epi.value(h) > 0), "SAX_RV_EPICARDIAL")
    # the RV insertion points: the ends of the septum
    if "SAX_RV_SEPTUM" in out:
        sep = max(out["SAX_RV_SEPTUM"], key=len)
        out["RV_INSERT"] = [np.vstack([sep[0], sep[-1]])]
    # drop tiny closed curves (the very tip of a cavity): fewer than 4 points
    for kind in ("SAX_LV_ENDOCARDIAL", "SAX_LV_EPICARDIAL"):
        if kind in out:
            out[kind] = [c for c in out[kind] if len(c) >= 4]
            if not out[kind]:
                del out[kind]
    return out


# ---------------------------------------------------------------- acquisition


def ed_es_times(anatomy: PhantomAnatomy) -> NDArray[np.float64]:
    """Acquisition times (s) of a study of end-diastole and end-systole only: ``[0, t_ES]``.

    ``t_ES = systole_fraction · period``, where the phase reaches 1 (:func:`phantom_phase`
    without snapping).
    """
    return np.array([0.0, anatomy.systole_fraction * anatomy.period])


def _frame_schedule(an: PhantomAnatomy, n_frames: int | None,
                    frame_times: ArrayLike | None) -> tuple[NDArray[np.float64], int | None]:
    """(frame times in s, ``n_frames`` for :func:`phantom_phase`'s snapping or None)."""
    if frame_times is None:
        n = 20 if n_frames is None else n_frames
        if not (isinstance(n, (int, np.integer)) and not isinstance(n, bool) and 2 <= n <= 200):
            raise ValueError(f"n_frames must be an integer in 2..200, got {n!r}")
        n = int(n)
        return np.arange(n) * (an.period / n), n
    t = np.asarray(frame_times, float).reshape(-1)
    if not 2 <= len(t) <= 200 or not np.all(np.isfinite(t)):
        raise ValueError(f"frame_times must be 2..200 finite times in s, got {np.asarray(frame_times).tolist()!r}")
    if t[0] != 0.0 or np.any(np.diff(t) <= 0) or t[-1] >= an.period:
        raise ValueError(f"frame_times must increase from 0 (end-diastole) and stay below the period "
                         f"{an.period} s, got {t.tolist()}")
    if n_frames is not None and n_frames != len(t):
        raise ValueError(f"n_frames {n_frames!r} differs from the {len(t)} frame_times")
    return t, None


def slice_normal(plane_tilt: float, tilt_azimuth: float = 0.0) -> NDArray[np.float64]:
    """Unit slice normal in the heart frame, ``plane_tilt`` degrees from the long axis (+z)
    toward the short-axis direction ``tilt_azimuth`` degrees from +x (RV) toward +y."""
    t, a = math.radians(plane_tilt), math.radians(tilt_azimuth)
    if not tilt_azimuth:
        return np.array([math.sin(t), 0.0, math.cos(t)])
    return np.array([math.sin(t) * math.cos(a), math.sin(t) * math.sin(a), math.cos(t)])


def _centre_shift(an: PhantomAnatomy) -> NDArray[np.float64]:
    """Heart-frame offset (mm) of the slices' centres from the long axis, toward the RV."""
    return np.array([12.0 * an.scale, 0.0, 0.0])


def anatomical_contours(contours: list[SliceContour], truth: dict) -> list[SliceContour]:
    """The contours of a phantom with breath-hold offsets, moved to where the heart really is.

    :func:`make_phantom` returns the *image truth*: each slice's contours where its
    images show the heart, displaced by that slice's breath-hold offset. This
    subtracts the offset (``truth["breath_hold_offsets_lps_mm"]``, mm), giving the
    sections of the one, undisplaced heart by the prescribed planes: what a
    perfect 3-D reconstruction passes through. Without offsets, the contours as they are.

    Parameters
    ----------
    contours : list of SliceContour
        As returned by :func:`make_phantom`; points in patient mm.
    truth : dict
        ``stack.extra["truth"]`` of the same phantom.
    """
    shifts = truth.get("breath_hold_offsets_lps_mm")
    if shifts is None:
        return list(contours)
    shifts = np.asarray(shifts, float)
    out = []
    for c in contours:
        if not 1 <= c.slice_id <= len(shifts):
            raise ValueError(f"contour of slice {c.slice_id}: the truth has offsets of slices 1..{len(shifts)}")
        out.append(SliceContour(c.frame, c.slice_id, c.kind, c.points - shifts[c.slice_id - 1]))
    return out


# ---------------------------------------------------------------- phantom


def make_phantom(
    anatomy: PhantomAnatomy | str = "default",
    *,
    n_slices: int = 8,
    n_frames: int | None = None,
    frame_times: ArrayLike | None = None,
    matrix: tuple[int, int] = (128, 128),
    pixel_spacing: float = 1.8,
    slice_thickness: float = 8.0,
    slice_gap: float = 2.0,
    base_offset: float = 6.0,
    plane_tilt: float = 0.0,
    tilt_azimuth: float = 0.0,
    roll: float = 0.0,
    breath_hold_offsets: ArrayLike | None = None,
    noise: float = 0.03,
    bias: float = 0.15,
    blood_intensity: float = 80.0,
    seed: int = 0,
    patient_id: str = "phantom",
) -> tuple[SliceStack, NDArray[np.uint8], list[SliceContour]]:
    """Make a synthetic cine short-axis patient with its ground truth.

    Parameters
    ----------
    anatomy : PhantomAnatomy or str, default "default"
        The heart, or the name of a preset in :data:`PRESETS`.
    n_slices : int, default 8
        Short-axis slices, base to apex.
    n_frames : int, optional
        Frames over one cycle, at ``t_k = k · period / n_frames``, end-systole
        snapped to the nearest of them (:func:`phantom_phase`); default 20, or
        ``len(frame_times)``.
    frame_times : array_like of shape (F,), s, optional
        The frames' own acquisition times instead (F ≥ 2, increasing, the first
        0 = end-diastole, all within one period), e.g. ``[0, t_ES]`` for a study
        of end-diastole and end-systole only (:func:`ed_es_times`). The phase is
        then evaluated at these times as they are (no snapping); ``es_frame`` is
        the frame of the largest phase. ``n_frames``, when given too, must equal F.
    matrix : (rows, cols), default (128, 128)
    pixel_spacing : float, default 1.8
        mm, square pixels.
    slice_thickness, slice_gap : float, default 8.0, 2.0
        mm; slice centres are ``thickness + gap`` apart.
    base_offset : float, default 6.0
        mm: the most basal slice plane crosses the heart's long axis this far
        below the ED base plane (with no tilt, it leaves the ventricles as the
        base descends in systole); in [-150, 150].
    plane_tilt : float, default 0.0
        Degrees in [-60, 60]: the angle between the slice normal and the heart's
        long axis, as an imperfect short-axis prescription. Untilted slice
        centres lie on the long axis (shifted toward the RV); tilted planes are
        still ``thickness + gap`` apart along their normal, and each slice's
        centre is the projection on its plane of a point of the mid-ventricle,
        as a scanner centres every slice of a stack on one point.
    tilt_azimuth : float, default 0.0
        Degrees: the direction toward which the slice normal leans, in the heart's
        short-axis plane from its +x (RV) toward +y (anterior); 0 tilts about
        the heart's y axis.
    roll : float, default 0.0
        Degrees: rotation of the image's row and column directions about the
        slice normal (from X toward Y), as a scanner's in-plane rotation.
    breath_hold_offsets : array_like of shape (n_slices, 2), mm, optional
        Per slice, the heart's in-plane displacement during that slice's breath
        hold, along the slice's row direction X and column direction Y. The
        images, the labels and the returned contours show the heart displaced;
        the slice geometry stays the prescribed one, as in a real study with
        breath-hold misregistration. The contours are thus the *image truth*
        (what a perfect segmentation returns); the heart itself (volumes,
        ``heart_origin``) does not move: :func:`anatomical_contours` gives the
        contours where the heart really is. Recorded in the truth as
        ``breath_hold_offsets_mm`` and ``breath_hold_offsets_lps_mm``.
    noise : float, default 0.03
        Rician noise σ as a fraction of the blood intensity.
    bias : float, default 0.15
        Peak-to-peak relative amplitude of a smooth linear coil bias.
    blood_intensity : float, default 80.0
        Intensity of blood; images are rounded to integers ≥ 0.
    seed : int, default 0
        Seeds the noise and the bias direction; same seed, same patient.
    patient_id : str, default "phantom"
        Stored in the stack.

    Returns
    -------
    stack : SliceStack
        ``n_slices`` slices (ids 1 … n base → apex), ``ed_frame`` 0 and
        ``es_frame`` the frame of end-systole. ``stack.extra["truth"]`` holds
        the anatomy, the phase and the exact volumes per frame (mL), EFs,
        ``es_frame`` and the placement of the heart frame
        (``heart_origin``, ``heart_axes`` columns x, y, z in LPS).
    labels : ndarray of shape (slices, frames, rows, cols), uint8
        ACDC codes: 0 background, 1 RV cavity, 2 LV myocardium, 3 LV cavity,
        at each pixel centre on the slice plane.
    contours : list of SliceContour
        Per frame and slice: ``SAX_LV_ENDOCARDIAL``, ``SAX_LV_EPICARDIAL``
        (closed), ``SAX_RV_FREEWALL``, ``SAX_RV_SEPTUM``,
        ``SAX_RV_EPICARDIAL`` (open arcs, RV free wall plus septum enclose the
        RV cavity) and ``RV_INSERT`` (the two insertion points); points in
        patient mm about one pixel apart, ordered by increasing angle from
        the row direction X toward the column direction Y.
    """
    an = preset(anatomy) if isinstance(anatomy, str) else anatomy
    if not isinstance(an, PhantomAnatomy):
        raise TypeError(f"anatomy must be a PhantomAnatomy or a preset name, got {type(anatomy).__name__}")
    if not (isinstance(n_slices, int) and 1 <= n_slices <= 64):
        raise ValueError(f"n_slices must be an integer in 1..64, got {n_slices!r}")
    times, snap = _frame_schedule(an, n_frames, frame_times)
    n_frames = len(times)
    rows, cols = (int(v) for v in matrix)
    if not (16 <= rows <= 1024 and 16 <= cols <= 1024):
        raise ValueError(f"matrix must be (rows, cols) in 16..1024, got {matrix!r}")
    for name, v, lo, hi in (("pixel_spacing", pixel_spacing, 0.3, 5.0), ("slice_thickness", slice_thickness, 1.0, 20.0),
                            ("slice_gap", slice_gap, 0.0, 20.0), ("plane_tilt", plane_tilt, -60.0, 60.0),
                            ("tilt_azimuth", tilt_azimuth, -360.0, 360.0), ("roll", roll, -360.0, 360.0),
                            ("noise", noise, 0.0, 1.0), ("bias", bias, 0.0, 1.0),
                            ("blood_intensity", blood_intensity, 1.0, 30000.0),
                            ("base_offset", base_offset, -150, 150)):
        if not (np.isfinite(v) and lo <= v <= hi):
            raise ValueError(f"{name} must be in [{lo}, {hi}], got {v!r}")

    offsets = None
    if breath_hold_offsets is not None:
        offsets = np.asarray(breath_hold_offsets, float)
        if offsets.shape != (n_slices, 2) or not np.all(np.isfinite(offsets)):
            raise ValueError(f"breath_hold_offsets must be {n_slices} finite (row, column) pairs in mm, "
                             f"got shape {offsets.shape}")
        if np.abs(offsets).max() > 20.0:
            raise ValueError(f"breath_hold_offsets must be within 20 mm, got {np.abs(offsets).max():.3g} mm")

    heart = _Heart.build(an)
    place = _placement(an, heart)
    rng = np.random.default_rng(seed)
    phases = np.atleast_1d(phantom_phase(an, times, n_frames=snap))
    es_frame = int(np.argmax(phases))
    shapes = [heart.shape(float(p)) for p in phases]

    # slice planes (heart frame): centre on the axis, optional tilt
    n_h = slice_normal(plane_tilt, tilt_azimuth)
    n_p = place.R @ n_h
    x_img, y_img = _scanner_axes(n_p)
    if roll:
        r = math.radians(roll)
        x_img, y_img = math.cos(r) * x_img + math.sin(r) * y_img, math.cos(r) * y_img - math.sin(r) * x_img
    ex, ey = place.R.T @ x_img, place.R.T @ y_img  # plane axes in the heart frame
    spacing = slice_thickness + slice_gap
    centre_shift = _centre_shift(an)
    tilted = plane_tilt != 0.0
    if tilted:
        # a scanner's stack: planes `spacing` apart along their normal, every slice centred on one
        # point (the mid-ventricle) projected on its plane; the first plane through the point the
        # untilted stack would centre on
        mid = np.array([0.0, 0.0, heart.L / 2]) + centre_shift
        s_first = float(n_h @ (np.array([0.0, 0.0, heart.L - base_offset]) + centre_shift))
    bias_dir = rng.normal(size=2)
    bias_dir /= np.linalg.norm(bias_dir)

    # sample offsets: 2 x 2 in-plane, 3 across the slice
    sub = np.array([-0.25, 0.25])
    du, dv = np.meshgrid(sub, sub, indexing="ij")
    through = np.array([-1.0, 0.0, 1.0]) * slice_thickness / 3
    rr, cc = np.meshgrid(np.arange(rows, dtype=float), np.arange(cols, dtype=float), indexing="ij")
    sigma = noise * blood_intensity
    # a cylinder about (cx, 0) parallel to the heart axis holding every painted structure
    cx = 10.0 * an.scale
    fat = an.epicardial_fat * an.scale
    ed = shapes[0]
    radii = [abs(heart.rv_cx - cx) + max(heart.rv_a, heart.rv_b) + heart.rv_wall + fat, heart.a_epi * 1.2 + fat + cx]
    for wall, _ in ed.atria:
        radii.append(float(np.hypot(wall.center[0] - cx, wall.center[1])) + float(wall.semi[:2].max()))
    heart_reach = (cx, max(radii) + 3.0, heart.L + 60.0 * an.scale)

    slices, labels, contours = [], np.zeros((n_slices, n_frames, rows, cols), np.uint8), []
    for k in range(n_slices):
        sid = k + 1
        if tilted:
            centre_h = mid + (s_first - k * spacing - float(n_h @ mid)) * n_h
        else:
            z = heart.L - base_offset - k * spacing
            centre_h = np.array([0.0, 0.0, z]) + centre_shift
        centre_p = place.to_patient(centre_h)
        origin_p = centre_p - (cols - 1) / 2 * pixel_spacing * x_img - (rows - 1) / 2 * pixel_spacing * y_img
        # the heart is displaced by `shift` in this slice: the tissue seen at p is the heart's at p - shift
        shift = None if offsets is None else offsets[k, 0] * x_img + offsets[k, 1] * y_img
        origin_h = place.to_heart(origin_p if shift is None else origin_p - shift)
        # sample points (S, rows, cols, 3) in patient and heart coordinates
        pts = []
        for t_off in through:
            for a, b in zip(du.ravel(), dv.ravel()):
                p = (origin_p + t_off * n_p
                     + ((cc + b) * pixel_spacing)[..., None] * x_img
                     + ((rr + a) * pixel_spacing)[..., None] * y_img)
                pts.append(p)
        pts_p = np.stack(pts)
        body = _body_intensity(pts_p, an).astype(np.float32).reshape(-1)
        pts_h = place.to_heart(pts_p if shift is None else pts_p - shift).reshape(-1, 3)
        # only points near the heart need the per-frame painting
        near = (np.hypot(pts_h[:, 0] - heart_reach[0], pts_h[:, 1]) <= heart_reach[1]) & (pts_h[:, 2] <= heart_reach[2])
        idx = np.flatnonzero(near)
        hx, hy, hz = (np.ascontiguousarray(pts_h[idx, i], dtype=np.float32) for i in range(3))
        theta = np.arctan2(hy, hx)
        body_near = body[idx]
        centre_pts_h = origin_h + (cc * pixel_spacing)[..., None] * ex + (rr * pixel_spacing)[..., None] * ey
        u = (cc - (cols - 1) / 2) / cols
        v = (rr - (rows - 1) / 2) / rows
        gain = 1.0 + bias * (bias_dir[0] * u + bias_dir[1] * v)
        images = np.empty((n_frames, rows, cols), np.float32)
        for f, shape in enumerate(shapes):
            full = body.copy()
            full[idx] = _paint_heart(body_near, hx, hy, hz, theta, shape)
            img = full.reshape(len(pts), rows, cols).mean(axis=0, dtype=np.float64)
            img = ndimage.gaussian_filter(img, 0.5, mode="nearest") * gain * blood_intensity
            noisy = np.hypot(img + rng.normal(0, sigma, img.shape), rng.normal(0, sigma, img.shape))
            images[f] = np.round(noisy)
            labels[k, f] = _labels(centre_pts_h, shape)
            for kind, curves in _plane_contours(shape, origin_h, ex, ey, pixel_spacing).items():
                for uv in curves:
                    xyz = origin_p + uv[:, :1] * x_img + uv[:, 1:2] * y_img
                    contours.append(SliceContour(f, sid, kind, xyz))
        slices.append(
            Slice(
                slice_id=sid,
                images=images,
                position=origin_p,
                orientation=np.concatenate([x_img, y_img]),
                pixel_spacing=np.array([pixel_spacing, pixel_spacing]),
                frame_times=times,
                source=f"phantom {an.name} slice {sid}",
                thickness=slice_thickness,
                meta={"image_file": f"slice_{sid:03d}/frame_000.dcm", "view": "SAX", "cycle_s": float(an.period)},
            )
        )
    contours.sort(key=lambda c: (c.frame, c.slice_id))
    vols = phantom_volumes(an, times, n_frames=snap)
    lv, rv = np.array(vols["lv_cavity_ml"]), np.array(vols["rv_cavity_ml"])
    truth = {
        "anatomy": asdict(an),
        "seed": seed,
        "es_frame": es_frame,
        "ed_frame": 0,
        "frame_times_s": times.tolist(),
        **vols,
        "lv_ejection_fraction": float((lv[0] - lv[es_frame]) / lv[0]),
        "rv_ejection_fraction": float((rv[0] - rv[es_frame]) / rv[0]),
        "apex_to_base_mm": [float(heart.L * (1 - an.longitudinal_shortening * p)) for p in phases],
        "mid_wall_thickness_mm": [heart.mid_wall(float(p)) for p in phases],
        "heart_origin": place.origin.tolist(),
        "heart_axes": place.R.tolist(),
        "slice_spacing_mm": spacing,
    }
    if tilted or tilt_azimuth or roll:
        truth.update(plane_tilt_deg=float(plane_tilt), tilt_azimuth_deg=float(tilt_azimuth), roll_deg=float(roll))
    if offsets is not None:
        truth["breath_hold_offsets_mm"] = offsets.tolist()
        truth["breath_hold_offsets_lps_mm"] = [(o[0] * x_img + o[1] * y_img).tolist() for o in offsets]
        truth["contours"] = ("image truth: the heart displaced in each slice by its breath-hold offset, "
                             "in the prescribed slice geometry (anatomical_contours undoes it)")
    stack = SliceStack(slices, patient_id=patient_id, ed_frame=0, es_frame=es_frame,
                       extra={"format": "phantom", "truth": truth})
    return stack, labels, contours


# ---------------------------------------------------------------- true clinical indices


def _ellipsoid_cup(ell: _Ellipsoid, z_top: float, *, rings: int = 90, around: int = 180):
    """A triangulated ellipsoid below ``z = z_top`` (nodes, triangles, node area weights)."""
    a, c, zc = float(ell.semi[0]), float(ell.semi[2]), float(ell.center[2])
    mu_top = math.acos(max(-1.0, min(1.0, (z_top - zc) / c)))
    mu = np.linspace(math.pi, mu_top, rings + 1)[1:]
    th = np.arange(around) * 2 * math.pi / around
    pts = [np.array([[0.0, 0.0, zc - c]])]
    for m in mu:
        pts.append(np.column_stack([a * math.sin(m) * np.cos(th), a * math.sin(m) * np.sin(th),
                                    np.full(around, zc + c * math.cos(m))]))
    pts = np.vstack(pts)
    tri = [[0, 1 + (j + 1) % around, 1 + j] for j in range(around)]
    for r in range(rings - 1):
        lo, hi = 1 + r * around, 1 + (r + 1) * around
        for j in range(around):
            j1 = (j + 1) % around
            tri += [[lo + j, lo + j1, hi + j1], [lo + j, hi + j1, hi + j]]
    tri = np.array(tri)
    p = pts[tri]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    w = np.zeros(len(pts))
    for k in range(3):
        np.add.at(w, tri[:, k], area / 3)
    return pts, tri, w


def _closest_on_ellipse(y0: NDArray, y1: NDArray, e0: float, e1: float) -> tuple[NDArray, NDArray]:
    """Closest points of the ellipse ``(x0/e0)² + (x1/e1)² = 1`` (``e0 >= e1``) to points
    ``(y0, y1)`` of the first quadrant (Eberly's method: bisection on the root of
    ``(e0 y0/(t + e0²))² + (e1 y1/(t + e1²))² = 1``, to double precision)."""
    x0, x1 = np.empty_like(y0), np.empty_like(y1)
    both = (y0 > 0) & (y1 > 0)
    if both.any():
        u, v = y0[both], y1[both]
        lo = -e1 * e1 + e1 * v
        hi = -e1 * e1 + np.sqrt(e0 * e0 * u * u + e1 * e1 * v * v)
        for _ in range(120):  # the bracket halves each time: 2^-120 of it is far below round-off
            t = 0.5 * (lo + hi)
            g = (e0 * u / (t + e0 * e0)) ** 2 + (e1 * v / (t + e1 * e1)) ** 2 - 1.0
            lo, hi = np.where(g > 0, t, lo), np.where(g > 0, hi, t)
        t = 0.5 * (lo + hi)
        x0[both], x1[both] = e0 * e0 * u / (t + e0 * e0), e1 * e1 * v / (t + e1 * e1)
    on0 = ~both & (y1 > 0)          # on the minor axis: its vertex
    x0[on0], x1[on0] = 0.0, e1
    axis = ~both & ~on0             # on the major axis (y1 = 0)
    if axis.any():
        u = y0[axis]
        near = u < (e0 * e0 - e1 * e1) / e0
        xa = np.where(near, e0 * e0 * u / (e0 * e0 - e1 * e1), e0)
        x0[axis], x1[axis] = xa, np.where(near, e1 * np.sqrt(np.maximum(0.0, 1 - (xa / e0) ** 2)), 0.0)
    return x0, x1


def _distance_to_spheroid(points: NDArray, ell: _Ellipsoid, z_top: float, coarse: int = 1025) -> NDArray:
    """Distance (mm) from points to a spheroid's surface below ``z_top``, exactly: in each point's
    meridian plane, to the meridian ellipse's arc below ``z_top``.

    The nearest point of the whole ellipse (:func:`_closest_on_ellipse`) counts when it lies on
    the arc; the arc's own nearest point is found from the best of ``coarse`` samples by
    bisection on the derivative of the squared distance within its neighbours' bracket (to
    double precision), its ends included. A point inside has up to four normals to an ellipse:
    the samples pick the right one wherever two are not within the samples' own error."""
    a, c, zc = float(ell.semi[0]), float(ell.semi[2]), float(ell.center[2])
    r = np.hypot(points[:, 0], points[:, 1])
    z = points[:, 2] - zc
    top = min(max(z_top - zc, -c), c)
    mu_end = math.pi - math.acos(top / c)            # the arc: (a sin μ, -c cos μ), 0 <= μ <= μ_end
    # the whole ellipse's nearest point, in its frame (major axis first, first quadrant)
    if a >= c:
        x0, x1 = _closest_on_ellipse(r, np.abs(z), a, c)
        xr, xz = x0, np.copysign(x1, z)
    else:
        x0, x1 = _closest_on_ellipse(np.abs(z), r, c, a)
        xr, xz = x1, np.copysign(x0, z)
    whole = np.where(xz <= top, np.hypot(r - xr, z - xz), np.inf)

    def dsq(mu):
        return (a * np.sin(mu) - r) ** 2 + (-c * np.cos(mu) - z) ** 2

    def slope(mu):  # d/dμ of dsq / 2
        return (a * np.sin(mu) - r) * a * np.cos(mu) + (-c * np.cos(mu) - z) * c * np.sin(mu)

    grid = np.linspace(0.0, mu_end, coarse)
    k, best = np.zeros(len(r), np.int64), np.full(len(r), np.inf)
    for i, m in enumerate(grid):  # the best sample, without holding (coarse, n) distances
        d_i = dsq(m)
        closer = d_i < best
        k[closer], best[closer] = i, d_i[closer]
    lo, hi = grid[np.maximum(k - 1, 0)], grid[np.minimum(k + 1, coarse - 1)]
    s_lo, s_hi = slope(lo), slope(hi)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        rising = slope(mid) > 0
        lo, hi = np.where(rising, lo, mid), np.where(rising, mid, hi)
    mu = np.where(s_lo >= 0, grid[np.maximum(k - 1, 0)], np.where(s_hi <= 0, grid[np.minimum(k + 1, coarse - 1)],
                                                                    0.5 * (lo + hi)))
    arc = np.sqrt(np.minimum.reduce([dsq(mu), dsq(np.zeros_like(r)), dsq(np.full_like(r, mu_end))]))
    return np.minimum(whole, arc)


def _rv_wall_ml(shape: _Shape, step: float = 0.5) -> float:
    """Volume (mL) of the RV free wall: inside the RV epicardium, outside the RV cavity and the LV, below the base."""
    lo = shape.rv_epi.center - shape.rv_epi.semi
    hi = shape.rv_epi.center + shape.rv_epi.semi
    xs = np.arange(lo[0] + step / 2, hi[0], step)
    ys = np.arange(lo[1] + step / 2, hi[1], step)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    total = 0
    for z in np.arange(lo[2] + step / 2, min(hi[2], shape.base_z), step):
        h = np.stack([X, Y, np.full_like(X, z)], axis=-1)
        inside = (shape.rv_epi.value(h) <= 0) & (shape.rv_endo.value(h) > 0) & (shape.lv_epi.value(h) > 0)
        total += int(inside.sum())
    return total * step**3 / 1000.0


def phantom_indices(anatomy: PhantomAnatomy | str = "default", *, n_frames: int | None = None,
                    frame_times: ArrayLike | None = None) -> dict:
    """The true clinical indices of a phantom (ARCHITECTURE §12 keys where the truth is known).

    The frames are those of :func:`make_phantom` with the same ``n_frames`` / ``frame_times``.

    * ``lv``, ``rv``: volumes per frame from the analytic shapes (the LV cavity with its
      papillary muscles), ED frame 0 and ES at φ = 1, rates from the frame times (None with
      fewer than 3 frames: two frames give no rate); ``mass_g`` of the LV
      (its myocardium, septum included) and of the RV free wall (inside the RV epicardium, outside the RV
      cavity and the LV) at ED, × 1.05 g/mL.
    * ``thickness_mm``: per AHA segment, the area-weighted mean over the LV endocardium of the
      distance to the LV epicardium at ED and ES, the endocardium moving as the phantom moves it
      (``(x, y, z) → (ρ x, ρ y, λ z)``), the segments of :func:`heartsteer.clinical.aha_segments`
      in the heart frame (apex at the endocardial tip, base centre on the base plane, the anterior
      insertion the most anterior point of the septum in the mid-ventricular third).
    * ``strain_percent``: where the motion is analytic: ``mid_ventricular`` Green-Lagrange strains at
      ES: circumferential of the mid-wall circle, radial of the wall thickness, longitudinal of the
      apex-to-base distance (the phantom scales the axis uniformly). The phantom does not define the
      motion inside the wall, so no per-segment strain; it does not twist (``twist_deg`` 0).
    """
    from heartsteer.clinical import LVFrame, aha_segments, volume_indices

    an = preset(anatomy) if isinstance(anatomy, str) else anatomy
    heart = _Heart.build(an)
    times, snap = _frame_schedule(an, n_frames, frame_times)
    phases = np.atleast_1d(phantom_phase(an, times, n_frames=snap))
    es = int(np.argmax(phases))
    vols = phantom_volumes(an, times, n_frames=snap)
    rates = len(times) >= 3
    out = {
        "lv": volume_indices(vols["lv_cavity_ml"], times, ed_frame=0, es_frame=es, rates=rates),
        "rv": volume_indices(vols["rv_cavity_ml"], times, ed_frame=0, es_frame=es, rates=False),
    }
    if not rates:
        out["lv"].update(peak_ejection_ml_s=None, peak_filling_ml_s=None)
    ed_shape, es_shape = heart.shape(0.0), heart.shape(1.0)
    out["lv"]["mass_g"] = vols["lv_myocardium_ml"][0] * 1.05
    out["rv"]["mass_g"] = _rv_wall_ml(ed_shape) * 1.05

    # the AHA frame of the ED heart
    endo_apex = np.array([0.0, 0.0, heart.zc - heart.c_endo])
    base = np.array([0.0, 0.0, heart.L])
    length = heart.L - endo_apex[2]
    zs = endo_apex[2] + length * np.linspace(1 / 3, 2 / 3, 41)[:-1]
    th = np.radians(np.linspace(0.0, 179.9, 3600))
    best = -np.inf
    for z in zs:
        r = heart.a_epi * math.sqrt(max(0.0, 1 - ((z - heart.zc) / heart.c_epi) ** 2))
        p = np.column_stack([r * np.cos(th), r * np.sin(th), np.full_like(th, z)])
        inside = np.flatnonzero(ed_shape.rv_endo.value(p) < 0)
        if len(inside):
            best = max(best, float(np.degrees(th[inside.max()])))
    frame = LVFrame(apex=endo_apex, base=base, axis=np.array([0.0, 0.0, 1.0]), septal=np.array([1.0, 0.0, 0.0]),
                    anterior=np.array([0.0, 1.0, 0.0]), anterior_insertion_deg=best)
    endo, _, w = _ellipsoid_cup(ed_shape.lv_endo, heart.L)
    lam, rho_i, _, _ = heart.scales(1.0)
    endo_es = endo * np.array([rho_i, rho_i, lam])
    seg = aha_segments(endo, frame)
    thick = []
    for shape, pts in ((ed_shape, endo), (es_shape, endo_es)):
        thick.append(_distance_to_spheroid(pts, shape.lv_epi, shape.base_z))
    aha = {}
    for s in range(1, 18):
        m = seg == s
        t_ed = float(w[m] @ thick[0][m] / w[m].sum())
        t_es = float(w[m] @ thick[1][m] / w[m].sum())
        aha[str(s)] = {"ed": t_ed, "es": t_es, "thickening_percent": 100.0 * (t_es / t_ed - 1.0)}
    out["thickness_mm"] = {"aha": aha}
    lam_, rho_i_, rho_e_, _ = heart.scales(1.0)
    r_mid0 = 0.5 * (heart.r_endo_mid + heart.r_epi_mid)
    r_mid1 = 0.5 * (rho_i_ * heart.r_endo_mid + rho_e_ * heart.r_epi_mid)
    t0, t1 = heart.mid_wall(0.0), heart.mid_wall(1.0)
    out["strain_percent"] = {"mid_ventricular": {
        "circumferential": 50.0 * ((r_mid1 / r_mid0) ** 2 - 1),
        "radial": 50.0 * ((t1 / t0) ** 2 - 1),
        "longitudinal": 50.0 * (lam_**2 - 1)}}
    out["twist_deg"] = 0.0
    out["torsion_deg_per_cm"] = 0.0
    out["frame"] = {"anterior_insertion_deg": best, "lv_length_mm": float(length)}
    out["conventions"] = {"thickness": "area-weighted over the analytic endocardium; see phantom_indices",
                          "strain": "mid-ventricular analytic strains at ES only (the wall's interior motion is "
                                    "not defined by the phantom)",
                          "ed_es": "ED frame 0 (phase 0), ES the frame of phase 1"}
    return out
