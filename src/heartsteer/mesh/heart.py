"""A generic biventricular heart: a layered tetrahedral wall built on structured grids.

Construction (generic frame, ARCHITECTURE §3: epicardial apex at the origin, long axis
+z toward a flat base plane at ``z = length``, RV on +x):

* The LV wall is a truncated prolate-spheroidal shell: ``layers`` confocal spheroids
  (surfaces of constant transmural coordinate λ) from the endocardium (semi-axes
  ``lv_radius``, ``lv_semi_axis``) to the epicardium (short semi-axis
  ``lv_radius + lv_wall``), cut by the base plane. Node (layer, ring, column) sits at
  (λ, μ, θ) with θ the angle about the axis and μ the polar angle from the apex: ring
  0 is the apex (one node per layer) and each layer's μ runs to that layer's base
  circle in the same proportions (rings evenly spaced in arc length on the mid-wall).
  Lines of constant (μ, θ) cross the confocal layers at right angles, so the grid's
  transmural edges follow the wall normal; the wall is thinnest at the apex. The rings
  nearest the apex keep only every 2nd, 4th, ... column so that their cells are about
  as wide as they are long instead of slivers around the pole.
* The RV free wall is a second layered shell over the +x side: the LV epicardial grid
  nodes of the septal arc ``|θ| <= rv_arc / 2`` and of the rings above the RV apex,
  pushed out along the LV epicardial normal (turned horizontal toward the base, so
  that the RV base lies in the base plane) by the cavity depth (layer 0, the RV
  endocardium) plus a fraction of the free-wall thickness (outer layers). Depth and
  thickness fall to zero on the boundary of that patch (the anterior and posterior
  insertion lines and the RV apex ring), where the RV nodes *are* the LV epicardial
  nodes: the RV cavity is a crescent that closes on the LV epicardium, and the
  septum is the LV wall between the cavities.
* Every grid hexahedron (between two layers, rings and columns) is cut into the six
  tetrahedra of the Kuhn (Freudenthal) subdivision, which is conforming on any
  structured grid; then merged nodes are substituted and tetrahedra that lost a node
  (around the LV apex, in its coarser rings and along the RV boundary) are dropped. What remains is a
  conforming mesh of positively oriented tetrahedra.

Everything is vectorized over the grid: 100 000 nodes, springs included, take about
two seconds.
"""

from __future__ import annotations

from itertools import permutations

import numpy as np
from numpy.typing import NDArray

from heartsteer.errors import InputError
from heartsteer.mesh._mesh import Mesh, NodeLabel
from heartsteer.mesh.springs import springs_from_cells

#: Grid of the default heart (resolution 1): columns around, rings apex to base.
_COLUMNS = 40
_RINGS = 17

#: Exponents of the RV profiles: the cavity depth rises as (distance from the apex
#: ring)**_DEPTH_UP and from the insertion lines as **_DEPTH_ACROSS (a crescent with
#: pointed ends); the free wall reaches its thickness quickly (**_WALL_EDGE).
_DEPTH_UP = 1.0
_DEPTH_ACROSS = 1.0
_WALL_EDGE = 0.25


