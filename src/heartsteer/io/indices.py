"""``indices.csv``: clinical indices (ARCHITECTURE §12), one row per patient (or run).

Comma-separated, a header of column names (the §12 key paths joined by ``_``, first
``patient``), empty cells for missing values, floats as Python writes them (round trip
exact). :func:`read` returns strings turned back into numbers where they are numbers.
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path

from heartsteer.errors import InputError
from heartsteer.io.atomic import atomic_path

__all__ = ["read", "write"]


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v) if v == v else ""
    return str(v)


def write(path: str | os.PathLike[str], rows: list[dict]) -> Path:
    """Write rows (dicts with the same keys, in order) to ``path`` atomically."""
    if not rows:
        raise InputError(f"{path}: no rows of indices to write")
    columns = list(rows[0])
    for r in rows[1:]:
        if list(r) != columns:
            raise InputError(f"{path}: rows of indices with different columns")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_cell(r[c]) for c in columns])
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(buf.getvalue(), encoding="utf-8")
    return path


def _value(text: str):
    if text == "":
        return None
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def read(path: str | os.PathLike[str]) -> list[dict]:
    """Rows of an indices CSV, numbers as int or float, empty cells as None."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    reader = csv.DictReader(io.StringIO(text))
    if not reader.fieldnames:
        raise InputError(f"{path}: no header")
    return [{k: _value(v or "") for k, v in r.items()} for r in reader]
