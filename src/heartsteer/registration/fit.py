"""Fit the generic heart to a patient's end-diastolic contours (ARCHITECTURE §9.2).

Two stages, both Gauss-Newton iterations on the in-plane distances of
:mod:`._pairs` (correspondences found again at every iteration, an ICP) with Huber
weights, each then run to convergence with its last correspondences kept:

1. **Similarity**: rotation, translation and separate radial and axial scales,
   ``x_patient = origin + τ + Rot · A · S · (x_generic - pivot)``, started from the
   patient frame (:func:`heartsteer.registration.patient_frame`: ``A``, ``origin``)
   with the generic base centre as ``pivot`` and a scale from the LV cavity radii.
   What the slices cannot see is kept in place. Short-axis slices do not see the base:
   the model's base plane is held exactly at the frame's base level (``hold_base``,
   ``auto`` when no long-axis contours are fitted), the axial translation following from
   the other parameters. Left free, the basal slices' radii pulled it up along the generic
   shape's taper (the generic LV narrows toward its base more than a patient's may), well
   above the true base on both sample phantoms, adding cavity there (issue #20). With
   long-axis contours, which do see the base, it is a prior (σ = ``base_sigma_mm``). The
   axial scale is kept near the radial one (σ = ``anisotropy_sigma`` in log scale).
2. **Nonrigid**: a displacement of every node (:func:`fit_nonrigid`), regularized by the
   discrete bending energy ``α Σ_i V_i |(L U)_i / ℓ_i²|²`` (``L`` the graph Laplacian
   of the tetrahedron edges, ``V_i`` the node's volume, ``ℓ_i`` its mean edge length, so
   the energy approximates ``∫ |∇²u|²`` whatever the mesh resolution), a weak membrane
   energy ``γ Σ_e ℓ_e |U_i - U_j|²`` (≈ ``∫ |∇u|²``: it resists local stretch), a
   small ``Σ V_i |U_i|²`` and a barrier on every tetrahedron's volume ratio and
   principal stretches (:class:`_TetBarrier`: zero for a healthy tetrahedron, without
   bound at ``min_volume_ratio`` and ``max_stretch`` relative to the similarity-aligned
   mesh); ``α`` starts eight times stronger and relaxes to ``smoothness ·
   smoothing_length⁴ · (data weight per volume)``, ``γ = membrane · smoothing_length² ·
   (data weight per volume)``. Each pair asks its surface point to move along the
   surface normal by what closes its in-plane distance; the tangential part is held
   still too, which keeps the coordinates apart (one sparse scalar system for three
   right-hand sides, the barrier's rank-one terms added by conjugate gradients).
   Without long-axis contours nothing sees the apex below the stack: the LV's cap is
   pulled along the axis so that its endocardial tip reaches the apex extrapolated from
   the cavity's taper (:func:`apex_pulls`, ``apex_from_taper``).

Both fits are continuous functions of the contours: a micrometre's move of every guide
point moves the fitted mesh by about as much (``bench/rounding.py`` measures it). What made
them jump before were the pairs' face normals, which switched from face to face as a
point slid along the model's cut, ICP stopped wherever its iterations ran out while a
node near the base swung back and forth, and tetrahedra stiffened tenfold once a step
crossed a quality threshold.

The interior follows the surfaces through the same smooth field, so the walls keep
their layers. Fibres are pushed forward with the deformation gradient (``F f``),
wall normals with its inverse transpose (``F⁻ᵀ n``), both renormalized and the fibre
made tangent to the wall again; ``F`` at a node is the volume-weighted mean of its
tetrahedra's.

A healthy rest mesh can still buckle in the generic heartbeat (the real study's LV base
does in systole, whatever the time step); :func:`first_stable` then backs the nonrigid
warp off where the pilot failed, then everywhere (:meth:`FitResult.with_warp`), until the
pilot runs.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix, diags, identity
from scipy.sparse.linalg import splu

from heartsteer.errors import InputError
from heartsteer.mesh import Mesh, NodeLabel
from heartsteer.registration._pairs import Pairs, Target, build_pairs, huber
from heartsteer.registration.compare import compare_frame, lv_centre, summarize_distances
from heartsteer.registration.contours import ContourSet
from heartsteer.registration.frame import PatientFrame, apex_levels, patient_frame, polygon_area_centroid
from heartsteer.registration.options import RegisterOptions
from heartsteer.registration.slicing import SlicePlane, cut_surface
from heartsteer.registration.surfaces import contour_surfaces

__all__ = ["WARP_FRACTIONS", "AxialPulls", "FitResult", "Similarity", "apex_pulls", "fit_similarity", "fit_nonrigid",
           "first_stable", "register_mesh", "smallest_volume_ratio", "tet_quality", "warp_directions"]

#: Fractions of the nonrigid warp :func:`first_stable` tries in turn (0: the similarity-aligned heart).
WARP_FRACTIONS = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.25, 0.0)
#: Where the nonrigid fit's barrier starts, as a fraction of the way (in log space) from the
#: rest shape to the limit (``min_volume_ratio``, ``max_stretch``): 0.5 lets a tetrahedron
#: shrink freely to 0.5 of its volume when the limit is 0.25, and stretch to 1.58 when it is 2.5.
BARRIER_ONSET = 0.5
#: Radius (mm, on the generic mesh) of :func:`first_stable`'s local back-offs of the warp.
LOCAL_RADIUS_MM = 25.0

_F = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class Similarity:
    """``x ↦ translation + rotation · diag(s_r, s_r, s_a) · (x - pivot)`` (generic → patient).

    Attributes
    ----------
    rotation : ndarray of shape (3, 3)
        Proper rotation; its columns are the generic x, y, z axes in patient coordinates.
    translation : ndarray of shape (3,), mm
        Patient position of the generic ``pivot``.
    pivot : ndarray of shape (3,), mm
        Generic point held (the centre of the generic base plane).
    radial_scale, axial_scale : float
        Scale across and along the long axis.
    """

    rotation: _F
    translation: _F
    pivot: _F
    radial_scale: float
    axial_scale: float

    def apply(self, points: NDArray[np.float64]) -> _F:
        """Map generic points (n, 3) to patient mm."""
        s = np.array([self.radial_scale, self.radial_scale, self.axial_scale])
        return (np.asarray(points, float) - self.pivot) * s @ self.rotation.T + self.translation

    def summary(self) -> dict:
        return {"rotation": self.rotation.tolist(), "translation_mm": self.translation.tolist(),
                "pivot_mm": self.pivot.tolist(), "radial_scale": self.radial_scale,
                "axial_scale": self.axial_scale}


@dataclass(frozen=True, eq=False)
class FitResult:
    """The adapted end-diastolic mesh and how it was found.

    Attributes
    ----------
    mesh : Mesh
        The generic mesh in patient coordinates (labels, layers, anchors kept; fibres and
        wall normals carried by the warp).
    frame : PatientFrame
    similarity : Similarity
    residuals : dict
        ``{"similarity": ..., "nonrigid": ...}``: per type, the ED short-axis contour
        distances (:func:`heartsteer.registration.compare.summarize_distances`), and
        ``"long_axis"`` for the long-axis contours when there are any.
    quality : dict
        ``inverted`` tetrahedra, ``min_volume_ratio`` and ``max_stretch`` of the
        nonrigid step, ``min_tet_volume_mm3``.
    seconds : dict
        Wall time per stage.
    """

    mesh: Mesh
    frame: PatientFrame
    similarity: Similarity
    residuals: dict
    quality: dict
    seconds: dict = field(default_factory=dict)
    iterations: dict = field(default_factory=dict)
    generic: Mesh | None = None

    def summary(self) -> dict:
        return {"frame": self.frame.summary(), "similarity": self.similarity.summary(),
                "residuals": self.residuals, "quality": self.quality, "seconds": self.seconds,
                "iterations": self.iterations}

    def with_warp(self, weights) -> Mesh:
        """The adapted mesh with only ``weights`` (0 … 1, one number or one per node) of the
        nonrigid displacement: ``similarity + w · (fitted - similarity)``, fibres and wall
        normals carried by that warp.

        A milder fit, everywhere or around one region, for when the fitted shape does not
        survive the pilot's beat.
        """
        if self.generic is None:
            raise InputError("with_warp needs the generic mesh of the fit")
        w = np.asarray(weights, float)
        if w.ndim not in (0, 1) or (w.ndim == 1 and len(w) != self.mesh.n_nodes):
            raise InputError(f"warp weights must be one number or one per node ({self.mesh.n_nodes})")
        if not np.all((w >= 0.0) & (w <= 1.0)):
            raise InputError("warp fractions must be in [0, 1]")
        if np.all(w == 1.0):
            return self.mesh
        X_sim = self.similarity.apply(self.generic.points)
        X = X_sim + (w[:, None] if w.ndim else w) * (self.mesh.points - X_sim)
        fibres, normal = warp_directions(self.generic, X)
        return replace(self.mesh, points=X, fibres=fibres, transmural=normal)

    def with_warp_fraction(self, fraction: float) -> Mesh:
        """:meth:`with_warp` with one fraction for every node."""
        return self.with_warp(float(fraction))

    def warp_of(self, points: _F) -> tuple[_F, float]:
        """The per-node warp weights of a mesh this fit made (:meth:`with_warp`) from its
        node positions, and the largest distance (mm) by which ``points`` miss the mesh
        those weights make: least squares along each node's nonrigid displacement."""
        X_sim = self.similarity.apply(self.generic.points)
        U = self.mesh.points - X_sim
        uu = np.einsum("ij,ij->i", U, U)
        w = np.where(uu > 1e-18, np.einsum("ij,ij->i", points - X_sim, U) / np.maximum(uu, 1e-300), 1.0)
        w = np.clip(w, 0.0, 1.0)
        off = float(np.abs(X_sim + w[:, None] * U - points).max())
        return w, off


