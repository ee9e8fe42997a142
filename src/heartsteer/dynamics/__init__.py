"""Mass-spring dynamics: Model/State/Control, force kernels, BDF2 and explicit integrators."""

from heartsteer.dynamics.heartbeat import GAIN_KEYS, Activation, active_strain, regional_gains
from heartsteer.dynamics.integrators import (
    BDF2,
    INTEGRATORS,
    BackwardEuler,
    SolverOptions,
    StepSystem,
    SymplecticEuler,
    energy,
    make_integrator,
)
from heartsteer.dynamics.model import Control, Model, State, build_model
from heartsteer.dynamics.simulate import Trajectory, simulate

__all__ = [
    "Activation",
    "GAIN_KEYS",
    "active_strain",
    "regional_gains",
    "BDF2",
    "BackwardEuler",
    "SymplecticEuler",
    "INTEGRATORS",
    "SolverOptions",
    "StepSystem",
    "energy",
    "make_integrator",
    "Control",
    "Model",
    "State",
    "build_model",
    "Trajectory",
    "simulate",
]