def generic_heart(
    *,
    resolution: float = 1.0,
    layers: int = 4,
    length: float = 90.0,
    lv_radius: float = 26.0,
    lv_semi_axis: float = 58.0,
    lv_wall: float = 10.0,
    rv_depth: float = 32.0,
    rv_wall: float = 4.5,
    rv_arc_deg: float = 150.0,
    rv_apex_fraction: float = 0.2,
    helix_endo_deg: float = 60.0,
    helix_epi_deg: float = -60.0,
) -> Mesh:
    """A generic adult biventricular heart at end-diastole, as layered tetrahedra.

    Parameters
    ----------
    resolution : float, default 1.0
        Node density: about ``3400 * resolution`` nodes (the number of nodes per layer
        scales with it; ``layers`` stays as given). 30 gives about 100 000 nodes.
        The geometry does not depend on it, only its sampling.
    layers : int, default 4
        Node layers through each wall, from endocardium (0) to epicardium.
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
        RV free-wall thickness away from its edges.
    rv_arc_deg : float, degrees, default 150.0
        Angle about the long axis between the anterior (+y) and posterior (-y) RV
        insertion lines, centred on +x.
    rv_apex_fraction : float, default 0.2
        Height of the RV apex as a fraction of the LV epicardial meridian length from
        the apex to the base.
    helix_endo_deg, helix_epi_deg : float, degrees, default +60 and -60
        Fibre helix angle at the endocardium and the epicardium, varying linearly with
        the layer in between. The angle is measured from the circumferential direction
        (counter-clockwise seen from the base, i.e. increasing θ about +z) toward the
        longitudinal direction (toward the base): ``f = cos(α) c + sin(α) l``.

    Returns
    -------
    Mesh
        Tetrahedra (positively oriented), springs from :func:`springs_from_cells` with
        the layers and wall normals; ``node_labels`` (:class:`NodeLabel`: 1 LV
        endocardium, 2 RV endocardium (free-wall inner surface and the septal LV
        epicardium inside the RV insertion lines), 3 epicardium (including the RV
        insertion lines), 4 the basal plane (overrides the others), 0 interior);
        ``layer`` (0 at each endocardium); ``fibres`` and ``transmural`` (unit, per
        node); ``anchors`` = the base nodes; name ``"heart"``.

    Notes
    -----
    The defaults give 3420 nodes, an LV cavity of 134 mL, an RV cavity of 141 mL, an LV
    short-axis cavity radius of 24.7 mm and wall of 9.7 mm at mid-ventricle (z = 45),
    an apical wall of 5.1 mm, an RV free wall of 4.1-4.5 mm and 189 g of myocardium.
    The RV free wall thins to nothing at its insertion lines (it is hinged there on
    the LV epicardium) and at its apex ring, so its tetrahedra there are flat.
    """
    _check(resolution=resolution, layers=layers, length=length, lv_radius=lv_radius,
           lv_semi_axis=lv_semi_axis, lv_wall=lv_wall, rv_depth=rv_depth,
           rv_wall=rv_wall, rv_arc_deg=rv_arc_deg, rv_apex_fraction=rv_apex_fraction)
    L = int(layers)
    grow = np.sqrt(float(resolution))
    n_ring = max(6, int(round(_RINGS * grow)))
    half_arc = np.deg2rad(rv_arc_deg) / 2
    i_rv = int(np.clip(round(rv_apex_fraction * n_ring), 1, n_ring - 2))

    # ---------------------------------------------------------------- rings
    # fractions of meridian arc length, with the RV apex exactly on ring i_rv
    s = np.concatenate([
        np.linspace(0.0, rv_apex_fraction, i_rv + 1),
        np.linspace(rv_apex_fraction, 1.0, n_ring - i_rv + 1)[1:],
    ])
    t = np.linspace(0.0, 1.0, L)  # transmural fraction of each layer
    focal = np.sqrt(lv_semi_axis**2 - lv_radius**2)
    a = lv_radius + lv_wall * t  # equal layer spacing at the equator
    c = np.hypot(focal, a)  # confocal: c² - a² = focal²
    z_centre = c[-1]  # epicardial apex at the origin
    mu_base = np.arccos((z_centre - length) / c)
    mid_a, mid_c = lv_radius + lv_wall / 2, np.hypot(focal, lv_radius + lv_wall / 2)
    fraction = _meridian(mid_a, mid_c, z_centre, length, s)  # of each layer's base angle
    mu = fraction[None, :] * mu_base[:, None]  # (layer, ring)

    # ---------------------------------------------------------------- columns
    # Near the apex, rings are short: ring r keeps one node per 2**coarsen[r] columns
    # so that its cells are about as wide as they are long (a polar grid would make
    # slivers around the apex). Rings from the RV apex up keep every column.
    mid_mu = fraction * np.arccos((z_centre - length) / mid_c)
    mid = np.stack([mid_a * np.sin(mid_mu), -mid_c * np.cos(mid_mu)], axis=1)  # (radius, z)
    spacing = np.r_[np.inf, np.linalg.norm(np.diff(mid, axis=0), axis=1)]
    ideal = 2 * np.pi * mid[:, 0] / spacing  # columns for square cells on each ring
    wanted = max(12, int(round(_COLUMNS * grow)))
    coarsen = _coarsening(wanted, ideal, i_rv)
    step = 2 ** int(coarsen[1:].max())
    n_col = int(np.ceil(wanted / step)) * step
    coarsen = np.minimum(_coarsening(n_col, ideal, i_rv), int(np.log2(step)))
    n_arc = int(np.clip(round(n_col * rv_arc_deg / 360.0), 3, n_col - 3))
    # columns 0..n_arc span the septal arc exactly, the rest the free LV wall
    theta = np.concatenate([
        np.linspace(-half_arc, half_arc, n_arc + 1),
        np.linspace(half_arc, 2 * np.pi - half_arc, n_col - n_arc + 1)[1:-1],
    ])
    # real node of each (ring, column), and its angle: the mean over its columns
    group = np.empty((n_ring + 1, n_col), np.int64)
    ring_theta = np.empty((n_ring + 1, n_col))
    ring_size = np.empty(n_ring + 1, np.int64)
    for r in range(n_ring + 1):
        width = n_col if r == 0 else 2 ** int(coarsen[r])
        group[r] = np.arange(n_col) // width
        ring_theta[r] = np.repeat(theta.reshape(-1, width).mean(axis=1), width)
        ring_size[r] = n_col // width

    # ---------------------------------------------------------------- LV nodes
    sin_mu, cos_mu = np.sin(mu), np.cos(mu)
    cos_t, sin_t = np.cos(ring_theta), np.sin(ring_theta)  # (ring, column)
    lv = np.empty((L, n_ring + 1, n_col, 3))
    lv[..., 0] = (a[:, None] * sin_mu)[:, :, None] * cos_t[None]
    lv[..., 1] = (a[:, None] * sin_mu)[:, :, None] * sin_t[None]
    lv[..., 2] = (z_centre - c[:, None] * cos_mu)[:, :, None]
    lv[:, -1, :, 2] = length  # exactly on the base plane
    lv_normal = np.empty_like(lv)  # gradient of the spheroid's implicit function
    lv_normal[..., 0] = lv[..., 0] / (a**2)[:, None, None]
    lv_normal[..., 1] = lv[..., 1] / (a**2)[:, None, None]
    lv_normal[..., 2] = (lv[..., 2] - z_centre) / (c**2)[:, None, None]
    lv_normal /= np.linalg.norm(lv_normal, axis=-1, keepdims=True)
    circ = np.stack([-sin_t, cos_t, np.zeros_like(cos_t)], axis=-1)
    lv_circ = np.broadcast_to(circ[None], lv.shape).copy()
    lv_circ[:, 0] = (0.0, 1.0, 0.0)  # the apex has no circumferential direction

    # real ids: per layer, ring by ring (the apex is ring 0, a single node)
    offset = np.r_[0, np.cumsum(ring_size)]
    per_layer = int(offset[-1])
    lv_id = (np.arange(L)[:, None, None] * per_layer + (offset[:-1, None] + group)[None]).astype(np.int64)
    n_lv = L * per_layer
    cos_t, sin_t = np.cos(theta), np.sin(theta)  # the full column angles, for the RV

    # ---------------------------------------------------------------- RV nodes
    u = theta[: n_arc + 1] / half_arc  # -1 .. 1 across the septal arc
    v = (s[i_rv:] - rv_apex_fraction) / (1.0 - rv_apex_fraction)  # 0 at RV apex .. 1 at base
    # profiles across (u) and up (v) the RV: 0 on its boundary, 1 in the middle of the base
    across = 1.0 - u**2
    up = v * (2.0 - v)
    across[[0, -1]] = 0.0
    up[0] = 0.0
    depth = rv_depth * np.outer(up**_DEPTH_UP, across**_DEPTH_ACROSS)
    thick = rv_wall * np.outer(up, across) ** _WALL_EDGE
    height = depth[None] + thick[None] * t[:, None, None]  # (layer, RV ring, column)
    foot = lv[L - 1, i_rv:, : n_arc + 1]  # LV epicardial nodes under the RV
    # push along the epicardial normal, turned horizontal over the upper half of the RV
    level = np.clip(2.0 * v - 1.0, 0.0, 1.0)
    out = lv_normal[L - 1, i_rv:, : n_arc + 1].copy()
    out[..., 2] *= (1.0 - level**3 * (10 - 15 * level + 6 * level**2))[:, None]
    out /= np.linalg.norm(out, axis=-1, keepdims=True)
    rv = foot[None] + height[..., None] * out[None]
    rv_id = np.broadcast_to(lv_id[L - 1, i_rv:, : n_arc + 1], rv.shape[:3]).copy()
    inner = np.zeros(rv.shape[:3], bool)
    inner[:, 1:, 1:-1] = True
    rv_id[inner] = n_lv + np.arange(int(inner.sum()))
    n_nodes = n_lv + int(inner.sum())

    # ---------------------------------------------------------------- node arrays
    points = np.empty((n_nodes, 3))
    points[lv_id.ravel()] = lv.reshape(-1, 3)  # merged columns share one position
    points[rv_id[inner]] = rv[inner]

    layer = np.empty(n_nodes, np.int16)
    layer[lv_id.ravel()] = np.repeat(np.arange(L), (n_ring + 1) * n_col)  # id order: layer first
    layer[rv_id[inner]] = np.broadcast_to(np.arange(L)[:, None, None], rv.shape[:3])[inner]

    normal = np.empty((n_nodes, 3))
    normal[lv_id.ravel()] = lv_normal.reshape(-1, 3)
    rv_normal, rv_circ = _shell_frame(rv, out)
    normal[rv_id[inner]] = rv_normal[inner]
    circumferential = np.empty((n_nodes, 3))
    circumferential[lv_id.ravel()] = lv_circ.reshape(-1, 3)
    circumferential[rv_id[inner]] = rv_circ[inner]
    # make c exactly tangent, then l = n x c points toward the base
    circumferential -= np.einsum("ij,ij->i", circumferential, normal)[:, None] * normal
    circumferential /= np.linalg.norm(circumferential, axis=1, keepdims=True)
    longitudinal = np.cross(normal, circumferential)
    helix = np.deg2rad(helix_endo_deg + (helix_epi_deg - helix_endo_deg) * t)[layer]
    fibres = np.cos(helix)[:, None] * circumferential + np.sin(helix)[:, None] * longitudinal

    labels = np.zeros(n_nodes, np.int8)
    labels[lv_id[0].ravel()] = NodeLabel.LV_ENDO
    labels[lv_id[L - 1].ravel()] = NodeLabel.EPI
    labels[lv_id[L - 1, i_rv + 1:, 1:n_arc].ravel()] = NodeLabel.RV_ENDO  # septum facing the RV
    labels[rv_id[0][inner[0]]] = NodeLabel.RV_ENDO
    labels[rv_id[L - 1][inner[L - 1]]] = NodeLabel.EPI
    on_base = np.concatenate([lv_id[:, -1].ravel(), rv_id[:, -1][inner[:, -1]].ravel()])
    labels[on_base] = NodeLabel.BASE
    anchors = np.unique(on_base)

    # ---------------------------------------------------------------- tetrahedra
    tets = np.concatenate([_kuhn(lv_id, periodic=True), _kuhn(rv_id, periodic=False)])
    tets = _orient(points, tets)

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
    if not values["rv_arc_deg"] < 300:
        raise InputError(f"generic_heart: rv_arc_deg must be below 300, got {values['rv_arc_deg']}")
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