# --------------------------------------------------------------------------- helpers


def _rot(w: _F) -> _F:
    """Rotation matrix of a rotation vector (Rodrigues)."""
    th = float(np.linalg.norm(w))
    if th < 1e-12:
        return np.eye(3)
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * (K @ K)


def _tet_matrices(X: _F, tets: NDArray[np.int64]) -> _F:
    p = X[tets]
    return np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]], axis=-1)  # (m, 3, 3) columns


def tet_quality(reference: _F, points: _F, tets: NDArray[np.int64]) -> dict:
    """Volume ratios and principal stretches of the map ``reference → points`` per tetrahedron.

    Returns
    -------
    dict
        ``inverted`` (count of tetrahedra whose signed volume changed sign or vanished),
        ``min_volume_ratio``, ``max_stretch`` (the largest of σ_max and 1/σ_min of the
        deformation gradient over all tetrahedra), ``min_tet_volume_mm3`` (signed, of
        ``points``).
    """
    from heartsteer.registration._kernels import tet_quality_stats

    inverted, ratio, stretch, volume = tet_quality_stats(np.ascontiguousarray(reference, float),
                                                         np.ascontiguousarray(points, float),
                                                         np.ascontiguousarray(tets, np.int64))
    return {"inverted": int(inverted), "min_volume_ratio": float(ratio), "max_stretch": float(stretch),
            "min_tet_volume_mm3": float(volume)}


def smallest_volume_ratio(positions, reference: _F, tets: NDArray[np.int64]) -> tuple[float, int, int]:
    """The smallest signed-volume ratio of any tetrahedron in any of ``positions`` (a sequence
    of (n, 3) node positions) to its volume in ``reference``: (ratio, index of that sample,
    index of that tetrahedron). Tetrahedra degenerate or inverted in ``reference`` are skipped."""
    from heartsteer.mesh.quality import min_volume_ratio

    tets = np.ascontiguousarray(tets, np.int64)
    reference = np.ascontiguousarray(reference, float)
    best = (np.inf, -1, -1)
    for k, q in enumerate(positions):
        ratio, worst = min_volume_ratio(np.ascontiguousarray(q, float), reference, tets)
        if ratio < best[0]:
            best = (float(ratio), k, int(worst))
    return best


def warp_directions(mesh: Mesh, points: _F) -> tuple[_F | None, _F | None]:
    """Fibres and wall normals of ``mesh`` carried to the node positions ``points``.

    ``F`` per tetrahedron maps the mesh's rest shape to ``points``; per node the
    volume-weighted mean of the tetrahedra around it. Fibres become ``F f``, wall
    normals ``F⁻ᵀ n``; both are renormalized and the fibre is made orthogonal to the
    wall normal again.
    """
    if mesh.fibres is None and mesh.transmural is None:
        return None, None
    tets = np.asarray(mesh.cells, np.int64)
    D0 = _tet_matrices(mesh.points, tets)
    D1 = _tet_matrices(points, tets)
    F = D1 @ np.linalg.inv(D0)
    vol = np.abs(np.linalg.det(D0))[:, None, None]
    acc = np.zeros((mesh.n_nodes, 3, 3))
    wsum = np.zeros(mesh.n_nodes)
    for k in range(4):
        np.add.at(acc, tets[:, k], F * vol)
        np.add.at(wsum, tets[:, k], vol[:, 0, 0])
    Fn = acc / np.maximum(wsum, 1e-30)[:, None, None]
    normal = None
    if mesh.transmural is not None:
        normal = np.einsum("nji,nj->ni", np.linalg.inv(Fn), mesh.transmural)  # F^-T n
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    fibres = None
    if mesh.fibres is not None:
        fibres = np.einsum("nij,nj->ni", Fn, mesh.fibres)
        if normal is not None:
            fibres -= np.einsum("ij,ij->i", fibres, normal)[:, None] * normal
        fibres /= np.maximum(np.linalg.norm(fibres, axis=1, keepdims=True), 1e-12)
    return fibres, normal


