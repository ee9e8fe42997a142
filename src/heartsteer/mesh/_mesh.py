"""The :class:`Mesh` container that every generator and reader returns."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Protocol

import numpy as np
from numpy.typing import NDArray


class SpringKind(IntEnum):
    """Values of ``/springs/kind`` (ARCHITECTURE §6, §7)."""

    STRUCTURAL = 0
    SHEAR = 1
    BENDING = 2
    TRANSMURAL = 3


class NodeLabel(IntEnum):
    """Values of ``/mesh/node_labels`` for the generic heart (ARCHITECTURE §6)."""

    INTERIOR = 0
    LV_ENDO = 1
    RV_ENDO = 2
    EPI = 3
    BASE = 4


class Kinematics(Protocol):
    """Prescribed motion of the fixed nodes of a mesh.

    ``positions(t)`` and ``velocities(t)`` return arrays of shape (k, 3) in mm
    and mm/s for the ``k`` fixed nodes, in the order ``np.flatnonzero(fixed)``.
    """

    def positions(self, t: float) -> NDArray[np.float64]: ...

    def velocities(self, t: float) -> NDArray[np.float64]: ...


@dataclass(frozen=True, eq=False)
class Mesh:
    """Geometry and topology of a deformable object, before material is assigned.

    Attributes
    ----------
    points : ndarray of shape (n, 3), float64, mm
        Rest positions.
    cells : ndarray of shape (m, 3) or (m, 4), int64
        Triangles (shells) or tetrahedra (volumes).
    springs : ndarray of shape (s, 2), int64
        Node pairs, ``i < j``, unique.
    spring_kind : ndarray of shape (s,), int8
        :class:`SpringKind` of each spring.
    node_labels : ndarray of shape (n,), int8
        :class:`NodeLabel` for the heart; zeros elsewhere.
    fixed : ndarray of shape (n,), bool
        Nodes whose motion is prescribed (held still, or moved by ``kinematics``).
    anchors : ndarray of shape (a,), int64
        Nodes tied to their rest position by stiff anchor springs (heart base).
    fibres : ndarray of shape (n, 3), float64, or None
        Unit myofibre direction per node (heart only).
    transmural : ndarray of shape (n, 3), float64, or None
        Unit wall normal per node, pointing from endocardium to epicardium (heart only).
    layer : ndarray of shape (n,), int16, or None
        Wall layer of each node, 0 at the endocardium (layered walls only).
    thickness : float or None
        Shell thickness in mm used for lumped masses of triangle meshes.
    kinematics : Kinematics or None
        Prescribed motion of the fixed nodes; ``None`` holds them at rest.
    name : str
        Scene or file name, for messages and metadata.
    """

    points: NDArray[np.float64]
    cells: NDArray[np.int64]
    springs: NDArray[np.int64]
    spring_kind: NDArray[np.int8]
    node_labels: NDArray[np.int8] = field(default=None)  # type: ignore[assignment]
    fixed: NDArray[np.bool_] = field(default=None)  # type: ignore[assignment]
    anchors: NDArray[np.int64] = field(default=None)  # type: ignore[assignment]
    fibres: NDArray[np.float64] | None = None
    transmural: NDArray[np.float64] | None = None
    layer: NDArray[np.int16] | None = None
    thickness: float | None = None
    kinematics: Kinematics | None = None
    name: str = "mesh"

    def __post_init__(self) -> None:
        n = len(self.points)
        if self.node_labels is None:
            object.__setattr__(self, "node_labels", np.zeros(n, np.int8))
        if self.fixed is None:
            object.__setattr__(self, "fixed", np.zeros(n, bool))
        if self.anchors is None:
            object.__setattr__(self, "anchors", np.zeros(0, np.int64))

    @property
    def n_nodes(self) -> int:
        return len(self.points)
