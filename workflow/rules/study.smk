# Studies: every patient of the study under every named run (configs/studies/<study>.yaml),
# each a complete patient run under results/study/{study}/{run}/{patient}/, then one
# comparison page. The stage rules are reused with the run's folder and its own settings.


use rule stage_config as study_config with:
    output:
        "results/study/{study}/{run}/{patient}/config.yaml",
    log:
        "logs/study/{study}/{run}/config/{patient}.log",
    params:
        run=study_run_settings,


use rule segment as study_segment with:
    input:
        images=patient_images,
        config="results/study/{study}/{run}/{patient}/config.yaml",
    output:
        guidepoints=directory("results/study/{study}/{run}/{patient}/segment/guidepoints"),
        labels="results/study/{study}/{run}/{patient}/segment/labels.nii.gz",
        overlays=directory("results/study/{study}/{run}/{patient}/segment/overlays"),
        summary="results/study/{study}/{run}/{patient}/segment/segment.json",
    log:
        "logs/study/{study}/{run}/segment/{patient}.log",


use rule register as study_register with:
    input:
        guidepoints="results/study/{study}/{run}/{patient}/segment/guidepoints",
        times="results/study/{study}/{run}/{patient}/segment/segment.json",
        config="results/study/{study}/{run}/{patient}/config.yaml",
    output:
        mesh="results/study/{study}/{run}/{patient}/register/mesh_ed.vtu",
        targets="results/study/{study}/{run}/{patient}/register/targets.h5",
        summary="results/study/{study}/{run}/{patient}/register/registration.json",
        tuned="results/study/{study}/{run}/{patient}/register/pilot.yaml",
    log:
        "logs/study/{study}/{run}/register/{patient}.log",


use rule simulate as study_simulate with:
    input:
        mesh="results/study/{study}/{run}/{patient}/register/mesh_ed.vtu",
        config="results/study/{study}/{run}/{patient}/config.yaml",
        tuned="results/study/{study}/{run}/{patient}/register/pilot.yaml",
    output:
        pilot="results/study/{study}/{run}/{patient}/simulate/pilot.h5",
        pvd="results/study/{study}/{run}/{patient}/simulate/pilot.pvd",
        frames=directory("results/study/{study}/{run}/{patient}/simulate/pilot"),
    log:
        "logs/study/{study}/{run}/simulate/{patient}.log",


use rule control as study_control with:
    input:
        pilot="results/study/{study}/{run}/{patient}/simulate/pilot.h5",
        targets="results/study/{study}/{run}/{patient}/register/targets.h5",
        config="results/study/{study}/{run}/{patient}/config.yaml",
    output:
        controlled="results/study/{study}/{run}/{patient}/control/controlled.h5",
        pvd="results/study/{study}/{run}/{patient}/control/controlled.pvd",
        frames=directory("results/study/{study}/{run}/{patient}/control/controlled"),
    log:
        "logs/study/{study}/{run}/control/{patient}.log",


use rule patient_report as study_patient_report with:
    input:
        images=patient_images,
        config="results/study/{study}/{run}/{patient}/config.yaml",
        segment="results/study/{study}/{run}/{patient}/segment/segment.json",
        overlays="results/study/{study}/{run}/{patient}/segment/overlays",
        registration="results/study/{study}/{run}/{patient}/register/registration.json",
        targets="results/study/{study}/{run}/{patient}/register/targets.h5",
        pilot="results/study/{study}/{run}/{patient}/simulate/pilot.h5",
        pilot_pvd="results/study/{study}/{run}/{patient}/simulate/pilot.pvd",
        controlled="results/study/{study}/{run}/{patient}/control/controlled.h5",
        controlled_pvd="results/study/{study}/{run}/{patient}/control/controlled.pvd",
    output:
        metrics="results/study/{study}/{run}/{patient}/metrics.json",
        html="results/study/{study}/{run}/{patient}/report.html",
    log:
        "logs/study/{study}/{run}/report/{patient}.log",


rule study_report:
    input:
        study_run_reports,
    output:
        report(
            "results/study/{study}/report.html",
            caption="../report/study.rst",
            category="Study",
        ),
    log:
        "logs/study/{study}/report.log",
    params:
        exe=HEARTSTEER,
        runs=study_run_dirs,
        labels=study_run_labels,
    conda:
        "../envs/heartsteer.yaml"
    shell:
        "{params.exe} study --runs {params.runs:q} --labels {params.labels:q} --out {output} > {log} 2>&1"
