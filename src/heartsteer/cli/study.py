"""``heartsteer study``: one comparison page across runs (ARCHITECTURE §10).

    heartsteer study --runs R1 R2 ... [--labels L1 L2 ...] [--title T] --out results/study/report.html

Each run is a patient results folder with its ``metrics.json`` (a sweep over patients ×
parameter values); the page tabulates the §8 metrics per run, links each run's own
``report.html`` and plots them side by side.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from heartsteer.cli._common import Progress


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("study", help="write one comparison page across runs (patients × parameters)",
                              description="A table of the metrics of every run and comparison plots, in one HTML file.")
    p.add_argument("--runs", type=Path, nargs="+", required=True, metavar="DIR", help="results folders")
    p.add_argument("--labels", nargs="+", metavar="LABEL", help="one label per run (default: patient and folder)")
    p.add_argument("--title", default="Study", help="page title")
    p.add_argument("--out", type=Path, required=True, metavar="FILE.html", help="output page")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--reference-indices", type=Path, metavar="CSV",
                   help="reference clinical indices (indices.csv columns, rows matched by patient): "
                        "Bland-Altman and correlation plots with bias, limits of agreement and r")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from heartsteer.report.study import write_study_report

    progress = Progress("study", enabled=not args.quiet, unit="stage")
    try:
        reference = None
        if args.reference_indices is not None:
            from heartsteer.io import indices

            reference = indices.read(args.reference_indices)
        page = write_study_report(args.runs, args.out, labels=args.labels, title=args.title, progress=progress,
                                  reference_indices=reference)
    finally:
        progress.close()
    print(page)
    return 0
