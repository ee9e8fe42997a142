"""The skirt scene and its walking waist."""

from __future__ import annotations

import numpy as np
import pytest

from heartsteer.mesh import WalkingMotion, skirt


def test_counts_shape_and_fixed_waist():
    mesh = skirt()
    assert mesh.n_nodes == 36 * 55 == 1980 and mesh.cells.shape == (2 * 36 * 54, 3)
    # structural: 55 rings + 54 x 36 verticals + one diagonal per square; shear: the
    # other diagonal; bending: skips along rings, verticals and diagonals (+72 at the
    # waist and hem where a diagonal meets the ring at 26 degrees)
    assert np.bincount(mesh.spring_kind, minlength=4).tolist() == [5868, 1944, 5868, 0]
    waist = np.flatnonzero(mesh.fixed)
    assert len(waist) == 36 and np.all(mesh.points[waist, 2] == 0.0)
    assert np.allclose(np.hypot(*mesh.points[waist, :2].T), 140.0)
    hem = mesh.points[-36:]
    assert np.allclose(hem[:, 2], -600.0) and np.allclose(np.hypot(hem[:, 0], hem[:, 1]), 330.0)
    # outward normals
    p = mesh.points[mesh.cells]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    centre = p.mean(axis=1)
    assert (np.einsum("ij,ij->i", normal[:, :2], centre[:, :2]) > 0).all()
    assert isinstance(mesh.kinematics, WalkingMotion) and mesh.name == "skirt"


def test_walking_velocities_are_the_derivative_of_positions():
    motion = skirt().kinematics
    h = 1e-5
    for t in (0.05, 0.2, 0.3, 0.61, 1.37):
        fd = (motion.positions(t + h) - motion.positions(t - h)) / (2 * h)
        v = motion.velocities(t)
        assert np.linalg.norm(v - fd) <= 1e-6 * np.linalg.norm(v)


def test_walking_starts_from_rest_and_reaches_its_amplitudes():
    rest = skirt().points[:36]
    motion = WalkingMotion(rest, frequency=1.0)
    assert np.array_equal(motion.positions(0.0), rest) and np.array_equal(motion.positions(-1.0), rest)
    assert np.all(motion.velocities(0.0) == 0.0)
    # continuous at the end of the ramp
    assert np.allclose(motion.velocities(0.3 - 1e-9), motion.velocities(0.3 + 1e-9), atol=1e-5)
    t = np.linspace(1.0, 2.0, 2001)  # one gait period after the ramp
    centre = np.array([motion.positions(ti).mean(axis=0) for ti in t])
    assert np.ptp(centre[:, 0]) == pytest.approx(50.0, rel=1e-4)  # +-25 mm sway
    assert np.ptp(centre[:, 2]) == pytest.approx(24.0, rel=1e-4)  # +-12 mm bob
    # at t = 1 s the swing is at its +8 degree peak (phase pi/2); a diameter of the ring
    # shows the rotation alone
    ring = motion.positions(1.0)
    d = ring[9] - ring[27]  # nodes at 90 and 270 degrees
    assert np.degrees(np.arctan2(d[1], d[0]) - np.pi / 2) == pytest.approx(8.0, rel=1e-9)
