"""Shared inputs of the registration tests: the sample patients' true contours and their fits.

The sample patients (``sample_data/phantom01``: preset ``default``, NIfTI;
``phantom02``: preset ``variant``, DICOM) carry their true guide points and
``truth.json`` (heart placement, slice spacing). Fitting takes a few seconds, so each
patient is fitted once per session.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]
SAMPLE = REPO / "sample_data"
PHANTOMS = ("phantom01", "phantom02")

_cache: dict = {}


def truth_folder(name: str) -> Path:
    return SAMPLE / name / "truth" / "guidepoints"


def load_phantom(name: str):
    """(ContourSet, truth dict) of a sample patient's true contours."""
    if ("contours", name) not in _cache:
        folder = truth_folder(name)
        if not (folder / "SliceInfoFile.txt").is_file():
            pytest.skip(f"{folder} is absent (make sample-data)")
        from heartsteer.io import gpfile
        from heartsteer.registration import contour_set

        contours = contour_set(gpfile.read_gpfiles(folder), gpfile.read_slice_info(folder / "SliceInfoFile.txt"))
        truth = json.loads((SAMPLE / name / "truth" / "truth.json").read_text())
        _cache[("contours", name)] = (contours, truth)
    return _cache[("contours", name)]


def generic_mesh():
    if "generic" not in _cache:
        from heartsteer.mesh import generic_heart

        _cache["generic"] = generic_heart()
    return _cache["generic"]


def fitted(name: str):
    """FitResult of a sample patient with the default options."""
    if ("fit", name) not in _cache:
        from heartsteer.registration import register_mesh

        contours, _ = load_phantom(name)
        _cache[("fit", name)] = register_mesh(generic_mesh(), contours)
    return _cache[("fit", name)]
