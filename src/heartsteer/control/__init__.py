"""Localized optimal control (ARCHITECTURE §8): targets, the locally optimal controller,
the adjoint baseline and metrics."""

from heartsteer.control.locally_optimal import TARGET_DTYPE, ControlledRun, LocallyOptimal, run_control
from heartsteer.control.options import CONTROL_SCHEMA, ControlOptions, control_options
from heartsteer.control.spread import spread_matrix
from heartsteer.control.targets import (
    PilotMotion,
    TargetSet,
    WindowGroup,
    image_targets,
    plan_windows,
    resolve_edits,
    target_error,
)

__all__ = [
    "CONTROL_SCHEMA", "ControlOptions", "ControlledRun", "LocallyOptimal", "PilotMotion",
    "TARGET_DTYPE", "TargetSet", "WindowGroup", "control_options", "image_targets",
    "plan_windows", "resolve_edits", "run_control", "spread_matrix", "target_error",
]
