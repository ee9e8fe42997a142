"""``heartsteer register`` end to end and on bad input (the ``mesh_ed.vtu`` and ``targets.h5``
round trips are tests/unit/registration/test_register_io.py's)."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from heartsteer.cli.main import main
from heartsteer.io import edits, gpfile, meshvtu, yamlfile
from heartsteer.io.targets import read_frame_times
from tests.unit.registration._phantoms import truth_folder

QUICK = "simulation:\n  dt: 2.0e-3\n  output_dt: 0.02\n"


@pytest.fixture(scope="module")
def registered(tmp_path_factory):
    folder = truth_folder("phantom01")
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    tmp = tmp_path_factory.mktemp("register")
    config = tmp / "config.yaml"
    config.write_text(QUICK + "register:\n  band: 0.4\n  tune_pilot: false\n")
    out = tmp / "out"
    rc = main(["register", "--contours", str(folder), "--config", str(config), "--out", str(out), "--quiet"])
    return rc, out


def test_register_writes_the_mesh_targets_and_summary(registered):
    rc, out = registered
    assert rc == 0
    mesh = meshvtu.read(out / "mesh_ed.vtu")
    table = edits.read_target_table(out / "targets.h5")
    frame_times = read_frame_times(out / "targets.h5")
    summary = json.loads((out / "registration.json").read_text())
    assert len(frame_times) == summary["n_frames"] == 20
    # GP files alone: evenly spaced frames, aligned with the pilot's beat by LV area landmarks
    phase = summary["targets"]["phase_alignment"]
    assert phase["method"] == "lv_area" and len(phase["image_landmarks_s"]) == 7, phase
    assert np.allclose(frame_times, summary["targets"]["frame_times_s"])
    assert frame_times[0] == 0.0 and np.all(np.diff(frame_times) > 0) and frame_times[-1] < 0.8
    linear = np.arange(20) * 0.04
    assert np.abs(frame_times - linear).max() == pytest.approx(phase["largest_shift_s"], abs=1e-4)
    assert phase["largest_shift_s"] < 0.1
    assert table["node"].max() < mesh.n_nodes and np.all(np.isin(table["time"], frame_times))
    assert summary["options"]["band"] == 0.4 and summary["targets"]["band_mm"] == pytest.approx(4.0, abs=0.01)
    res = summary["residuals"]["nonrigid"]
    assert res["lv_endo"]["symmetric_mm"] < 1.0 and res["rv_endo"]["symmetric_mm"] < 1.5
    assert summary["quality"]["inverted"] == 0
    assert set(summary["seconds"]) >= {"read", "fit_similarity", "fit_nonrigid", "pilot", "targets"}
    assert summary["targets"]["rows"] == len(table["node"])
    pilot = summary["targets"]["pilot_contour_distance_mm"]
    assert set(pilot) == {"lv_endo", "lv_epi", "rv_endo"}
    # the generic heart chosen by its similarity fit of the RV (straight insertion lines here)
    template = summary["template"]
    assert template["chosen_by"] == "similarity fit of the RV" and template["rv_arc_apex_deg"] == 150.0
    assert [c["rv_arc_apex_deg"] for c in template["candidates"]] == [150.0, 100.0, 50.0]
    assert min(template["candidates"], key=lambda c: c["rv_endo_mm"])["rv_arc_apex_deg"] == 150.0
    # its RV reaches every ED contour at the generic heart's RV apex height: no other is tried
    assert [t["rv_apex_fraction"] for t in template["rv_apex_fraction_tried"]] == [0.2]
    assert template["rv_apex_fraction_tried"][0]["pilot_rv_endo_missed"] == 0
    assert "rv_apex_retries" not in summary["seconds"]
    assert "template" in summary["seconds"]


def test_register_with_a_pilot_of_its_mesh(registered, tmp_path):
    from heartsteer.config import load_config
    from heartsteer.dynamics import simulate
    from heartsteer.io import hdf5
    from heartsteer.scenes import build_scene, model_arrays

    _, out = registered
    config = load_config(None, scene="heart", overrides={"simulation": {"dt": 2e-3, "output_dt": 0.02}})
    scene = build_scene(config, mesh=meshvtu.read(out / "mesh_ed.vtu"))
    traj = simulate(scene.model, dt=2e-3, duration=0.8, solver=scene.solver, output_every=10)
    mesh, springs = model_arrays(scene.model)
    pilot = hdf5.write(tmp_path / "pilot.h5", mesh=mesh, springs=springs, time=traj.time, positions=traj.positions,
                       velocities=traj.velocities, dt=traj.dt, integrator=traj.integrator,
                       wall_time_s=traj.wall_time_s, config=config)
    again = tmp_path / "again"
    rc = main(["register", "--contours", str(truth_folder("phantom01")), "--pilot", str(pilot), "--out", str(again),
               "--quiet"])
    assert rc == 0
    assert np.array_equal(meshvtu.read(again / "mesh_ed.vtu").points, meshvtu.read(out / "mesh_ed.vtu").points)
    summary = json.loads((again / "registration.json").read_text())
    assert summary["pilot"] == str(pilot) and summary["pilot_attempts"] == []
    table = edits.read_target_table(again / "targets.h5")
    assert len(table["node"]) > 1000


def test_register_with_a_pilot_of_another_mesh_fails(registered, tmp_path, capsys):
    from heartsteer.config import load_config
    from heartsteer.dynamics import simulate
    from heartsteer.io import hdf5
    from heartsteer.scenes import build_scene, model_arrays

    config = load_config(None, scene="heart", overrides={"simulation": {"dt": 2e-3, "duration": 0.02}})
    scene = build_scene(config)  # the generic heart, not the adapted one
    traj = simulate(scene.model, dt=2e-3, duration=0.02, solver=scene.solver)
    mesh, springs = model_arrays(scene.model)
    pilot = hdf5.write(tmp_path / "pilot.h5", mesh=mesh, springs=springs, time=traj.time, positions=traj.positions,
                       velocities=traj.velocities, dt=traj.dt, integrator=traj.integrator,
                       wall_time_s=traj.wall_time_s, config=config)
    rc = main(["register", "--contours", str(truth_folder("phantom01")), "--pilot", str(pilot),
               "--out", str(tmp_path / "o"), "--quiet"])
    assert rc == 2
    assert "not simulated on this adapted mesh" in capsys.readouterr().err


def _write_case(tmp_path, case: str):
    """A guide-point folder made unusable in one way."""
    src = truth_folder("phantom01")
    if not src.is_dir():
        pytest.skip(f"{src} is absent")
    records = gpfile.read_gpfiles(src)
    infos = gpfile.read_slice_info(src / "SliceInfoFile.txt")
    folder = tmp_path / case
    if case == "few_slices":
        records = [r for r in records if r.slice_id <= 2]
    elif case == "no_lv":
        records = [r for r in records if "_LV_" not in r.kind]
    elif case == "inconsistent":
        infos = [gpfile.SliceInfo(i.image_file, i.slice_id, i.position + (8.0 * np.cross(i.orientation[:3],
                 i.orientation[3:]) if i.slice_id == 3 else 0.0), i.orientation, i.pixel_spacing) for i in infos]
    gpfile.write_gpfiles(folder, records)
    gpfile.write_slice_info(folder / "SliceInfoFile.txt", infos)
    if case == "nan":
        p = folder / "GPFile_000.txt"
        lines = p.read_text().splitlines()
        cols = lines[5].split("\t")
        cols[1] = "nan"
        lines[5] = "\t".join(cols)
        p.write_text("\n".join(lines) + "\n")
    if case == "no_slice_info":
        (folder / "SliceInfoFile.txt").unlink()
    return folder


@pytest.mark.parametrize("case, message", [
    ("few_slices", "too few short-axis slices with LV contours"),
    ("no_lv", "no LV"),
    ("nan", "non-finite"),
    ("inconsistent", "inconsistent geometry"),
    ("no_slice_info", "SliceInfoFile"),
])
def test_register_bad_input_exits_2(tmp_path, capsys, case, message):
    folder = _write_case(tmp_path, case)
    rc = main(["register", "--contours", str(folder), "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_register_unknown_config_key_exits_2(tmp_path, capsys):
    config = tmp_path / "c.yaml"
    config.write_text("register:\n  bnad: 0.3\n")
    rc = main(["register", "--contours", str(truth_folder("phantom01")), "--config", str(config),
               "--out", str(tmp_path / "out")])
    assert rc == 2 and "register.bnad: unknown key" in capsys.readouterr().err


def _phantom01_with(tmp_path, *register_keys: str):
    """phantom01's true contours and a quick config with these ``register:`` keys (and band 0.4)."""
    folder = truth_folder("phantom01")
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    config = tmp_path / "config.yaml"
    config.write_text(QUICK + "register:\n  band: 0.4\n" + "".join(f"  {k}\n" for k in register_keys))
    return folder, config


