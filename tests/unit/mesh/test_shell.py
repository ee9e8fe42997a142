"""The thin shell scene."""

from __future__ import annotations

import numpy as np

from heartsteer.mesh import SpringKind, thin_shell


def test_counts_and_placement():
    mesh = thin_shell()
    assert mesh.n_nodes == 400 and mesh.cells.shape == (722, 3)
    assert np.bincount(mesh.spring_kind, minlength=4).tolist() == [1121, 361, 1044, 0]
    assert np.allclose(mesh.points.mean(axis=0), 0.0) and np.all(mesh.points[:, 2] == 0.0)
    assert np.ptp(mesh.points[:, 0]) == 95.0 and not mesh.fixed.any()
    assert mesh.thickness == 1.0 and mesh.name == "thin_shell"


def test_grid_springs_are_the_classic_cloth_pattern():
    nx = ny = 20
    mesh = thin_shell(nx=nx, ny=ny)
    ij = np.rint(mesh.points[:, :2] / 5.0 + (nx - 1) / 2).astype(int)
    pairs = {k: {tuple(sorted(p)) for p in mesh.springs[mesh.spring_kind == k].tolist()} for k in SpringKind}
    node = lambda i, j: j * nx + i  # noqa: E731
    # bending: every other node along the rows and columns, and along the diagonals
    # through the nodes where four diagonals meet (i + j even)
    expected = set()
    for j in range(ny):
        for i in range(nx):
            if i + 2 < nx:
                expected.add((node(i, j), node(i + 2, j)))
            if j + 2 < ny:
                expected.add((node(i, j), node(i, j + 2)))
            if 0 < i < nx - 1 and 0 < j < ny - 1 and (i + j) % 2 == 0:
                expected.add(tuple(sorted((node(i - 1, j - 1), node(i + 1, j + 1)))))
                expected.add(tuple(sorted((node(i + 1, j - 1), node(i - 1, j + 1)))))
    assert pairs[SpringKind.BENDING] == expected
    # shear: exactly one diagonal per grid square, crossing the structural one
    shear = np.array(sorted(pairs[SpringKind.SHEAR]))
    d = np.abs(ij[shear[:, 1]] - ij[shear[:, 0]])
    assert (d == 1).all() and len(shear) == (nx - 1) * (ny - 1)
    assert not pairs[SpringKind.SHEAR] & pairs[SpringKind.STRUCTURAL]
