"""Fit the generic heart to a patient's end-diastolic contours (ARCHITECTURE §9.2).

Two stages, both Gauss-Newton iterations on the in-plane distances of
:mod:`._pairs` (correspondences found again at every iteration, an ICP) with Huber
weights:

1. **Similarity**: rotation, translation and separate radial and axial scales,
   ``x_patient = origin + τ + Rot · A · S · (x_generic - pivot)``, started from the
   patient frame (:func:`heartsteer.registration.patient_frame`: ``A``, ``origin``)
   with the generic base centre as ``pivot`` and a scale from the LV cavity radii.
   Two priors keep what the slices cannot see in place: the model's base plane at the
   frame's base level (σ = ``base_sigma_mm``) and the axial scale near the radial one
   (σ = ``anisotropy_sigma`` in log scale).
2. **Nonrigid**: a displacement of every node (:func:`fit_nonrigid`), regularized by the
   discrete bending energy ``α Σ_i κ_i V_i |(L U)_i / ℓ_i²|²`` (``L`` the graph Laplacian
   of the tetrahedron edges, ``V_i`` the node's volume, ``ℓ_i`` its mean edge length, so
   the energy approximates ``∫ |∇²u|²`` whatever the mesh resolution), a weak membrane
   energy ``γ Σ_e κ_e ℓ_e |U_i - U_j|²`` (≈ ``∫ |∇u|²``: it resists local stretch) and a
   small ``Σ V_i |U_i|²``; ``α`` starts eight times stronger and relaxes to
   ``smoothness · smoothing_length⁴ · (data weight per volume)``, ``γ = membrane ·
   smoothing_length² · (data weight per volume)``. Each pair asks its surface point to
   move along the surface normal by what closes its in-plane distance; the tangential
   part is held still too, which keeps the coordinates apart (one sparse scalar system
   for three right-hand sides). Where a step would shrink a tetrahedron below
   ``min_volume_ratio`` or stretch it beyond ``max_stretch`` (relative to the
   similarity-aligned mesh), the stiffness ``κ`` of its nodes and their neighbours grows
   tenfold and the step is solved again.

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
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix, diags, identity
from scipy.sparse.linalg import splu

from heartsteer.errors import InputError
from heartsteer.mesh import Mesh, NodeLabel
from heartsteer.registration._pairs import Target, build_pairs, huber
from heartsteer.registration.compare import compare_frame, lv_centre, summarize_distances
from heartsteer.registration.contours import ContourSet
from heartsteer.registration.frame import PatientFrame, patient_frame, polygon_area_centroid
from heartsteer.registration.options import RegisterOptions
from heartsteer.registration.slicing import SlicePlane, cut_surface
from heartsteer.registration.surfaces import contour_surfaces

__all__ = ["WARP_FRACTIONS", "FitResult", "Similarity", "fit_similarity", "fit_nonrigid", "first_stable",
           "register_mesh", "smallest_volume_ratio", "tet_quality", "warp_directions"]

#: Fractions of the nonrigid warp :func:`first_stable` tries in turn (0: the similarity-aligned heart).
WARP_FRACTIONS = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.25, 0.0)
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
    from heartsteer.dynamics._kernels import min_volume_ratio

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


def _fit_targets(contours: ContourSet, options: RegisterOptions) -> list[Target]:
    ed = options.ed_frame
    out = []
    for (sid, typ), arcs in contours.of_frame(ed).items():
        view = contours.views[sid]
        if view == "LAX" and not options.use_long_axis:
            continue
        w = (options.rv_epi_weight if typ == "rv_epi" else 1.0) * (options.long_axis_weight if view == "LAX" else 1.0)
        if w <= 0:
            continue
        centre = lv_centre(contours, ed, sid) if (typ == "lv_epi" and view == "SAX") else None
        out.append(Target(contours.planes[sid], typ, view, arcs, w, centre, symmetric=view == "SAX"))
    return out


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

    Returns
    -------
    Similarity, dict
        The transform and ``{"iterations", "scale0"}``.
    """
    n = mesh.n_nodes
    pivot = _generic_pivot(mesh)
    A = frame.axes
    base_nodes = np.flatnonzero(np.asarray(mesh.node_labels) == NodeLabel.BASE)
    s0 = _initial_scale(mesh, surfaces, frame, pivot)
    R = np.eye(3)
    tau = np.zeros(3)
    lsr = lsa = float(np.log(s0))
    x_rel = np.asarray(mesh.points, float) - pivot
    z_axis = A[:, 2]

    it_done = 0
    for it in range(options.similarity_iterations):
        sc = np.exp([lsr, lsr, lsa])
        M = R @ A
        Y = (x_rel * sc) @ M.T
        X = frame.origin + tau + Y
        pairs = build_pairs(X, surfaces, targets, symmetric_weight=options.symmetric_weight)
        if len(pairs) == 0:
            raise InputError("registration: no contour point could be paired with the model")
        J = pairs.jacobian(n)
        # dX/dθ for θ = (rotation vector (3), translation (3), log s_r, log s_a)
        D = np.zeros((n, 3, 8))
        for i in range(3):
            e = np.zeros(3)
            e[i] = 1.0
            D[:, :, i] = np.cross(e, Y)
            D[:, i, 3 + i] = 1.0
        D[:, :, 6] = (x_rel * np.array([sc[0], sc[0], 0.0])) @ M.T
        D[:, :, 7] = (x_rel * np.array([0.0, 0.0, sc[2]])) @ M.T
        G = J @ D.reshape(3 * n, 8)
        w = pairs.omega * huber(pairs.r0, options.huber_mm)
        H = G.T @ (w[:, None] * G)
        g = G.T @ (w * pairs.r0)
        # priors, each worth 2 % of the data weight at one sigma
        wp = 0.02 * float(w.sum())
        if len(base_nodes):
            b = float(np.mean((X[base_nodes] - frame.origin) @ z_axis)) / options.base_sigma_mm
            db = np.einsum("nkp,k->p", D[base_nodes], z_axis) / len(base_nodes) / options.base_sigma_mm
            H += wp * np.outer(db, db)
            g += wp * b * db
        da = np.zeros(8)
        da[6], da[7] = -1.0 / options.anisotropy_sigma, 1.0 / options.anisotropy_sigma
        a = (lsa - lsr) / options.anisotropy_sigma
        H += wp * np.outer(da, da)
        g += wp * a * da
        H += 1e-6 * np.trace(H) / 8 * np.eye(8)
        step = -np.linalg.solve(H, g)
        # bounded steps: 5°, 5 mm, 5 % per iteration
        lim = np.r_[np.full(3, np.radians(5.0)), np.full(3, 5.0), 0.05, 0.05]
        step *= min(1.0, float(np.min(lim / np.maximum(np.abs(step), 1e-15))))
        R = _rot(step[:3]) @ R
        tau = tau + step[3:6]
        lsr += step[6]
        lsa += step[7]
        it_done = it + 1
        if np.all(np.abs(step) < 1e-3 * lim):
            break
    sim = Similarity(rotation=R @ A, translation=frame.origin + tau, pivot=pivot,
                     radial_scale=float(np.exp(lsr)), axial_scale=float(np.exp(lsa)))
    return sim, {"iterations": it_done, "scale0": s0}


