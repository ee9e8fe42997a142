"""A generic biventricular heart: layered tetrahedral walls extruded from surface meshes.

Construction (generic frame, ARCHITECTURE §3: epicardial apex at the origin, long axis
+z toward a flat base plane at ``z = length``, RV on +x):

* The LV wall is a truncated prolate-spheroidal shell: ``layers`` confocal spheroids
  (surfaces of constant transmural coordinate λ) from the endocardium (semi-axes
  ``lv_radius``, ``lv_semi_axis``) to the epicardium (short semi-axis
  ``lv_radius + lv_wall``), cut by the base plane. A node sits at (λ, μ, θ), θ the
  angle about the axis and μ the polar angle from the apex; each layer's μ runs to
  that layer's base circle in the same proportions. Lines of constant (μ, θ) cross the
  confocal layers at right angles, so every layer has the same surface mesh and the
  transmural edges follow the wall normal; the wall is thinnest at the apex.
* That surface mesh is a triangulation of the (μ, θ) cap with near-equilateral
  triangles of side ``h`` on the mid-wall: rings evenly spaced in mid-wall arc length
  (the last one, under the held base ring, 1.5 times as far), each with as many nodes
  as its circumference holds (5-6 on the first ring around the apex node, more on
  every ring out), consecutive rings zipped together by (about) the shorter diagonal.
  There is no pole singularity (the apex node is an ordinary vertex with a fan of 5-6
  triangles in every layer) and no column-halving transition. From the RV apex ring
  up, every ring has a node on each RV insertion line (θ = ±rv_arc / 2).
* The RV free wall is a second, thinner layered shell (``rv_layers`` node layers, 2 by
  default for the 4.5 mm wall: one element across, about as thick as it is wide)
  over the septal patch ``|θ| <= rv_arc / 2`` above the RV apex ring. Its inner
  surface (the RV endocardium) is the LV epicardium pushed out along its normal
  (turned horizontal toward the base, so that the RV base lies in the base plane) by
  the cavity depth, which falls to zero on the patch boundary (the insertion lines and
  the RV apex ring); there the RV endocardial nodes *are* the LV epicardial nodes and
  the RV cavity, a crescent, closes on the LV epicardium (the septum is the LV wall
  between the cavities). The outer layers lie ``rv_wall`` further out along the same
  normal everywhere, boundary included: the free wall does not taper to nothing. The
  RV has its own triangulation: its rows are the LV rings (so that its boundary nodes
  are LV epicardial nodes), each with as many nodes as its own length holds (the RV
  rows are up to twice as long as the septal arc under them).
* The junction: outside the patch the outer RV layers come down onto the LV epicardium
  over a band about three RV walls wide, in whole cells (the wall is
  ``rv_wall * sqrt(1 - k / n)`` thick ``k`` of ``n`` edges out from the boundary), so
  that the free wall is joined to the LV free wall and the LV apex over a width of
  several wall thicknesses at any resolution instead of being hinged on one line of
  nodes. (Hinged, the unpressurized free wall, which shortens along its arch during
  systole, peeled off the LV at the pointed ends of the crescent and inverted the
  cells there.)
* Every prism (a surface triangle between two layers; junction prisms have collapsed
  vertical edges) is cut into tetrahedra by the rule of the first-ranked node on each
  quadrilateral face (Dompierre et al. 1999), which is conforming between any
  neighbours; tetrahedra that lost a node to a collapse are dropped. Nodes are ranked
  so that across the RV wall every diagonal runs from an outer node to the inner node
  one step further from the patch boundary: where the free wall leaves the LV at an
  acute angle that is the shorter diagonal, and the other one makes slivers that
  invert as the crescent's ends open in systole.

Everything is vectorized per ring: even 100 000 nodes, springs included, take only seconds.
"""

from __future__ import annotations

from itertools import permutations

import numpy as np
from numpy.typing import NDArray

from heartsteer.errors import InputError
from heartsteer.mesh._mesh import Mesh, NodeLabel
from heartsteer.mesh.quality import signed_volumes
from heartsteer.mesh.springs import springs_from_cells

#: Edge length of the surface meshes (LV mid-wall, RV rows) at resolution 1, mm: about
#: 3372 nodes with 4 LV and 2 RV layers. It scales as resolution ** -1/2.
_SPACING = 5.4

#: Ring spacing over in-ring node spacing: sqrt(3)/2 makes equilateral triangles.
_RING_RATIO = 0.9

#: The interval between the base ring and the ring below it, relative to the others: the
#: base ring is held, and a longer last interval keeps the cells under it from being
#: flattened when the wall below thickens (and gives the base nodes more mass).
_BASE_INTERVAL = 1.5

#: Width of the band over which the RV free wall comes down onto the LV epicardium
#: outside its insertion lines, in RV wall thicknesses (rounded to whole cells, at least
#: one), and the exponent of the wall thickness over it: ``(1 - k / n) ** exponent``.
#: The square root keeps the last cells, where the wall ends, from being slivers.
_JUNCTION = 3.0
_JUNCTION_PROFILE = 0.5

#: Exponents of the RV cavity depth: it rises as (distance from the apex ring)**_DEPTH_UP
#: and from the insertion lines as **_DEPTH_ACROSS (a crescent with pointed ends).
_DEPTH_UP = 1.0
_DEPTH_ACROSS = 1.0


