"""The LV's own frame and the AHA 17-segment model on a heart mesh.

Conventions:

* Long axis: from the LV endocardial apex (the LV endocardial node farthest from the
  basal rim's centroid) to that centroid (the base centre). Height ``t`` along it is
  0 at the endocardial apex and 1 at the base.
* Septal direction ``e_x``: from the axis toward the RV cavity's centroid, normal to
  the axis; ``e_y = e_z × e_x`` is anterior (ARCHITECTURE §3 frame).
* The anterior RV insertion is the most anterior (largest angle from ``e_x`` toward
  ``e_y``) node where the RV endocardium lies on the LV epicardium (the septum), in the
  mid-ventricular third.
* Levels: segment 17 (apex) is the apical cap below ``t = 0.1`` (the wall beyond the
  cavity's tip included); apical ``0.1 ≤ t < 1/3``, mid ``1/3 ≤ t < 2/3``, basal above.
* Sectors (Cerqueira et al. 2002): basal and mid rings in 60° sectors starting at the
  anterior insertion and turning toward the septum: 2/8 anteroseptal, 3/9
  inferoseptal, 4/10 inferior, 5/11 inferolateral, 6/12 anterolateral, 1/7 anterior;
  apical ring in 90° sectors centred on the septum's middle (60° from the insertion):
  14 septal, 15 inferior, 16 lateral, 13 anterior.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer.errors import InputError

__all__ = ["AHA_NAMES", "LVFrame", "aha_segments", "lv_frame", "open_rim_nodes"]

AHA_NAMES = {
    1: "basal anterior", 2: "basal anteroseptal", 3: "basal inferoseptal", 4: "basal inferior",
    5: "basal inferolateral", 6: "basal anterolateral", 7: "mid anterior", 8: "mid anteroseptal",
    9: "mid inferoseptal", 10: "mid inferior", 11: "mid inferolateral", 12: "mid anterolateral",
    13: "apical anterior", 14: "apical septal", 15: "apical inferior", 16: "apical lateral", 17: "apex",
}

#: Height (fraction of the cavity's apex-to-base length) below which a point is segment 17.
APEX_CAP = 0.1


@dataclass(frozen=True)
class LVFrame:
    """Apex, base and directions of the LV (mm; unit vectors).

    Attributes
    ----------
    apex, base : ndarray of shape (3,)
        Endocardial apex and base centre.
    axis, septal, anterior : ndarray of shape (3,)
        ``e_z`` (apex → base), ``e_x`` (toward the RV), ``e_y = e_z × e_x``.
    anterior_insertion_deg : float
        Angle of the anterior RV insertion from ``e_x`` toward ``e_y``.
    """

    apex: NDArray[np.float64]
    base: NDArray[np.float64]
    axis: NDArray[np.float64]
    septal: NDArray[np.float64]
    anterior: NDArray[np.float64]
    anterior_insertion_deg: float

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.base - self.apex))

    def height(self, points: ArrayLike) -> NDArray[np.float64]:
        """``t`` of points (..., 3): 0 at the endocardial apex, 1 at the base."""
        return (np.asarray(points, float) - self.apex) @ self.axis / self.length

    def angle_deg(self, points: ArrayLike) -> NDArray[np.float64]:
        """Angle about the axis from ``e_x`` toward ``e_y``, degrees in (-180, 180]."""
        d = np.asarray(points, float) - self.apex
        return np.degrees(np.arctan2(d @ self.anterior, d @ self.septal))


def open_rim_nodes(triangles: ArrayLike) -> NDArray[np.int64]:
    """Nodes on the edges of a surface that only one triangle uses (its open rims)."""
    tri = np.asarray(triangles, np.int64)
    e = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    return np.unique(uniq[counts == 1])


def lv_frame(points: ArrayLike, lv_endo: ArrayLike, rv_endo: ArrayLike, lv_epi: ArrayLike) -> LVFrame:
    """The LV frame of a heart at one pose (normally end-diastole); see the module conventions.

    Parameters
    ----------
    points : array_like of shape (n, 3), mm
    lv_endo, rv_endo, lv_epi : array_like of shape (k, 3), int
        Surface triangles (:class:`heartsteer.clinical.HeartParts`).
    """
    q = np.asarray(points, float)
    lv_endo = np.asarray(lv_endo, np.int64)
    rim = open_rim_nodes(lv_endo)
    if not len(rim):
        raise InputError("the LV endocardium has no open basal rim")
    base = q[rim].mean(axis=0)
    endo_nodes = np.unique(lv_endo)
    apex = q[endo_nodes[np.argmax(np.linalg.norm(q[endo_nodes] - base, axis=1))]]
    ez = base - apex
    ez /= np.linalg.norm(ez)
    rv_nodes = np.unique(np.asarray(rv_endo, np.int64))
    if not len(rv_nodes):
        raise InputError("the heart has no RV endocardium: no septal direction")
    d = q[rv_nodes].mean(axis=0) - apex
    ex = d - (d @ ez) * ez
    if np.linalg.norm(ex) < 1e-9:
        raise InputError("the RV cavity's centroid lies on the LV long axis: no septal direction")
    ex /= np.linalg.norm(ex)
    ey = np.cross(ez, ex)
    septum = np.intersect1d(rv_nodes, np.unique(np.asarray(lv_epi, np.int64)))
    length = float(np.linalg.norm(base - apex))
    t = (q[septum] - apex) @ ez / length
    mid = septum[(t >= 1 / 3) & (t < 2 / 3)]
    if not len(mid):
        mid = septum
    if not len(mid):
        raise InputError("the RV endocardium nowhere lies on the LV epicardium: no RV insertion")
    dm = q[mid] - apex
    ang = np.degrees(np.arctan2(dm @ ey, dm @ ex))
    return LVFrame(apex=apex, base=base, axis=ez, septal=ex, anterior=ey, anterior_insertion_deg=float(ang.max()))


def aha_segments(points: ArrayLike, frame: LVFrame, *, apex_cap: float = APEX_CAP) -> NDArray[np.int8]:
    """AHA segment (1..17) of each point (..., 3), by height and angle in ``frame``."""
    q = np.asarray(points, float)
    t = frame.height(q)
    phi = np.mod(frame.anterior_insertion_deg - frame.angle_deg(q), 360.0)
    ring6 = ((np.floor(phi / 60.0).astype(int) % 6 + 1) % 6) + 1
    ring4 = 13 + (np.floor(np.mod(phi - 15.0, 360.0) / 90.0).astype(int) % 4 + 1) % 4
    seg = np.where(t >= 2 / 3, ring6, np.where(t >= 1 / 3, ring6 + 6, np.where(t >= apex_cap, ring4, 17)))
    return seg.astype(np.int8)
