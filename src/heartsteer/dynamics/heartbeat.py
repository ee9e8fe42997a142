"""Heartbeat actuation of the pilot (ARCHITECTURE §7).

Myocardial springs change their rest length with an activation a(t) in [0, 1]
(an *active strain* model): along the fibres they shorten, across the wall they
lengthen (wall thickening), so that the active deformation roughly preserves
wall volume as myocardium does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from heartsteer.errors import InputError


@dataclass(frozen=True)
class Activation:
    """Periodic activation a(t): systole, relaxation, diastasis.

    With cycle phase φ = (t mod period) / period,
    ``a = sin²(π φ / (2 φ_s))`` while contracting (φ < φ_s),
    ``a = cos²(π (φ - φ_s) / (2 (φ_r - φ_s)))`` while relaxing (φ_s ≤ φ < φ_r),
    and 0 in diastasis. a is C¹ everywhere.

    Parameters
    ----------
    period : float
        Cardiac cycle length, s.
    systole : float
        φ_s, the fraction of the cycle at which contraction peaks.
    relaxation : float
        φ_r, the fraction of the cycle at which the muscle is relaxed again.
    """

    period: float = 0.8
    systole: float = 0.35
    relaxation: float = 0.6

    def __post_init__(self) -> None:
        if not (np.isfinite(self.period) and self.period > 0):
            raise InputError(f"heartbeat period must be > 0 s, got {self.period}")
        if not (0 < self.systole < self.relaxation <= 1):
            raise InputError(
                f"heartbeat phases must satisfy 0 < systole < relaxation <= 1, got "
                f"systole={self.systole}, relaxation={self.relaxation}"
            )

    def phase(self, t: float) -> float:
        return (t / self.period) % 1.0

    def __call__(self, t: float) -> float:
        phi = self.phase(t)
        if phi < self.systole:
            return float(np.sin(0.5 * np.pi * phi / self.systole) ** 2)
        if phi < self.relaxation:
            x = (phi - self.systole) / (self.relaxation - self.systole)
            return float(np.cos(0.5 * np.pi * x) ** 2)
        return 0.0


def active_strain(
    points: NDArray[np.float64],
    springs: NDArray[np.int64],
    fibres: NDArray[np.float64],
    transmural: NDArray[np.float64],
    *,
    fibre: float = -0.18,
    sheet: float = 0.50,
    cross: float = -0.15,
    gains: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Fractional rest-length change of each spring at full activation.

    A spring of unit direction e in a local frame (fibre f, sheet-normal /
    transmural n, cross-fibre c = f × n) gets
    ``ε = fibre (e·f)² + sheet (e·n)² + cross (e·c)²``.

    Parameters
    ----------
    points : ndarray of shape (n, 3), mm
    springs : ndarray of shape (s, 2), int64
    fibres, transmural : ndarray of shape (n, 3)
        Unit directions per node; the spring uses the mean of its two nodes.
    fibre, sheet, cross : float
        Strains along the fibres, across the wall and across the fibres in
        the wall plane (negative = shortening). The defaults keep the
        active volume change small: (1 + fibre)(1 + sheet)(1 + cross) ≈ 1.05;
        on the generic heart they give a physiological EF, longitudinal shortening
        and wall thickening (tests/unit/dynamics/test_heartbeat.py checks them).
    gains : ndarray of shape (n,), optional
        Per-node scale of the whole active strain (:func:`regional_gains`); a
        spring takes the mean of its two nodes'. None: 1 everywhere.

    Returns
    -------
    ndarray of shape (s,)
    """
    i, j = springs[:, 0], springs[:, 1]
    e = points[j] - points[i]
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    fi, fj = fibres[i], fibres[j]
    sign = np.sign(np.einsum("ij,ij->i", fi, fj))
    sign[sign == 0] = 1.0
    f = fi + sign[:, None] * fj
    f /= np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-12)
    n = transmural[i] + transmural[j]
    n -= np.einsum("ij,ij->i", n, f)[:, None] * f
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    c = np.cross(f, n)
    ef = np.einsum("ij,ij->i", e, f) ** 2
    en = np.einsum("ij,ij->i", e, n) ** 2
    ec = np.einsum("ij,ij->i", e, c) ** 2
    eps = fibre * ef + sheet * en + cross * ec
    if gains is not None:
        g = np.asarray(gains, float)
        if g.shape != (len(points),) or not np.all(np.isfinite(g)) or (g < 0).any():
            raise InputError(f"active strain gains must be {len(points)} finite values >= 0, got shape {g.shape}")
        eps = eps * (0.5 * (g[i] + g[j]))
    return eps


#: Keys of the heartbeat ``gains`` mapping and their generic values (:func:`regional_gains`).
GAIN_KEYS = {"lv_free_wall": 1.0, "septum": 1.0, "rv_free_wall": 1.0, "apex_to_base": 0.0}


def regional_gains(region: NDArray[np.int8], height: NDArray[np.float64], *, lv_free_wall: float = 1.0,
                   septum: float = 1.0, rv_free_wall: float = 1.0, apex_to_base: float = 0.0,
                   depth: NDArray[np.float64] | None = None, transmural: float = 0.0) -> NDArray[np.float64]:
    """Per-node active strain scale from region gains, a base-to-apex and a transmural gradient.

    ``g = g_region · max(0, 1 + apex_to_base · (h - 1/2)) · (1 + transmural · (1 - 2 d))``
    with ``g_region`` the gain of the node's :class:`~heartsteer.mesh.regions.WallRegion`
    (0 LV free wall, 1 septum, 2 RV free wall), ``h`` its long-axis height (0 apex, 1 base)
    and ``d`` its depth in the wall (0 endocardium, 1 epicardium): a positive
    ``apex_to_base`` contracts the base more than the apex, a positive ``transmural`` the
    endocardium more than the epicardium, as hearts do (their circumferential shortening
    is about twice as large at the endocardium). The endocardium must shorten more than
    the wall's middle for the cavity to empty; without that gradient its elements are
    squeezed flat long before the LV ejects 65 %.

    Returns
    -------
    ndarray of shape (n,)
    """
    per_region = np.array([lv_free_wall, septum, rv_free_wall], float)
    if not np.all(np.isfinite(per_region)) or (per_region < 0).any() or not np.isfinite(apex_to_base):
        raise InputError(f"heartbeat gains must be finite and >= 0, got lv_free_wall={lv_free_wall}, "
                         f"septum={septum}, rv_free_wall={rv_free_wall}, apex_to_base={apex_to_base}")
    if not (np.isfinite(transmural) and abs(transmural) < 1):
        raise InputError(f"heartbeat transmural gradient must lie in (-1, 1), got {transmural}")
    r = np.asarray(region, np.int64)
    g = per_region[r] * np.maximum(0.0, 1.0 + apex_to_base * (np.asarray(height, float) - 0.5))
    if transmural:
        if depth is None:
            raise InputError("heartbeat transmural gradient needs the nodes' depth in the wall")
        g = g * (1.0 + transmural * (1.0 - 2.0 * np.clip(np.asarray(depth, float), 0.0, 1.0)))
    return g