def generic_heart(
    *,
    resolution: float = 1.0,
    layers: int = 4,
    rv_layers: int | None = None,
    length: float = 90.0,
    lv_radius: float = 26.0,
    lv_semi_axis: float = 58.0,
    lv_wall: float = 10.0,
    rv_depth: float = 32.0,
    rv_wall: float = 4.5,
    rv_arc_deg: float = 150.0,
    rv_arc_apex_deg: float | None = None,
    rv_apex_fraction: float = 0.2,
    helix_endo_deg: float = 60.0,
    helix_epi_deg: float = -60.0,
) -> Mesh:
    """A generic adult biventricular heart at end-diastole, as layered tetrahedra.

    Parameters
    ----------
    resolution : float, default 1.0
        Node density: about ``3372 * resolution`` nodes (the number of nodes per layer
        scales with it; the layer counts stay as given). 30 gives about 100 000 nodes.
        The geometry does not depend on it, only its sampling.
    layers : int, default 4
        Node layers through the LV wall, from endocardium (0) to epicardium.
    rv_layers : int, optional
        Node layers through the RV free wall (at least 2). By default the RV wall gets
        the LV's layer spacing: ``1 + round((layers - 1) * rv_wall / lv_wall)``, at
        least 2 (2 for the defaults). RV nodes take the LV layer index nearest to
        their place across the wall, so the RV endocardium is layer 0 and the RV
        epicardium layer ``layers - 1`` like the LV's.
    length : float, mm, default 90.0
        Epicardial apex (z = 0) to base plane (z = length).
    lv_radius, lv_semi_axis : float, mm, default 26.0 and 58.0
        Short (equatorial) and long semi-axes of the LV endocardial spheroid
        (``lv_semi_axis > lv_radius``); they fix the focal length of the family.
    lv_wall : float, mm, default 10.0
        LV wall thickness at the equator (the epicardial short semi-axis is
        ``lv_radius + lv_wall``). The apical wall follows from confocality:
        ``sqrt(f² + (lv_radius + lv_wall)²) - lv_semi_axis`` (5 mm by default).
    rv_depth : float, mm, default 32.0
        Largest width of the RV cavity (septum to free wall, in the middle of the base).
    rv_wall : float, mm, default 4.5
        RV free-wall thickness, measured along the LV epicardial normal (turned
        horizontal toward the base).
    rv_arc_deg : float, degrees, default 150.0
        Angle about the long axis between the anterior (+y) and posterior (-y) RV
        insertion lines at the base, centred on +x.
    rv_arc_apex_deg : float, degrees, optional
        The same angle on the RV apex ring; in between it varies linearly with the
        height above that ring. Real RVs narrow toward their apex (the real study's
        insertion lines close markedly from its most basal short-axis slice to its most
        apical). Default: ``rv_arc_deg`` (insertion lines along meridians).
    rv_apex_fraction : float, default 0.2
        Height of the RV apex as a fraction of the LV mid-wall meridian length from
        the apex to the base.
    helix_endo_deg, helix_epi_deg : float, degrees, default +60 and -60
        Fibre helix angle at the endocardium and the epicardium, varying linearly
        across the wall in between. The angle is measured from the circumferential
        direction (counter-clockwise seen from the base, i.e. increasing θ about +z)
        toward the longitudinal direction (toward the base): ``f = cos(α) c + sin(α) l``.

    Returns
    -------
    Mesh
        Tetrahedra (positively oriented), springs from :func:`springs_from_cells` with
        the layers and wall normals; ``node_labels`` (:class:`NodeLabel`: 1 LV
        endocardium, 2 RV endocardium (free-wall inner surface and the septal LV
        epicardium inside the RV insertion lines), 3 epicardium (including the RV
        insertion lines and the RV apex ring, where the RV cavity closes), 4 the basal
        plane (overrides the others), 0 interior (also the LV epicardial nodes under
        the RV junction)); ``layer`` (0 at each endocardium, ``layers - 1`` at the
        epicardium); ``fibres`` and ``transmural`` (unit, per node); ``anchors`` = the
        base nodes; name ``"heart"``.

    Notes
    -----
    The defaults give an adult-sized heart (``tests/unit/mesh/test_heart.py`` checks its
    cavity volumes, its LV short-axis cavity radius and wall at mid-ventricle (z = 45) and
    its RV free wall against adult ranges). Edges within the walls are nearly
    uniform, the same in the RV as in the LV, and shorter across the walls (shortest at
    the apex, where the wall is thinnest). Tetrahedron quality (``6 sqrt(2) V / l_rms³``,
    1 for a regular one) is well above zero everywhere, the RV's no worse than the LV's.
    Lumped node masses spread little: the lightest are the anchored base rim and the thin
    apex, the heaviest lie under the RV junction, where three walls meet.
    """
    if rv_arc_apex_deg is None:
        rv_arc_apex_deg = rv_arc_deg
    _check(resolution=resolution, layers=layers, length=length, lv_radius=lv_radius,
           lv_semi_axis=lv_semi_axis, lv_wall=lv_wall, rv_depth=rv_depth,
           rv_wall=rv_wall, rv_arc_deg=rv_arc_deg, rv_apex_fraction=rv_apex_fraction,
           rv_arc_apex_deg=rv_arc_apex_deg)
    L = int(layers)
    if rv_layers is None:
        L_rv = max(2, min(L, 1 + int(round((L - 1) * rv_wall / lv_wall))))
    else:
        if int(rv_layers) != rv_layers or rv_layers < 2:
            raise InputError(f"generic_heart: rv_layers must be an integer >= 2, got {rv_layers!r}")
        L_rv = int(rv_layers)
    h = _SPACING / np.sqrt(float(resolution))
    f_rv = float(rv_apex_fraction)
    insertion = _InsertionArc(np.deg2rad(rv_arc_deg) / 2, np.deg2rad(rv_arc_apex_deg) / 2, f_rv)

    # ---------------------------------------------------------------- LV geometry
    t = np.linspace(0.0, 1.0, L)  # transmural fraction of each LV layer
    focal = np.sqrt(lv_semi_axis**2 - lv_radius**2)
    a = lv_radius + lv_wall * t  # equal layer spacing at the equator
    c = np.hypot(focal, a)  # confocal: c² - a² = focal²
    z_centre = c[-1]  # epicardial apex at the origin
    mu_base = np.arccos((z_centre - length) / c)
    mid_a = lv_radius + lv_wall / 2
    mid_c = np.hypot(focal, mid_a)
    meridian = _Meridian(mid_a, mid_c, z_centre, length)
    epi = _Spheroid(a[-1], c[-1], z_centre, mu_base[-1], length)

    # ---------------------------------------------------------------- rings
    n_ring = max(6, int(round(meridian.length / (_RING_RATIO * h))))
    i_rv = int(np.clip(round(f_rv * n_ring), 1, n_ring - 2))
    # mid-wall arc-length fraction of each ring, the RV apex exactly on ring i_rv and the
    # last interval _BASE_INTERVAL times the others
    above = np.r_[0.0, np.cumsum(np.r_[np.ones(n_ring - i_rv - 1), _BASE_INTERVAL])]
    s = np.concatenate([
        np.linspace(0.0, f_rv, i_rv + 1),
        f_rv + (1.0 - f_rv) * above[1:] / above[-1],
    ])
    s[-1] = 1.0
    fraction = meridian.fraction(s)  # of each layer's base angle
    half = insertion(s)  # half the angle between the RV insertion lines on each ring (rings >= i_rv)
    rho = mid_a * np.sin(fraction * meridian.mu_base)  # mid-wall ring radius
    ring_theta: list[NDArray[np.float64]] = [np.zeros(1)]
    n_sept = np.zeros(n_ring + 1, np.int64)  # septal-arc intervals of rings >= i_rv
    for r in range(1, n_ring + 1):
        if r < i_rv:
            n = max(5, int(round(2 * np.pi * rho[r] / h)))
            ring_theta.append((np.arange(n) + 0.5 * (r % 2)) * (2 * np.pi / n))
        else:
            half_arc = half[r]
            ns = max(2, int(round(2 * half_arc * rho[r] / h)))
            nf = max(2, int(round((2 * np.pi - 2 * half_arc) * rho[r] / h)))
            n_sept[r] = ns
            ring_theta.append(np.concatenate([
                np.linspace(-half_arc, half_arc, ns + 1),
                np.linspace(half_arc, 2 * np.pi - half_arc, nf + 1)[1:-1],
            ]))
    size = np.array([len(th) for th in ring_theta])
    first = np.r_[0, np.cumsum(size)]  # surface id of each ring's first node
    n_surf = int(first[-1])
    surf_ring = np.repeat(np.arange(n_ring + 1), size)
    surf_theta = np.concatenate(ring_theta)

    # surface triangles; `septal` marks those of the septal patch (under the RV cavity)
    tris, septal = [], []
    for r in range(n_ring):
        lo = first[r] + np.arange(size[r])
        up = first[r + 1] + np.arange(size[r + 1])
        if r < i_rv:
            tri = _periodic_strip(lo, ring_theta[r], up, ring_theta[r + 1])
            tris.append(tri)
            septal.append(np.zeros(len(tri), bool))
            continue
        ls, us = n_sept[r], n_sept[r + 1]
        # septal arc (zipped by angle, so where the insertion lines lean each quad is cut
        # along its shorter diagonal); from the RV apex ring (all boundary) no triangle may
        # have only boundary nodes, or the RV cavity would get a hole
        tri = _strip(lo[: ls + 1], ring_theta[r][: ls + 1], up[: us + 1], ring_theta[r + 1][: us + 1],
                     force_ends=r == i_rv)
        tris.append(tri)
        septal.append(np.ones(len(tri), bool))
        th_lo = np.r_[ring_theta[r][ls:], 2 * np.pi - half[r]]
        th_up = np.r_[ring_theta[r + 1][us:], 2 * np.pi - half[r + 1]]
        tri = _strip(np.r_[lo[ls:], lo[0]], th_lo, np.r_[up[us:], up[0]], th_up)
        tris.append(tri)
        septal.append(np.zeros(len(tri), bool))
    lv_tri = np.concatenate(tris)
    lv_septal = np.concatenate(septal)
    keep = _proper(lv_tri)
    lv_tri, lv_septal = lv_tri[keep], lv_septal[keep]

    # ---------------------------------------------------------------- LV nodes
    mu = fraction[surf_ring][None, :] * mu_base[:, None]  # (layer, surface node)
    cos_t, sin_t = np.cos(surf_theta), np.sin(surf_theta)
    lv = np.empty((L, n_surf, 3))
    lv[..., 0] = a[:, None] * np.sin(mu) * cos_t
    lv[..., 1] = a[:, None] * np.sin(mu) * sin_t
    lv[..., 2] = z_centre - c[:, None] * np.cos(mu)
    lv[:, surf_ring == n_ring, 2] = length  # exactly on the base plane
    lv_normal = np.empty_like(lv)  # gradient of the spheroid's implicit function
    lv_normal[..., :2] = lv[..., :2] / (a**2)[:, None, None]
    lv_normal[..., 2] = (lv[..., 2] - z_centre) / (c**2)[:, None]
    lv_normal /= np.linalg.norm(lv_normal, axis=-1, keepdims=True)
    lv_circ = np.stack([-sin_t, cos_t, np.zeros_like(cos_t)], axis=-1)
    lv_circ[0] = (0.0, 1.0, 0.0)  # the apex has no circumferential direction
    lv_id = np.arange(L * n_surf).reshape(L, n_surf)
    n_lv = L * n_surf
    epi_id = lv_id[L - 1]

    # ---------------------------------------------------------------- RV surface
    rv = _RightVentricle(epi, meridian, f_rv, insertion, rv_depth, rv_wall, length)
    rows_u: list[NDArray[np.float64]] = []
    rows_p: list[NDArray[np.float64]] = []  # arc-length fraction along the row, for zipping
    rows_lv: list[NDArray[np.int64]] = []  # LV surface node of a boundary node, else -1
    for r in range(i_rv, n_ring + 1):
        ns = n_sept[r]
        dense = np.linspace(-1.0, 1.0, 257)
        x = rv.point(dense, s[r], 0.5)
        arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(x, axis=0), axis=1))]
        if r == i_rv:
            u = ring_theta[r][: ns + 1] / half[r]
            lv_nodes = first[r] + np.arange(ns + 1)
        else:
            m = max(2, int(round(arc[-1] / h)))
            u = np.interp(np.linspace(0.0, arc[-1], m + 1), arc, dense)
            lv_nodes = np.full(m + 1, -1, np.int64)
            lv_nodes[[0, -1]] = first[r] + np.array([0, ns])
        u[[0, -1]] = (-1.0, 1.0)
        rows_u.append(u)
        rows_p.append(np.interp(u, dense, arc) / arc[-1])
        rows_lv.append(lv_nodes)
    row_size = np.array([len(u) for u in rows_u])
    row_first = np.r_[0, np.cumsum(row_size)]
    n_rv_surf = int(row_first[-1])
    rv_s = np.repeat(s[i_rv:], row_size)
    rv_u = np.concatenate(rows_u)
    rv_lv = np.concatenate(rows_lv)  # LV surface node under each boundary node, else -1
    boundary = rv_lv >= 0
    rv_tri = np.concatenate([
        _strip(row_first[j] + np.arange(row_size[j]), rows_p[j],
               row_first[j + 1] + np.arange(row_size[j + 1]), rows_p[j + 1], force_ends=j == 0)
        for j in range(len(rows_u) - 1)
    ])
    rv_tri = rv_tri[_proper(rv_tri)]

    # ---------------------------------------------------------------- RV nodes
    tau = np.linspace(0.0, 1.0, L_rv)  # transmural fraction of each RV layer
    rv_id = np.empty((L_rv, n_rv_surf), np.int64)
    rv_id[0, boundary] = epi_id[rv_lv[boundary]]  # the RV endocardium closes on the LV epicardium
    new = np.ones((L_rv, n_rv_surf), bool)
    new[0, boundary] = False
    rv_id[new] = n_lv + np.arange(int(new.sum()))
    n_rv = int(new.sum())
    rv_points = np.stack([rv.point(rv_u, rv_s, tk) for tk in tau])
    rv_points[0, boundary] = lv[L - 1, rv_lv[boundary]]
    rv_points[:, rv_s == 1.0, 2] = length
    rv_normal, rv_circ = rv.frame(rv_u, rv_s, tau)
    # on the boundary the wall is crossed along the turned LV normal, as in the junction
    rv_normal[:, boundary] = _turn_horizontal(lv_normal[L - 1, rv_lv[boundary]], (rv_s[boundary] - f_rv) / (1.0 - f_rv))

    # ---------------------------------------------------------------- junction
    # The outer RV layers come down onto the LV epicardium over a band outside the patch,
    # about _JUNCTION RV walls wide, in whole cells: k_band steps (in edges of the LV
    # epicardial mesh) from the patch boundary. The free wall is so joined to the LV
    # over several wall thicknesses at any resolution, not hinged on one line of nodes.
    k_band = max(1, int(round(_JUNCTION * rv_wall / h)))
    on_boundary = np.zeros(n_surf, bool)
    on_boundary[rv_lv[boundary]] = True
    outside_tri = lv_tri[~lv_septal]
    step = np.where(on_boundary, 0, np.iinfo(np.int64).max)
    e = np.concatenate([outside_tri[:, [0, 1]], outside_tri[:, [1, 2]], outside_tri[:, [2, 0]]])
    e = np.concatenate([e, e[:, ::-1]])
    for g in range(1, k_band):
        reached = e[step[e[:, 0]] == g - 1, 1]
        step[reached[step[reached] > g]] = g
    band = np.flatnonzero((step >= 1) & (step < k_band))  # LV epicardial nodes under the band
    band_v = (s[surf_ring[band]] - f_rv) / (1.0 - f_rv)
    band_out = _turn_horizontal(lv_normal[L - 1, band], band_v)
    band_height = rv_wall * (1.0 - step[band] / k_band) ** _JUNCTION_PROFILE
    band_id = n_lv + n_rv + np.arange((L_rv - 1) * len(band)).reshape(L_rv - 1, len(band))
    band_points = lv[L - 1, band][None] + (tau[1:, None] * band_height[None])[..., None] * band_out[None]
    band_points[:, surf_ring[band] == n_ring, 2] = length
    n_nodes = n_lv + n_rv + band_id.size

    # ---------------------------------------------------------------- node arrays
    points = np.empty((n_nodes, 3))
    points[lv_id.ravel()] = lv.reshape(-1, 3)
    points[rv_id[new]] = rv_points[new]
    points[band_id.ravel()] = band_points.reshape(-1, 3)
    layer = np.empty(n_nodes, np.int16)
    layer[lv_id.ravel()] = np.repeat(np.arange(L), n_surf)
    rv_layer = np.rint(tau * (L - 1)).astype(np.int16)
    layer[rv_id[new]] = np.broadcast_to(rv_layer[:, None], new.shape)[new]
    layer[band_id] = rv_layer[1:, None]
    across = np.empty(n_nodes)  # transmural fraction, for the helix angle
    across[lv_id.ravel()] = np.repeat(t, n_surf)
    across[rv_id[new]] = np.broadcast_to(tau[:, None], new.shape)[new]
    across[band_id] = tau[1:, None]
    normal = np.empty((n_nodes, 3))
    normal[lv_id.ravel()] = lv_normal.reshape(-1, 3)
    normal[rv_id[new]] = rv_normal[new]
    normal[band_id] = lv_normal[L - 1, band][None]
    circumferential = np.empty((n_nodes, 3))
    circumferential[lv_id.ravel()] = np.broadcast_to(lv_circ, lv.shape).reshape(-1, 3)
    circumferential[rv_id[new]] = rv_circ[new]
    circumferential[band_id] = lv_circ[band][None]
    # make c exactly tangent, then l = n x c points toward the base
    circumferential -= np.einsum("ij,ij->i", circumferential, normal)[:, None] * normal
    circumferential /= np.linalg.norm(circumferential, axis=1, keepdims=True)
    longitudinal = np.cross(normal, circumferential)
    helix = np.deg2rad(helix_endo_deg + (helix_epi_deg - helix_endo_deg) * across)
    fibres = np.cos(helix)[:, None] * circumferential + np.sin(helix)[:, None] * longitudinal

    labels = np.zeros(n_nodes, np.int8)
    labels[lv_id[0]] = NodeLabel.LV_ENDO
    labels[epi_id] = NodeLabel.EPI
    in_patch = np.zeros(n_surf, bool)  # strictly inside the septal patch
    for r in range(i_rv + 1, n_ring + 1):
        in_patch[first[r] + 1 : first[r] + n_sept[r]] = True
    labels[epi_id[in_patch]] = NodeLabel.RV_ENDO  # septum facing the RV
    labels[rv_id[0, ~boundary]] = NodeLabel.RV_ENDO
    labels[rv_id[L_rv - 1]] = NodeLabel.EPI
    labels[epi_id[band]] = NodeLabel.INTERIOR  # covered by the junction
    labels[band_id[-1]] = NodeLabel.EPI
    on_base = np.flatnonzero(points[:, 2] == length)
    labels[on_base] = NodeLabel.BASE
    anchors = on_base.astype(np.int64)

    # ---------------------------------------------------------------- tetrahedra
    bottoms, tops = [], []
    for k in range(L - 1):  # LV wall
        bottoms.append(lv_id[k][lv_tri])
        tops.append(lv_id[k + 1][lv_tri])
    for k in range(L_rv - 1):  # RV free wall
        bottoms.append(rv_id[k][rv_tri])
        tops.append(rv_id[k + 1][rv_tri])
    # the junction: LV epicardial triangles outside the patch within the band, between
    # RV layers whose nodes beyond the band fall onto the LV epicardium
    ext = np.broadcast_to(epi_id, (L_rv, n_surf)).copy()
    ext[:, rv_lv[boundary]] = rv_id[:, boundary]
    ext[1:, band] = band_id
    junction = outside_tri[(step[outside_tri] < k_band).any(axis=1)]
    for k in range(L_rv - 1):
        bottoms.append(ext[k][junction])
        tops.append(ext[k + 1][junction])
    # Diagonals of the quadrilateral faces go through the node ranked first. Across the
    # RV wall the outer nodes come first, those nearest the patch boundary first of all:
    # the diagonals then run from an outer node to the inner node one step further from
    # the boundary, the shorter diagonal where the wall leaves the LV epicardium at an
    # acute angle (the first cells of the free wall would otherwise be cut into slivers).
    to_boundary = rv.to_boundary(rv_u, rv_s)
    first_ids = np.concatenate([rv_id[k][np.argsort(to_boundary, kind="stable")] for k in range(L_rv - 1, 0, -1)])
    rank = np.empty(n_nodes, np.int64)
    rest = np.setdiff1d(np.arange(n_nodes), first_ids)
    rank[np.r_[first_ids, rest]] = np.arange(n_nodes)
    tets = _prisms_to_tets(points, np.concatenate(bottoms), np.concatenate(tops), rank=rank)

    springs, kind = springs_from_cells(points, tets, layer=layer, normals=normal, name="heart")
    return Mesh(
        points=points,
        cells=tets,
        springs=springs,
        spring_kind=kind,
        node_labels=labels,
        anchors=anchors,
        fibres=fibres,
        transmural=normal,
        layer=layer,
        name="heart",
    )