def frame_targets(contours: ContourSet, frame: int, options: RegisterOptions, *,
                  types: tuple[str, ...] | None = None) -> list[Target]:
    """The contours of one frame as fit targets (every type, or those of ``types``)."""
    out = []
    for (sid, typ), arcs in contours.of_frame(frame).items():
        if types is not None and typ not in types:
            continue
        view = contours.views[sid]
        if view == "LAX" and not options.use_long_axis:
            continue
        w = (options.rv_epi_weight if typ == "rv_epi" else 1.0) * (options.long_axis_weight if view == "LAX" else 1.0)
        if w <= 0:
            continue
        centre = lv_centre(contours, frame, sid) if (typ == "lv_epi" and view == "SAX") else None
        out.append(Target(contours.planes[sid], typ, view, arcs, w, centre, symmetric=view == "SAX"))
    return out


def _fit_targets(contours: ContourSet, options: RegisterOptions) -> list[Target]:
    return frame_targets(contours, options.ed_frame, options)


def _generic_pivot(mesh: Mesh) -> _F:
    base = np.asarray(mesh.node_labels) == NodeLabel.BASE
    z = float(mesh.points[base, 2].mean()) if base.any() else float(mesh.points[:, 2].max())
    return np.array([0.0, 0.0, z])


def _equivalent_radius(points: _F, tri: NDArray[np.int64], z: float) -> float | None:
    plane = SlicePlane(0, [0.0, 0.0, z], [1, 0, 0, 0, 1, 0], [1.0, 1.0])
    cuts = [c for c in cut_surface(points, tri, plane) if c.closed]
    if not cuts:
        return None
    a, _ = polygon_area_centroid(cuts[0].points[:, :2])
    return float(np.sqrt(a / np.pi))


def _initial_scale(mesh: Mesh, surfaces: dict, frame: PatientFrame, pivot: _F) -> float:
    """Radial = axial scale matching the LV cavity radii of the slices to the generic ones."""
    s = 1.0
    for _ in range(3):
        ratios = []
        for sid, r_pat in frame.lv_radius.items():
            z = pivot[2] + frame.slice_levels[sid] / s
            r_gen = _equivalent_radius(mesh.points, surfaces["lv_endo"], z)
            if r_gen and r_gen > 1.0:
                ratios.append(r_pat / r_gen)
        if not ratios:
            break
        s = float(np.clip(np.median(ratios), 0.5, 2.0))
    return s


# --------------------------------------------------------------------------- similarity


def fit_similarity(mesh: Mesh, surfaces: dict, targets: list[Target], frame: PatientFrame,
                   options: RegisterOptions) -> tuple[Similarity, dict]:
    """Gauss-Newton fit of the similarity (rotation, translation, radial and axial scale).

    ``similarity_iterations`` ICP iterations (the pairs found again at each, steps bounded
    by 5°, 5 mm and 5 % of scale), then the last pairs are kept and the same energy (the
    pairs' Huber loss and the two priors), now smooth in the eight parameters, is
    minimized to convergence: Gauss-Newton steps halved until it decreases, stopping when
    a step is below 10⁻⁶ of those bounds. ICP alone ends wherever it is after its
    iterations: on the real study, its slices grazing the base, inputs a micrometre apart
    took very different iteration counts and ended at visibly different scales.

    Returns
    -------
    Similarity, dict
        The transform and ``{"iterations", "refinements", "scale0"}``.
    """
    n = mesh.n_nodes
    pivot = _generic_pivot(mesh)
    A = frame.axes
    base_nodes = np.flatnonzero(np.asarray(mesh.node_labels) == NodeLabel.BASE)
    s0 = _initial_scale(mesh, surfaces, frame, pivot)
    x_rel = np.asarray(mesh.points, float) - pivot
    z_axis = A[:, 2]
    lim = np.r_[np.full(3, np.radians(5.0)), np.full(3, 5.0), 0.05, 0.05]   # 5°, 5 mm, 5 % per step
    hold = len(base_nodes) > 0 and (options.hold_base == "always" or (
        options.hold_base == "auto" and not any(t.view == "LAX" for t in targets)))

    def base_shift(X, D):
        """Move along the axis that puts the base nodes' mean at the frame's base level, and its dθ."""
        shift = -float(np.mean((X[base_nodes] - frame.origin) @ z_axis))
        return shift, -np.einsum("nkp,k->p", D[base_nodes], z_axis) / len(base_nodes)

    def place(R, tau, lsr, lsa):
        """Node positions and dX/dθ (n, 3, 8), θ = (rotation vector, translation, log s_r, log s_a);
        with ``hold``, the axial translation follows from the rest (the base plane at the base level)."""
        sc = np.exp([lsr, lsr, lsa])
        M = R @ A
        Y = (x_rel * sc) @ M.T
        D = np.zeros((n, 3, 8))
        for i in range(3):
            e = np.zeros(3)
            e[i] = 1.0
            D[:, :, i] = np.cross(e, Y)
            D[:, i, 3 + i] = 1.0
        D[:, :, 6] = (x_rel * np.array([sc[0], sc[0], 0.0])) @ M.T
        D[:, :, 7] = (x_rel * np.array([0.0, 0.0, sc[2]])) @ M.T
        X = frame.origin + tau + Y
        if hold:
            shift, dshift = base_shift(X, D)
            X = X + shift * z_axis
            D = D + z_axis[None, :, None] * dshift[None, None, :]
        return X, D

    def priors(X, D, lsr, lsa, wp):
        """Energy, gradient and Gauss-Newton Hessian of the base-level and anisotropy priors."""
        e, g, H = 0.0, np.zeros(8), np.zeros((8, 8))
        if len(base_nodes) and not hold:
            b = float(np.mean((X[base_nodes] - frame.origin) @ z_axis)) / options.base_sigma_mm
            db = np.einsum("nkp,k->p", D[base_nodes], z_axis) / len(base_nodes) / options.base_sigma_mm
            e, g, H = e + wp * b * b, g + wp * b * db, H + wp * np.outer(db, db)
        da = np.zeros(8)
        da[6], da[7] = -1.0 / options.anisotropy_sigma, 1.0 / options.anisotropy_sigma
        a = (lsa - lsr) / options.anisotropy_sigma
        return e + wp * a * a, g + wp * a * da, H + wp * np.outer(da, da)

    def gauss_newton(G, r, omega, X, D, lsr, lsa, wp):
        w = omega * huber(r, options.huber_mm)
        e_p, g_p, H_p = priors(X, D, lsr, lsa, wp)
        H = G.T @ (w[:, None] * G) + H_p
        H += 1e-6 * np.trace(H) / 8 * np.eye(8)
        step = -np.linalg.solve(H, G.T @ (w * r) + g_p)
        return step * min(1.0, float(np.min(lim / np.maximum(np.abs(step), 1e-15))))

    def moved(state, step):
        R, tau, lsr, lsa = state
        return _rot(step[:3]) @ R, tau + step[3:6], lsr + step[6], lsa + step[7]

    state = (np.eye(3), np.zeros(3), float(np.log(s0)), float(np.log(s0)))
    it_done = 0
    for it in range(options.similarity_iterations):
        X, D = place(*state)
        pairs = build_pairs(X, surfaces, targets, symmetric_weight=options.symmetric_weight)
        if len(pairs) == 0:
            raise InputError("registration: no contour point could be paired with the model")
        J = pairs.jacobian(n)
        wp = 0.02 * float((pairs.omega * huber(pairs.r0, options.huber_mm)).sum())  # priors: 2 % of the data at 1σ
        step = gauss_newton(J @ D.reshape(3 * n, 8), pairs.r0, pairs.omega, X, D, state[2], state[3], wp)
        state = moved(state, step)
        it_done = it + 1
    # the last pairs kept: r(θ) = r0 + J (X(θ) - X_pairs), a smooth energy of θ
    X_pairs, _ = place(*state)
    pairs = build_pairs(X_pairs, surfaces, targets, symmetric_weight=options.symmetric_weight)
    if len(pairs) == 0:
        raise InputError("registration: no contour point could be paired with the model")
    J = pairs.jacobian(n)
    wp = 0.02 * float((pairs.omega * huber(pairs.r0, options.huber_mm)).sum())

    def residual(X):
        return pairs.r0 + J @ (X - X_pairs).ravel()

    def energy(st):
        X, D = place(*st)
        r = np.abs(residual(X))
        data = float(
            pairs.omega @ np.where(r <= options.huber_mm, r * r, 2 * options.huber_mm * r - options.huber_mm**2)
        )
        return data + priors(X, D, st[2], st[3], wp)[0]

    refinements = 0
    e0 = energy(state)
    for _ in range(100):
        X, D = place(*state)
        step = gauss_newton(J @ D.reshape(3 * n, 8), residual(X), pairs.omega, X, D, state[2], state[3], wp)
        if np.all(np.abs(step) < 1e-6 * lim):
            break
        t = 1.0
        while t > 1e-4:
            trial = moved(state, t * step)
            e1 = energy(trial)
            if e1 <= e0:
                break
            t *= 0.5
        else:
            break   # no decrease along the step: at the minimum to round-off
        state, e0 = trial, e1
        refinements += 1
    R, tau, lsr, lsa = state
    if hold:   # the axial translation that place() added, made part of the transform
        _, D_end = place(*state)
        tau = tau + base_shift(frame.origin + tau + (x_rel * np.exp([lsr, lsr, lsa])) @ (R @ A).T, D_end)[0] * z_axis
    sim = Similarity(rotation=R @ A, translation=frame.origin + tau, pivot=pivot,
                     radial_scale=float(np.exp(lsr)), axial_scale=float(np.exp(lsa)))
    return sim, {"iterations": it_done, "refinements": refinements, "scale0": s0, "base_held": bool(hold)}