# --------------------------------------------------------------------------- nonrigid


def _edges(tets: NDArray[np.int64]) -> NDArray[np.int64]:
    e = np.concatenate([tets[:, [i, j]] for i, j in ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))])
    return np.unique(np.sort(e, axis=1), axis=0)


class _Regularizer:
    """Bending and membrane energies of the node displacement (per coordinate), with
    per-node stiffening factors ``kappa``.

    * bending ``Σ_i κ_i V_i |(L U)_i / ℓ_i²|²``: ``L`` the uniform graph Laplacian of the
      tetrahedron edges, ``ℓ_i²`` the node's mean squared edge length, ``V_i`` its volume
      (≈ ``∫ |∇²u|² / 36``);
    * membrane ``Σ_e max(κ_i, κ_j) ℓ_e |U_i - U_j|²`` (≈ ``∫ |∇u|²`` up to a constant);
    * mass ``Σ_i V_i |U_i|²``.
    """

    def __init__(self, X0: _F, tets: NDArray[np.int64]) -> None:
        n = len(X0)
        e = _edges(tets)
        self.n, self.e = n, e
        A = coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                       shape=(n, n)).tocsr()
        deg = np.asarray(A.sum(axis=1)).ravel()
        l2 = np.sum((X0[e[:, 0]] - X0[e[:, 1]]) ** 2, axis=1)
        self.edge_length = np.sqrt(l2)
        l2_node = np.zeros(n)
        np.add.at(l2_node, e[:, 0], l2)
        np.add.at(l2_node, e[:, 1], l2)
        l2_node /= np.maximum(deg, 1)
        L = identity(n, format="csr") - diags(1.0 / np.maximum(deg, 1)) @ A
        self.R = (diags(1.0 / np.maximum(l2_node, 1e-9)) @ L).tocsr()
        vol = np.abs(np.linalg.det(_tet_matrices(X0, tets))) / 6.0
        V = np.zeros(n)
        for k in range(4):
            np.add.at(V, tets[:, k], vol / 4.0)
        self.V = V

    def bending(self, kappa: _F):
        return (self.R.T @ diags(self.V * kappa) @ self.R).tocsr()

    def membrane(self, kappa: _F):
        e, n = self.e, self.n
        w = self.edge_length * np.maximum(kappa[e[:, 0]], kappa[e[:, 1]])
        i, j = e[:, 0], e[:, 1]
        return coo_matrix((np.r_[w, w, -w, -w], (np.r_[i, j, i, j], np.r_[i, j, j, i])), shape=(n, n)).tocsr()