def _check(**values: float) -> None:
    for key, value in values.items():
        if not np.isfinite(value) or value <= 0:
            raise InputError(f"generic_heart: {key} must be a positive number, got {value!r}")
    if int(values["layers"]) != values["layers"] or values["layers"] < 2:
        raise InputError(f"generic_heart: layers must be an integer >= 2, got {values['layers']!r}")
    if not values["rv_apex_fraction"] < 1:
        raise InputError(f"generic_heart: rv_apex_fraction must be below 1, got {values['rv_apex_fraction']}")
    for key in ("rv_arc_deg", "rv_arc_apex_deg"):
        if not values[key] < 300:
            raise InputError(f"generic_heart: {key} must be below 300, got {values[key]}")
    if not values["lv_semi_axis"] > values["lv_radius"]:
        raise InputError(
            f"generic_heart: lv_semi_axis ({values['lv_semi_axis']}) must exceed lv_radius "
            f"({values['lv_radius']}) for a prolate LV"
        )
    focal2 = values["lv_semi_axis"] ** 2 - values["lv_radius"] ** 2
    epi_c = np.sqrt(focal2 + (values["lv_radius"] + values["lv_wall"]) ** 2)
    top = epi_c + values["lv_semi_axis"]
    if not values["length"] < top:
        raise InputError(
            f"generic_heart: length {values['length']} mm must be below the top of the LV endocardial "
            f"spheroid ({top:.1f} mm)"
        )


