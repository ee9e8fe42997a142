"""springs_from_cells: kinds, de-duplication, validation."""

from __future__ import annotations

import numpy as np
import pytest

from heartsteer.errors import InputError
from heartsteer.mesh import SpringKind, springs_from_cells


def _pairs(index, kind, which):
    return {tuple(p) for p in index[kind == which].tolist()}


def test_two_triangles_give_edges_and_one_shear_spring():
    points = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    cells = np.array([[0, 1, 2], [0, 2, 3]])
    index, kind = springs_from_cells(points, cells)
    assert _pairs(index, kind, SpringKind.STRUCTURAL) == {(0, 1), (1, 2), (0, 2), (2, 3), (0, 3)}
    assert _pairs(index, kind, SpringKind.SHEAR) == {(1, 3)}
    assert not (kind == SpringKind.BENDING).any()  # no straight two-edge path here
    assert index.dtype == np.int64 and kind.dtype == np.int8


def test_straight_strip_gets_skip_springs_and_no_duplicates():
    # a 4 x 2 strip: the every-other-node pairs along each row are bending springs
    x = np.arange(4.0)
    points = np.array([[xi, yi, 0] for yi in (0.0, 1.0) for xi in x])
    cells = np.array([[0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6]])
    index, kind = springs_from_cells(points, cells)
    bending = _pairs(index, kind, SpringKind.BENDING)
    assert {(0, 2), (1, 3), (4, 6), (5, 7)} <= bending
    keys = index[:, 0] * 100 + index[:, 1]
    assert len(np.unique(keys)) == len(keys)
    assert (index[:, 0] < index[:, 1]).all()


def test_flags_drop_shear_and_bending():
    points = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [2, 1, 0]], float)
    cells = np.array([[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4]])
    _, kind = springs_from_cells(points, cells, shear=False, bending=False)
    assert set(kind.tolist()) == {SpringKind.STRUCTURAL}


def test_single_tetrahedron_has_six_structural_springs():
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    index, kind = springs_from_cells(points, [[0, 1, 2, 3]])
    assert len(index) == 6 and (kind == SpringKind.STRUCTURAL).all()


def test_layered_slab_separates_transmural_from_shear():
    # two layers of a 3 x 3 grid, 1 mm apart, cut into tetrahedra (two prisms per square)
    from heartsteer.mesh.heart import _kuhn

    nx = 3
    ids = np.arange(2 * nx * nx).reshape(2, nx, nx)
    k, i, j = np.meshgrid(np.arange(2), np.arange(nx), np.arange(nx), indexing="ij")
    points = np.stack([3.0 * i, 3.0 * j, 1.0 * k], axis=-1).reshape(-1, 3).astype(float)
    tets = _kuhn(ids, periodic=False)
    layer = k.ravel()
    index, kind = springs_from_cells(points, tets, layer=layer)
    d = points[index[:, 1]] - points[index[:, 0]]
    vertical = (np.abs(d[:, 0]) < 1e-12) & (np.abs(d[:, 1]) < 1e-12)
    # the 9 vertical edges are transmural, the between-layer diagonals shear
    assert ((kind == SpringKind.TRANSMURAL) == vertical).all()
    assert vertical.sum() == nx * nx
    across = layer[index[:, 0]] != layer[index[:, 1]]
    assert (kind[across & ~vertical] == SpringKind.SHEAR).all()
    assert (kind[~across] != SpringKind.SHEAR).all()


@pytest.mark.parametrize(
    ("points", "cells", "message"),
    [
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.zeros((0, 3), int), "no cells"),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 3]], "outside 0..2 (first: cell 0 has node 3)"),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, -1]], "outside 0..2"),
        ([[0, 0, 0], [np.nan, 0, 0], [0, 1, 0]], [[0, 1, 2]], "1 points are not finite (first: node 1"),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 1]], "repeated node"),
        (
            [[0, 0, 0], [1, 0, 0], [1, 0, 0], [0, 1, 0]],
            [[0, 1, 3], [1, 2, 3]],
            "1 springs have zero length (first: nodes 1-2)",
        ),
    ],
)
def test_bad_input_names_the_offender(points, cells, message):
    with pytest.raises(InputError, match="mesh foo.obj") as info:
        springs_from_cells(np.asarray(points, float), cells, name="foo.obj")
    assert message in str(info.value)