def _pcg(matvec, solve, b: _F, x0: _F, *, rtol: float = 1e-6, maxiter: int = 60) -> tuple[_F, int]:
    """Preconditioned conjugate gradients for the columns of ``b`` at once."""
    x = x0.copy()
    r = b - matvec(x)
    bnorm = np.maximum(np.linalg.norm(b, axis=0), 1e-30)
    z = solve(r)
    p = z.copy()
    rz = np.einsum("ij,ij->j", r, z)
    for k in range(maxiter):
        if np.all(np.linalg.norm(r, axis=0) <= rtol * bnorm):
            return x, k
        Ap = matvec(p)
        pap = np.einsum("ij,ij->j", p, Ap)
        if np.any(pap <= 0) or np.any(rz <= 0):  # lost to round-off: let the caller refactor
            return x, maxiter
        a = rz / pap
        x += a * p
        r -= a * Ap
        z = solve(r)
        rz_new = np.einsum("ij,ij->j", r, z)
        p = z + (rz_new / np.maximum(rz, 1e-300)) * p
        rz = rz_new
    return x, maxiter


def _tet_bad(X0: _F, X: _F, tets: NDArray[np.int64], options: RegisterOptions) -> NDArray[np.bool_]:
    D0 = _tet_matrices(X0, tets)
    F = _tet_matrices(X, tets) @ np.linalg.inv(D0)
    ratio = np.linalg.det(F)
    sv = np.linalg.svd(F, compute_uv=False)
    stretch = np.maximum(sv[:, 0], 1.0 / np.maximum(sv[:, 2], 1e-12))
    return (ratio < options.min_volume_ratio) | (stretch > options.max_stretch)