# ----------------------------------------------------------------------------- geometry


class _Meridian:
    """Arc length along the meridian ``(a sin μ, z_centre - c cos μ)`` of a spheroid from
    its apex (μ = 0) to the plane ``z = z_base``."""

    def __init__(self, a: float, c: float, z_centre: float, z_base: float) -> None:
        self.mu_base = float(np.arccos(np.clip((z_centre - z_base) / c, -1.0, 1.0)))
        mu = np.linspace(0.0, self.mu_base, 4097)
        speed = np.hypot(a * np.cos(mu), c * np.sin(mu))
        self._arc = np.r_[0.0, np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(mu))]
        self._mu = mu
        self.length = float(self._arc[-1])

    def fraction(self, s: NDArray[np.float64]) -> NDArray[np.float64]:
        """Polar angle μ as a fraction of its value at the base plane, at each arc-length
        fraction ``s`` (0 apex, 1 base)."""
        return np.interp(np.asarray(s) * self.length, self._arc, self._mu) / self.mu_base


class _Spheroid:
    """Points and normals of a truncated spheroid (one LV layer) by (μ fraction, θ)."""

    def __init__(self, a: float, c: float, z_centre: float, mu_base: float, z_base: float) -> None:
        self.a, self.c, self.z_centre, self.mu_base, self.z_base = a, c, z_centre, mu_base, z_base

    def point(self, fraction: NDArray[np.float64], theta: NDArray[np.float64]) -> NDArray[np.float64]:
        mu = fraction * self.mu_base
        r = self.a * np.sin(mu)
        return np.stack([r * np.cos(theta), r * np.sin(theta), self.z_centre - self.c * np.cos(mu)], axis=-1)

    def normal(self, p: NDArray[np.float64]) -> NDArray[np.float64]:
        g = np.stack([p[..., 0] / self.a**2, p[..., 1] / self.a**2, (p[..., 2] - self.z_centre) / self.c**2], axis=-1)
        return g / np.linalg.norm(g, axis=-1, keepdims=True)