# --------------------------------------------------------------------------- nonrigid


def _edges(tets: NDArray[np.int64]) -> NDArray[np.int64]:
    e = np.concatenate([tets[:, [i, j]] for i, j in ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))])
    return np.unique(np.sort(e, axis=1), axis=0)


class _Regularizer:
    """Bending and membrane energies of the node displacement (per coordinate).

    * bending ``Σ_i V_i |(L U)_i / ℓ_i²|²``: ``L`` the graph Laplacian of the tetrahedron
      edges, ``ℓ_i²`` the node's mean squared edge length, ``V_i`` its volume (≈ ``∫ |∇²u|²
      / 36`` for uniform weights). An edge between adjacent layers of a wall weighs
      ``coupling``, any other 1: below 1 the endo- and epicardium bend as smooth sheets
      but their distance may change, so the wall's thickness follows the contours
      rather than the template's;
    * membrane ``Σ_e ℓ_e |U_i - U_j|²`` (≈ ``∫ |∇u|²`` up to a constant);
    * mass ``Σ_i V_i |U_i|²``.
    """

    def __init__(self, X0: _F, tets: NDArray[np.int64], layer: NDArray | None = None,
                 coupling: float = 1.0) -> None:
        n = len(X0)
        e = _edges(tets)
        self.n, self.e = n, e
        w = np.ones(len(e))
        if layer is not None:
            layer = np.asarray(layer)
            # adjacent layers of one wall; the RV's endocardium (layer 0) meets the LV's
            # epicardium (its top layer) at the insertions, which stay one sheet
            w[np.abs(layer[e[:, 0]] - layer[e[:, 1]]) == 1] = coupling
        A = coo_matrix((np.r_[w, w], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n)).tocsr()
        deg = np.asarray(A.sum(axis=1)).ravel()
        l2 = np.sum((X0[e[:, 0]] - X0[e[:, 1]]) ** 2, axis=1)
        self.edge_length = np.sqrt(l2)
        l2_node = np.zeros(n)  # the weighted mean, as the Laplacian weighs the edges
        np.add.at(l2_node, e[:, 0], w * l2)
        np.add.at(l2_node, e[:, 1], w * l2)
        l2_node /= np.maximum(deg, 1e-12)
        L = identity(n, format="csr") - diags(1.0 / np.maximum(deg, 1e-12)) @ A
        self.R = (diags(1.0 / np.maximum(l2_node, 1e-9)) @ L).tocsr()
        vol = np.abs(np.linalg.det(_tet_matrices(X0, tets))) / 6.0
        V = np.zeros(n)
        for k in range(4):
            np.add.at(V, tets[:, k], vol / 4.0)
        self.V = V

    def bending(self):
        return (self.R.T @ diags(self.V) @ self.R).tocsr()

    def membrane(self):
        e, n = self.e, self.n
        w = self.edge_length
        i, j = e[:, 0], e[:, 1]
        return coo_matrix((np.r_[w, w, -w, -w], (np.r_[i, j, i, j], np.r_[i, j, j, i])), shape=(n, n)).tocsr()


