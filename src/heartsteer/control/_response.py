"""The control nodes' response to their forces within one step: Γ = ∂q_C/∂f.

Within a step the engine's scheme is linear in the control force
(:mod:`heartsteer.control._stepper`): forces f (P, 3) on the control nodes, spread
by W, move the nodes by ``a² A⁻¹ W f``; restricted to the control nodes that is
``Γ f`` with the (3P × 3P) matrix Γ = a² Pᵀ A⁻¹ W. The step's response is local
(A ≈ M + b K decays within a few springs), so nodes couple only through nearby
patches: Γ is sparse. It is probed with graph colouring: nodes closer than twice
the coupling radius get different colours, and one CG solve per colour and axis
(all nodes of a colour pushed at once) gives every block Γ_{c'c} with c' within
the coupling radius of its source c; blocks farther apart are taken as zero. (The
diagonal mode needs only each node's own block Γ_cc, so there only nodes within
the coupling radius of each other get different colours.)

Solving ``Γ_AA f_A = d_A`` for the active nodes (a sparse LU, kept while the
active set is unchanged) gives the forces that move every active node by ``d``
at once, neighbours' pushes included; a block-diagonal model instead makes
neighbouring control nodes fight each other (their corrections add up and the
feedback loop can go unstable).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.linalg import splu

from heartsteer.control import _blocks
from heartsteer.control.spread import geodesic_distances

_F = NDArray[np.float64]


#: Diagonal mode's series: half the highest power of (D⁻¹N) summed, tried in turn.
SERIES_HALF_ORDERS = (2, 3, 4)


def greedy_colouring(conflict: sp.csr_matrix) -> NDArray[np.int64]:
    """Colours of the vertices of a graph so that no edge joins two of one colour."""
    n = conflict.shape[0]
    order = np.argsort(-np.diff(conflict.indptr), kind="stable")
    colour = np.full(n, -1, np.int64)
    for v in order:
        nb = conflict.indices[conflict.indptr[v]:conflict.indptr[v + 1]]
        used = set(colour[nb][colour[nb] >= 0].tolist())
        c = 0
        while c in used:
            c += 1
        colour[v] = c
    return colour


class CoupledResponse:
    """Γ among the control nodes of a window group, probed and factorized.

    Parameters
    ----------
    model : Model
    nodes : ndarray of shape (P,)
        Control node of each path (a node may repeat across paths that are never
        active together).
    spread : sparse (n, P)
        Force spread of each path.
    radius : float or ndarray of shape (P,)
        Reach of each node's response, mm (geodesic; its spread patch plus the few
        springs over which a step's response decays): the block between two nodes is
        zero unless they are closer than the sum of their reaches.
    mode : ``"calibrated"``, ``"diagonal"`` or ``"mass"``
        ``mass`` is eq. 16 of the paper: Γ = a²/m_c on the diagonal, no coupling.
        ``diagonal``: the node's own block only (no coupling between control nodes,
        no solve per step), tracked at every step from the step's matrix:
        ``Γ_cc = C_c a² W_cc D_c⁻¹``, with D_c the node's 3×3 diagonal block of A (mass,
        damping and the springs' stiffness at the node, read from the last step) and
        C_c the 3×3 correction that makes it equal the probed block at the first
        probe (the part of the node's motion its spread patch and its neighbours
        add). It is measured once, by the Neumann series when ``series_tol`` is given
        (:meth:`probe`); on the beating heart with hundreds of control nodes the blocks are
        close to ``a² D_c⁻¹`` (the patches are single nodes there).
    series_tol : float, optional
        Diagonal mode: the largest remainder of the Neumann series, relative to each block,
        at which its sum is taken instead of CG solves (none: always the solves). The
        geodesic colouring of the solves is then made only if they are needed.
    """

    def __init__(self, model, nodes: NDArray[np.int64], spread, radius: float, mode: str = "calibrated",
                 series_tol: float | None = None) -> None:
        self.model, self.nodes, self.spread, self.mode = model, np.asarray(nodes, np.int64), spread, mode
        #: Diagonal mode: measure the own blocks by the Neumann series (:meth:`probe`) when its
        #: remainder is below this (relative); None: by CG solves only.
        self.series_tol = series_tol if mode == "diagonal" else None
        #: How the last :meth:`probe` measured the blocks: "series", "cg" or "" (not yet).
        self.probed_by = ""
        P = len(self.nodes)
        self.P = P
        self.blocks: _F | None = None      # (P, 3, 3) diagonal blocks
        self.diag_inverse: _F | None = None
        self.matrix: sp.csr_matrix | None = None
        self.a = None
        self._lu = {}
        self.correction: _F | None = None     # diagonal mode: C (P, 3, 3) and its inverse
        self._correction_inverse: _F | None = None
        self._series_structure = None          # each node's springs and W's columns, for the series
        self.series_remainder = float("nan")   # the last series' largest relative remainder
        self.own = np.asarray(spread[self.nodes, np.arange(P)], float).reshape(P) if P else np.zeros(0)
        if mode == "mass" or P == 0:
            self.pairs = (np.arange(P), np.arange(P))
            self.colour = np.zeros(P, np.int64)
            return
        self._reach = np.broadcast_to(np.asarray(radius, float), (P,))
        if self.series_tol is None:
            self._probe_structure()
        else:                       # the pairs are each node's own; colours only if CG is needed
            self.pairs = (np.arange(P), np.arange(P))
            self.colour = None

    def _probe_structure(self) -> None:
        """The probed pairs (receiver, source) and the colours of the sources, from the
        geodesic distances between the control nodes."""
        model, P, mode = self.model, self.P, self.mode
        reach = self._reach
        uniq, first, inv = np.unique(self.nodes, return_index=True, return_inverse=True)
        limit = 2.0 * float(reach.max())
        d = geodesic_distances(model, uniq, limit, targets=uniq).tocsc()[:, uniq].tocsr()   # (U, U)
        d = d[inv][:, inv].tocoo()                                            # (P, P)
        same = self.nodes[d.row] == self.nodes[d.col]
        pair_reach = reach[d.row] + reach[d.col]
        near = (d.data <= pair_reach) & ~(same & (d.row != d.col))
        if mode == "diagonal":
            near &= d.row == d.col                         # only each node's own block
        self.pairs = (d.row[near], d.col[near])            # (receiver, source)
        # Two sources may share a probe if no receiver is within reach of both. The
        # receivers of a source are the control nodes within pair reach of it; in diagonal
        # mode only the source itself, so sources farther apart than their pair reach may
        # share (on the heart with hundreds of control nodes far fewer colours; the probed
        # blocks change by no more than the probe's rtol leaves in them against a much
        # tighter solve).
        margin = 0.0 if mode == "diagonal" else 2.0 * float(reach.max())
        clash = d.data <= pair_reach + margin
        conflict = sp.csr_matrix((np.ones(int(clash.sum())), (d.row[clash], d.col[clash])), shape=(P, P))
        conflict = conflict - sp.diags(conflict.diagonal())
        # Paths on one node are never active together; they may share a colour only if
        # nothing else conflicts, so give them distinct colours like any conflict.
        self.colour = greedy_colouring(conflict.tocsr())

    @property
    def n_probes(self) -> int:
        """CG solves of a probe by solves (three per colour)."""
        if self.mode == "mass" or not self.P:
            return 0
        if self.colour is None:
            self._probe_structure()
        return 3 * (int(self.colour.max()) + 1)

    @property
    def needs_probe(self) -> bool:
        """Whether :meth:`probe` will run CG solves (and so needs a freshly predicted step)."""
        if self.mode == "diagonal":
            return self.correction is None and self.P > 0
        return self.a is None

    @property
    def uncoupled(self) -> bool:
        """Whether Γ is block-diagonal (no solve couples the nodes)."""
        return self.mode in ("mass", "diagonal")

    def invalidate(self) -> None:
        """Forget the probed values (the next :meth:`probe` measures them again)."""
        self.a = None
        self.correction = self._correction_inverse = None

    def _node_model(self, stepper, a: float) -> tuple[_F, _F]:
        """``a² W_cc D_c⁻¹`` and its inverse from the workspace's last matrix, (P, 3, 3) each."""
        ws = stepper.system
        base, inverse = np.empty((self.P, 3, 3)), np.empty((self.P, 3, 3))
        _blocks.node_model(ws.block, ws.dinv, self.nodes, self.own, float(a), base, inverse)
        return base, inverse

    def track(self, stepper, a: float) -> None:
        """Diagonal mode: Γ's blocks from the workspace's last matrix with the probed
        correction (no solve)."""
        base, base_inv = self._node_model(stepper, a)
        self.blocks = _blocks.matmul(self.correction, base, np.empty_like(base))
        self.diag_inverse = _blocks.matmul(base_inv, self._correction_inverse, np.empty_like(base_inv))
        self.a = a

    def probe(self, stepper, *, rtol: float = 1e-3) -> None:
        """Measure Γ on the stepper's last predicted step (3 solves per colour).

        Diagonal mode with ``series_tol``: each node's own block ``a² [A⁻¹ W]_cc`` is first
        summed from the Neumann series of the block-Jacobi splitting of A
        (:func:`heartsteer.control._blocks.neumann_own_blocks`), to the 4-, 6- and at most
        8-th power, until the last terms are below ``series_tol`` of every block; only if
        they never are does it solve. On the beating heart with hundreds of control nodes
        the series gets there: the blocks then agree with the solves' at ``rtol`` 1e-3 to
        well within ``series_tol``, in a fraction of the time of the solves and the geodesic
        colouring (``bench/control_overhead.py`` times it, ``parts_s.response_setup``)."""
        P, a = self.P, stepper.a
        self.a = a
        self._lu = {}
        if self.series_tol is not None and P and self._series(stepper, a):
            self.probed_by = "series"
            return
        if self.colour is None and self.mode != "mass":
            self._probe_structure()
        self.probed_by = "cg"
        if self.mode == "mass":
            g = a * a / self.model.mass[self.nodes]
            self.blocks = g[:, None, None] * np.eye(3)[None]
            self.diag_inverse = (1.0 / g)[:, None, None] * np.eye(3)[None]
            rows = np.repeat(np.arange(3 * P), 1)
            self.matrix = sp.csr_matrix((np.repeat(g, 3), (rows, rows)), shape=(3 * P, 3 * P))
            return
        recv, src = self.pairs
        vals = np.zeros((len(recv), 3, 3))
        x = np.zeros((self.model.n_nodes, 3))
        for colour in range(int(self.colour.max()) + 1):
            members = self.colour == colour
            sel = members[src]
            for axis in range(3):
                f = np.zeros((P, 3))
                f[members, axis] = 1.0
                x[:] = 0.0
                stepper.respond(np.asarray(self.spread @ f), x, rtol=rtol, atol=0.0, position_tol=0.0, zero_start=True)
                vals[sel, :, axis] = a * x[self.nodes[recv[sel]]]
        r = (3 * recv[:, None, None] + np.arange(3)[None, :, None]) * np.ones((1, 1, 3), np.int64)
        c = (3 * src[:, None, None] + np.arange(3)[None, None, :]) * np.ones((1, 3, 1), np.int64)
        self.matrix = sp.csr_matrix((vals.ravel(), (r.ravel(), c.ravel())), shape=(3 * P, 3 * P))
        diag = recv == src
        self.blocks = np.zeros((P, 3, 3))
        self.blocks[recv[diag]] = vals[diag]
        self.diag_inverse = np.linalg.inv(self.blocks)
        if self.mode == "diagonal":
            self._calibrate(stepper, a)

    def _calibrate(self, stepper, a: float) -> None:
        """Diagonal mode: the correction C (and the inverse of the model it makes) that takes
        the node model ``a² W_cc D_c⁻¹`` of this step onto the measured blocks."""
        base, base_inv = self._node_model(stepper, a)
        self.correction = _blocks.matmul(self.blocks, base_inv, np.empty_like(base_inv))
        self._correction_inverse = _blocks.matmul(base, self.diag_inverse, np.empty_like(base))  # no inverse of C

    def _series(self, stepper, a: float) -> bool:
        """Diagonal mode's own blocks from the Neumann series, if it converges within
        ``series_tol``; sets blocks, their inverses and the correction. Returns whether it did."""
        ws, model = stepper.system, self.model
        if self._series_structure is None:   # fixed for the response: made at its first series
            W = sp.csc_matrix(self.spread)
            self._series_structure = (*_blocks.node_springs(model.spring_index, model.n_nodes), ~model.fixed,
                                      W.indptr.astype(np.int64), W.indices.astype(np.int64), W.data.astype(float))
        ptr, spring, other, free, w_ptr, w_idx, w_val = self._series_structure
        blocks, tail = np.empty((self.P, 3, 3)), np.empty(self.P)
        for m in SERIES_HALF_ORDERS:
            _blocks.neumann_own_blocks(ptr, spring, other, ws.springs, ws.dinv, free, w_ptr, w_idx, w_val,
                                       self.nodes, m, float(a), blocks, tail)
            if tail.max() <= self.series_tol:
                break
        else:
            return False
        self.blocks = blocks
        self.diag_inverse = np.linalg.inv(blocks)
        self._calibrate(stepper, a)
        self.series_remainder = float(tail.max())
        return True

    def rescale(self, a: float) -> None:
        """Scale Γ by (a / a_probe)² when the step's ``a`` changes (first step to BDF2)."""
        if self.a is not None and a != self.a:
            s = (a / self.a) ** 2
            if self.matrix is not None:
                self.matrix = self.matrix * s
            self.blocks = self.blocks * s
            self.diag_inverse = self.diag_inverse / s
            self.a = a
            self._lu = {}

    def _restricted(self, active: NDArray[np.int64]):
        """(Γ_AA as CSR, its sparse LU), kept while the active set repeats."""
        key = active.tobytes()
        hit = self._lu.get(key)
        if hit is None:
            idx = (3 * active[:, None] + np.arange(3)[None]).ravel()
            sub = self.matrix[idx][:, idx].tocsr()
            if len(self._lu) > 8:
                self._lu.clear()
            hit = self._lu[key] = (sub, splu(sub.tocsc()))
        return hit

    def _rows(self, blocks: _F, active: NDArray[np.int64]) -> _F:
        """``blocks[active]`` (``active``: increasing path indices), a view if it is every path."""
        return blocks if len(active) == self.P else blocks[active]

    def solve(self, active: NDArray[np.int64], d: _F) -> _F:
        """Forces (A, 3) on the active paths (increasing) that move them by ``d`` (A, 3) together."""
        if self.uncoupled or len(active) == 1:
            return _blocks.matvec(self._rows(self.diag_inverse, active), np.asarray(d, float),
                                  np.empty((len(active), 3)))
        lu = self._restricted(active)[1]
        return lu.solve(np.ascontiguousarray(d, float).ravel()).reshape(-1, 3)

    def apply(self, active: NDArray[np.int64], f: _F) -> _F:
        """Γ_AA f: the predicted displacements of the active nodes for forces ``f``."""
        if self.uncoupled or len(active) == 1:
            return _blocks.matvec(self._rows(self.blocks, active), np.asarray(f, float), np.empty((len(active), 3)))
        return (self._restricted(active)[0] @ np.ascontiguousarray(f, float).ravel()).reshape(-1, 3)