class _InsertionArc:
    """Half the angle between the RV insertion lines at LV mid-wall arc-length fraction
    ``s``: ``apex`` on the RV apex ring (``s = f_rv``), ``base`` at the base, linear in between."""

    def __init__(self, base: float, apex: float, f_rv: float) -> None:
        self.base, self.apex, self.f_rv = float(base), float(apex), float(f_rv)

    def __call__(self, s) -> NDArray[np.float64]:
        v = np.clip((np.asarray(s, float) - self.f_rv) / (1.0 - self.f_rv), 0.0, 1.0)
        return self.apex + (self.base - self.apex) * v


class _RightVentricle:
    """The RV free wall as a function of (u, s, τ): u from -1 (posterior insertion line,
    θ = -arc(s)) to 1 (anterior, θ = arc(s)), s the LV mid-wall arc-length fraction (the RV
    apex ring to the base) and τ from 0 (RV endocardium) to 1 (RV epicardium)."""

    def __init__(self, epi: _Spheroid, meridian: _Meridian, f_rv: float, arc: _InsertionArc,
                 depth: float, wall: float, length: float) -> None:
        self.epi, self.meridian = epi, meridian
        self.f_rv, self.arc, self.depth, self.wall, self.length = f_rv, arc, depth, wall, length

    def point(self, u, s, tau) -> NDArray[np.float64]:
        u, s = np.broadcast_arrays(np.asarray(u, float), np.asarray(s, float))
        foot = self.epi.point(self.meridian.fraction(s), u * self.arc(s))
        foot[..., 2] = np.where(s >= 1.0, self.length, foot[..., 2])
        v = (s - self.f_rv) / (1.0 - self.f_rv)  # 0 at the RV apex ring, 1 at the base
        out = _turn_horizontal(self.epi.normal(foot), v)
        up = np.clip(v * (2.0 - v), 0.0, None) ** _DEPTH_UP
        across = np.clip(1.0 - u**2, 0.0, None) ** _DEPTH_ACROSS
        height = self.depth * up * across + self.wall * np.asarray(tau, float)
        return foot + height[..., None] * out

    def to_boundary(self, u, s) -> NDArray[np.float64]:
        """About how far (mm, along the LV epicardium) (u, s) lies from the patch boundary."""
        ring = self.epi.a * np.sin(self.meridian.fraction(s) * self.epi.mu_base)
        return np.minimum((1.0 - np.abs(u)) * self.arc(s) * ring, (s - self.f_rv) * self.meridian.length)

    def frame(self, u, s, tau) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Unit outward normal and circumferential (increasing u) tangent of each RV layer
        at (u, s), shape (layer, node, 3)."""
        du, ds = 1e-4, 1e-4
        normals, tangents = [], []
        for tk in tau:
            u0, u1 = np.clip(u - du, -1, 1), np.clip(u + du, -1, 1)
            s0, s1 = np.clip(s - ds, self.f_rv, 1), np.clip(s + ds, self.f_rv, 1)
            along_u = self.point(u1, s, tk) - self.point(u0, s, tk)
            along_s = self.point(u, s1, tk) - self.point(u, s0, tk)
            n = np.cross(along_u, along_s)
            n /= np.linalg.norm(n, axis=-1, keepdims=True)
            flip = np.einsum("ij,ij->i", n, self.point(u, s, tk) - self.point(u, s, tk - 1.0)) < 0
            n[flip] *= -1
            normals.append(n)
            tangents.append(along_u / np.linalg.norm(along_u, axis=-1, keepdims=True))
        return np.stack(normals), np.stack(tangents)


def _turn_horizontal(normal: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """The LV epicardial normal turned horizontal over the upper half of the RV (``v`` from
    0 at the RV apex ring to 1 at the base), so that the RV base lies in the base plane."""
    level = np.clip(2.0 * np.asarray(v) - 1.0, 0.0, 1.0)
    out = np.array(normal, float)
    out[..., 2] *= 1.0 - level**3 * (10 - 15 * level + 6 * level**2)
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


# ----------------------------------------------------------------------------- topology


def _strip(lo: NDArray[np.int64], a: NDArray[np.float64], up: NDArray[np.int64], b: NDArray[np.float64],
           *, force_ends: bool = False) -> NDArray[np.int64]:
    """Triangles between two rows of nodes with increasing parameters ``a`` and ``b``
    (the rows start together and end together): each edge of either row gets the
    triangle toward the other row's node that its midpoint falls next to (the shorter
    diagonal when the rows are parallel). ``force_ends`` makes the first and last
    triangles use an upper edge, so that no triangle has three nodes of the lower row
    or of the rows' ends."""
    ma = 0.5 * (a[1:] + a[:-1])
    mb = 0.5 * (b[1:] + b[:-1])
    if force_ends and len(mb) >= 2:
        mb = mb.copy()
        mb[0], mb[-1] = -np.inf, np.inf
    key = np.r_[ma, mb]
    is_up = np.r_[np.zeros(len(ma), bool), np.ones(len(mb), bool)]
    order = np.lexsort((is_up, key))
    up_before = np.cumsum(is_up[order]) - is_up[order]  # upper edges before each position
    lo_before = np.cumsum(~is_up[order]) - (~is_up[order])
    tri = np.empty((len(order), 3), np.int64)
    lower = ~is_up[order]
    i = order[lower]
    tri[lower] = np.stack([lo[i], lo[i + 1], up[up_before[lower]]], axis=1)
    j = order[~lower] - len(ma)
    tri[~lower] = np.stack([lo[lo_before[~lower]], up[j + 1], up[j]], axis=1)
    return tri


