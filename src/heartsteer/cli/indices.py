"""``heartsteer indices``: gather patients' ``indices.csv`` rows into one table.

    heartsteer indices results/*/indices.csv --out results/indices.csv

Every input must have the same columns (ARCHITECTURE §12 key paths joined by ``_``);
rows keep the order of the inputs.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("indices", help="gather per-patient indices.csv files into one table",
                              description="Concatenate per-patient clinical indices (indices.csv) into one CSV.")
    p.add_argument("inputs", nargs="+", type=Path, metavar="CSV", help="indices.csv files")
    p.add_argument("--out", required=True, type=Path, metavar="FILE", help="the gathered CSV")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from heartsteer.errors import InputError
    from heartsteer.io import indices

    rows = []
    columns = None
    for path in args.inputs:
        got = indices.read(path)
        for r in got:
            if columns is None:
                columns = list(r)
            elif list(r) != columns:
                raise InputError(f"{path}: its columns differ from {args.inputs[0]}'s")
        rows.extend(got)
    indices.write(args.out, rows)
    print(f"wrote {args.out} ({len(rows)} rows)")
    return 0
