"""``heartsteer report``, ``study`` and ``export --images`` as a user runs them."""

import json

import numpy as np
import pytest

import heartsteer.cli.main as cli
from heartsteer.io import imageplanes, vtk
from tests.unit.report._results import fixture_metrics


@pytest.fixture(autouse=True)
def _subcommands(monkeypatch):
    names = tuple(dict.fromkeys(cli.SUBCOMMANDS + ("report", "study")))
    monkeypatch.setattr(cli, "SUBCOMMANDS", names)


def _run(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_report_writes_page_and_paraview(phantom01_fast_run, tmp_path, capsys):
    # a real patient results folder: the session's `heartsteer run` of phantom01 (tests/conftest.py);
    # the page and the series go to tmp_path, and its metrics.json already holds the report's time
    root = phantom01_fast_run
    config = tmp_path / "c.yaml"
    config.write_text("report:\n  frames: [0, 8]\n  snapshots: false\n  n_nodes: 2\n", encoding="utf-8")
    out = tmp_path / "page" / "report.html"
    code, stdout, err = _run(capsys, "report", "--results", root, "--config", config, "--out", out,
                             "--paraview", tmp_path / "vtk", "--quiet")
    assert code == 0, err
    html = out.read_text(encoding="utf-8")
    assert "3D snapshots (turned off in the config)" in html and "frames 0, 8" in html
    assert "Nodes " in html
    assert str(out) in stdout
    # ParaView: pilot, controlled (with deviation from the pilot) and the image planes at the frames' times
    ctl = vtk.read_pvd(tmp_path / "vtk" / "controlled.pvd")
    m = vtk.read_frame(ctl[-1][1])
    assert {"displacement", "control_force", "deviation_from_pilot"} <= set(m.point_data)
    planes = imageplanes.read(tmp_path / "vtk" / "images.pvd")
    assert len(planes) == 8 and planes[0].kind == "label"
    from heartsteer.io.targets import read_frame_times

    np.testing.assert_allclose(planes[0].frame_times, read_frame_times(root / "register" / "targets.h5"), atol=1e-9)


@pytest.mark.parametrize("argv,needle", [
    (["--results", "{tmp}/missing"], "results folder not found"),
    (["--results", "{tmp}", "--config", "{tmp}/bad.yaml"], "report.colour: unknown key"),
])
def test_report_bad_input_exits_2(tmp_path, capsys, argv, needle):
    (tmp_path / "bad.yaml").write_text("report:\n  colour: red\n", encoding="utf-8")
    code, _, err = _run(capsys, "report", *[a.format(tmp=tmp_path) for a in argv], "--quiet")
    assert code == 2 and needle in err and "Traceback" not in err


def test_study_cli(tmp_path, capsys):
    runs = []
    for k in range(2):
        r = tmp_path / f"run{k}"
        r.mkdir()
        (r / "metrics.json").write_text(json.dumps(fixture_metrics(f"p{k}")), encoding="utf-8")
        runs.append(r)
    out = tmp_path / "study" / "report.html"
    code, _, err = _run(capsys, "study", "--runs", *runs, "--labels", "a=1", "a=2", "--out", out, "--quiet")
    assert code == 0, err
    html = out.read_text(encoding="utf-8")
    assert "a=1" in html and "p1" in html and "data:image/png;base64," in html
    code, _, err = _run(capsys, "study", "--runs", *runs, "--labels", "only-one", "--out", out, "--quiet")
    assert code == 2 and "1 labels for 2 runs" in err


def test_export_images_of_a_patient_folder(tmp_path, capsys):
    from tests.unit.report._results import PHANTOM

    if not (PHANTOM / "nifti").is_dir():
        pytest.skip("sample_data/phantom01 is absent")
    code, stdout, err = _run(capsys, "export", "--images", PHANTOM / "nifti", "--out", tmp_path)
    assert code == 0, err
    planes = imageplanes.read(tmp_path / "images.pvd")
    truth = imageplanes.read_planes(PHANTOM / "nifti")
    assert len(planes) == len(truth) == 8 and planes[0].n_frames == 20
    for a, b in zip(planes, truth):
        np.testing.assert_allclose(imageplanes.plane_corners(a), imageplanes.plane_corners(b), atol=1e-6)
        np.testing.assert_array_equal(a.images, b.images)
    code, _, err = _run(capsys, "export", "--out", tmp_path)
    assert code == 2 and "give a trajectory" in err
