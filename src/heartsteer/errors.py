"""Exceptions shared by every stage.

Core code raises these; only :mod:`heartsteer.cli` turns them into exit codes
(2 for :class:`HeartsteerError` and its subclasses, 1 for anything else).
"""

from __future__ import annotations


class HeartsteerError(Exception):
    """Base class of the errors a user can act on (bad input, bad config, divergence)."""


class InputError(HeartsteerError, ValueError):
    """An input file, array or parameter is unusable; the message names it."""


class ConfigError(InputError):
    """A configuration value is wrong; the message names the key."""


class UnstablePilotError(InputError):
    """No adapted mesh tried gives a pilot that runs through its beat; the message says what was tried."""


class DivergenceError(HeartsteerError, RuntimeError):
    """A simulation blew up. Carries the step, time and worst node.

    Parameters
    ----------
    reason : str
        What was detected (``"NaN"``, ``"energy blow-up"``, ``"inverted element"``).
    step : int
        Index of the step that failed (0 = first step after the initial state).
    time : float
        Simulation time of that step, s.
    node : int
        The node with the largest offending value.
    """

    def __init__(self, reason: str, *, step: int, time: float, node: int) -> None:
        self.reason = reason
        self.step = int(step)
        self.time = float(time)
        self.node = int(node)
        super().__init__(
            f"simulation diverged ({reason}) at step {self.step}, t = {self.time:.6g} s, "
            f"node {self.node}; reduce dt or the stiffness"
        )