def _periodic_strip(lo: NDArray[np.int64], a: NDArray[np.float64], up: NDArray[np.int64],
                    b: NDArray[np.float64]) -> NDArray[np.int64]:
    """Triangles between two closed rings of nodes at angles ``a`` and ``b`` (radians,
    increasing)."""
    rel = np.angle(np.exp(1j * (b - a[0])))  # upper angles relative to the first lower node
    j0 = int(np.argmin(np.abs(rel)))
    pa = np.r_[np.mod(a - a[0], 2 * np.pi), 2 * np.pi]
    pa[0] = 0.0
    ids_up = np.r_[up[j0:], up[:j0], up[j0]]
    pb = np.mod(np.r_[b[j0:], b[:j0]] - b[j0], 2 * np.pi)
    pb[0] = 0.0
    pb = rel[j0] + np.r_[pb, 2 * np.pi]
    return _strip(np.r_[lo, lo[0]], pa, ids_up, pb)


def _proper(tri: NDArray[np.int64]) -> NDArray[np.bool_]:
    s = np.sort(tri, axis=1)
    return (s[:, 1:] != s[:, :-1]).all(axis=1)


#: Prism corners 0, 1, 2 (bottom) and 3, 4, 5 (above them): the relabelling that brings
#: corner m to position 0 (a rotation of the triangles, then swapping bottom and top).
_ROTATE = np.array([
    [0, 1, 2, 3, 4, 5], [1, 2, 0, 4, 5, 3], [2, 0, 1, 5, 3, 4],
    [3, 5, 4, 0, 2, 1], [4, 3, 5, 1, 0, 2], [5, 4, 3, 2, 1, 0],
])
#: The three tetrahedra of a prism whose corner 0 has the smallest index, by the diagonal
#: of face (1, 2, 5, 4): 1-5 or 2-4 (Dompierre et al. 1999).
_SPLIT_15 = np.array([[0, 1, 2, 5], [0, 1, 5, 4], [0, 4, 5, 3]])
_SPLIT_24 = np.array([[0, 1, 2, 4], [0, 4, 2, 5], [0, 4, 5, 3]])