class _TetBarrier:
    """A smooth barrier that keeps the nonrigid fit's tetrahedra healthy.

    Of each tetrahedron's deformation gradient ``F`` relative to ``X0`` (singular values
    σ₁ ≥ σ₂ ≥ σ₃) three measures, each in log space against its limit: the volume ratio
    ``J = σ₁σ₂σ₃`` against ``min_volume_ratio``, and the stretches ``σ₁`` and ``1/σ₃``
    against ``max_stretch``. With ``x`` the measure's log over its limit's (0 at rest, 1
    at the limit), each contributes

        ``μ V s² / (1 - s)``,  ``s = (x - x_on) / (1 - x_on)`` for ``x > x_on``, else 0,

    ``V`` the tetrahedron's volume in ``X0``: zero and flat up to the onset ``x_on``
    (:data:`BARRIER_ONSET`), growing without bound at the limit, so a fit that starts
    healthy never crosses it. Unlike stiffening the tetrahedra that crossed a threshold,
    this is a smooth function of the node positions (where the singular values are
    distinct), so the fitted mesh moves continuously with the contours.

    :meth:`linearize` gives the gradient and the Gauss-Newton curvature, one rank-one
    term ``c (g · u)²`` per measure and tetrahedron.
    """

    def __init__(self, X0: _F, tets: NDArray[np.int64], options: RegisterOptions, weight: float) -> None:
        D0 = _tet_matrices(X0, tets)
        vol = np.linalg.det(D0) / 6.0
        keep = vol > 1e-9 * max(float(np.abs(vol).max()), 1e-30)
        self.tets, self.vol0 = tets[keep], vol[keep]
        self.B = np.ascontiguousarray(np.linalg.inv(D0[keep]))   # F = D(X) B
        self.tets = np.ascontiguousarray(self.tets, np.int64)
        self.log_limit = np.array([np.log(options.min_volume_ratio), np.log(options.max_stretch),
                                   -np.log(options.max_stretch)])   # of log J, log σ₁, log σ₃
        self.mu = float(weight)
        self.n = len(X0)

    @staticmethod
    def _profile(x: _F) -> tuple[_F, _F, _F]:
        """``φ(x)``, ``φ'(x)``, ``φ''(x)`` of the unit barrier (inf at and past the limit)."""
        s = np.clip((x - BARRIER_ONSET) / (1.0 - BARRIER_ONSET), 0.0, None)
        inside = s < 1.0
        q = np.where(inside, 1.0 - s, 1.0)
        phi = np.where(inside, s * s / q, np.inf)
        d1 = np.where(inside, s * (2.0 - s) / q**2, np.inf) / (1.0 - BARRIER_ONSET)
        d2 = np.where(inside & (s > 0), 2.0 / q**3, 0.0) / (1.0 - BARRIER_ONSET) ** 2
        return phi, d1, d2

    def _measures(self, X: _F):
        """``x`` (m, 3) of log J, log σ₁, log σ₃ over their limits; F's SVD; whether inverted."""
        F = _tet_matrices(X, self.tets) @ self.B
        u, sv, vt = np.linalg.svd(F)
        det = np.linalg.det(F)
        inverted = det <= 0
        logs = np.log(np.maximum(sv, 1e-300))
        x = np.stack([logs.sum(axis=1), logs[:, 0], logs[:, 2]], axis=1) / self.log_limit
        return x, (u, sv, vt, det), inverted

    def energy(self, X: _F) -> float:
        """The barrier's energy at node positions ``X``; inf past a limit or inverted."""
        from heartsteer.registration._kernels import tet_log_stretches

        logs = tet_log_stretches(np.ascontiguousarray(X, float), self.tets, self.B)
        if not np.all(np.isfinite(logs)):
            return np.inf
        phi, _, _ = self._profile(logs / self.log_limit)
        return self.mu * float(self.vol0 @ phi.sum(axis=1))

    def step_to_limit(self, X: _F, step: _F) -> float:
        """The largest ``t`` ≤ 1 with every tetrahedron inside its limits at ``X + t step``
        (by bisection, to 2⁻³⁰: a continuous function of ``X`` and ``step``)."""
        if np.isfinite(self.energy(X + step)):
            return 1.0
        lo, hi = 0.0, 1.0
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            if np.isfinite(self.energy(X + mid * step)):
                lo = mid
            else:
                hi = mid
        return lo

    def linearize(self, X: _F) -> tuple[_F, _RankOnes]:
        """The energy's gradient (n, 3) and half its Gauss-Newton Hessian (the normal
        equations of the fit take ``∇²/2``, as they take its quadratic terms whole)."""
        x, (u, sv, vt, det), _ = self._measures(X)
        _, d1, d2 = self._profile(x)
        # dx/dF of each measure: d log σ_i / dF = u_i v_iᵀ / σ_i, d log J / dF = F⁻ᵀ
        dlog = [u[:, :, i, None] * vt[:, None, i, :] / sv[:, i, None, None] for i in range(3)]
        dxdF = np.stack([dlog[0] + dlog[1] + dlog[2], dlog[0], dlog[2]], axis=1) / self.log_limit[None, :, None, None]
        # to node gradients: dF/dD · Bᵀ gives columns for nodes 1..3, node 0 the negative sum
        dD = dxdF @ np.swapaxes(self.B, 1, 2)[:, None]                     # (m, 3 measures, 3, 3)
        g_nodes = np.concatenate([-dD.sum(axis=3, keepdims=True), dD], axis=3)  # (m, 3, 3 xyz, 4 nodes)
        g_nodes = np.swapaxes(g_nodes, 2, 3)                                 # (m, 3, 4, 3)
        w = self.mu * self.vol0[:, None]
        grad = np.zeros((self.n, 3))
        contrib = np.einsum("tm,tmkd->tkd", w * np.where(np.isfinite(d1), d1, 0.0), g_nodes)
        for k in range(4):
            np.add.at(grad, self.tets[:, k], contrib[:, k])
        return grad, _RankOnes(self.tets, g_nodes, 0.5 * w * d2, self.n)


class _RankOnes:
    """``Σ_t Σ_m c_tm (g_tm · u_t)² `` as an operator on node displacements (n, 3)."""

    def __init__(self, tets, g, c, n: int) -> None:
        active = (c > 0).any(axis=1)
        self.tets, self.g, self.c, self.n = tets[active], g[active], c[active], n
        diag = np.zeros(n)
        d = np.einsum("tm,tmkd->tk", self.c, self.g**2)
        for k in range(4):
            np.add.at(diag, self.tets[:, k], d[:, k])
        self.diagonal = diag / 3.0   # per node, the mean over x, y, z of the exact diagonal

    def __matmul__(self, U: _F) -> _F:
        if len(self.tets) == 0:
            return np.zeros_like(U)
        ut = U[self.tets]                                            # (t, 4, 3)
        dots = np.einsum("tmkd,tkd->tm", self.g, ut) * self.c
        back = np.einsum("tm,tmkd->tkd", dots, self.g)
        out = np.zeros_like(U)
        for k in range(4):
            np.add.at(out, self.tets[:, k], back[:, k])
        return out


def _pcg_coupled(matvec, solve, b: _F, x0: _F, *, rtol: float = 1e-6, maxiter: int = 200) -> tuple[_F, int]:
    """Preconditioned conjugate gradients on (n, 3) arrays with one global inner product
    (the barrier couples the coordinates)."""
    x = x0.copy()
    r = b - matvec(x)
    bnorm = max(float(np.linalg.norm(b)), 1e-30)
    z = solve(r)
    p = z.copy()
    rz = float(np.sum(r * z))
    for k in range(maxiter):
        if np.linalg.norm(r) <= rtol * bnorm:
            return x, k
        Ap = matvec(p)
        pap = float(np.sum(p * Ap))
        if pap <= 0 or rz <= 0:  # lost to round-off: let the caller refactor
            return x, maxiter
        a = rz / pap
        x += a * p
        r -= a * Ap
        z = solve(r)
        rz_new = float(np.sum(r * z))
        p = z + (rz_new / max(rz, 1e-300)) * p
        rz = rz_new
    return x, maxiter


