"""Registration of the generic heart to the real study's reference contours.

``bivme-patient1`` (see ``../shared/data/README.md``): biv-me's guide points of a real
cine study (short-axis slices 2-6 at end-diastole, frame 0; slice 1, Se11, lies at the
valves and has no short-axis contours; long-axis views 7-11 with valve landmarks).
The generic heart is fitted to the end-diastolic contours (short and long axis) and the
fitted surfaces are cut by the short-axis planes; the distances are in-plane and
symmetric (:func:`heartsteer.registration.compare_frame`: mean of reference → model and
model → reference, the latter within an open reference's angular extent, since biv-me's
LV epicardium leaves out the septum).

Aims: LV endocardium ≤ 2 mm, LV epicardium ≤ 2.5 mm, RV endocardium ≤ 3 mm (about
two of the study's 1.4 mm pixels; biv-me's contours step 3 mm). Measured 1.14, 0.83 and
2.98 mm: the RV passes with almost no margin, because its apical slices (5 and 6: 4.7 and
4.1 mm) show an RV that lies anterior to the LV there, where the generic RV lies to its
side, and a smooth warp that keeps the mesh healthy (stretch ≤ 2.5) only gets part of the way.
"""

from __future__ import annotations

import numpy as np
import pytest

from heartsteer.io import gpfile
from heartsteer.mesh import generic_heart
from heartsteer.registration import contour_set, register_mesh

pytestmark = pytest.mark.realdata

AIM_MM = {"lv_endo": 2.0, "lv_epi": 2.5, "rv_endo": 3.0}


@pytest.fixture(scope="module")
def fit(data_dir):
    folder = data_dir / "bivme-patient1" / "guidepoints"
    if not (folder / "SliceInfoFile.txt").is_file():
        pytest.skip(f"{folder} lacks the guide points")
    contours = contour_set(gpfile.read_gpfiles(folder), gpfile.read_slice_info(folder / "SliceInfoFile.txt"))
    return contours, register_mesh(generic_heart(), contours)


def test_ed_contour_distances(fit):
    contours, result = fit
    res = result.residuals["nonrigid"]
    print({k: round(v["symmetric_mm"], 2) for k, v in res.items()},
          {k: v["per_slice_mm"] for k, v in res.items() if k in AIM_MM})
    for typ, aim in AIM_MM.items():
        assert res[typ]["missed"] == 0, typ
        assert res[typ]["n"] == 5, typ  # short-axis slices 2-6
        assert res[typ]["symmetric_mm"] <= aim, (typ, res[typ])
    # the long-axis contours, fitted too, end up close as well
    lax = result.residuals["long_axis"]
    assert lax["lv_endo"]["symmetric_mm"] <= 3.0 and lax["lv_epi"]["symmetric_mm"] <= 3.0


def test_frame_and_mesh(fit):
    contours, result = fit
    fr = result.frame
    # the short-axis planes are prescribed nearly perpendicular to the long axis
    sax_normal = contours.planes[3].normal
    tilt = np.degrees(np.arccos(abs(fr.long_axis @ sax_normal)))
    assert tilt < 20.0
    assert fr.base_from == "valves" and fr.basal_slice == 2 and fr.apical_slice == 6
    assert fr.spacing == pytest.approx(17.7, abs=0.1)
    assert result.quality["inverted"] == 0 and result.quality["nonrigid_max_stretch"] <= 2.5
    assert np.all(np.isfinite(result.mesh.points))


def test_slice_info_repeated_per_frame_as_bivme_writes_it_gives_the_same_contours(data_dir, tmp_path):
    """biv-me's own SliceInfoFile.txt may list every slice once per frame: the study's
    contours read from such a file are the ones read from the file that lists each once."""
    folder = data_dir / "bivme-patient1" / "guidepoints"
    if not (folder / "SliceInfoFile.txt").is_file():
        pytest.skip(f"{folder} lacks the guide points")
    lines = (folder / "SliceInfoFile.txt").read_text().splitlines()
    frames = sorted(folder.glob("GPFile_*.txt"))
    repeated = tmp_path / "SliceInfoFile.txt"
    repeated.write_text("\n".join(f"frame{f:02d}_{line}" for f in range(len(frames)) for line in lines) + "\n")
    assert len(repeated.read_text().splitlines()) == len(frames) * len(lines)
    contours = gpfile.read_gpfiles(folder)
    once = contour_set(contours, gpfile.read_slice_info(folder / "SliceInfoFile.txt"))
    again = contour_set(contours, gpfile.read_slice_info(repeated))
    assert sorted(once.planes) == sorted(again.planes)
    assert once.views == again.views
    for sid, plane in once.planes.items():
        for name in ("position", "orientation", "pixel_spacing"):
            np.testing.assert_array_equal(getattr(plane, name), getattr(again.planes[sid], name))
    assert sorted(once.arcs) == sorted(again.arcs)
    for key, arcs in once.arcs.items():
        for a, b in zip(arcs, again.arcs[key], strict=True):
            np.testing.assert_array_equal(a.points, b.points)