def _prisms_to_tets(points: NDArray[np.float64], bottom: NDArray[np.int64],
                    top: NDArray[np.int64], rank: NDArray[np.int64] | None = None) -> NDArray[np.int64]:
    """Positively oriented tetrahedra of prisms (bottom triangle, the nodes above it),
    by the smallest-index rule on every quadrilateral face, which makes neighbouring
    prisms conforming. A vertical edge may be collapsed (same node at the bottom and
    top): the tetrahedra that lose a node are dropped (a pyramid or one tetrahedron
    remains). Fails loudly if a tetrahedron comes out inverted or flat, which would be
    a generator bug."""
    corners = np.concatenate([bottom, top], axis=1)
    order = corners if rank is None else rank[corners]
    key = 2 * order + np.array([0, 0, 0, 1, 1, 1])  # a collapsed edge: the bottom node first
    perm = _ROTATE[np.argmin(key, axis=1)]
    p = np.take_along_axis(corners, perm, axis=1)
    k = np.take_along_axis(key, perm, axis=1)
    use_15 = np.minimum(k[:, 1], k[:, 5]) < np.minimum(k[:, 2], k[:, 4])
    local = np.where(use_15[:, None, None], _SPLIT_15[None], _SPLIT_24[None])  # (prism, 3, 4)
    tets = np.take_along_axis(p[:, None, :], local, axis=2).reshape(-1, 4)
    # expected orientation: the prism's handedness (bottom winding against the direction
    # to the top) times the orientation of the tetrahedron in a right prism
    q = points
    wind = np.cross(q[bottom[:, 1]] - q[bottom[:, 0]], q[bottom[:, 2]] - q[bottom[:, 0]])
    rise = q[top].mean(axis=1) - q[bottom].mean(axis=1)
    hand = np.sign(np.einsum("ij,ij->i", wind, rise))
    ref = _REFERENCE[np.take_along_axis(perm[:, None, :], local, axis=2).reshape(-1, 4) @ _BASE6]
    expected = np.repeat(hand, 3) * ref
    proper = _proper(tets)
    tets, expected = tets[proper], expected[proper]
    vol = signed_volumes(points, tets)
    bad = (vol * expected <= 1e-9 * np.abs(vol).mean()) | (expected == 0)
    if bad.any():  # pragma: no cover - guards the construction
        raise RuntimeError(
            f"generic_heart built {int(bad.sum())} inverted or flat tetrahedra "
            f"(first: {tets[bad][0].tolist()}, volume {vol[bad][0]:.3g} mm³)"
        )
    flip = vol < 0
    tets[flip] = tets[flip][:, [0, 1, 3, 2]]
    return tets


