# Helpers shared by the rules: the patients table, each run's stage settings, the targets.
# No science here: the rules call the heartsteer CLI.

import csv
import json


HEARTSTEER = config["heartsteer"]
DEMO_SCENES = config["demo_scenes"]
STUDY = config["study"]
ID = r"[A-Za-z0-9][A-Za-z0-9_-]*"


wildcard_constraints:
    patient=ID,
    study=ID,
    run=r"[A-Za-z0-9][A-Za-z0-9_.-]*",


def read_patients(path):
    """The patients table as {patient id: row}, every row checked against its schema."""
    with open(path, newline="", encoding="utf-8") as table:
        rows = [row for row in csv.DictReader(table, delimiter="\t") if any(row.values())]
    patients = {}
    for row in rows:
        validate(row, "../schemas/patients.schema.yaml")
        if row["patient"] in patients:
            raise ValueError(f"{path}: patient {row['patient']!r} is listed twice")
        patients[row["patient"]] = row
    if not patients:
        raise ValueError(f"{path}: no patients")
    return patients


PATIENTS = read_patients(config["patients"])


# Patient runs -------------------------------------------------------------------------


def patient_images(wildcards):
    return PATIENTS[wildcards.patient]["path"]


def patient_format(wildcards):
    return PATIENTS[wildcards.patient]["format"]


def settings_json(settings):
    """Stage settings as one JSON argument for `heartsteer config --set` (the sections that
    validate() filled in empty are left out: they mean the stage's defaults)."""
    given = {key: value for key, value in settings.items() if value}
    return json.dumps(given, sort_keys=True, separators=(",", ":"))


def patient_outputs(patients):
    return expand(
        [
            "results/{patient}/report.html",
            "results/{patient}/metrics.json",
            "results/{patient}/simulate/pilot.pvd",
            "results/{patient}/control/controlled.pvd",
            "results/{patient}/images/images.pvd",
        ],
        patient=patients,
    ) + ["results/indices.csv"]


def patient_indices(wildcards):
    return expand("results/{patient}/indices.csv", patient=list(PATIENTS))


# Studies ------------------------------------------------------------------------------


def study_patients():
    chosen = STUDY["patients"] or list(PATIENTS)
    unknown = [p for p in chosen if p not in PATIENTS]
    if unknown:
        raise ValueError(
            f"study {STUDY['name']}: patient(s) {', '.join(unknown)} are not in {config['patients']}"
        )
    return chosen


def study_run_settings(wildcards):
    return settings_json(STUDY["runs"][wildcards.run])


def study_run_dirs(wildcards):
    """Every run × patient folder of the study, in the order of the config."""
    return expand(
        "results/study/{study}/{run}/{patient}",
        study=wildcards.study,
        run=list(STUDY["runs"]),
        patient=study_patients(),
    )


def study_run_labels(wildcards):
    return expand("{run}/{patient}", run=list(STUDY["runs"]), patient=study_patients())


def study_run_reports(wildcards):
    return expand(
        "results/study/{study}/{run}/{patient}/{name}",
        study=wildcards.study,
        run=list(STUDY["runs"]),
        patient=study_patients(),
        name=["metrics.json", "report.html"],
    )


# Targets ------------------------------------------------------------------------------


def demo_outputs():
    return expand("results/demo/{scene}/{scene}.pvd", scene=DEMO_SCENES)


def scene_config(wildcards):
    return f"configs/scenes/{wildcards.scene}.yaml"


def all_outputs():
    """A study's comparison page when a study is configured, else every patient's results."""
    if STUDY["name"]:
        return [f"results/study/{STUDY['name']}/report.html"]
    return patient_outputs(list(PATIENTS))
