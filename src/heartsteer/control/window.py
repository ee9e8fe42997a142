"""One window group as the controllers see it (:class:`Group`), made by :func:`make_group`,
and its response Γ (:func:`coupled_response`, :func:`probe_response`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from heartsteer.control._response import CoupledResponse
from heartsteer.control._stepper import ResponseStepper
from heartsteer.control.options import ControlOptions
from heartsteer.control.spread import median_edge_length, neighbour_limited_radii, spread_matrix
from heartsteer.control.targets import PilotMotion, TargetSet, WindowGroup
from heartsteer.dynamics.model import Model

_F = NDArray[np.float64]


@dataclass(eq=False)
class Group:
    """Everything about one window group that does not depend on the attempt: its paths
    (node, local start and due steps, target, in-plane projector, target radius and
    weight), the spread of their forces, the pilot's positions of their nodes over the
    window and the response Γ (:class:`~heartsteer.control._response.CoupledResponse`)."""

    window: WindowGroup
    paths: NDArray[np.int64]
    node: NDArray[np.int64]
    start: NDArray[np.int64]      # local step of each path's start (0 = group start)
    end: NDArray[np.int64]        # local step at which each path is due
    target: _F
    proj: _F                      # (P, 3, 3)
    normal: _F                    # (P, 3), zeros for ball targets
    plane: NDArray[np.bool_]
    radius: _F
    weight: _F
    spread: object                # sparse (n, P)
    pilot: _F                     # (S + 1, P, 3) pilot positions of the control nodes
    edge: _F                      # (P,) spring length scale at each control node, mm
    spread_radius: float          # mm (0: no spread)
    response: object = None       # CoupledResponse (probed lazily, kept for later groups on the same nodes)
    motion: object = None         # the PilotMotion (every node), for the volume guard

    @classmethod
    def without_paths(cls, window: WindowGroup, motion) -> Group:
        """A stretch of the run with no targets (the tail after the last window)."""
        none = np.zeros(0, np.int64)
        return cls(window=window, paths=none, node=none, start=none, end=none, target=np.zeros((0, 3)),
                   proj=np.zeros((0, 3, 3)), normal=np.zeros((0, 3)), plane=np.zeros(0, bool),
                   radius=np.zeros(0), weight=np.zeros(0), spread=None,
                   pilot=np.zeros((window.end - window.start + 1, 0, 3)), edge=np.zeros(0), spread_radius=0.0,
                   motion=motion)

    @property
    def n_steps(self) -> int:
        return self.window.end - self.window.start

    @property
    def n_paths(self) -> int:
        return len(self.paths)


def node_edge_lengths(model: Model) -> _F:
    """Mean rest length of the springs at each node, mm."""
    n = model.n_nodes
    idx = model.spring_index
    total = np.bincount(idx.ravel(), weights=np.repeat(model.rest_length, 2), minlength=n)
    count = np.bincount(idx.ravel(), minlength=n)
    return np.where(count > 0, total / np.maximum(count, 1), median_edge_length(model))


def make_group(model, pilot: PilotMotion, targets: TargetSet, window: WindowGroup,
                options: ControlOptions, edge_lengths: _F, spread_radius: float | None,
                cache: dict | None = None) -> Group:
    """The :class:`Group` of ``window`` (paths of ``targets``), with its spread (radius
    ``spread_radius`` mm, limited by the neighbouring control nodes) and its response, not
    yet probed. ``cache`` keeps the groups made so far by their nodes: a later window on
    the same nodes reuses their spread and response."""
    p = window.paths
    ts = targets.select(p)
    steps = np.arange(window.start, window.end + 1)
    key = ts.node.tobytes()
    if cache is not None and key in cache:
        group = cache[key]
        return Group(
            window=window, paths=p, node=ts.node, start=ts.start - window.start,
            end=ts.end - window.start, target=ts.target, proj=ts.projectors(), normal=ts.normal,
            plane=ts.is_plane, radius=ts.radius, weight=ts.weight, spread=group.spread,
            pilot=pilot.at_steps(ts.node, steps), edge=group.edge, spread_radius=group.spread_radius,
            response=group.response, motion=pilot)
    radii = None
    if options.spread.enabled and spread_radius:
        radii = neighbour_limited_radii(model, ts.node, spread_radius, options.spread.neighbour_fraction)
    group = Group(
        window=window, paths=p, node=ts.node, start=ts.start - window.start,
        end=ts.end - window.start, target=ts.target, proj=ts.projectors(), normal=ts.normal,
        plane=ts.is_plane,
        radius=ts.radius, weight=ts.weight,
        spread=spread_matrix(model, ts.node, radius=radii, falloff=options.spread.falloff,
                             enabled=options.spread.enabled),
        pilot=pilot.at_steps(ts.node, steps), edge=edge_lengths[ts.node],
        spread_radius=float(radii.max()) if radii is not None else 0.0, motion=pilot)
    group.response = coupled_response(model, group, options)
    if cache is not None:
        if len(cache) > 4:
            cache.clear()
        cache[key] = group
    return group


#: ``response: diagonal`` measures each control node's own block by the Neumann series
#: when its remainder is below this (:meth:`CoupledResponse.probe`): the diagonal model
#: leaves out the coupling between control nodes, which moves them by more than that, so
#: a block to 1 % is as good as the solves'.
DIAGONAL_SERIES_TOL = 1e-2


def coupled_response(model: Model, group: Group, options: ControlOptions) -> CoupledResponse:
    """The group's Γ (not yet probed). Each node's reach is its spread patch plus two of its
    spring lengths (a step's response decays within a few springs)."""
    series_tol = DIAGONAL_SERIES_TOL if options.response == "diagonal" else None
    if not group.n_paths:
        return CoupledResponse(model, group.node, group.spread, 0.0, mode=options.response, series_tol=series_tol)
    W = group.spread.tocsc()
    patch = np.zeros(group.n_paths)
    for p in range(group.n_paths):
        members = W.indices[W.indptr[p]:W.indptr[p + 1]]
        patch[p] = np.max(np.linalg.norm(model.rest_points[members] - model.rest_points[group.node[p]], axis=1)) \
            if len(members) else 0.0
    reach = patch + 2.0 * group.edge
    return CoupledResponse(model, group.node, group.spread, reach, mode=options.response, series_tol=series_tol)


def probe_response(stepper: ResponseStepper, model: Model, group: Group,
                   options: ControlOptions) -> CoupledResponse:
    """Γ of the group probed on the stepper's last predicted step."""
    response = coupled_response(model, group, options)
    response.probe(stepper)
    return response
