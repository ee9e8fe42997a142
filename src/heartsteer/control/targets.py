"""Targets of the controlled run: the pilot's motion, target sets, edits, windows.

* :class:`PilotMotion` holds the pilot trajectory and evaluates it at any step
  (:mod:`heartsteer.dynamics.motion`: cubic Hermite between stored samples, using the
  stored velocities; exact at the samples, so a pilot stored every step is used as is).
* :class:`TargetSet` is a flat, vectorized table of *paths*: one control node, a
  window of steps ``[start, end)``, a target position reached at the end of the
  window, a target set D (a ball of radius r_D, or for slice targets the in-plane
  cylinder of that radius around the target, given the plane normal), a weight.
* :func:`resolve_edits` turns the edits structure of ARCHITECTURE §8 (dragged
  targets and predefined poses, node ids or ``nearest_to``, ``target`` or
  ``offset``) into a :class:`TargetSet`; :func:`image_target_set` does it for the
  slice targets of registration.
* :func:`plan_windows` applies §8.6: windows in time order, a window that starts
  inside an earlier one has its start moved to that one's start, and they are
  computed together (a *group*).

Times are in s, positions in mm. Steps count from the pilot's first sample:
step ``k`` is at ``t0 + k * dt``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer.dynamics.motion import combine, interpolate, weights_at
from heartsteer.errors import InputError

_F = NDArray[np.float64]
_I = NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class PilotMotion:
    """The pilot trajectory, evaluated at integration steps.

    Parameters
    ----------
    time : ndarray of shape (T,), s
        Sample times, increasing; ``time[0]`` is the run start.
    positions, velocities : ndarray of shape (T, n, 3), mm and mm/s
    dt : float
        Integration step of the pilot, s (the controlled run uses the same).
    """

    time: _F
    positions: _F
    velocities: _F
    dt: float

    def __post_init__(self) -> None:
        t = np.asarray(self.time, float)
        if t.ndim != 1 or len(t) < 2 or not np.all(np.diff(t) > 0):
            raise InputError("pilot: time must hold at least two increasing samples")
        if self.positions.shape != (len(t), self.positions.shape[1], 3) or \
                self.velocities.shape != self.positions.shape:
            raise InputError(f"pilot: positions {self.positions.shape} and velocities "
                             f"{self.velocities.shape} do not match {len(t)} samples")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise InputError(f"pilot: dt must be > 0 s, got {self.dt}")

    @classmethod
    def from_trajectory(cls, traj) -> PilotMotion:
        """From a :class:`~heartsteer.dynamics.Trajectory` or an HDF5 ``TrajectoryFile``."""
        dt = getattr(traj, "dt", None)
        if dt is None:
            dt = float(traj.attrs["dt"])
        return cls(np.asarray(traj.time, float), np.asarray(traj.positions, float),
                   np.asarray(traj.velocities, float), float(dt))

    @property
    def t0(self) -> float:
        return float(self.time[0])

    @property
    def n_nodes(self) -> int:
        return self.positions.shape[1]

    @property
    def n_steps(self) -> int:
        """Steps of size dt that cover the pilot's time span."""
        return max(1, int(round((self.time[-1] - self.time[0]) / self.dt)))

    def step_of(self, t: ArrayLike) -> NDArray[np.int64]:
        return np.rint((np.asarray(t, float) - self.t0) / self.dt).astype(np.int64)

    def time_of(self, step: ArrayLike) -> _F:
        return self.t0 + np.asarray(step, float) * self.dt

    def sample_steps(self) -> NDArray[np.int64]:
        """Step index of every stored sample."""
        return self.step_of(self.time)

    def at_times(self, nodes: ArrayLike, times: ArrayLike) -> _F:
        """Positions of ``nodes`` at ``times``: array of shape (len(times), len(nodes), 3), mm.

        Cubic Hermite between the samples around each time (positions and
        velocities), exact at a sample. Times are clamped to the pilot's span.
        """
        return interpolate(self.time, self.positions, self.velocities, times, nodes, snap=1e-9 * self.dt)

    def hermite_at(self, step: int) -> tuple[int, tuple[float, float, float, float] | None]:
        """Where one integration step lies among the samples, as :meth:`at_times` puts it:
        ``(i, None)`` if it is sample i (to :meth:`at_times`' tolerance), else ``(i, (h00,
        h10, h01, h11))``, the Hermite weights of positions[i], velocities[i],
        positions[i + 1] and velocities[i + 1]. Plain floats, the same numbers."""
        times = self._times
        return weights_at(times, times[0] + float(step) * self.dt, snap=1e-9 * self.dt)

    @property
    def _times(self) -> list[float]:
        times = self.__dict__.get("_time_list")
        if times is None:
            times = [float(t) for t in self.time]
            object.__setattr__(self, "_time_list", times)
        return times

    def all_at_step(self, step: int) -> _F:
        """Every node's position at one integration step, (n, 3): :meth:`at_steps` for all
        nodes, to the bit, without its per-node copies."""
        i, weights = self.hermite_at(step)
        if weights is None:
            return self.positions[i]
        return combine(self.positions[i], self.velocities[i], self.positions[i + 1], self.velocities[i + 1], weights)

    def at_steps(self, nodes: ArrayLike, steps: ArrayLike) -> _F:
        """Positions of ``nodes`` at integration ``steps``, (len(steps), len(nodes), 3)."""
        return self.at_times(nodes, self.time_of(steps))


