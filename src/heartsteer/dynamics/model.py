"""Model (built once, then frozen), State (changes every step) and Control (what we add).

Units: mm, s, g; forces in g·mm/s² (µN); stiffness in g/s²; damping in g/s.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer.dynamics.heartbeat import Activation
from heartsteer.errors import InputError
from heartsteer.mesh import Kinematics, Mesh, SpringKind

_F = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class Model:
    """Topology and parameters of a mass-spring object.

    Build it with :func:`build_model`; treat it as immutable afterwards.

    Attributes
    ----------
    rest_points : ndarray of shape (n, 3), mm
    cells : ndarray of shape (m, 3|4), int64
    node_labels : ndarray of shape (n,), int8
    mass : ndarray of shape (n,), g
    fixed : ndarray of shape (n,), bool
        Nodes with prescribed motion (``kinematics``, or held at rest).
    spring_index : ndarray of shape (s, 2), int64
    rest_length : ndarray of shape (s,), mm
    stiffness : ndarray of shape (s,), g/s²
    damping : ndarray of shape (s,), g/s
    spring_kind : ndarray of shape (s,), int8
    activation_strain : ndarray of shape (s,)
        Fractional rest-length change at full activation ``a = 1``: the rest
        length at time t is ``rest_length * (1 + a(t) * activation_strain)``.
    anchor_nodes : ndarray of shape (a,), int64
    anchor_points : ndarray of shape (a, 3), mm
    anchor_stiffness, anchor_damping : float
        Per anchor spring, g/s² and g/s.
    gravity : ndarray of shape (3,), mm/s²
    drag : float
        Viscous drag on every node, 1/s: ``f = -drag * m * v``.
    activation : Activation or None
        Heartbeat a(t) in [0, 1]; ``None`` means no active springs.
    kinematics : Kinematics or None
        Prescribed motion of the fixed nodes.
    volume_cells : ndarray of shape (v, 4), int64
        Tetrahedra with a volume floor (none unless ``build_model``'s ``bulk_modulus``).
    volume_floor : ndarray of shape (v,), mm³
        Their floors F = φ V⁰, signed as their rest volumes V⁰.
    volume_stiffness : ndarray of shape (v,), g/(mm⁴·s²)
        ``c = κ / |V⁰|`` of each: the energy ``½ c min(0, σ (V - F))²`` (see
        :mod:`heartsteer.dynamics._volume`).
    """

    rest_points: _F
    cells: NDArray[np.int64]
    node_labels: NDArray[np.int8]
    mass: _F
    fixed: NDArray[np.bool_]
    spring_index: NDArray[np.int64]
    rest_length: _F
    stiffness: _F
    damping: _F
    spring_kind: NDArray[np.int8]
    activation_strain: _F
    anchor_nodes: NDArray[np.int64]
    anchor_points: _F
    anchor_stiffness: float = 0.0
    anchor_damping: float = 0.0
    gravity: _F = field(default_factory=lambda: np.zeros(3))
    drag: float = 0.0
    activation: Activation | None = None
    kinematics: Kinematics | None = None
    name: str = "model"
    volume_cells: NDArray[np.int64] = field(default_factory=lambda: np.zeros((0, 4), np.int64))
    volume_floor: _F = field(default_factory=lambda: np.zeros(0))
    volume_stiffness: _F = field(default_factory=lambda: np.zeros(0))

    @property
    def n_nodes(self) -> int:
        return len(self.mass)

    @property
    def n_springs(self) -> int:
        return len(self.rest_length)

    @property
    def fixed_nodes(self) -> NDArray[np.int64]:
        return np.flatnonzero(self.fixed)

    def prescribed(self, t: float) -> tuple[_F, _F]:
        """Positions and velocities of the fixed nodes at time ``t``, each (k, 3)."""
        idx = self.fixed_nodes
        if self.kinematics is None:
            return self.rest_points[idx], np.zeros((len(idx), 3))
        return (np.asarray(self.kinematics.positions(t), float),
                np.asarray(self.kinematics.velocities(t), float))

    def activation_at(self, t: float) -> float:
        return 0.0 if self.activation is None else float(self.activation(t))

    def with_(self, **changes) -> Model:
        """A copy with some fields replaced (the model itself stays frozen)."""
        return replace(self, **changes)


@dataclass(eq=False)
class State:
    """Everything that changes from step to step.

    ``q_prev`` and ``v_prev`` hold the previous step for BDF2; they equal
    ``q``/``v`` at the first step, where backward Euler starts the scheme.
    """

    t: float
    q: _F
    v: _F
    q_prev: _F
    v_prev: _F
    step: int = 0
    cg_iterations: int = 0
    #: Velocity two steps back, for the extrapolated CG warm start (None at the start).
    v_prev2: _F | None = None
    #: Velocities three and four steps back, for a higher-order warm start (None until known).
    v_prev3: _F | None = None
    v_prev4: _F | None = None

    @classmethod
    def at_rest(cls, model: Model, *, t: float = 0.0, q: ArrayLike | None = None,
                v: ArrayLike | None = None) -> State:
        q0 = np.array(model.rest_points if q is None else q, dtype=float)
        v0 = np.zeros_like(q0) if v is None else np.array(v, dtype=float)
        if q0.shape != (model.n_nodes, 3) or v0.shape != q0.shape:
            raise InputError(f"initial state must have shape ({model.n_nodes}, 3), got {q0.shape}, {v0.shape}")
        if model.fixed.any():
            pq, pv = model.prescribed(t)
            q0[model.fixed] = pq
            v0[model.fixed] = pv
        return cls(t=t, q=q0, v=v0, q_prev=q0.copy(), v_prev=v0.copy(), step=0)

    def copy(self) -> State:
        def copy(a):
            return None if a is None else a.copy()

        return State(self.t, self.q.copy(), self.v.copy(), self.q_prev.copy(),
                     self.v_prev.copy(), self.step, self.cg_iterations, copy(self.v_prev2),
                     copy(self.v_prev3), copy(self.v_prev4))


@dataclass(eq=False)
class Control:
    """External forces applied during one step, (n, 3) in g·mm/s² (zeros where unused).

    ``warm_nodes`` and ``warm_dv`` (optional) give the implicit step's CG a better start
    for some nodes: their Δv = v_{n+1} - v_n as the caller predicts it (e.g. a controller
    that knows where it pushes its nodes), in place of the extrapolation from the last
    steps. Only the CG starting point depends on them, not the solution.
    """

    forces: _F
    warm_nodes: NDArray[np.int64] | None = None
    warm_dv: _F | None = None


def critical_damping(stiffness: _F, mass: _F, index: NDArray[np.int64]) -> _F:
    """Critical damping ``2 sqrt(k μ)`` of each spring, μ the reduced mass of its two nodes."""
    mi, mj = mass[index[:, 0]], mass[index[:, 1]]
    mu = mi * mj / (mi + mj)
    return 2.0 * np.sqrt(stiffness * mu)


def build_model(
    mesh: Mesh,
    *,
    density: float,
    stiffness: dict[int, float] | None = None,
    youngs_modulus: float | None = None,
    kind_weights: dict[int, float] | None = None,
    damping_ratio: float = 0.0,
    gravity: ArrayLike = (0.0, 0.0, 0.0),
    drag: float = 0.0,
    anchor_stiffness: float = 0.0,
    anchor_damping_ratio: float = 1.0,
    activation: Activation | None = None,
    activation_strain: ArrayLike | None = None,
    mass: ArrayLike | None = None,
    bulk_modulus: float = 0.0,
    volume_floor: float = 0.8,
) -> Model:
    """Assign material to a mesh and freeze it into a :class:`Model`.

    Parameters
    ----------
    mesh : Mesh
    density : float
        g/mm³ (1.06e-3 for myocardium). Lumped masses come from cell areas
        (times ``mesh.thickness``) or volumes unless ``mass`` is given.
    stiffness : dict of SpringKind -> float, optional
        Spring stiffness per kind, g/s², each > 0. Springs of kinds not named
        are dropped.
    youngs_modulus : float, optional
        Alternative to ``stiffness``: Pa (= g/(mm·s²)). Each node's volume
        (its lumped mass over ``density``) is shared among its springs, half
        to each end, giving each spring a volume V_e (they sum to the object's
        volume), and ``k = c · w_kind · E · V_e / l0²``. With c = 5 an
        isotropic spread of springs under a uniform uniaxial strain ε stores
        the strain energy ½ E ε² V of the continuum (⟨cos⁴θ⟩ = 1/5 over
        directions in 3-D); c = 8/3 for triangle shells (⟨cos⁴θ⟩ = 3/8 in 2-D).
        ``kind_weights`` w_kind scale each kind.
    damping_ratio : float
        Spring damping as a fraction of each spring's critical damping.
    gravity : array_like of shape (3,), mm/s²
    drag : float, 1/s
    anchor_stiffness : float, g/s²
        Stiffness of the springs tying ``mesh.anchors`` to their rest positions.
    anchor_damping_ratio : float
        Anchor damping as a fraction of the critical damping of the lightest
        anchored node.
    activation, activation_strain
        Heartbeat a(t) and each spring's fractional rest-length change at a = 1.
    bulk_modulus, volume_floor : float
        κ, Pa, and φ: each tetrahedron of a volume mesh squeezed below φ of its rest
        volume resists with the energy ``½ κ |V⁰| (V/V⁰ - φ)²`` (κ = 0: none). Springs
        alone let a thin wall of tetrahedra flatten at little cost.
    """
    if not (np.isfinite(density) and density > 0):
        raise InputError(f"density must be > 0, got {density}")
    n = mesh.n_nodes
    if mass is None:
        from heartsteer.mesh.masses import lumped_masses

        m = lumped_masses(mesh.points, mesh.cells, density=density, thickness=mesh.thickness)
    else:
        m = np.asarray(mass, float)
    if m.shape != (n,) or not np.all(np.isfinite(m)) or np.any(m <= 0):
        raise InputError("node masses must be finite and > 0")

    index = np.asarray(mesh.springs, np.int64)
    kind = np.asarray(mesh.spring_kind, np.int8)
    rest = np.linalg.norm(mesh.points[index[:, 1]] - mesh.points[index[:, 0]], axis=1)
    if youngs_modulus is not None:
        if not (np.isfinite(youngs_modulus) and youngs_modulus > 0):
            raise InputError(f"youngs_modulus must be > 0, got {youngs_modulus}")
        weights = dict(DEFAULT_KIND_WEIGHTS if kind_weights is None else kind_weights)
        w = np.array([weights.get(int(k), 0.0) for k in range(len(SpringKind))])[kind]
        degree = np.bincount(index.ravel(), minlength=n).astype(float)
        node_volume = m / density
        share = 0.5 * node_volume / np.maximum(degree, 1.0)
        spring_volume = share[index[:, 0]] + share[index[:, 1]]
        c = 5.0 if mesh.cells.ndim == 2 and mesh.cells.shape[1] == 4 else 8.0 / 3.0
        k_s = c * youngs_modulus * w * spring_volume / rest**2
    elif stiffness is not None:
        for key, value in stiffness.items():
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"stiffness of {SpringKind(key).name.lower()} springs must be > 0, got {value}")
        k_s = np.array([stiffness.get(int(k), 0.0) for k in range(len(SpringKind))])[kind]
    else:
        raise InputError("give either stiffness per spring kind or youngs_modulus")
    keep = k_s > 0
    if not keep.any():
        raise InputError("every spring has zero stiffness")
    if activation_strain is None:
        eps = np.zeros(len(index))
    else:
        eps = np.asarray(activation_strain, float)
    # Springs as (i, j) with i < j, sorted by their node pair: the kernels then sweep
    # memory in order (faster than kind-by-kind order on the heart), and the
    # spring list is the upper triangle of the step's matrix row by row, which the
    # Gauss–Seidel preconditioner needs. A spring's force does not depend on the order
    # of its nodes.
    index = np.sort(index, axis=1)
    order = np.flatnonzero(keep)
    order = order[np.lexsort((index[order, 1], index[order, 0]))]
    index, kind, rest, k_s, eps = index[order], kind[order], rest[order], k_s[order], eps[order]
    if damping_ratio < 0:
        raise InputError(f"damping_ratio must be >= 0, got {damping_ratio}")
    k_d = damping_ratio * critical_damping(k_s, m, index)

    if not (np.isfinite(bulk_modulus) and bulk_modulus >= 0):
        raise InputError(f"bulk_modulus must be >= 0, got {bulk_modulus}")
    if not (0 < volume_floor <= 1):
        raise InputError(f"volume_floor must be in (0, 1], got {volume_floor}")
    cells = np.asarray(mesh.cells, np.int64)
    volume_cells = np.zeros((0, 4), np.int64)
    rest_volume = np.zeros(0)
    if bulk_modulus > 0 and cells.ndim == 2 and cells.shape[1] == 4:
        from heartsteer.dynamics._volume import volumes

        volume_cells = np.ascontiguousarray(cells)
        rest_volume = volumes(np.ascontiguousarray(mesh.points, float), volume_cells)
        if np.any(rest_volume == 0):
            raise InputError("a tetrahedron of zero volume cannot carry a volume floor")
    volume_stiffness = float(bulk_modulus) / np.abs(rest_volume) if len(rest_volume) else np.zeros(0)

    anchors = np.asarray(mesh.anchors, np.int64)
    a_damp = 0.0
    if len(anchors) and anchor_stiffness > 0:
        # Critical damping of the lightest anchored node: heavier ones are a little
        # under-damped, but no node is over-damped (which would cap an explicit step).
        a_damp = anchor_damping_ratio * 2.0 * np.sqrt(anchor_stiffness * float(np.min(m[anchors])))
    return Model(
        rest_points=np.ascontiguousarray(mesh.points, float),
        cells=np.asarray(mesh.cells, np.int64),
        node_labels=np.asarray(mesh.node_labels, np.int8),
        mass=m,
        fixed=np.asarray(mesh.fixed, bool),
        spring_index=np.ascontiguousarray(index),
        rest_length=rest,
        stiffness=k_s,
        damping=k_d,
        spring_kind=kind,
        activation_strain=eps,
        anchor_nodes=anchors if anchor_stiffness > 0 else np.zeros(0, np.int64),
        anchor_points=np.ascontiguousarray(mesh.points[anchors] if anchor_stiffness > 0 else np.zeros((0, 3))),
        anchor_stiffness=float(anchor_stiffness),
        anchor_damping=float(a_damp),
        gravity=np.asarray(gravity, float).reshape(3),
        drag=float(drag),
        activation=activation,
        kinematics=mesh.kinematics,
        name=mesh.name,
        volume_cells=volume_cells,
        volume_floor=float(volume_floor) * rest_volume,
        volume_stiffness=volume_stiffness,
    )


#: Relative stiffness of each spring kind under ``youngs_modulus`` calibration.
DEFAULT_KIND_WEIGHTS = {
    SpringKind.STRUCTURAL: 1.0,
    SpringKind.SHEAR: 0.5,
    SpringKind.BENDING: 0.25,
    SpringKind.TRANSMURAL: 1.0,
}