class _DataTerm:
    """The pairs' squared in-plane distances as a quadratic in the displacement step:
    ``Σ w |u_p - δ_p|²`` with ``w = ω h s²`` (``h`` the Huber IRLS weight) and ``δ_p`` the
    smallest displacement of the pair's surface point that closes its distance (along the
    surface normal, the tangential part held still): ``A`` (n, n) and ``b`` (n, 3) of its
    normal equations, one scalar system for the three coordinates."""

    def __init__(self, pairs, n: int, huber_mm: float) -> None:
        w = pairs.omega * huber(pairs.r0, huber_mm) * pairs.scale**2
        delta_p = pairs.normal * (pairs.r0 / pairs.scale)[:, None]
        rows = np.repeat(pairs.nodes, 4, axis=1).ravel()
        cols = np.tile(pairs.nodes, (1, 4)).ravel()
        vals = (w[:, None, None] * pairs.w[:, :, None] * pairs.w[:, None, :]).ravel()
        self.A = coo_matrix((vals, (rows, cols)), shape=(n, n)).tocsr()
        self.b = np.zeros((n, 3))
        for k in range(4):
            np.add.at(self.b, pairs.nodes[:, k], (w * pairs.w[:, k])[:, None] * delta_p)
        self.c = float(np.sum(w * np.einsum("ij,ij->i", delta_p, delta_p)))

    def energy(self, step: _F) -> float:
        return float(np.sum(step * (self.A @ step)) - 2.0 * np.sum(step * self.b)) + self.c


@dataclass(frozen=True, eq=False)
class AxialPulls:
    """Nodes asked to move along ``axis`` (unit) by ``displacement`` (mm) each, with weights ``omega``."""

    nodes: NDArray[np.int64]
    displacement: _F
    omega: _F
    axis: _F

    def pairs(self, U: _F) -> Pairs:
        """The pulls as pairs at the displacement ``U`` (n, 3) from the fit's start."""
        m = len(self.nodes)
        r0 = self.displacement - U[self.nodes] @ self.axis
        return Pairs(np.repeat(self.nodes[:, None], 4, axis=1), np.tile([1.0, 0.0, 0.0, 0.0], (m, 1)),
                     np.tile(self.axis, (m, 1)), np.ones(m), r0, self.omega.copy(), np.full(m, -1, np.int64),
                     np.zeros(m, bool))


def _concat_pairs(a: Pairs, b: Pairs) -> Pairs:
    return Pairs(*(np.concatenate([getattr(a, k), getattr(b, k)]) for k in
                   ("nodes", "w", "normal", "scale", "r0", "omega", "group", "inverse")))


def apex_pulls(X: _F, surfaces: dict, frame: PatientFrame, apex: tuple[float, float],
               weight: float) -> tuple[AxialPulls | None, dict]:
    """Pulls that stretch (or shorten) the LV's cap below the most apical slice so that its
    endocardial tip reaches the apex extrapolated from the cavity's taper
    (:func:`heartsteer.registration.frame.apex_levels`), the epicardium moving with it.

    ``Δ`` is the extrapolated apex's height less the endocardial tip's. A node of either LV
    surface at height ``h`` between the apical slice's level ``h_s`` and that surface's tip
    ``h_tip`` is asked to move along the long axis by ``Δ (h_s - h) / (h_s - h_tip)``: zero
    at the slice, whose contours hold the surfaces there, ``Δ`` at the tips, so the apical
    wall keeps the thickness the fit gave it. The short axis sees the blood's taper well (a
    bright cavity in a dark wall); the epicardium's far less (its apical sections blur into
    lung and liver, and come out small): on the phantom population's tune seeds, pulling the
    epicardium to its own extrapolation put its tip farther from the truth, in the median
    and far more at worst. Each pull weighs ``weight`` times the surface's mean edge
    length, as an image point does its spacing.

    Returns
    -------
    AxialPulls or None, dict
        The pulls (None without any) and ``{"apex_mm", "apical_slice_mm", "shift_mm", "tip_mm":
        {surface: tip}}`` (heights along the long axis from the frame's origin, before the fit).
    """
    level, h_slice = apex
    heights = {typ: _heights(X, surfaces[typ], frame) for typ in ("lv_endo", "lv_epi") if len(surfaces.get(typ, ()))}
    if "lv_endo" not in heights:
        return None, {}
    tips = {typ: float(h.min()) for typ, (_, h) in heights.items()}
    shift = level - tips["lv_endo"]
    info = {"apex_mm": level, "apical_slice_mm": h_slice, "shift_mm": shift, "tip_mm": tips}
    nodes, disp, omega = [], [], []
    for typ, (surf, h) in heights.items():
        tri, tip = surfaces[typ], tips[typ]
        below = h < h_slice
        if weight <= 0 or not below.any() or h_slice - tip < 1e-6:
            continue
        edges = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
        step = float(np.mean(np.linalg.norm(X[edges[:, 0]] - X[edges[:, 1]], axis=1)))
        nodes.append(surf[below])
        disp.append(shift * (h_slice - h[below]) / (h_slice - tip))
        omega.append(np.full(int(below.sum()), weight * step))
    if not nodes:
        return None, info
    return AxialPulls(np.concatenate(nodes), np.concatenate(disp), np.concatenate(omega), frame.long_axis.copy()), info


def _heights(X: _F, tri: NDArray[np.int64], frame: PatientFrame) -> tuple[NDArray[np.int64], _F]:
    """A surface's nodes and their heights along the long axis from the frame's origin, mm."""
    surf = np.unique(tri)
    return surf, (X[surf] - frame.origin) @ frame.long_axis