@dataclass(frozen=True, eq=False)
class TargetSet:
    """Control paths, one per (node, target); all arrays have length P.

    Attributes
    ----------
    node : ndarray of int64
        Control node of each path.
    start, end : ndarray of int64
        Window ``[start, end)`` in steps; the target is due at step ``end``.
    target : ndarray of shape (P, 3), mm
    normal : ndarray of shape (P, 3)
        Unit slice normal for in-plane (cylinder) targets; zeros for ball targets.
    radius : ndarray, mm
        r_D of each target set.
    weight : ndarray
        Multiplies β of the path's J (0: the target is reported but not steered to).
    frame, slice : ndarray of int64
        Image frame and slice of slice targets; -1 for edits.
    source : ndarray of int64
        Index of the edit (or table row) the path came from, for messages.
    """

    node: _I
    start: _I
    end: _I
    target: _F
    normal: _F
    radius: _F
    weight: _F
    frame: _I
    slice: _I
    source: _I

    def __len__(self) -> int:
        return len(self.node)

    @property
    def is_plane(self) -> NDArray[np.bool_]:
        return np.any(self.normal != 0, axis=1)

    def projectors(self) -> _F:
        """(P, 3, 3): I - n nᵀ for slice targets, I for ball targets."""
        return np.eye(3)[None] - self.normal[:, :, None] * self.normal[:, None, :]

    def errors(self, positions: ArrayLike) -> _F:
        """Distance of ``positions`` (P, 3) to each target, in-plane for slice targets, mm."""
        return target_error(positions, self.target, self.normal)

    def select(self, index: ArrayLike) -> TargetSet:
        idx = np.asarray(index)
        return TargetSet(**{f: getattr(self, f)[idx] for f in _FIELDS})

    def with_(self, **changes) -> TargetSet:
        return replace(self, **changes)

    @classmethod
    def concatenate(cls, sets: list[TargetSet]) -> TargetSet:
        if not sets:
            return empty_target_set()
        return cls(**{f: np.concatenate([getattr(s, f) for s in sets]) for f in _FIELDS})


_FIELDS = ("node", "start", "end", "target", "normal", "radius", "weight", "frame", "slice", "source")


def empty_target_set() -> TargetSet:
    z = np.zeros(0, np.int64)
    return TargetSet(z, z, z, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0), z, z, z)


