# Every stage of a run reads one stage config file (--config): the run's settings, checked
# against the stages' own schemas once, before any stage starts. `run` holds a study run's
# own settings (workflow/rules/study.smk); a patient run has none.


# Writing a run's config file takes a second: never worth a cluster job.
localrules:
    stage_config,
    study_config,


rule stage_config:
    output:
        "results/{patient}/config.yaml",
    log:
        "logs/config/{patient}.log",
    params:
        exe=HEARTSTEER,
        settings=settings_json(config["settings"]),
        run=settings_json({}),
    conda:
        "../envs/heartsteer.yaml"
    shell:
        "{params.exe} config --set {params.settings:q} --set {params.run:q} --out {output} > {log} 2>&1"
