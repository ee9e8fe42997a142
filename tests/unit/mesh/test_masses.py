"""lumped_masses: totals, orphan nodes, degenerate cells."""

from __future__ import annotations

import numpy as np
import pytest

from heartsteer.errors import InputError
from heartsteer.mesh import MYOCARDIUM_DENSITY, generic_heart, lumped_masses, thin_shell


def test_tetrahedral_masses_sum_to_density_times_volume():
    mesh = generic_heart(resolution=0.5)
    mass = lumped_masses(mesh.points, mesh.cells, density=MYOCARDIUM_DENSITY)
    p = mesh.points[mesh.cells]
    signed = np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0])) / 6
    volume = np.abs(signed).sum()
    assert mass.sum() == pytest.approx(MYOCARDIUM_DENSITY * volume, rel=1e-12)
    assert (mass > 0).all() and mass.dtype == np.float64


def test_shell_masses_sum_to_density_times_area_times_thickness():
    mesh = thin_shell()  # 95 mm x 95 mm
    mass = lumped_masses(mesh.points, mesh.cells, density=2e-3, thickness=mesh.thickness)
    assert mass.sum() == pytest.approx(2e-3 * 95.0 * 95.0 * 1.0, rel=1e-12)
    # an interior node of the union-jack grid: 8 or 4 triangles of 12.5 mm²
    assert set(np.round(mass / (2e-3 * 12.5 / 3), 9)) <= {1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0}


def test_node_in_no_cell_gets_the_mean_mass():
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [5, 5, 5]], float)
    mass = lumped_masses(points, [[0, 1, 2, 3]], density=1.0)
    assert mass[:4] == pytest.approx(np.full(4, 1 / 24))
    assert mass[4] == pytest.approx(1 / 24)


@pytest.mark.parametrize(
    ("points", "cells", "kwargs", "message"),
    [
        ([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], {"thickness": 1.0}, "1 cells have zero area (first: cell 0 "),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], [[0, 1, 2, 3]], {}, "1 cells have zero volume"),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], {}, "needs a shell thickness"),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], {"thickness": -1.0}, "thickness must be a positive"),
    ],
)
def test_bad_cells_and_parameters(points, cells, kwargs, message):
    with pytest.raises(InputError, match="mesh m") as info:
        lumped_masses(np.asarray(points, float), cells, density=1e-3, name="m", **kwargs)
    assert message in str(info.value)


def test_density_must_be_positive():
    with pytest.raises(InputError, match="density"):
        lumped_masses([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], density=0.0, thickness=1.0)
