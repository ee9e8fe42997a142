"""Run one benchmark and keep its JSON in ``bench/results/NAME.json``, for ``docs/results.md``.

    .venv/bin/python bench/record.py NAME -- bench/patient.py [ARGS ...]

The benchmark's last stdout line (one JSON object, as every ``bench/*.py`` prints) is stored
with the command, the commit it ran on (``-dirty`` with uncommitted changes), the date and
the machine. Then ``.venv/bin/python bench/results.py`` writes ``docs/results.md`` from every
stored result; a test checks that the page is what the stored results give.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def commit() -> str:
    """The checkout's commit, ``-dirty`` if src/, bench/ (its stored results aside) or configs/ have
    uncommitted changes (taken when the benchmark starts)."""
    head = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=ROOT, capture_output=True,
                          text=True).stdout.strip() or "unknown"
    paths = ["src", "bench", "configs", ":(exclude)bench/results"]
    dirty = subprocess.run(["git", "status", "--porcelain", "--", *paths], cwd=ROOT,
                           capture_output=True, text=True).stdout.strip()
    return head + ("-dirty" if dirty else "")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("name", help="the result's name: bench/results/NAME.json")
    ap.add_argument("command", nargs=argparse.REMAINDER, help="-- the bench script and its arguments")
    args = ap.parse_args()
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        ap.error("give the benchmark after --")
    started, measured_on = dt.datetime.now(dt.UTC), commit()
    run = subprocess.run([sys.executable, *command], cwd=ROOT, stdout=subprocess.PIPE, text=True,
                         env={**os.environ, "PYTHONHASHSEED": "0"})
    lines = [line for line in run.stdout.splitlines() if line.strip()]
    if run.returncode != 0 or not lines:
        sys.exit(f"bench/record.py: {' '.join(command)} failed (exit {run.returncode})")
    record = {"name": args.name, "command": " ".join(command), "commit": measured_on,
              "date_utc": started.strftime("%Y-%m-%d %H:%M"), "machine": f"{platform.machine()}, "
              f"{os.cpu_count()} cores, Python {platform.python_version()}", "result": json.loads(lines[-1])}
    out = ROOT / "bench" / "results" / f"{args.name}.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
    print(f"bench/record.py: {out.relative_to(ROOT)}", file=sys.stderr)


if __name__ == "__main__":
    main()