def target_error(positions: ArrayLike, target: ArrayLike, normal: ArrayLike | None = None) -> _F:
    """Distance to the target set's centre: full 3-D for a ball, in-plane for a slice.

    Parameters
    ----------
    positions, target : array_like of shape (P, 3), mm
    normal : array_like of shape (P, 3), optional
        Unit plane normals; rows of zeros (or None) mean ball targets.
    """
    d = np.asarray(positions, float) - np.asarray(target, float)
    if normal is not None:
        n = np.asarray(normal, float)
        d = d - np.einsum("pi,pi->p", d, n)[:, None] * n
    return np.linalg.norm(d, axis=1)


# -- edits ------------------------------------------------------------------------

def _vec3(value, what: str) -> _F:
    a = np.asarray(value, float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InputError(f"{what} must be three finite numbers (mm), got {value!r}")
    return a


def _check_node(node, n: int, fixed: NDArray[np.bool_], what: str) -> int:
    if isinstance(node, bool) or not isinstance(node, (int, np.integer)):
        raise InputError(f"{what}: node ids must be integers, got {node!r}")
    if not 0 <= int(node) < n:
        raise InputError(f"{what}: unknown node id {int(node)} (the model has nodes 0..{n - 1})")
    if fixed[int(node)]:
        raise InputError(f"{what}: node {int(node)} is fixed (its motion is prescribed) and cannot be controlled")
    return int(node)


def resolve_edits(
    edits: list[dict],
    pilot: PilotMotion,
    *,
    fixed: ArrayLike,
    rest_points: ArrayLike,
    radius: float = 0.5,
    alpha: float = 0.01,
    min_window_steps: int = 10,
) -> TargetSet:
    """Turn the edits structure (ARCHITECTURE §8) into a :class:`TargetSet`.

    Each edit is a mapping with ``time`` (s, the drag start T), either ``node`` /
    ``nodes`` (ids) or ``nearest_to`` (one point or a list, mm), and either
    ``target`` / ``targets`` (mm) or ``offset`` / ``offsets`` (mm, added to the
    node's pilot position at the end of the window). Optional: ``window`` (s;
    default ``alpha * distance``, at least ``min_window_steps`` steps; the distance is
    ``|offset|`` for offsets and ``|q^pilot(T) - target|`` otherwise), ``radius``
    (r_D, mm), ``weight`` (>= 0, default 1), ``normal`` (a plane normal: only the
    in-plane error counts), ``nearest_in`` (``pilot``: the pilot position at
    ``time``, the default; or ``rest``).

    Raises
    ------
    InputError
        Naming the edit: unknown or fixed node ids, non-finite targets, negative
        weights, non-positive radii or windows, or a window outside the pilot's
        time span.
    """
    fixed = np.asarray(fixed, bool)
    rest_points = np.asarray(rest_points, float)
    n = pilot.n_nodes
    if len(fixed) != n or rest_points.shape != (n, 3):
        raise InputError(f"edits: the model has {len(fixed)} nodes but the pilot {n}")
    t0, t1, h = pilot.t0, float(pilot.time[-1]), pilot.dt
    free = np.flatnonzero(~fixed)
    rows = []
    if not isinstance(edits, (list, tuple)):
        raise InputError("edits: expected a list of edits")
    for e_index, edit in enumerate(edits):
        what = f"edit #{e_index}"
        if not isinstance(edit, dict):
            raise InputError(f"{what}: expected a mapping, got {type(edit).__name__}")
        time = edit.get("time")
        if not isinstance(time, (int, float)) or isinstance(time, bool) or not math.isfinite(time):
            raise InputError(f"{what}: time must be a finite number of seconds, got {time!r}")
        if "node" in edit or "nodes" in edit:
            ids = edit["nodes"] if "nodes" in edit else [edit["node"]]
            if not isinstance(ids, (list, tuple)) or not ids:
                raise InputError(f"{what}: nodes must be a non-empty list of node ids")
            nodes = [_check_node(i, n, fixed, what) for i in ids]
        elif "nearest_to" in edit:
            pts = np.asarray(edit["nearest_to"], float)
            pts = pts.reshape(1, 3) if pts.shape == (3,) else pts
            if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
                raise InputError(f"{what}: nearest_to must be finite points [x, y, z] (mm)")
            where = edit.get("nearest_in", "pilot")
            if where not in ("pilot", "rest"):
                raise InputError(f"{what}: nearest_in must be 'pilot' or 'rest', got {where!r}")
            if not t0 - 1e-9 <= time <= t1 + 1e-9:
                raise InputError(f"{what}: time {time} s is outside the pilot's time span [{t0:g}, {t1:g}] s")
            ref = rest_points[free] if where == "rest" else pilot.at_times(free, [time])[0]
            d2 = ((ref[None, :, :] - pts[:, None, :]) ** 2).sum(-1)
            nodes = [int(free[j]) for j in np.argmin(d2, axis=1)]
        else:
            raise InputError(f"{what}: give node, nodes or nearest_to")
        # targets
        if "target" in edit or "targets" in edit:
            raw = edit.get("targets") if "targets" in edit else [edit["target"]]
            kind = "target"
        elif "offset" in edit or "offsets" in edit:
            raw = edit.get("offsets") if "offsets" in edit else [edit["offset"]]
            kind = "offset"
        else:
            raise InputError(f"{what}: give target(s) or offset(s)")
        if not isinstance(raw, (list, tuple)):
            raise InputError(f"{what}: {kind}s must be a list of [x, y, z]")
        vecs = [_vec3(v, f"{what}: {kind}") for v in raw]
        if len(vecs) == 1 and len(nodes) > 1:
            vecs = vecs * len(nodes)
        if len(vecs) != len(nodes):
            raise InputError(f"{what}: {len(nodes)} nodes but {len(vecs)} {kind}s")
        r = edit.get("radius", radius)
        if not isinstance(r, (int, float)) or not (math.isfinite(r) and r > 0):
            raise InputError(f"{what}: radius must be > 0 mm, got {r!r}")
        w = edit.get("weight", 1.0)
        if not isinstance(w, (int, float)) or not math.isfinite(w) or w < 0:
            raise InputError(f"{what}: weight must be a finite number >= 0, got {w!r}")
        normal = np.zeros(3)
        if edit.get("normal") is not None:
            normal = _vec3(edit["normal"], f"{what}: normal")
            norm = np.linalg.norm(normal)
            if norm == 0:
                raise InputError(f"{what}: normal must not be zero")
            normal = normal / norm
        start = int(round((time - t0) / h))
        if start < 0 or time < t0 - 1e-9 * max(1.0, abs(t0)):
            raise InputError(f"{what}: time {time} s is before the pilot's start {t0:g} s")
        window = edit.get("window")
        if window is not None and (not isinstance(window, (int, float)) or not (math.isfinite(window) and window > 0)):
            raise InputError(f"{what}: window must be > 0 s, got {window!r}")
        node_arr = np.asarray(nodes)
        q_start = pilot.at_steps(node_arr, [min(start, pilot.n_steps)])[0]
        for j, (c, vec) in enumerate(zip(nodes, vecs)):
            if window is not None:
                steps = max(1, int(round(window / h)))
            else:
                dist = np.linalg.norm(vec) if kind == "offset" else np.linalg.norm(q_start[j] - vec)
                steps = max(int(min_window_steps), int(math.ceil(alpha * dist / h - 1e-9)))
            end = start + steps
            if end > pilot.n_steps:
                raise InputError(
                    f"{what}: window [{time:g}, {t0 + end * h:g}] s is outside the pilot's time "
                    f"span [{t0:g}, {t1:g}] s")
            target = pilot.at_steps([c], [end])[0, 0] + vec if kind == "offset" else vec
            rows.append((c, start, end, target, normal, float(r), float(w), e_index))
    if not rows:
        return empty_target_set()
    P = len(rows)
    return TargetSet(
        node=np.array([r[0] for r in rows], np.int64),
        start=np.array([r[1] for r in rows], np.int64),
        end=np.array([r[2] for r in rows], np.int64),
        target=np.array([r[3] for r in rows], float).reshape(P, 3),
        normal=np.array([r[4] for r in rows], float).reshape(P, 3),
        radius=np.array([r[5] for r in rows], float),
        weight=np.array([r[6] for r in rows], float),
        frame=np.full(P, -1, np.int64), slice=np.full(P, -1, np.int64),
        source=np.array([r[7] for r in rows], np.int64),
    )


def image_target_set(
    table: dict[str, NDArray],
    pilot: PilotMotion,
    *,
    fixed: ArrayLike,
    radius: float = 0.5,
    window: float | None = None,
    passive: ArrayLike | None = None,
) -> TargetSet:
    """Slice targets (from registration) as a :class:`TargetSet`.

    Parameters
    ----------
    table : dict of arrays, length P
        ``node``, ``time`` (s: when the target is due, the frame's time), ``target``
        (P, 3) mm, ``frame``, ``slice``, ``weight`` and ``normal`` (P, 3; unit slice
        normal, zeros for a ball target); optional ``radius`` (P,) mm. This is the
        layout :func:`heartsteer.io.edits.read_target_table` returns.
    window : float, optional
        Window length, s, ending at each target's time. By default a window starts at
        the previous due time of any target (the previous image frame), or the run start.
    passive : array_like of shape (n,), bool, optional
        Nodes whose targets are measured but not steered (weight 0), e.g. nodes next to
        the anchors, which a push would crush against them.

    Raises
    ------
    InputError
        Unknown or fixed node ids, non-finite values, negative weights, times
        outside the pilot's span.
    """
    fixed = np.asarray(fixed, bool)
    n = pilot.n_nodes
    node = np.asarray(table["node"], np.int64).ravel()
    P = len(node)
    time = np.asarray(table["time"], float).reshape(P)
    target = np.asarray(table["target"], float).reshape(P, 3)
    weight = np.asarray(table.get("weight", np.ones(P)), float).reshape(P)
    normal = np.asarray(table.get("normal", np.zeros((P, 3))), float).reshape(P, 3)
    frame = np.asarray(table.get("frame", np.full(P, -1)), np.int64).reshape(P)
    slc = np.asarray(table.get("slice", np.full(P, -1)), np.int64).reshape(P)
    rad = np.asarray(table.get("radius", np.full(P, radius)), float).reshape(P)
    bad = np.flatnonzero((node < 0) | (node >= n))
    if len(bad):
        raise InputError(f"targets row {bad[0]}: unknown node id {node[bad[0]]} (the model has nodes 0..{n - 1})")
    bad = np.flatnonzero(fixed[node])
    if len(bad):
        raise InputError(f"targets row {bad[0]}: node {node[bad[0]]} is fixed and cannot be controlled")
    for name, arr in (("time", time), ("target", target), ("weight", weight), ("normal", normal), ("radius", rad)):
        bad = np.flatnonzero(~np.all(np.isfinite(arr.reshape(P, -1)), axis=1))
        if len(bad):
            raise InputError(f"targets row {bad[0]}: {name} is not finite")
    bad = np.flatnonzero(weight < 0)
    if len(bad):
        raise InputError(f"targets row {bad[0]}: weight must be >= 0, got {weight[bad[0]]}")
    bad = np.flatnonzero(rad <= 0)
    if len(bad):
        raise InputError(f"targets row {bad[0]}: radius must be > 0 mm, got {rad[bad[0]]}")
    norms = np.linalg.norm(normal, axis=1)
    normal = np.where(norms[:, None] > 0, normal / np.where(norms > 0, norms, 1.0)[:, None], 0.0)
    if passive is not None:
        weight = np.where(np.asarray(passive, bool)[node], 0.0, weight)
    t0, t1, h = pilot.t0, float(pilot.time[-1]), pilot.dt
    bad = np.flatnonzero((time < t0 - 1e-9) | (time > t1 + 1e-9))
    if len(bad):
        raise InputError(f"targets row {bad[0]}: time {time[bad[0]]:g} s is outside the pilot's "
                         f"time span [{t0:g}, {t1:g}] s")
    end = np.clip(pilot.step_of(time), 0, pilot.n_steps)
    start = np.zeros(P, np.int64)
    if window is not None:
        start = np.maximum(0, end - max(1, int(round(window / h))))
    else:
        # Frame by frame: every window opens at the previous due time (the previous image
        # frame), so the windows of one frame form one group and groups follow each other
        # instead of merging into one run-long group.
        due = np.unique(end)
        prev = np.concatenate([[0], due[:-1]])
        start = prev[np.searchsorted(due, end)]
    return TargetSet(node=node, start=start, end=end, target=target, normal=normal, radius=rad,
                     weight=weight, frame=frame, slice=slc, source=np.arange(P, dtype=np.int64))


def near_nodes(points: ArrayLike, nodes: ArrayLike, distance: float | None) -> NDArray[np.bool_]:
    """Nodes within ``distance`` mm of any of ``nodes`` (all False for None or no nodes)."""
    pts = np.asarray(points, float)
    nodes = np.asarray(nodes, np.int64).reshape(-1)
    out = np.zeros(len(pts), bool)
    if distance is None or not len(nodes):
        return out
    from scipy.spatial import cKDTree

    hits = cKDTree(pts[nodes]).query_ball_point(pts, float(distance), return_length=True)
    return np.asarray(hits) > 0


# -- windows ----------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class WindowGroup:
    """Paths computed together over steps ``[start, end)`` (§8.6)."""

    start: int
    end: int
    paths: _I = field(default_factory=lambda: np.zeros(0, np.int64))


def plan_windows(targets: TargetSet) -> tuple[TargetSet, list[WindowGroup]]:
    """Merge overlapping windows (ARCHITECTURE §8.6).

    Windows are taken in time order; when a window starts inside the current
    group's span its start moves to the group's start and the group grows to
    cover it. Within a group, a node's later path starts when its earlier path
    ends (a node follows one target at a time).

    Returns
    -------
    targets : TargetSet
        With the moved ``start`` of every path.
    groups : list of WindowGroup
        In time order; every path is in exactly one group.

    Raises
    ------
    InputError
        If a node's later window lies entirely inside its earlier one.
    """
    P = len(targets)
    if P == 0:
        return targets, []
    start = targets.start.copy()
    end = targets.end
    order = np.lexsort((end, start))
    groups: list[list] = []
    for p in order:
        if groups and start[p] < groups[-1][1]:
            g = groups[-1]
            start[p] = g[0]
            g[1] = max(g[1], int(end[p]))
            g[2].append(int(p))
        else:
            groups.append([int(start[p]), int(end[p]), [int(p)]])
    for g in groups:
        members = sorted(g[2], key=lambda p: (int(targets.node[p]), int(end[p])))
        last_node, last_end, last_p = -1, 0, -1
        for p in members:
            if targets.node[p] == last_node:
                if end[p] <= last_end:
                    raise InputError(
                        f"edit #{targets.source[p]}: node {targets.node[p]} has a window that lies inside "
                        f"that of edit #{targets.source[last_p]} (a node follows one target at a time)")
                start[p] = max(start[p], last_end)
            last_node, last_end, last_p = int(targets.node[p]), int(end[p]), p
    out = targets.with_(start=start)
    return out, [WindowGroup(g[0], g[1], np.array(sorted(g[2]), np.int64)) for g in groups]
