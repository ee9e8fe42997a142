"""Small helpers shared by the subcommands."""

from __future__ import annotations

import math
import sys
import time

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
    """Progress of a long loop on stderr, called as ``progress(done, total)``; silent when
    ``enabled`` is False.

    On a terminal it is a tqdm bar redrawn in place. Anywhere else (a Snakemake log, a
    cluster job's output, a pipe) every update is a line of its own, so that the log reads
    well with cat, less and grep::

        control heart: 80/800 steps (10%), 5 s elapsed, ~46 s left

    one on the first call, then at most one every ``interval`` seconds, and one when
    ``done`` reaches ``total``; ``close()`` adds nothing. Elapsed time counts from when the
    Progress was made (the stage's set-up included). The time left assumes the remaining
    units go at the pace since the first update: the first unit often carries one-off costs
    (numba compiling, caches filling) that would inflate the estimate.
    """

    def __init__(self, desc: str, *, enabled: bool = True, unit: str = "step",
                 interval: float = 10.0) -> None:
        self.desc, self.enabled, self.unit = desc, enabled, unit
        self.interval = float(interval)
        self.bar = None
        self._start = time.monotonic()
        self._last_line: float | None = None  # when the last log line was printed
        self._first: tuple[float, int] | None = None  # (time, done) of the first update
        self._finished = False

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        if self._finished:
            if done >= total:
                return  # 100 % was reported already
            self._finished, self._last_line, self._first = False, None, None  # a new loop
        if sys.stderr.isatty():
            self._update_bar(done, total)
        else:
            self._log_line(done, total)
        if done >= total:
            self._finished = True

    def _update_bar(self, done: int, total: int) -> None:
        if self.bar is None:
            self.bar = tqdm(total=total, desc=self.desc, unit=self.unit, file=sys.stderr,
                            mininterval=0.5, dynamic_ncols=True, leave=True)
        self.bar.update(done - self.bar.n)
        if done >= total:
            self.close()

    def _log_line(self, done: int, total: int) -> None:
        now = time.monotonic()
        if not (self._last_line is None or done >= total or now - self._last_line >= self.interval):
            return
        self._last_line = now
        elapsed = now - self._start
        if self._first is None:
            self._first = (now, done)
        units = self.unit if total == 1 else f"{self.unit}s"
        percent = math.floor(100 * done / total) if total > 0 else 100
        line = f"{self.desc}: {done}/{total} {units} ({percent}%), {_duration(elapsed)} elapsed"
        if 0 < done < total:
            t_first, done_first = self._first
            per_unit = (now - t_first) / (done - done_first) if done > done_first else elapsed / done
            line += f", ~{_duration(per_unit * (total - done))} left"
        print(line, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _duration(seconds: float) -> str:
    """``seconds`` for a person: '5 s', '3 min 07 s', '1 h 02 min'."""
    s = int(round(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"