def _coarsening(n_col: int, ideal: NDArray[np.float64], i_rv: int) -> NDArray[np.int64]:
    """Per ring, log2 of the columns merged into one node (0 from the RV apex ring up)."""
    with np.errstate(divide="ignore"):
        level = np.floor(np.log2(n_col / np.maximum(ideal, 1e-12)))
    level = np.clip(level, 0, None).astype(np.int64)
    level[0] = 0
    level[i_rv:] = 0
    # never finer toward the apex than further out
    level[1:] = np.maximum.accumulate(level[1:][::-1])[::-1]
    return level


def _meridian(a: float, c: float, z_centre: float, z_base: float, s: NDArray[np.float64]) -> NDArray[np.float64]:
    """Polar angle μ, as a fraction of its value at the base plane ``z = z_base``, of each
    arc-length fraction ``s`` on the meridian ``(a sin μ, z_centre - c cos μ)`` of a
    spheroid, from its apex (μ = 0)."""
    mu_base = np.arccos(np.clip((z_centre - z_base) / c, -1.0, 1.0))
    mu = np.linspace(0.0, mu_base, 4097)
    speed = np.hypot(a * np.cos(mu), c * np.sin(mu))
    arc = np.r_[0.0, np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(mu))]
    return np.interp(s * arc[-1], arc, mu) / mu_base