def fit_nonrigid(mesh: Mesh, X0: _F, surfaces: dict, targets: list[Target],
                 options: RegisterOptions) -> tuple[_F, dict]:
    """Smooth displacement of every node from ``X0`` (n, 3) toward the contours.

    Each iteration turns every pair into the smallest displacement of its surface point
    that closes its in-plane distance (``δ = n r |P n|``, along the surface normal) and
    solves ``min Σ ω s² |u_p - δ|² + α E_bend(U) + γ E_membrane(U) + β Σ V_i |U_i|²`` for
    the total displacement ``U``: the point-to-plane fit with its tangential part held
    still, which keeps the three coordinates apart (one scalar system, three right-hand
    sides) and lets the surfaces slide only as the correspondences move. It is solved by
    conjugate gradients preconditioned with a factorization that is renewed only when
    they are slow.

    Where a step would shrink a tetrahedron below ``min_volume_ratio`` or stretch it
    beyond ``max_stretch`` (relative to ``X0``), the regularization of its nodes and
    their neighbours is stiffened tenfold and the step solved again (at most four
    times, then the step is halved): the rest of the mesh keeps fitting while the
    offending region (typically a thin apex pulled by a grazing apical slice) holds.

    Returns
    -------
    ndarray of shape (n, 3), dict
        Node positions and ``{"iterations", "halvings", "stiffened_nodes", "inverted",
        "min_volume_ratio", "max_stretch", ...}`` of the accepted result relative to ``X0``.
    """
    n = len(X0)
    tets = np.asarray(mesh.cells, np.int64)
    quality = tet_quality(X0, X0, tets)
    if options.nonrigid_iterations == 0:
        return X0.copy(), {"iterations": 0, "halvings": 0, "stiffened_nodes": 0, "factorizations": 0, **quality}
    reg = _Regularizer(X0, tets)
    V = reg.V
    kappa = np.ones(n)
    bend, memb = reg.bending(kappa), reg.membrane(kappa)
    U = np.zeros((n, 3))
    halvings = factorizations = 0
    done = 0
    lu = None
    for it in range(options.nonrigid_iterations):
        X = X0 + U
        pairs = build_pairs(X, surfaces, targets, symmetric_weight=options.symmetric_weight)
        if len(pairs) == 0:
            break
        w = pairs.omega * huber(pairs.r0, options.huber_mm) * pairs.scale**2
        delta_p = pairs.normal * (pairs.r0 / pairs.scale)[:, None]  # wanted displacement of each point
        rows = np.repeat(pairs.nodes, 4, axis=1).ravel()
        cols = np.tile(pairs.nodes, (1, 4)).ravel()
        vals = (w[:, None, None] * pairs.w[:, :, None] * pairs.w[:, None, :]).ravel()
        A_d = coo_matrix((vals, (rows, cols)), shape=(n, n)).tocsr()
        b = np.zeros((n, 3))
        for k in range(4):
            np.add.at(b, pairs.nodes[:, k], (w * pairs.w[:, k])[:, None] * delta_p)
        density = float(pairs.omega.sum()) / float(V.sum())
        alpha = options.smoothness * options.smoothing_length_mm**4 * density * max(1.0, 8.0 * 0.5**it)
        gamma = options.membrane * options.smoothing_length_mm**2 * density
        beta = 1e-3 * density
        accepted = False
        for attempt in range(5):
            regm = (alpha * bend + gamma * memb + diags(beta * V)).tocsr()
            H = (A_d + regm).tocsr()
            rhs = b - regm @ U
            if lu is None or attempt > 0:  # no factorization yet, or the stiffening changed the matrix
                lu = splu(H.tocsc(), permc_spec="MMD_ATA")
                factorizations += 1
            step, k_cg = _pcg(lambda x: H @ x, lu.solve, rhs, np.zeros((n, 3)))
            if k_cg >= 30:  # the factorization is stale: renew it
                lu = splu(H.tocsc(), permc_spec="MMD_ATA")
                factorizations += 1
                step, _ = _pcg(lambda x: H @ x, lu.solve, rhs, step)
            bad = _tet_bad(X0, X0 + U + step, tets, options)
            if not bad.any():
                accepted = True
                break
            if attempt == 4:
                break
            hot = np.zeros(n, bool)
            hot[tets[bad].ravel()] = True
            hot[reg.e[hot[reg.e[:, 0]], 1]] = True
            hot[reg.e[hot[reg.e[:, 1]], 0]] = True
            kappa[hot] = np.minimum(kappa[hot] * 10.0, 1e4)
            bend, memb = reg.bending(kappa), reg.membrane(kappa)
        if not accepted:
            for _ in range(6):
                step *= 0.5
                halvings += 1
                if not _tet_bad(X0, X0 + U + step, tets, options).any():
                    accepted = True
                    break
        if not accepted:
            break
        U = U + step
        done = it + 1
        if np.sqrt(np.mean(step**2)) < 0.005:
            break
    quality = tet_quality(X0, X0 + U, tets)
    return X0 + U, {"iterations": done, "halvings": halvings, "stiffened_nodes": int((kappa > 1).sum()),
                    "factorizations": factorizations, **quality}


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
    X, nr_info = fit_nonrigid(mesh, X_sim, surfaces, targets, options)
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
                   nonrigid_max_stretch=nr_info["max_stretch"], stiffened_nodes=nr_info["stiffened_nodes"])
    t4 = time.perf_counter()
    return FitResult(mesh=adapted, frame=frame, similarity=sim, residuals=residuals, quality=quality, generic=mesh,
                     seconds={"frame": t1 - t0, "similarity": t2 - t1, "nonrigid": t3 - t2, "report": t4 - t3},
                     iterations={"similarity": sim_info["iterations"], "nonrigid": nr_info["iterations"],
                                 "halvings": nr_info["halvings"], "factorizations": nr_info["factorizations"],
                                 "initial_scale": sim_info["scale0"]})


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
    InputError
        If even the last fraction diverges.
    """
    from heartsteer.errors import DivergenceError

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
            here = f"{fraction:g} of the warp" + (f", halved around nodes {centres}" if centres else "")
            node = int(exc.node)
            local_step = k < local_tries and 0 <= node < n
            if local_step:
                d = np.linalg.norm(rest - rest[node], axis=1)
                local *= 1.0 - 0.5 * np.where(d < local_radius_mm, 0.5 * (1.0 + np.cos(np.pi * d / local_radius_mm)), 0.0)
                centres.append(node)
                k += 1
            else:
                k = max(k + 1, local_tries + 1)      # on to the global fractions
            if k >= len(plan):
                tried = ", ".join(f"{f:g}" for f in [1.0] + [f for f in fractions if f < 1.0])
                raise InputError(f"the pilot diverged on every adapted mesh tried (warp fractions {tried}"
                                 f"{', after local back-offs' if centres else ''}): {exc}") from None
            if on_retry is not None:
                following = (f"{plan[k]:g} of the warp" + (f", halved around nodes {centres}" if centres else ""))
                on_retry(here, exc, following)
    raise InputError("first_stable: no warp fraction to try")  # pragma: no cover (plan is never empty)
