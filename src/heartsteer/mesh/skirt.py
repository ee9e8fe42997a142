"""The skirt scene: a flared tube hanging from a waist that walks."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer.errors import InputError
from heartsteer.mesh._mesh import Mesh
from heartsteer.mesh.shell import grid_triangles
from heartsteer.mesh.springs import springs_from_cells


class WalkingMotion:
    """Prescribed motion of a waist ring on a body walking in place.

    The ring moves rigidly: a side-to-side hip sway along x at the gait frequency, a
    vertical bob at twice that frequency, and a swing rotation about the vertical axis
    through ``centre`` at the gait frequency. Every term is multiplied by a ramp that
    rises smoothly from 0 to 1 over ``ramp_time`` (quintic smoothstep, zero first and
    second derivatives at both ends), so the motion starts from rest at t = 0 with
    continuous velocity and acceleration. Before t = 0 the ring is at rest.

    Parameters
    ----------
    rest : array_like of shape (k, 3), mm
        Rest positions of the fixed nodes, in the order ``np.flatnonzero(mesh.fixed)``.
    frequency : float, Hz, default 0.9
        Gait (stride) frequency.
    sway_amplitude : float, mm, default 25.0
        Hip sway along x: ``sway_amplitude * sin(2 pi f t)``.
    bob_amplitude : float, mm, default 12.0
        Vertical bob: ``bob_amplitude * sin(4 pi f t)``.
    swing_amplitude_deg : float, degrees, default 8.0
        Rotation about the vertical axis: ``swing * sin(2 pi f t + swing_phase)``.
    swing_phase : float, rad, default pi/2
        Phase of the swing relative to the sway (a quarter period: the hips turn
        while they pass the middle).
    ramp_time : float, s, default 0.3
        Duration of the start-up ramp.
    centre : array_like of shape (3,), mm, default (0, 0, 0)
        A point on the vertical swing axis.
    """

    def __init__(
        self,
        rest: ArrayLike,
        *,
        frequency: float = 0.9,
        sway_amplitude: float = 25.0,
        bob_amplitude: float = 12.0,
        swing_amplitude_deg: float = 8.0,
        swing_phase: float = np.pi / 2,
        ramp_time: float = 0.3,
        centre: ArrayLike = (0.0, 0.0, 0.0),
    ) -> None:
        self.rest = np.array(rest, dtype=np.float64)
        if self.rest.ndim != 2 or self.rest.shape[1] != 3:
            raise InputError(f"WalkingMotion: rest has shape {self.rest.shape}, expected (k, 3)")
        if not frequency > 0:
            raise InputError(f"WalkingMotion: frequency must be positive, got {frequency}")
        if not ramp_time >= 0:
            raise InputError(f"WalkingMotion: ramp_time must be >= 0, got {ramp_time}")
        self.frequency = float(frequency)
        self.sway_amplitude = float(sway_amplitude)
        self.bob_amplitude = float(bob_amplitude)
        self.swing_amplitude = np.deg2rad(float(swing_amplitude_deg))
        self.swing_phase = float(swing_phase)
        self.ramp_time = float(ramp_time)
        self.centre = np.asarray(centre, dtype=np.float64).reshape(3)

    def _ramp(self, t: float) -> tuple[float, float]:
        """Ramp value and its time derivative."""
        if t <= 0.0:
            return 0.0, 0.0
        if self.ramp_time == 0.0 or t >= self.ramp_time:
            return 1.0, 0.0
        u = t / self.ramp_time
        return u**3 * (10 - 15 * u + 6 * u**2), 30 * u**2 * (1 - u) ** 2 / self.ramp_time

    def _terms(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64], float, float]:
        """Translation, its rate, swing angle and its rate at time ``t``."""
        r, dr = self._ramp(t)
        w = 2 * np.pi * self.frequency
        sway, dsway = np.sin(w * t), w * np.cos(w * t)
        bob, dbob = np.sin(2 * w * t), 2 * w * np.cos(2 * w * t)
        swing, dswing = np.sin(w * t + self.swing_phase), w * np.cos(w * t + self.swing_phase)
        shift = np.array([self.sway_amplitude * sway, 0.0, self.bob_amplitude * bob])
        dshift = np.array([self.sway_amplitude * dsway, 0.0, self.bob_amplitude * dbob])
        angle = self.swing_amplitude * r * swing
        dangle = self.swing_amplitude * (dr * swing + r * dswing)
        return r * shift, dr * shift + r * dshift, angle, dangle

    def positions(self, t: float) -> NDArray[np.float64]:
        """Positions of the fixed nodes at time ``t`` (s), shape (k, 3), mm."""
        shift, _, angle, _ = self._terms(float(t))
        rel = self.rest - self.centre
        c, s = np.cos(angle), np.sin(angle)
        rotated = np.stack([c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], axis=1)
        return self.centre + rotated + shift

    def velocities(self, t: float) -> NDArray[np.float64]:
        """Velocities of the fixed nodes at time ``t`` (s), shape (k, 3), mm/s."""
        _, dshift, angle, dangle = self._terms(float(t))
        rel = self.rest - self.centre
        c, s = np.cos(angle), np.sin(angle)
        # d/dt of R(angle) rel = dangle * (z x R rel)
        dx = -(s * rel[:, 0] + c * rel[:, 1])
        dy = c * rel[:, 0] - s * rel[:, 1]
        return np.stack([dangle * dx, dangle * dy, np.zeros(len(rel))], axis=1) + dshift


def skirt(
    *,
    n_around: int = 36,
    n_rings: int = 55,
    waist_radius: float = 140.0,
    hem_radius: float = 330.0,
    length: float = 600.0,
    bell: float = 0.3,
    thickness: float = 1.0,
) -> Mesh:
    """A skirt: a slightly belled truncated cone hanging (-z) from a walking waist ring.

    Parameters
    ----------
    n_around : int, default 36
        Nodes around each ring (even, to keep the diagonal pattern across the seam).
    n_rings : int, default 55
        Rings from the waist (ring 0, z = 0) to the hem (z = -length).
    waist_radius, hem_radius : float, mm, default 140.0 and 330.0
        Radii of the waist and the hem.
    length : float, mm, default 600.0
        Vertical drop from waist to hem.
    bell : float, default 0.3
        Flare of the profile: the radius at height fraction u is
        ``waist + (hem - waist) * ((1 - bell) u + bell u**2)``; 0 is a straight cone.
    thickness : float, mm, default 1.0
        Fabric thickness, stored for the lumped masses.

    Returns
    -------
    Mesh
        ``n_around * n_rings`` nodes (node ``a`` of ring ``r`` has index
        ``r * n_around + a``), rings evenly spaced along the profile; triangles with
        outward normals; the waist ring is ``fixed`` and moved by a
        :class:`WalkingMotion` (``mesh.kinematics``); name ``"skirt"``.
    """
    if n_around < 3 or n_rings < 2:
        raise InputError(f"skirt: need n_around >= 3 and n_rings >= 2, got {n_around}, {n_rings}")
    if not (waist_radius > 0 and hem_radius > 0 and length > 0 and thickness > 0):
        raise InputError("skirt: radii, length and thickness must be positive")
    if not 0 <= bell <= 1:
        raise InputError(f"skirt: bell must be in [0, 1], got {bell}")
    # rings evenly spaced in arc length along the profile
    u = np.linspace(0.0, 1.0, 2001)
    radius = waist_radius + (hem_radius - waist_radius) * ((1 - bell) * u + bell * u**2)
    z = -length * u
    arc = np.r_[0.0, np.cumsum(np.hypot(np.diff(radius), np.diff(z)))]
    target = np.linspace(0.0, arc[-1], n_rings)
    ring_r = np.interp(target, arc, radius)
    ring_z = np.interp(target, arc, z)
    ring_z[0], ring_z[-1] = 0.0, -length
    theta = 2 * np.pi * np.arange(n_around) / n_around
    points = np.stack(
        [
            np.outer(ring_r, np.cos(theta)).ravel(),
            np.outer(ring_r, np.sin(theta)).ravel(),
            np.repeat(ring_z, n_around),
        ],
        axis=1,
    )
    # grid (around, down) is clockwise seen from outside: reverse for outward normals
    cells = grid_triangles(n_around, n_rings, periodic_u=True)[:, ::-1].copy()
    springs, kind = springs_from_cells(points, cells, name="skirt")
    fixed = np.zeros(len(points), bool)
    fixed[:n_around] = True
    motion = WalkingMotion(points[fixed])
    return Mesh(
        points, cells, springs, kind, fixed=fixed, thickness=float(thickness), kinematics=motion, name="skirt"
    )