def _reference_signs() -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Orientation of every tetrahedron on the corners of a right prism, indexed by a
    base-6 code of its four corners."""
    corner = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1]], float)
    base = 6 ** np.arange(4)[::-1]
    codes = np.arange(6**4)
    digits = (codes[:, None] // base[None, :]) % 6
    p = corner[digits]
    vol = np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]))
    return np.sign(vol), base


_REFERENCE, _BASE6 = _reference_signs()


# ----------------------------------------------------------------------------- structured grids
# Not used by generic_heart any more; kept for layered test slabs (tests/unit/mesh/test_springs.py).

# The six Kuhn tetrahedra of a unit cube: the paths 000 -> 111 along the axes in every
# order, each with the parity of its axis order (the sign of its volume in grid space).
_KUHN: list[tuple[list[tuple[int, int, int]], int]] = []
for _perm in permutations(range(3)):
    _corner = [0, 0, 0]
    _path = [(0, 0, 0)]
    for _axis in _perm:
        _corner[_axis] = 1
        _path.append((_corner[0], _corner[1], _corner[2]))
    _parity = 1 if _perm in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1
    _KUHN.append((_path, _parity))

#: Grid axes (layer, ring, column) run along (wall normal, toward the base, increasing θ),
#: a left-handed frame: a tetrahedron positive in grid space is negative in space.
_GRID_HANDEDNESS = -1


def _kuhn(ids: NDArray[np.int64], *, periodic: bool) -> NDArray[np.int64]:
    """Positively oriented tetrahedra of the hexahedra of a (layer, ring, column) id grid,
    Kuhn-subdivided, without those that lost a node to merging; ``periodic`` closes
    the columns."""
    if periodic:
        ids = np.concatenate([ids, ids[:, :, :1]], axis=2)
    nk, ni, nj = (d - 1 for d in ids.shape)
    corner = {
        (dk, di, dj): ids[dk : dk + nk, di : di + ni, dj : dj + nj].ravel()
        for dk in (0, 1) for di in (0, 1) for dj in (0, 1)
    }
    parts = []
    for path, parity in _KUHN:
        order = path if parity * _GRID_HANDEDNESS > 0 else [path[0], path[1], path[3], path[2]]
        parts.append(np.stack([corner[p] for p in order], axis=1))
    tets = np.concatenate(parts)
    s = np.sort(tets, axis=1)
    return tets[(s[:, 1:] != s[:, :-1]).all(axis=1)]
