"""The guards of a controlled window (:class:`VolumeGuard`): an element crushed below a
fraction of its volume in the pilot, or a node run away from its pilot position, stops
the window as a divergence, so that it is run again more gently
(:mod:`heartsteer.control.fallbacks`)."""

from __future__ import annotations

import numpy as np

from heartsteer.control._blocks import pilot_guard
from heartsteer.control.targets import PilotMotion
from heartsteer.dynamics.model import Model, State
from heartsteer.errors import DivergenceError


class VolumeGuard:
    """Stops a controlled window whose forces crush an element the pilot keeps intact, or
    that sets a part of the mesh running away from the pilot.

    The inversion check of the engine only catches a tetrahedron that has already
    turned inside out; many control nodes pushing in one slice plane can flatten a
    one-element-thick wall (the RV free wall) long before. A controlled step that
    leaves any tetrahedron below ``min_volume_ratio`` of its volume in the pilot at
    the same time raises a DivergenceError, so the window is run again more gently.
    So does one that leaves a node more than ``max_pilot_deviation`` mm from its pilot
    position: the free edge of a warped heart's base can be set flapping by a small
    deviation (the real study from our own segmentation shows it within a window, its
    tetrahedra intact), far beyond what any target asks."""

    def __init__(self, model: Model, pilot: PilotMotion, ratio: float | None,
                 max_deviation: float | None = None) -> None:
        cells = np.asarray(model.cells)
        tets = cells.ndim == 2 and cells.shape[1] == 4 and len(cells) > 0
        self.ratio = float(ratio) if ratio is not None and tets else None
        self.max_deviation = None if max_deviation is None else float(max_deviation)
        self.on = pilot is not None and (self.ratio is not None or self.max_deviation is not None)
        if self.on:
            self.cells, self.pilot = np.ascontiguousarray(cells, np.int64), pilot
            self.tets = self.cells if self.ratio is not None else np.zeros((0, 4), np.int64)
            self._ref = np.empty((model.n_nodes, 3))

    def check(self, state: State, margin: float = 0.0) -> None:
        """Raise if a tetrahedron is below ``min_volume_ratio + margin`` of its pilot volume, or a
        node farther than ``max_pilot_deviation`` from its pilot position (the pilot interpolated at
        the step as :meth:`PilotMotion.all_at_step` does it)."""
        if not self.on:
            return
        pilot = self.pilot
        i, weights = pilot.hermite_at(state.step)
        if weights is None:   # a sample itself: the same numbers as its positions
            p0 = pilot.positions[i]
            dev, far, ratio, worst = pilot_guard(np.ascontiguousarray(state.q), p0, p0, p0, p0, 1.0, 0.0, 0.0, 0.0,
                                                 self.tets, self._ref)
        else:
            dev, far, ratio, worst = pilot_guard(np.ascontiguousarray(state.q), pilot.positions[i],
                                                 pilot.velocities[i], pilot.positions[i + 1],
                                                 pilot.velocities[i + 1], *weights, self.tets, self._ref)
        if self.ratio is not None and ratio < self.ratio + margin:
            at_end = f" at the end of its window (below {self.ratio + margin:.2g})" if margin else ""
            raise DivergenceError(f"control crushed an element to {ratio:.2g} of its volume in the pilot{at_end}",
                                  step=state.step, time=state.t, node=int(self.cells[worst, 0]))
        if self.max_deviation is not None and dev > self.max_deviation**2:
            raise DivergenceError(f"control moved a node {np.sqrt(dev):.3g} mm off its pilot position "
                                  f"(more than {self.max_deviation:g})", step=state.step, time=state.t, node=int(far))
