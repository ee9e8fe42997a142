"""Tiny models built in code for the control tests."""

from __future__ import annotations

import numpy as np

from heartsteer.dynamics import Activation, build_model
from heartsteer.mesh import Mesh, thin_shell


def small_sheet(*, n: int = 5, fixed=(0,), anchors=(4, 20), drag: float = 2.0, beat: bool = True,
                seed: int = 0):
    """An n x n sheet with a fixed node, anchors, drag, damping, gravity and an activation:
    every force term of the engine in a model small enough for finite differences."""
    sh = thin_shell(nx=n, ny=n, spacing=5.0)
    fx = np.zeros(n * n, bool)
    fx[list(fixed)] = True
    mesh = Mesh(sh.points, sh.cells, sh.springs, sh.spring_kind, fixed=fx,
                anchors=np.asarray(anchors, np.int64), thickness=1.0)
    eps = np.random.default_rng(seed).uniform(-0.1, 0.1, len(sh.springs)) if beat else None
    return build_model(mesh, density=1e-3, stiffness={0: 2e4, 1: 5e3, 2: 1e3}, damping_ratio=0.1,
                       gravity=(0, 0, -9810), drag=drag, anchor_stiffness=5e3 if len(anchors) else 0.0,
                       activation=Activation(period=0.05) if beat else None, activation_strain=eps)


def shell_slice_targets(pilot):
    """Three in-plane (slice) targets on the Fig. 3 shell's pilot, one of them with its
    pilot step along the slice normal (no in-plane radius vector): an image-targets table."""
    nodes = np.array([45, 210, 333])
    t = np.array([0.06, 0.08, 0.1])
    q = pilot.at_times(nodes, t)[np.arange(3), np.arange(3)]
    return {"node": nodes, "time": t, "target": q + np.array([[1.0, 0.5, 3.0], [-0.5, 1.0, 0.0], [0.0, 0.0, 2.0]]),
            "normal": np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
            "frame": np.array([1, 2, 3]), "slice": np.array([0, 1, 0]), "weight": np.ones(3)}
