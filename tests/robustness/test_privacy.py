"""Identifying DICOM header fields reach no output, log or message of segment and register.

The phantom's DICOM files get a fake name, birth date, patient id, address,
institution and physician (pydicom, in the test); segment and then register run
on them, and every byte they write or print is searched for each value (gzip
members are searched decompressed too).
"""

from __future__ import annotations

import gzip
import logging
from pathlib import Path

import pytest

from .conftest import assert_refused, run_cli

pydicom = pytest.importorskip("pydicom")

IDENTIFYING = {
    "PatientName": "Doe^Jane^Quincy",
    "PatientBirthDate": "19610203",
    "PatientID": "MRN-99-12345",
    "OtherPatientIDs": "ALT-77-31337",
    "PatientAddress": "12 Zzyzx Road Springfield",
    "InstitutionName": "Saint Elsewhere Hospital",
    "ReferringPhysicianName": "Kildare^Jim",
    "StudyDescription": "Cardiac Doe research",
    "AccessionNumber": "ACC8675309",
}

#: The strings that must never appear: every value, its longer parts and the birth date written
#: other ways. Parts shorter than 6 characters are left out: they occur by chance in base64 data.
NEEDLES = sorted({*IDENTIFYING.values(), "Doe^Jane", "Quincy", "Zzyzx Road", "Elsewhere", "Kildare",
                  "1961-02-03", "03.02.1961", "8675309"})


def _identified_copy(phantom_patient: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(phantom_patient / "dicom", dst)
    for p in sorted(dst.rglob("*.dcm")):
        ds = pydicom.dcmread(p)
        for key, value in IDENTIFYING.items():
            setattr(ds, key, value)
        ds.save_as(p, enforce_file_format=True)
    ds = pydicom.dcmread(next(dst.rglob("*.dcm")))
    assert str(ds.PatientName) == IDENTIFYING["PatientName"] and ds.PatientBirthDate == "19610203"
    return dst


def _leaks(blobs: dict[str, bytes]) -> list[tuple[str, str]]:
    found = []
    for where, data in blobs.items():
        variants = [data]
        if data[:2] == b"\x1f\x8b":
            variants.append(gzip.decompress(data))
        for needle in NEEDLES:
            for form in {needle, needle.upper(), needle.lower()}:
                if any(form.encode() in v for v in variants):
                    found.append((where, needle))
    return found


def _files(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def identified(phantom_patient, tmp_path_factory):
    return _identified_copy(phantom_patient, tmp_path_factory.mktemp("identified") / "dicom")


def test_the_leak_detector_finds_what_it_looks_for():
    plain = b"PN Doe^Jane^Quincy BD 19610203"
    assert {n for _, n in _leaks({"x": plain})} >= {"Doe^Jane^Quincy", "19610203", "Doe^Jane", "Quincy"}
    assert _leaks({"x.gz": gzip.compress(b"address: 12 ZZYZX ROAD SPRINGFIELD")})
    assert _leaks({"x": b"nothing to see"}) == []


def test_segment_and_register_never_write_or_print_identifying_fields(identified, tmp_path, capsys, caplog):
    caplog.set_level(logging.DEBUG)
    seg = tmp_path / "seg"
    code, out, err = run_cli(capsys, "segment", "--input", identified, "--format", "dicom", "--out", seg,
                             "--patient-id", "anon01")
    assert code == 0, err
    written = _files(seg)
    assert {"guidepoints/SliceInfoFile.txt", "segment.json", "labels.nii.gz"} <= set(written)
    assert any(name.startswith("overlays/") for name in written)
    assert b"anon01" in written["segment.json"]             # the configured id is what is written
    logs = "\n".join(r.getMessage() for r in caplog.records)
    assert _leaks({**written, "stdout": out.encode(), "stderr": err.encode(), "log": logs.encode()}) == []

    cfg = tmp_path / "small.yaml"
    cfg.write_text("mesh: {resolution: 0.3, layers: 2}\nsimulation: {dt: 2.0e-3, output_dt: 0.02}\n")
    reg = tmp_path / "reg"
    caplog.clear()
    code, out, err = run_cli(capsys, "register", "--contours", seg / "guidepoints", "--config", cfg,
                             "--quiet", "--out", reg)
    assert code == 0, err
    written = _files(reg)
    assert {"mesh_ed.vtu", "targets.h5", "registration.json"} <= set(written)
    logs = "\n".join(r.getMessage() for r in caplog.records)
    assert _leaks({**written, "stdout": out.encode(), "stderr": err.encode(), "log": logs.encode()}) == []


def test_errors_about_identified_files_name_files_not_people(identified, copy_of, tmp_path, capsys, caplog):
    caplog.set_level(logging.DEBUG)
    d = copy_of(identified, "broken")
    victim = d / "slice_002" / "frame_003.dcm"
    ds = pydicom.dcmread(victim)
    ds.PixelSpacing = ["0", "0"]
    ds.save_as(victim, enforce_file_format=True)
    out = tmp_path / "seg"
    result = run_cli(capsys, "segment", "--input", d, "--format", "dicom", "--out", out, "--patient-id", "anon01")
    line = assert_refused(result, ["slice_002/frame_003.dcm", "PixelSpacing"], out)
    logs = "\n".join(r.getMessage() for r in caplog.records)
    assert _leaks({"stderr": line.encode(), "stdout": result[1].encode(), "log": logs.encode()}) == []


def test_report_and_image_planes_never_show_identifying_fields(identified, tmp_path, capsys, caplog):
    """The whole patient run of an identified DICOM export: the page, metrics and ParaView planes."""
    caplog.set_level(logging.DEBUG)
    cfg = tmp_path / "small.yaml"
    cfg.write_text("mesh: {resolution: 0.3, layers: 2}\nsimulation: {dt: 2.0e-3, output_dt: 0.02}\n")
    R = tmp_path / "anon01"
    code, out, err = run_cli(capsys, "run", "--patient", identified, "--format", "dicom", "--out", R,
                             "--patient-id", "anon01", "--config", cfg, "--quiet")
    assert code == 0, err
    written = _files(R)
    assert {"report.html", "metrics.json", "images/images.pvd"} <= set(written)
    assert b"anon01" in written["report.html"]
    logs = "\n".join(r.getMessage() for r in caplog.records)
    assert _leaks({**written, "stdout": out.encode(), "stderr": err.encode(), "log": logs.encode()}) == []
