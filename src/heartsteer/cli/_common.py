"""Small helpers shared by the subcommands."""

from __future__ import annotations

import math
import sys

from tqdm import tqdm

from heartsteer.errors import InputError


def positive(name: str, value: float | None) -> float | None:
    """``value`` if it is a finite number > 0 (or None), else InputError naming ``name``."""
    if value is None:
        return None
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise InputError(f"{name} must be a number > 0, got {value}")
    return float(value)


class Progress:
    """A tqdm bar on stderr for long loops; silent when ``enabled`` is False.

    Logs get a line at most every few seconds (tqdm's ``mininterval``)."""

    def __init__(self, desc: str, *, enabled: bool = True, unit: str = "step") -> None:
        self.desc, self.enabled, self.unit = desc, enabled, unit
        self.bar = None

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        if self.bar is None:
            self.bar = tqdm(total=total, desc=self.desc, unit=self.unit, file=sys.stderr,
                            mininterval=0.5 if sys.stderr.isatty() else 5.0,
                            dynamic_ncols=True, leave=True)
        self.bar.update(done - self.bar.n)
        if done >= total:
            self.close()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