def fit_nonrigid(mesh: Mesh, X0: _F, surfaces: dict, targets: list[Target],
                 options: RegisterOptions, *, pulls: AxialPulls | None = None) -> tuple[_F, dict]:
    """Smooth displacement of every node from ``X0`` (n, 3) toward the contours.

    Minimizes the pairs' squared in-plane distances plus ``α E_bend(U) + γ E_membrane(U)
    + β Σ V_i |U_i|² + B(U)`` over the total displacement ``U``, ``B`` the barrier of
    :class:`_TetBarrier`, which keeps every tetrahedron above ``min_volume_ratio`` and
    every edge within ``max_stretch`` of ``X0``. Each pair asks its surface point to move
    along the surface normal by what closes its in-plane distance (``δ = n r |P n|``, with
    Huber weights), the tangential part held still (:class:`_DataTerm`). ``pulls``
    (:func:`apex_pulls`) add pairs that move given nodes along an axis by given amounts.

    Two phases:

    1. ``nonrigid_iterations`` ICP iterations: the pairs found again at each, ``α``
       relaxing from eight times its final value over the first three, each step solved
       once and taken up to 0.9 of the way to the barrier's limit.
    2. The pairs then stay as they are and the same energy, now a smooth function of
       ``U`` (a quadratic plus the barrier), is minimized to convergence: steps halved
       until the energy decreases, stopping when no node moves by more than
       ``nonrigid_tolerance_mm`` (at most 100 steps).

    ICP alone does not converge on a heart: where a slice grazes the base, a node that
    crosses the plane changes the cut and with it its own pairs, and swings back and
    forth for as long as it runs, so where it stopped moved the fit by far more than a
    micrometre's change of a contour. Phase 2 ends at a
    minimum, which moves continuously with the contours. Every linear system is solved by
    conjugate gradients preconditioned with a factorization renewed only when they are slow.

    Returns
    -------
    ndarray of shape (n, 3), dict
        Node positions and ``{"iterations" (ICP), "refinements", "converged",
        "last_step_mm", "halvings", "factorizations", "inverted", "min_volume_ratio",
        "max_stretch", ...}`` of the result relative to ``X0``.
    """
    n = len(X0)
    tets = np.asarray(mesh.cells, np.int64)
    quality = tet_quality(X0, X0, tets)
    if options.nonrigid_iterations == 0:
        return X0.copy(), {"iterations": 0, "refinements": 0, "converged": True, "last_step_mm": 0.0,
                           "halvings": 0, "factorizations": 0, **quality}
    reg = _Regularizer(X0, tets, mesh.layer, options.transmural_coupling)
    V = reg.V
    bend, memb = reg.bending(), reg.membrane()
    U = np.zeros((n, 3))
    counts = {"halvings": 0, "factorizations": 0}
    state: dict = {"lu": None}

    def solve(H, curvature, rhs, rtol):
        """``(H ⊗ I₃ + curvature) x = rhs``, preconditioned by a factorization of
        ``H + diag(curvature)``, renewed when it has gone stale."""
        def matvec(x):
            return H @ x + curvature @ x
        if state["lu"] is None:
            state["lu"] = splu((H + diags(curvature.diagonal)).tocsc(), permc_spec="MMD_ATA")
            counts["factorizations"] += 1
        step, k_cg = _pcg_coupled(matvec, state["lu"].solve, rhs, np.zeros((n, 3)), rtol=rtol)
        if k_cg >= 30:  # the factorization is stale: renew it
            state["lu"] = splu((H + diags(curvature.diagonal)).tocsc(), permc_spec="MMD_ATA")
            counts["factorizations"] += 1
            step, _ = _pcg_coupled(matvec, state["lu"].solve, rhs, step, rtol=rtol)
        return step

    def paired(U_):
        found = build_pairs(X0 + U_, surfaces, targets, symmetric_weight=options.symmetric_weight)
        return found if pulls is None or len(found) == 0 else _concat_pairs(found, pulls.pairs(U_))

    pairs = paired(np.zeros((n, 3)))
    if len(pairs) == 0:
        return X0.copy(), {"iterations": 0, "refinements": 0, "converged": True, "last_step_mm": 0.0,
                           **counts, **quality}
    density = float(pairs.omega.sum()) / float(V.sum())
    barrier = _TetBarrier(X0, tets, options, weight=options.barrier * density)
    gamma = options.membrane * options.smoothing_length_mm**2 * density
    beta = 1e-3 * density

    def regularizer(it: int):
        alpha = options.smoothness * options.smoothing_length_mm**4 * density * max(1.0, 8.0 * 0.5**it)
        return (alpha * bend + gamma * memb + diags(beta * V)).tocsr()

    def newton_step(data: _DataTerm, regm, U_, pull, rtol):
        """The step of the data term ``data`` (its pull measured from ``pull``), solved to ``rtol``."""
        g_b, curvature = barrier.linearize(X0 + U_)
        return solve((data.A + regm).tocsr(), curvature, data.b - data.A @ (U_ - pull) - regm @ U_ - 0.5 * g_b, rtol)

    done = 0
    for it in range(options.nonrigid_iterations):
        regm = regularizer(it)
        step = newton_step(_DataTerm(pairs, n, options.huber_mm), regm, U, U, 1e-4)  # the pairs move: no need for more
        U = U + min(1.0, 0.9 * barrier.step_to_limit(X0 + U, step)) * step
        done = it + 1
        trial = paired(U)
        if len(trial) == 0:
            break
        pairs = trial
    # phase 2: the last pairs, fixed; the energy of the step from where they were found
    data, regm, pull = _DataTerm(pairs, n, options.huber_mm), regularizer(options.nonrigid_iterations), U.copy()

    def energy(U_):
        return data.energy(U_ - pull) + float(np.sum(U_ * (regm @ U_))) + barrier.energy(X0 + U_)

    converged, last_step, refinements = False, np.inf, 0
    e0 = energy(U)
    for _ in range(100):
        step = newton_step(data, regm, U, pull, 1e-6)
        t = min(1.0, 0.9 * barrier.step_to_limit(X0 + U, step))
        while t > 1e-6:
            e1 = energy(U + t * step)
            if e1 <= e0:
                break
            t *= 0.5
            counts["halvings"] += 1
        else:
            converged, last_step = True, 0.0   # no decrease along the step: at the minimum to round-off
            break
        last_step = float(t * np.max(np.linalg.norm(step, axis=1)))
        U, e0 = U + t * step, e1
        refinements += 1
        if last_step < options.nonrigid_tolerance_mm:
            converged = True
            break
    quality = tet_quality(X0, X0 + U, tets)
    return X0 + U, {"iterations": done, "refinements": refinements, "converged": converged,
                    "last_step_mm": last_step, **counts, **quality}


# --------------------------------------------------------------------------- driver


def register_mesh(mesh: Mesh, contours: ContourSet, options: RegisterOptions | None = None, *,
                  frame: PatientFrame | None = None) -> FitResult:
    """Adapt the generic heart to a patient's end-diastolic contours.

    Parameters
    ----------
    mesh : Mesh
        The generic heart (generic frame, ARCHITECTURE §3), with labels and layers.
    contours : ContourSet
        The patient's contours (:func:`heartsteer.registration.contour_set`).
    options : RegisterOptions, optional
    frame : PatientFrame, optional
        Default: :func:`patient_frame` of the end-diastolic frame.

    Returns
    -------
    FitResult

    Raises
    ------
    InputError
        Contours that cannot be registered (see :func:`patient_frame`), or a fit whose
        result is not finite.
    """
    from heartsteer.registration.options import register_options

    options = options or register_options()
    t0 = time.perf_counter()
    if frame is None:
        frame = patient_frame(contours, frame=options.ed_frame, base_margin=options.base_margin,
                              use_valves=options.use_valves, min_slices=options.min_slices)
    t1 = time.perf_counter()
    surfaces = contour_surfaces(mesh)
    targets = _fit_targets(contours, options)
    sim, sim_info = fit_similarity(mesh, surfaces, targets, frame, options)
    X_sim = sim.apply(mesh.points)
    t2 = time.perf_counter()
    pulls, apex_info = None, {}
    if options.apex_from_taper and not any(t.view == "LAX" for t in targets):
        endo = apex_levels(contours, frame, types=("lv_endo",)).get("lv_endo")
        if endo is not None:
            pulls, apex_info = apex_pulls(X_sim, surfaces, frame, endo, options.apex_weight)
    X, nr_info = fit_nonrigid(mesh, X_sim, surfaces, targets, options, pulls=pulls)
    t3 = time.perf_counter()
    if not np.all(np.isfinite(X)):
        raise InputError("registration diverged: the fitted mesh has non-finite nodes")
    fibres, normal = warp_directions(mesh, X)
    adapted = replace(mesh, points=X, fibres=fibres, transmural=normal, name=f"{mesh.name}_patient")
    ed = options.ed_frame
    residuals = {
        "similarity": summarize_distances(compare_frame(X_sim, surfaces, contours, ed)),
        "nonrigid": summarize_distances(compare_frame(X, surfaces, contours, ed)),
    }
    if contours.slices("LAX", frame=ed):
        residuals["long_axis"] = summarize_distances(compare_frame(X, surfaces, contours, ed, view="LAX"))
    quality = tet_quality(mesh.points, X, np.asarray(mesh.cells, np.int64))
    quality.update(nonrigid_min_volume_ratio=nr_info["min_volume_ratio"],
                   nonrigid_max_stretch=nr_info["max_stretch"])
    t4 = time.perf_counter()
    return FitResult(mesh=adapted, frame=frame, similarity=sim, residuals=residuals, quality=quality, generic=mesh,
                     seconds={"frame": t1 - t0, "similarity": t2 - t1, "nonrigid": t3 - t2, "report": t4 - t3},
                     iterations={"similarity": sim_info["iterations"], "nonrigid": nr_info["iterations"],
                                 "nonrigid_refinements": nr_info["refinements"],
                                 "nonrigid_converged": nr_info["converged"],
                                 "nonrigid_last_step_mm": nr_info["last_step_mm"],
                                 "halvings": nr_info["halvings"], "factorizations": nr_info["factorizations"],
                                 "similarity_refinements": sim_info["refinements"],
                                 "initial_scale": sim_info["scale0"], "base_held": sim_info["base_held"],
                                 "apex": _apex_report(apex_info, X, surfaces, frame)})


