"""Shared, session-scoped pilots for the control tests (built once: they cost seconds)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from heartsteer.config import load_config, read_yaml
from heartsteer.control import PilotMotion, control_options, resolve_edits
from heartsteer.dynamics import simulate
from heartsteer.io import edits as edits_io
from heartsteer.scenes import build_scene

REPO = Path(__file__).resolve().parents[3]

SCENES = REPO / "configs" / "scenes"


@dataclass
class ScenePilot:
    config: dict
    model: object
    solver: object
    pilot: PilotMotion
    control: dict
    edits: list

    def targets(self, edits=None, **kw):
        o = control_options(self.control)
        return resolve_edits(self.edits if edits is None else edits, self.pilot, fixed=self.model.fixed,
                             rest_points=self.model.rest_points, radius=kw.get("radius", o.radius),
                             alpha=o.window.alpha, min_window_steps=o.window.min_steps)

    def options(self, **section):
        from heartsteer.config import deep_merge

        return control_options(deep_merge(self.control, section))


def scene_pilot(name: str, *, duration: float | None = None) -> ScenePilot:
    path = SCENES / f"{name}.yaml"
    over = {"simulation": {"duration": duration}} if duration else None
    config = load_config(path, overrides=over)
    scene = build_scene(config)
    sim = config["simulation"]
    traj = simulate(scene.model, dt=sim["dt"], duration=sim["duration"], integrator=sim["integrator"],
                    solver=scene.solver)
    edits_file = SCENES / f"{name}.edits.yaml"
    edits = edits_io.read(edits_file) if edits_file.exists() else []
    return ScenePilot(config, scene.model, scene.solver, PilotMotion.from_trajectory(traj),
                      read_yaml(path).get("control") or {}, edits)


@pytest.fixture(scope="session")
def fig3():
    return scene_pilot("fig3_drag")


@pytest.fixture(scope="session")
def fig4():
    return scene_pilot("fig4_spread")
