"""Code comments, docstrings and option descriptions hold no measured figures (issue #22 item 6).

Measured results live in docs/results.md, generated from the JSON of bench/*.py. This test
catches the forms such figures took in the source: a result on a named case ("phantom01 ...
0.47 mm", "the real study ... 20-45 mm"), a speed-up ("4x faster", "1.6× faster") and a
timing ("took 28 ms", "costs 1.5 ms a step")."""

from __future__ import annotations

import io
import re
import tokenize
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[3] / "src" / "heartsteer"

_NUMBER_UNIT = r"\d+(?:\.\d+)?(?:\s*[-–]\s*\d+(?:\.\d+)?)?\s*(?:mm|µm|%|mL|ms|s\b|degrees|°|points)"
PATTERNS = {
    "a result on a named case": re.compile(
        r"(?:phantom0\d|real study|sample phantoms|held[- ]out|pop0\d\d)[^.;:]{0,80}?" + _NUMBER_UNIT, re.I),
    "a speed-up": re.compile(r"\d+(?:\.\d+)?\s*(?:x|×)\s*(?:faster|slower|fewer|more|closer|the size)", re.I),
    "a timing": re.compile(r"\b(?:took|takes|costs?|in)\s+(?:about\s+)?\d+(?:\.\d+)?\s*(?:ms|µs|s)\b(?!\^)", re.I),
}


def _texts(path: Path):
    """(line, text) of every comment and string literal of a source file."""
    tokens = tokenize.generate_tokens(io.StringIO(path.read_text(encoding="utf-8")).readline)
    for tok in tokens:
        if tok.type in (tokenize.COMMENT, tokenize.STRING):
            yield tok.start[0], tok.string


def find_figures(path: Path) -> list[str]:
    """``file:line: kind: text`` of each measured figure in the comments and strings of ``path``."""
    found = []
    for line, text in _texts(path):
        flat = " ".join(text.split())
        for what, pattern in PATTERNS.items():
            match = pattern.search(flat)
            if match:
                found.append(f"{path.name}:{line}: {what}: {match.group(0)!r}")
    return found


def test_the_patterns_catch_the_figures_the_source_used_to_hold(tmp_path):
    old = tmp_path / "old.py"
    old.write_text(
        '"""Follows the contours as closely as calibrated (phantom01 and the real study to 0.01 mm)."""\n'
        "# zlib level of the VTK compressor (VTK maps 1-9; 5 is within a percent of 9 here, 4x faster).\n"
        "# As numpy the same search cost 1.5 ms a step; the batched SVD took 28 ms per frame.\n"
        "x = 1  # deviation on the real study from our own segmentation, 20-45 mm within a window\n",
        encoding="utf-8")
    found = find_figures(old)
    kinds = " ".join(found)
    assert len(found) >= 4, found
    for what in PATTERNS:
        assert what in kinds


@pytest.mark.parametrize("path", sorted(SRC.rglob("*.py")), ids=lambda p: str(p.relative_to(SRC)))
def test_no_measured_figures_in_the_source(path):
    assert find_figures(path) == []