def _apex_report(info: dict, X: _F, surfaces: dict, frame: PatientFrame) -> dict:
    """The extrapolated LV apex, the apical slice, the cap's shift and each LV surface's tip
    before (similarity) and after the nonrigid fit, mm along the long axis; {} without one."""
    if not info:
        return {}
    out = {"extrapolated_apex_mm": round(info["apex_mm"], 3), "apical_slice_mm": round(info["apical_slice_mm"], 3),
           "shift_mm": round(info["shift_mm"], 3)}
    for typ, tip in info["tip_mm"].items():
        after = float(_heights(X, surfaces[typ], frame)[1].min())
        out[typ] = {"tip_similarity_mm": round(tip, 3), "tip_mm": round(after, 3)}
    return out


def rank_templates(meshes: list[Mesh], contours: ContourSet, options: RegisterOptions | None = None, *,
                   frame: PatientFrame | None = None) -> list[dict]:
    """How closely each candidate generic heart meets the end-diastolic RV contours after the
    similarity fit alone (the nonrigid warp has the less to do, the closer it starts).

    Returns, per mesh, ``{"rv_endo_mm": mean symmetric in-plane distance of the RV
    endocardium over every view's slices (inf if none compares), "missed": RV contours its
    cut does not reach}``; the best is the one with the fewest misses, then the smallest
    distance.
    """
    from heartsteer.registration.options import register_options

    options = options or register_options()
    if frame is None:
        frame = patient_frame(contours, frame=options.ed_frame, base_margin=options.base_margin,
                              use_valves=options.use_valves, min_slices=options.min_slices)
    targets = _fit_targets(contours, options)
    out = []
    for mesh in meshes:
        surfaces = contour_surfaces(mesh)
        sim, _ = fit_similarity(mesh, surfaces, targets, frame, options)
        rv = summarize_distances(compare_frame(sim.apply(mesh.points), surfaces, contours, options.ed_frame,
                                               view="all", types=("rv_endo",))).get("rv_endo", {})
        out.append({"rv_endo_mm": float(rv.get("symmetric_mm", np.inf)), "missed": int(rv.get("missed", 0))})
    return out


def first_stable(fit: FitResult, run_pilot, *, fractions: tuple[float, ...] = WARP_FRACTIONS,
                 local_tries: int = 0, local_radius_mm: float = LOCAL_RADIUS_MM, on_retry=None):
    """The adapted mesh with the most of the nonrigid warp whose pilot runs.

    A fitted shape can buckle in the generic heartbeat: the pilot then diverges at some
    node (the real study's LV base inverts in systole, whatever the step). Usually one
    region fails, so with ``local_tries`` > 0 the warp is first halved there only: in a
    cosine bump of radius ``local_radius_mm`` (on the generic mesh) around the node the
    DivergenceError names, and the pilot is run again, at most ``local_tries`` times.
    Then (or at once) the weights are scaled by each of ``fractions`` in turn (the whole
    warp backed off).

    Parameters
    ----------
    fit : FitResult
    run_pilot : callable
        ``run_pilot(mesh) -> (mesh_used, pilot)``; raises DivergenceError when the run blows up.
    local_tries : int
        Local back-offs before the global ones (0: global only).
    on_retry : callable, optional
        ``on_retry(description, error, next_description)``, e.g. to warn.

    Returns
    -------
    mesh_used, pilot, weights, attempts
        ``weights`` (n,) is each node's fraction of the warp in ``mesh_used``;
        ``attempts`` lists ``{"warp_fraction", "backed_off_at", "error"}`` of the failed
        tries (the global fraction, the nodes around which the warp was halved so far).

    Raises
    ------
    UnstablePilotError
        If even the last fraction diverges.
    """
    from heartsteer.errors import DivergenceError, UnstablePilotError

    n = fit.mesh.n_nodes
    rest = fit.generic.points if fit.generic is not None else fit.mesh.points
    local = np.ones(n)
    centres: list[int] = []
    plan = [1.0] * (local_tries + 1) + [f for f in fractions if f < 1.0]
    attempts = []
    k = 0
    while k < len(plan):
        fraction = plan[k]
        weights = local * fraction
        try:
            mesh, pilot = run_pilot(fit.with_warp(weights))
            return mesh, pilot, weights, attempts
        except DivergenceError as exc:
            attempts.append({"warp_fraction": fraction, "backed_off_at": list(centres), "error": str(exc)})
            here = f"{fraction:g} of the warp" + _halved_around(centres)
            node = int(exc.node)
            local_step = k < local_tries and 0 <= node < n
            if local_step:
                d = np.linalg.norm(rest - rest[node], axis=1)
                local *= 1.0 - 0.5 * np.where(
                    d < local_radius_mm, 0.5 * (1.0 + np.cos(np.pi * d / local_radius_mm)), 0.0
                )
                centres.append(node)
                k += 1
            else:
                k = max(k + 1, local_tries + 1)      # on to the global fractions
            if k >= len(plan):
                tried = ", ".join(f"{f:g}" for f in [1.0] + [f for f in fractions if f < 1.0])
                raise UnstablePilotError(f"the pilot diverged on every adapted mesh tried (warp fractions {tried}"
                                         f"{', after local back-offs' if centres else ''}): {exc}") from None
            if on_retry is not None:
                following = f"{plan[k]:g} of the warp" + _halved_around(centres)
                on_retry(here, exc, following)
    raise InputError("first_stable: no warp fraction to try")  # pragma: no cover (plan is never empty)


def _halved_around(centres: list[int]) -> str:
    """``", halved around nodes 62, 1214 (3 times)"``: the local back-offs so far, each node once
    in the order first halved, with how often the warp was halved around it; '' without any."""
    if not centres:
        return ""
    counts = Counter(centres)    # in the order first seen
    named = ", ".join(f"{node}" + (f" ({n} times)" if n > 1 else "") for node, n in counts.items())
    return f", halved around node{'s' if len(counts) > 1 else ''} {named}"
