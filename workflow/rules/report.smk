# Stage 5: metrics.json and the patient's report.html from everything above.


rule patient_report:
    input:
        config="results/{patient}/config.yaml",
        segment="results/{patient}/segment/segment.json",
        overlays="results/{patient}/segment/overlays",
        registration="results/{patient}/register/registration.json",
        targets="results/{patient}/register/targets.h5",
        pilot="results/{patient}/simulate/pilot.h5",
        pilot_pvd="results/{patient}/simulate/pilot.pvd",
        controlled="results/{patient}/control/controlled.h5",
        controlled_pvd="results/{patient}/control/controlled.pvd",
    output:
        metrics=report(
            "results/{patient}/metrics.json",
            caption="../report/metrics.rst",
            category="Patients",
            subcategory="{patient}",
        ),
        html=report(
            "results/{patient}/report.html",
            caption="../report/patient_report.rst",
            category="Patients",
            subcategory="{patient}",
        ),
    log:
        "logs/report/{patient}.log",
    params:
        exe=HEARTSTEER,
        results=subpath(output.html, parent=True),
    conda:
        "../envs/heartsteer.yaml"
    shell:
        "{params.exe} report --results {params.results} --config {input.config} > {log} 2>&1"
