"""The workflow lints clean, plans every patient and every study run with the CLI contract's
commands, checks its config and patients table at start, and its profiles parse."""

from __future__ import annotations

import shlex

import yaml

from .conftest import REPO, copy_workflow, job_counts, output, shell_commands, snakemake

STAGES = ("stage_config", "segment", "register", "simulate", "control", "patient_report")


def _patients():
    lines = (REPO / "configs" / "patients.tsv").read_text().splitlines()
    return [line.split("\t") for line in lines[1:] if line.strip()]


def _command(commands, stage, needle):
    found = [c for c in commands if c.startswith(f"heartsteer {stage} ") and needle in c]
    assert len(found) == 1, (stage, needle, commands)
    return shlex.split(found[0])


def _option(argv, name):
    return argv[argv.index(name) + 1]


def test_lint(checkout):
    r = snakemake("--lint", cwd=checkout)
    assert r.returncode == 0, output(r)
    assert "Congratulations" in output(r)


def test_dry_run_plans_every_patient_through_every_stage(checkout):
    r = snakemake("-n", "-p", cwd=checkout)
    assert r.returncode == 0, output(r)
    patients = _patients()
    assert len(patients) == 2
    counts = job_counts(r.stdout)
    assert {stage: counts.get(stage) for stage in STAGES} == {stage: len(patients) for stage in STAGES}
    assert counts["all"] == 1
    commands = shell_commands(r.stdout)
    for patient, path, fmt in patients:
        run = f"results/{patient}"
        config = f"{run}/config.yaml"
        seg = _command(commands, "segment", f"--patient-id {patient}")
        assert (_option(seg, "--input"), _option(seg, "--format"), _option(seg, "--out")) == \
            (path, fmt, f"{run}/segment")
        assert _option(seg, "--config") == config
        reg = _command(commands, "register", f"{run}/")
        assert _option(reg, "--contours") == f"{run}/segment/guidepoints"
        assert _option(reg, "--out") == f"{run}/register"
        sim = _command(commands, "simulate", f"{run}/")
        assert _option(sim, "--mesh") == f"{run}/register/mesh_ed.vtu"
        assert (_option(sim, "--out"), _option(sim, "--vtk")) == (f"{run}/simulate/pilot.h5", f"{run}/simulate")
        ctl = _command(commands, "control", f"{run}/")
        assert _option(ctl, "--pilot") == f"{run}/simulate/pilot.h5"
        assert _option(ctl, "--targets") == f"{run}/register/targets.h5"
        assert (_option(ctl, "--out"), _option(ctl, "--vtk")) == (f"{run}/control/controlled.h5", f"{run}/control")
        rep = _command(commands, "report", f"{run} ")
        assert _option(rep, "--results") == run
        for argv in (reg, sim, ctl, rep):
            assert _option(argv, "--config") == config
        for stage in ("segment", "register", "simulate", "control", "report"):
            assert f"logs/{stage}/{patient}.log" in r.stdout


def test_study_dry_run_runs_every_patient_under_every_run(checkout):
    study = yaml.safe_load((REPO / "configs/studies/control_sweep.yaml").read_text())["study"]
    runs, patients = list(study["runs"]), [p for p, _, _ in _patients()]
    r = snakemake("-n", "-p", "--configfile", "configs/studies/control_sweep.yaml", cwd=checkout)
    assert r.returncode == 0, output(r)
    counts = job_counts(r.stdout)
    n = len(runs) * len(patients)
    assert n >= 4
    assert {s: counts.get(f"study_{s}") for s in ("config", "segment", "register", "simulate", "control",
                                                  "patient_report")} == dict.fromkeys(
        ("config", "segment", "register", "simulate", "control", "patient_report"), n)
    assert counts["study_report"] == 1
    assert "segment" not in counts  # a study does not run the patient workflow as well
    commands = shell_commands(r.stdout)
    argv = _command(commands, "study", "--runs")
    assert _option(argv, "--out") == "results/study/control_sweep/report.html"
    given = argv[argv.index("--runs") + 1: argv.index("--labels")]
    labels = argv[argv.index("--labels") + 1: argv.index("--out")]
    assert given == [f"results/study/control_sweep/{run}/{p}" for run in runs for p in patients]
    assert labels == [f"{run}/{p}" for run in runs for p in patients]
    # each run's own settings reach its config file, over the top-level settings
    configs = [shlex.split(c) for c in commands if c.startswith("heartsteer config ")]
    assert len(configs) == n
    by_out = {_option(c, "--out"): c for c in configs}
    gamma_low = by_out["results/study/control_sweep/gamma_low/phantom01/config.yaml"]
    assert gamma_low[gamma_low.index("--set") + 3] == '{"control":{"gamma_relative":0.01}}'


