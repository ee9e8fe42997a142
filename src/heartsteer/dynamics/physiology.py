"""Clinical measures of a simulated beat: ejection fraction, shortening, thickening.

They check that the generic pilot beat looks like a heart (ARCHITECTURE §7).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from heartsteer.errors import InputError
from heartsteer.mesh import NodeLabel


@dataclass(frozen=True)
class BeatMetrics:
    """Measures of one beat.

    Attributes
    ----------
    lv_volume_ml : ndarray of shape (T,)
        LV cavity volume over time, mL.
    edv_ml, esv_ml : float
        End-diastolic (largest) and end-systolic (smallest) LV volume, mL.
    ejection_fraction : float
        (EDV - ESV) / EDV.
    longitudinal_shortening : float
        1 - L_es / L_ed, L the distance from the base-ring centre to the LV
        epicardial apex, at the ED and ES samples.
    wall_thickening : float
        T_es / T_ed - 1 for the mean mid-ventricular LV wall thickness T
        (distance from each mid-ventricular LV free-wall endocardial node to the
        nearest epicardial node).
    es_time : float
        Time of end systole, s.
    rv_volume_ml : ndarray of shape (T,) or None
    """

    lv_volume_ml: NDArray[np.float64]
    edv_ml: float
    esv_ml: float
    ejection_fraction: float
    longitudinal_shortening: float
    wall_thickening: float
    es_time: float
    rv_volume_ml: NDArray[np.float64] | None = None


def beat_metrics(mesh, time: NDArray[np.float64], positions: NDArray[np.float64]) -> BeatMetrics:
    """Measure a heart beat.

    Parameters
    ----------
    mesh : Mesh
        The generic heart (labels and cells as made by ``generic_heart``).
    time : ndarray of shape (T,), s
    positions : ndarray of shape (T, n, 3), mm
    """
    from heartsteer.mesh.surfaces import cavity_volume, heart_surfaces

    positions = np.asarray(positions, float)
    if positions.ndim != 3 or positions.shape[1] != mesh.n_nodes:
        raise InputError(f"positions of shape {positions.shape} do not fit a {mesh.n_nodes}-node heart")
    surf = heart_surfaces(mesh)
    lv = np.array([abs(cavity_volume(q, surf["lv_endo"])) for q in positions]) / 1000.0
    rv = None
    if len(surf.get("rv_endo", ())):
        rv = np.array([abs(cavity_volume(q, surf["rv_endo"])) for q in positions]) / 1000.0
    ed, es = int(np.argmax(lv)), int(np.argmin(lv))
    labels = mesh.node_labels
    base = labels == NodeLabel.BASE
    epi = labels == NodeLabel.EPI
    lv_endo = labels == NodeLabel.LV_ENDO
    if not (base.any() and epi.any() and lv_endo.any()):
        raise InputError("the mesh lacks base, epicardial or LV endocardial node labels")

    # The apex: the epicardial node farthest from the base along the long axis at rest.
    rest = mesh.points
    base_c = rest[base].mean(axis=0)
    axis = base_c - rest[epi].mean(axis=0)
    axis /= np.linalg.norm(axis)
    apex = np.flatnonzero(epi)[np.argmin((rest[epi] - base_c) @ axis)]

    def length(q):
        return float(np.linalg.norm(q[base].mean(axis=0) - q[apex]))

    # Mid-ventricular band: the middle third of the LV endocardium's long-axis extent.
    h = (rest - base_c) @ axis
    h_endo = h[lv_endo]
    lo, hi = np.quantile(h_endo, [1 / 3, 2 / 3])
    # The LV free wall (RV on +x in the generic frame), away from the septum.
    free_wall = rest[:, 0] < rest[lv_endo, 0].mean()
    mid = np.flatnonzero(lv_endo & free_wall & (h >= lo) & (h <= hi))
    epi_idx = np.flatnonzero(epi)

    def thickness(q):
        d = np.linalg.norm(q[mid][:, None, :] - q[epi_idx][None, :, :], axis=2)
        return float(d.min(axis=1).mean())

    return BeatMetrics(
        lv_volume_ml=lv,
        edv_ml=float(lv[ed]),
        esv_ml=float(lv[es]),
        ejection_fraction=float((lv[ed] - lv[es]) / lv[ed]),
        longitudinal_shortening=1.0 - length(positions[es]) / length(positions[ed]),
        wall_thickening=thickness(positions[es]) / thickness(positions[ed]) - 1.0,
        es_time=float(time[es]),
        rv_volume_ml=rv,
    )