def _shell_frame(
    grid: NDArray[np.float64], out: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Outward unit normal and circumferential tangent of a (layer, ring, column) grid."""
    along_ring = np.gradient(grid, axis=2)  # toward increasing θ
    along_meridian = np.gradient(grid, axis=1)  # toward the base
    normal = np.cross(along_ring, along_meridian)
    normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-300)
    flip = np.einsum("...j,...j->...", normal, np.broadcast_to(out, normal.shape)) < 0
    normal[flip] *= -1
    return normal, along_ring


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


def _orient(points: NDArray[np.float64], tets: NDArray[np.int64]) -> NDArray[np.int64]:
    """Fail loudly on an inverted or flat tetrahedron (that would be a generator bug)."""
    vol = _signed_volumes(points, tets)
    bad = vol <= 1e-9 * np.abs(vol).mean()
    if bad.any():  # pragma: no cover - guards the construction
        raise RuntimeError(
            f"generic_heart built {int(bad.sum())} inverted or flat tetrahedra "
            f"(first: {tets[bad][0].tolist()}, volume {vol[bad][0]:.3g} mm³)"
        )
    return tets


def _signed_volumes(points: NDArray[np.float64], tets: NDArray[np.int64]) -> NDArray[np.float64]:
    p = points[tets]
    return np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0])) / 6.0