def test_rule_all_wants_reports_metrics_and_paraview_series(checkout):
    r = snakemake("-n", "--summary", cwd=checkout)
    assert r.returncode == 0, output(r)
    for patient, _, _ in _patients():
        for name in ("report.html", "metrics.json", "simulate/pilot.pvd", "control/controlled.pvd"):
            assert f"results/{patient}/{name}" in r.stdout


def test_bad_patients_table_is_refused_at_start(tmp_path):
    work = copy_workflow(tmp_path / "wf")
    table = work / "configs" / "patients.tsv"
    table.write_text(table.read_text().replace("\tnifti", "\tjpeg"))
    r = snakemake("-n", cwd=work)
    assert r.returncode != 0
    assert "jpeg" in output(r) and "format" in output(r)
    table.write_text("patient\tpath\tformat\nstudy\tsample_data/x\tnifti\n")
    r = snakemake("-n", cwd=work)
    assert r.returncode != 0 and "study" in output(r)


def test_bad_config_key_is_refused_at_start(tmp_path):
    work = copy_workflow(tmp_path / "wf", settings={"setings": {}})
    r = snakemake("-n", "--configfile", "test.yaml", cwd=work)
    assert r.returncode != 0
    assert "setings" in output(r)
    (work / "test.yaml").write_text(yaml.safe_dump({"settings": {"scene": "heart"}}))
    r = snakemake("-n", "--configfile", "test.yaml", cwd=work)
    assert r.returncode != 0 and "scene" in output(r)


def test_validate_fills_defaults(tmp_path):
    """A config file with only the patients table still runs: every other key has a default."""
    work = copy_workflow(tmp_path / "wf")
    (work / "configs" / "config.yaml").write_text("patients: configs/patients.tsv\n")
    r = snakemake("-n", "--quiet", "rules", cwd=work)
    assert r.returncode == 0, output(r)
    assert job_counts(r.stdout)["segment"] == 1


def test_stage_settings_become_the_run_config_file(tmp_path):
    settings = {"settings": {"control": {"gamma_relative": 0.02, "seek_angle": {"max_deg": 90.0}},
                             "register": {"band": 0.4}, "simulation": {"dt": 1.0e-3}}}
    work = copy_workflow(tmp_path / "wf", settings=settings)
    r = snakemake("--cores", "1", "results/phantom01/config.yaml", "--configfile", "test.yaml", cwd=work)
    assert r.returncode == 0, output(r)
    written = yaml.safe_load((work / "results/phantom01/config.yaml").read_text())
    assert written == settings["settings"]
    from heartsteer.config import load_config
    from heartsteer.control import control_options

    assert control_options(written["control"]).seek_angle.max_deg == 90.0
    assert load_config(work / "results/phantom01/config.yaml", scene="heart")["simulation"]["dt"] == 1.0e-3


def test_bad_stage_setting_stops_the_run_before_any_stage(tmp_path):
    work = copy_workflow(tmp_path / "wf", settings={"settings": {"control": {"gama": 0.1}}})
    r = snakemake("--cores", "1", "--configfile", "test.yaml", cwd=work)
    assert r.returncode != 0
    log = (work / "logs/config/phantom01.log").read_text()
    assert "config key control" in log and "gama" in log
    assert not (work / "results/phantom01/segment").exists()
    assert not (work / "results/phantom01/config.yaml").exists()


def test_changed_settings_rerun_the_patient(tmp_path):
    work = copy_workflow(tmp_path / "wf", settings={"settings": {"control": {"gamma_relative": 0.02}}})
    r = snakemake("--cores", "1", "results/phantom01/config.yaml", "--configfile", "test.yaml", cwd=work)
    assert r.returncode == 0, output(r)
    (work / "test.yaml").write_text(yaml.safe_dump({"settings": {"control": {"gamma_relative": 0.03}}}))
    r = snakemake("-n", "results/phantom01/config.yaml", "--configfile", "test.yaml", cwd=work)
    assert r.returncode == 0, output(r)
    assert job_counts(r.stdout)["stage_config"] == 1
    assert "params have changed" in output(r).lower()


def test_local_profile_plans_the_patients(checkout):
    r = snakemake("-n", "--profile", "workflow/profiles/local", cwd=checkout)
    assert r.returncode == 0, output(r)
    assert job_counts(r.stdout)["control"] == 2


def test_slurm_profile_sets_executor_and_per_rule_resources(checkout):
    profile = yaml.safe_load((REPO / "workflow/profiles/slurm/config.yaml").read_text())
    assert profile["executor"] == "slurm"
    assert profile["default-resources"]["mem_mb"] > 0
    for rule in ("segment", "register", "simulate", "control", "patient_report"):
        assert rule in profile["set-threads"]
    r = snakemake("-n", "-p", "--profile", "workflow/profiles/slurm", cwd=checkout)
    assert r.returncode == 0, output(r)
    text = r.stdout
    control_block = text[text.index("rule control:"):]
    control_block = control_block[: control_block.index("\n\n")]
    assert "mem_mb=4000" in control_block and "runtime=240" in control_block
