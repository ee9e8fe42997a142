"""Headless Chromium for page checks: find it, load a page, collect console messages.

Chromium logs every console message and uncaught error as an ``INFO:CONSOLE`` line
with ``--enable-logging=stderr --v=0``, whatever its level, and Content-Security-Policy
refusals too. heartsteer's pages print nothing to the console, so any such line is a
failure. Tests skip with a reason when no Chromium is installed
(``apt-get install -y chromium``).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import pytest

_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable", "chrome")
_CONSOLE = re.compile(r":INFO:CONSOLE[^\]]*\]\s*(.*)")


def find_chromium() -> str | None:
    """Path of a Chromium-like browser: ``$CHROMIUM`` or the first on PATH."""
    env = os.environ.get("CHROMIUM")
    if env and shutil.which(env):
        return shutil.which(env)
    for name in _NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


def require_chromium() -> str:
    path = find_chromium()
    if path is None:
        pytest.skip("no Chromium on PATH (apt-get install -y chromium, or set $CHROMIUM)")
    return path


@dataclass
class PageRun:
    console: list[str]
    dom: str
    screenshot: Path | None


def _run(browser: str, args: list[str], timeout: float) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory(prefix="hs-chromium-") as profile:
        cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--hide-scrollbars",
               "--disable-extensions", "--disable-background-networking", f"--user-data-dir={profile}",
               "--enable-logging=stderr", "--v=0", "--virtual-time-budget=5000", *args]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)


def load_page(page: Path, *, screenshot: Path | None = None, size: tuple[int, int] = (1400, 2400),
              timeout: float = 120.0) -> PageRun:
    """Load ``page`` headless: its DOM after the scripts ran, console messages, optional screenshot."""
    browser = require_chromium()
    url = Path(page).resolve().as_uri()
    dom = _run(browser, ["--dump-dom", url], timeout)
    console = [m.group(1) for line in dom.stderr.splitlines() if (m := _CONSOLE.search(line))]
    shot = None
    if screenshot is not None:
        run = _run(browser, [f"--screenshot={screenshot}", f"--window-size={size[0]},{size[1]}", url], timeout)
        console += [m.group(1) for line in run.stderr.splitlines() if (m := _CONSOLE.search(line))]
        shot = Path(screenshot) if Path(screenshot).is_file() else None
    return PageRun(console=console, dom=dom.stdout, screenshot=shot)