def test_a_pilot_that_squeezes_the_wall_backs_the_warp_off(tmp_path, capsys):
    """register.pilot_min_volume_ratio: a pilot that flattens a tetrahedron below it counts as
    failed like a divergence; with local_backoffs the warp is first halved where it failed,
    then everywhere, and with a bound no beat can keep, every mesh fails: exit 2 naming it."""
    folder, config = _phantom01_with(tmp_path, "pilot_min_volume_ratio: 0.999", "local_backoffs: 1",
                                     "pilot_contraction_backoffs: [0.5]")
    rc = main(["register", "--contours", str(folder), "--config", str(config), "--out", str(tmp_path / "out"),
               "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "diverged on every adapted mesh" in err and "after local back-offs" in err
    assert "of its rest volume" in err and "halved around node" in err
    assert "with the active contraction at 1, 0.5 of the config's" in err.strip().splitlines()[-1]
    assert not (tmp_path / "out").exists()


def test_a_heart_that_buckles_under_the_generic_beat_is_registered_with_a_weaker_one(tmp_path, capsys, monkeypatch):
    """register.pilot_contraction_backoffs: with a bound on the squeeze that the generic beat
    breaks on every warp of phantom01's fit (its tetrahedra keep at most 0.79 of their volume)
    but half its contraction keeps (0.95), the heart is registered again at half the gains:
    it runs through, says so, records the scale, and the tuned pilot starts from it."""
    from heartsteer.registration import pipeline

    folder, config = _phantom01_with(tmp_path, "pilot_min_volume_ratio: 0.9", "local_backoffs: 0",
                                     "pilot_fit_runs: 3")
    out = tmp_path / "out"
    fits = []

    def counted(*args, **kwargs):
        fits.append(1)
        return register_mesh(*args, **kwargs)

    register_mesh = pipeline.register_mesh
    monkeypatch.setattr(pipeline, "register_mesh", counted)
    rc = main(["register", "--contours", str(folder), "--config", str(config), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "diverged on every adapted mesh with the active contraction at 1 of the config's; trying 0.5" in err
    summary = json.loads((out / "registration.json").read_text())
    assert summary["pilot_contraction_scale"] == 0.5
    [failed] = summary["pilot_contraction_failed"]
    assert failed["pilot_contraction_scale"] == 1.0 and "diverged on every adapted mesh" in failed["error"]
    # one fit per RV apex height: the round at the weaker beat reuses the one the failed round made
    assert len(fits) == len(summary["template"].get("rv_apex_fraction_tried", [None]))
    assert summary["warp_fraction"] == 1.0 and summary["pilot_attempts"] == []
    start = summary["pilot_fit"]["start"]
    assert start["lv_free_wall"] == start["septum"] == start["rv_free_wall"] == 0.5
    gains = yamlfile.load(out / "pilot.yaml")["heartbeat"]["gains"]
    assert gains["lv_free_wall"] < 1.0 and gains["rv_free_wall"] < 1.0


def _with_an_apical_rv_slice(tmp_path):
    """phantom01's true contours plus a slice 4 mm beyond its most apical one that shows RV
    (slice 7's, projected onto it) at every frame: a patient whose RV reaches further toward
    the apex than the generic heart's."""
    import dataclasses

    from heartsteer.imaging.stack import SliceContour

    folder = truth_folder("phantom01")
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    records = gpfile.read_gpfiles(folder)
    slices = gpfile.read_slice_info(folder / "SliceInfoFile.txt")
    info = {s.slice_id: s for s in slices}
    last = max(info)
    normal = np.cross(info[last].orientation[:3], info[last].orientation[3:])
    extra = dataclasses.replace(info[last], slice_id=last + 1,
                                position=info[last].position + 0.4 * (info[last].position - info[last - 1].position))
    for r in [r for r in records if r.slice_id == last - 1 and r.kind in ("SAX_RV_FREEWALL", "SAX_RV_SEPTUM")]:
        pts = r.points - np.outer((r.points - extra.position) @ normal, normal)
        records.append(SliceContour(frame=r.frame, slice_id=extra.slice_id, kind=r.kind, points=pts,
                                    weights=np.ones(len(pts))))
    out = tmp_path / "contours"
    gpfile.write_gpfiles(out, records)
    gpfile.write_slice_info(out / "SliceInfoFile.txt", [*slices, extra])
    return out


def test_a_pilot_that_leaves_rv_contours_unreached_is_registered_again_with_a_lower_rv_apex(tmp_path, capsys):
    contours = _with_an_apical_rv_slice(tmp_path)
    config = tmp_path / "config.yaml"
    config.write_text(QUICK)
    out = tmp_path / "out"
    assert main(["register", "--contours", str(contours), "--config", str(config), "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "registration.json").read_text())
    tried = summary["template"]["rv_apex_fraction_tried"]
    assert [t["rv_apex_fraction"] for t in tried] == [0.2, 0.14], tried
    assert tried[0]["pilot_rv_endo_missed"] > 0 and tried[1]["pilot_rv_endo_missed"] == 0
    assert summary["template"]["rv_apex_fraction"] == 0.14
    assert summary["targets"]["pilot_contour_distance_mm"]["rv_endo"]["missed"] == 0
    assert summary["seconds"]["rv_apex_retries"] > 0
    assert "RV contours unreached with the RV apex at 0.2" in capsys.readouterr().err
    # the kept heart's targets reach the added slice (9)
    assert np.any(edits.read_target_table(out / "targets.h5")["slice"] == 9)


def test_a_lower_rv_apex_whose_pilot_runs_on_no_mesh_keeps_the_height_that_ran(tmp_path, capsys, monkeypatch):
    """The patient of the test above, with the lower RV apex's pilot diverging on every adapted
    mesh: the search stops there and keeps the first height (its pilot ran, missing RV
    contours), with its own mesh on disk; it does not start over at a weaker contraction."""
    from heartsteer.errors import UnstablePilotError
    from heartsteer.registration import pipeline

    contours = _with_an_apical_rv_slice(tmp_path)
    config = tmp_path / "config.yaml"
    config.write_text(QUICK)
    out = tmp_path / "out"
    calls, kept = [], []

    def second_fails(fit, run_pilot, **kwargs):
        calls.append(1)
        if len(calls) == 2:   # its mesh is written (and beats) before it fails
            run_pilot(fit.mesh)
            raise UnstablePilotError("the pilot diverged on every adapted mesh tried (warp fractions 1)")
        result = first_stable(fit, run_pilot, **kwargs)
        kept.append(result[0])
        return result

    first_stable = pipeline.first_stable
    monkeypatch.setattr(pipeline, "first_stable", second_fails)
    assert main(["register", "--contours", str(contours), "--config", str(config), "--out", str(out), "--quiet"]) == 0
    assert len(calls) == 2
    assert "with the RV apex at 0.14 of the LV's length" in capsys.readouterr().err
    summary = json.loads((out / "registration.json").read_text())
    tried = summary["template"]["rv_apex_fraction_tried"]
    assert [t["rv_apex_fraction"] for t in tried] == [0.2, 0.14]
    assert tried[0]["pilot_rv_endo_missed"] > 0 and "diverged on every adapted mesh" in tried[1]["error"]
    assert summary["template"]["rv_apex_fraction"] == 0.2
    assert summary["pilot_contraction_scale"] == 1.0 and summary["pilot_contraction_failed"] == []
    # the mesh on disk is the kept height's, not the failed one's last candidate
    np.testing.assert_array_equal(meshvtu.read(out / "mesh_ed.vtu", name="heart").points, kept[0].points)
    assert summary["targets"]["pilot_contour_distance_mm"]["rv_endo"]["missed"] == tried[0]["pilot_rv_endo_missed"]


def test_register_without_tuning_writes_the_configs_own_pilot_coefficients(registered):
    """pilot.yaml always exists (the workflow's simulate rule reads it); untuned, it changes nothing."""
    from heartsteer.config import deep_merge, load_config
    from heartsteer.io import yamlfile

    rc, out = registered
    summary = json.loads((out / "registration.json").read_text())
    assert summary["pilot_fit"] == {"enabled": False}
    fragment = yamlfile.load(out / "pilot.yaml")
    config = load_config(scene="heart")
    assert deep_merge(config, fragment) == config


def test_register_with_a_tuned_pilot_records_the_fit_and_simulate_beats_with_it(tmp_path):
    """tune_pilot: the fitted coefficients reach registration.json and pilot.yaml, and
    `simulate --config CONFIG --config pilot.yaml` rebuilds the very pilot the targets came from."""
    folder = truth_folder("phantom01")
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    config = tmp_path / "config.yaml"
    config.write_text(QUICK + "register:\n  tune_pilot: true\n  pilot_fit_runs: 5\n  pilot_fit_frames: 3\n")
    out = tmp_path / "out"
    assert main(["register", "--contours", str(folder), "--config", str(config), "--out", str(out), "--quiet"]) == 0
    fit = json.loads((out / "registration.json").read_text())["pilot_fit"]
    # the default method: each chamber's gain scaled until the pilot contracts as the images do
    assert fit["enabled"] and 1 < fit["runs"] <= 5 and len(fit["history"]) == fit["runs"]
    matched = fit["distance_mm"]
    for cavity in ("lv_endo", "rv_endo"):   # nearer the images, or within the tolerance already
        assert abs(matched["after"][cavity] - matched["images"][cavity]) <= \
            max(abs(matched["before"][cavity] - matched["images"][cavity]), 0.01), matched
    assert fit["coefficients"] != fit["start"], "the generic beat already contracts as phantom01's images do"
    assert fit["coefficients"]["septum"] == fit["coefficients"]["lv_free_wall"]
    assert set(fit["pilot_contour_distance_mm"]) == {"generic", "tuned"}
    from heartsteer.io import yamlfile

    beat = yamlfile.load(out / "pilot.yaml")["heartbeat"]
    # registration.json rounds the coefficients to 1e-6; pilot.yaml keeps them whole
    assert beat["gains"] == pytest.approx({k: fit["coefficients"][k] for k in beat["gains"]}, abs=1e-6)
    assert beat["systole"] == pytest.approx(fit["coefficients"]["systole"], abs=1e-6)
    pilot = tmp_path / "pilot.h5"
    assert main(["simulate", "--mesh", str(out / "mesh_ed.vtu"), "--config", str(config), "--config",
                 str(out / "pilot.yaml"), "--out", str(pilot), "--quiet"]) == 0
    with h5py.File(pilot) as f:
        stored = json.loads(f.attrs["config_json"])
    assert stored["heartbeat"]["gains"] == beat["gains"] and stored["heartbeat"]["systole"] == beat["systole"]
    assert stored["material"]["youngs_modulus"] == yamlfile.load(out / "pilot.yaml")["material"]["youngs_modulus"]


@pytest.fixture(scope="module")
def two_frame_contours(tmp_path_factory):
    """The default phantom's true contours at end-diastole and end-systole alone, and the
    segment.json cycle of its images (ES at 0.35 of a 0.9 s cycle)."""
    from heartsteer.imaging.phantom import PRESETS, make_phantom

    an = PRESETS["default"]
    t_es = an.systole_fraction * an.period
    stack, _, records = make_phantom("default", frame_times=[0.0, t_es])
    tmp = tmp_path_factory.mktemp("two_frames")
    gpfile.write_gpfiles(tmp / "gp", records, n_frames=2, decimals=1)
    gpfile.write_slice_info(tmp / "gp" / "SliceInfoFile.txt", stack.slices)
    times = tmp / "segment.json"
    times.write_text(json.dumps({"cycle": {"frame_times_s": [0.0, t_es], "cycle_s": stack.slices[0].cycle}}))
    config = tmp / "config.yaml"
    # the linear phase mapping alone, so that only the frame times place end-systole; a coarse mesh
    config.write_text(QUICK + "mesh:\n  resolution: 0.6\nregister:\n  phase_alignment: linear\n")
    return tmp / "gp", times, config, t_es / an.period


def test_register_places_a_two_frame_study_at_its_image_times(tmp_path, two_frame_contours):
    folder, times, config, es_phase = two_frame_contours
    out = tmp_path / "out"
    rc = main(["register", "--contours", str(folder), "--times", str(times), "--config", str(config),
               "--out", str(out), "--quiet"])
    assert rc == 0
    summary = json.loads((out / "registration.json").read_text())
    period = summary["period_s"]
    # end-systole at 0.35 of the cycle, as the images were taken; without the times two frames
    # would be taken as spread evenly over the cycle, end-systole at half of it
    np.testing.assert_allclose(read_frame_times(out / "targets.h5"), [0.0, es_phase * period], rtol=1e-12)
    assert summary["image_cycle"]["cycle_s"] == pytest.approx(0.9)
    assert edits.read_target_table(out / "targets.h5")["frame"].min() == 1


@pytest.mark.parametrize("cycle, message", [
    ({"frame_times_s": [0.0, 0.2, 0.4]}, "3 frame times for the contours' 2 frames"),
    ({"frame_times_s": [0.3, 0.0]}, "increasing"),
    ({"frame_times_s": [0.0, 0.3], "cycle_s": 0.2}, "longer than the frames' span"),
    (None, "no cycle.frame_times_s"),
])
def test_register_refuses_times_that_do_not_fit(tmp_path, capsys, two_frame_contours, cycle, message):
    folder, _, config, _ = two_frame_contours
    times = tmp_path / "segment.json"
    times.write_text(json.dumps({"cycle": cycle} if cycle is not None else {"patient": "x"}))
    rc = main(["register", "--contours", str(folder), "--times", str(times), "--config", str(config),
               "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and "Traceback" not in err, err
    assert not (tmp_path / "out").exists()
