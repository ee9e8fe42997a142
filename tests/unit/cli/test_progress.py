"""heartsteer.cli._common.Progress: a tqdm bar on a terminal, plain lines in a log (at the
first update, then at most every 10 s, and once at 100 %), nothing when disabled."""

from __future__ import annotations

import io
import re
import types

import pytest

from heartsteer.cli import _common
from heartsteer.cli._common import Progress

LINE = re.compile(r"^(?P<desc>.+): (?P<done>\d+)/(?P<total>\d+) (?P<unit>\w+) \((?P<pct>\d+)%\), "
                  r"(?P<elapsed>.+?) elapsed(?:, ~(?P<left>.+) left)?$")


class Clock:
    """A monotonic clock the test moves by hand (seconds)."""

    def __init__(self) -> None:
        self.now = 1000.0

    def monotonic(self) -> float:
        return self.now


@pytest.fixture
def clock(monkeypatch):
    fake = Clock()
    monkeypatch.setattr(_common, "time", types.SimpleNamespace(monotonic=fake.monotonic))
    return fake


class TTY(io.StringIO):
    def isatty(self) -> bool:
        return True


def _lines(capsys) -> list[str]:
    return capsys.readouterr().err.splitlines()


def test_log_line_reads_as_in_the_example(clock, capsys):
    progress = Progress("control heart")
    clock.now += 5.0
    progress(80, 800)
    assert _lines(capsys) == ["control heart: 80/800 steps (10%), 5 s elapsed, ~45 s left"]


def test_log_gets_first_update_then_every_10_s_then_100_percent_once(clock, capsys):
    progress = Progress("simulate heart")
    total = 800
    for done in range(1, total + 1):  # one step every 1/8 s (exact in binary): 100 s in all
        clock.now += 0.125
        progress(done, total)
    progress(total, total)  # callers may report the end twice (a window, then the tail)
    progress.close()
    err = capsys.readouterr().err
    assert "\r" not in err
    lines = err.splitlines()
    parsed = [LINE.match(line) for line in lines]
    assert all(parsed), lines
    done = [int(m["done"]) for m in parsed]
    # the first call, one line every 10 s (80 steps) after it, and the end exactly once
    assert done == [1, 81, 161, 241, 321, 401, 481, 561, 641, 721, 800]
    assert [m["pct"] for m in parsed][-1] == "100" and [m["pct"] for m in parsed].count("100") == 1
    assert parsed[-1]["left"] is None and parsed[-1]["elapsed"] == "1 min 40 s"
    # the estimate of the time left at 401/800 steps after 50.1 s is 50 s (same pace)
    assert parsed[5]["left"] == "50 s"
    assert all(m["desc"] == "simulate heart" and m["unit"] == "steps" for m in parsed)


def test_no_line_sooner_than_the_interval(clock, capsys):
    progress = Progress("segment p01", unit="slice")
    progress(1, 8)
    clock.now += 9.9
    progress(2, 8)
    clock.now += 0.1
    progress(3, 8)
    progress(4, 8)
    assert [LINE.match(line)["done"] for line in _lines(capsys)] == ["1", "3"]


def test_close_before_the_end_adds_nothing(clock, capsys):
    progress = Progress("control heart")
    progress(3, 800)
    capsys.readouterr()
    progress.close()
    progress.close()
    assert capsys.readouterr().err == ""


def test_units_and_a_single_unit_total(clock, capsys):
    Progress("segment p01", unit="slice")(8, 8)
    Progress("study", unit="stage")(1, 1)
    assert _lines(capsys) == ["segment p01: 8/8 slices (100%), 0 s elapsed",
                              "study: 1/1 stage (100%), 0 s elapsed"]


def test_a_second_loop_on_the_same_progress_is_reported_again(clock, capsys):
    progress = Progress("report p01", unit="stage")
    progress(2, 2)
    progress(1, 2)
    progress(2, 2)
    assert [LINE.match(line)["done"] for line in _lines(capsys)] == ["2", "1", "2"]


def test_long_durations_read_in_minutes_and_hours():
    assert _common._duration(59.4) == "59 s"
    assert _common._duration(187) == "3 min 07 s"
    assert _common._duration(3720) == "1 h 02 min"


def test_disabled_prints_nothing(clock, capsys):
    progress = Progress("control heart", enabled=False)
    progress(1, 10)
    progress(10, 10)
    progress.close()
    assert capsys.readouterr().err == ""


def test_terminal_gets_the_tqdm_bar(monkeypatch):
    tty = TTY()
    monkeypatch.setattr("sys.stderr", tty)
    progress = Progress("simulate heart")
    for done in range(1, 11):
        progress(done, 10)
    progress.close()
    text = tty.getvalue()
    assert "\r" in text  # redrawn in place
    assert "simulate heart" in text and "10/10" in text and "100%" in text
    assert progress.bar is None


def test_time_left_leaves_out_the_cost_of_the_first_update(clock, capsys):
    progress = Progress("control heart")
    clock.now += 20.0  # numba compiling during the first step
    progress(1, 100)
    clock.now += 10.0  # then 0.2 s a step
    progress(51, 100)
    first, second = (LINE.match(line) for line in _lines(capsys))
    assert first["left"] == "33 min 00 s"  # 99 more steps at the only pace known yet
    assert second["left"] == "10 s"  # 49 × 0.2 s
