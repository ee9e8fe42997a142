"""Localized optimal control (ARCHITECTURE §8).

* :mod:`~heartsteer.control.targets`: the targets, their windows and the pilot's motion;
* :mod:`~heartsteer.control.records`: the controlled run, its recorder and one attempt of a window;
* :mod:`~heartsteer.control.window`: one window group and its response;
* :mod:`~heartsteer.control.locally_optimal`: the locally optimal step and one run of a window with it;
* :mod:`~heartsteer.control.guards`: the volume and deviation guards;
* :mod:`~heartsteer.control.fallbacks`: the fallback ladder, as data;
* :mod:`~heartsteer.control.feedforward`: the feedforward second pass;
* :mod:`~heartsteer.control.naive`, :mod:`~heartsteer.control.adjoint`: the baselines;
* :mod:`~heartsteer.control.driver`: :func:`run_control`, which chooses the method;
* :mod:`~heartsteer.control.metrics`: metrics of a controlled run.
"""

from heartsteer.control.driver import run_control
from heartsteer.control.fallbacks import FALLBACK_LABELS, LADDER
from heartsteer.control.locally_optimal import LocallyOptimal
from heartsteer.control.options import CONTROL_SCHEMA, ControlOptions, control_options
from heartsteer.control.records import ControlledRun
from heartsteer.control.spread import spread_matrix
from heartsteer.control.targets import (
    PilotMotion,
    TargetSet,
    WindowGroup,
    image_target_set,
    plan_windows,
    resolve_edits,
    target_error,
)
from heartsteer.io.tables import TARGET_DTYPE

__all__ = [
    "CONTROL_SCHEMA", "FALLBACK_LABELS", "LADDER", "ControlOptions", "ControlledRun", "LocallyOptimal",
    "PilotMotion", "TARGET_DTYPE", "TargetSet", "WindowGroup", "control_options", "image_target_set",
    "plan_windows", "resolve_edits", "run_control", "spread_matrix", "target_error",
]
