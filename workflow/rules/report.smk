# Stage 5: the patient's slices as ParaView image planes; metrics.json and report.html from everything above.


rule images:
    input:
        images=patient_images,
        targets="results/{patient}/register/targets.h5",
    output:
        pvd="results/{patient}/images/images.pvd",
        frames=directory("results/{patient}/images/images"),
    log:
        "logs/images/{patient}.log",
    params:
        exe=HEARTSTEER,
        format=patient_format,
        outdir=subpath(output.pvd, parent=True),
    conda:
        "../envs/heartsteer.yaml"
    shell:
        "{params.exe} export --images {input.images:q} --image-format {params.format} "
        "--frame-times {input.targets} --out {params.outdir} > {log} 2>&1"


rule patient_report:
    input:
        images=patient_images,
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
        indices="results/{patient}/indices.csv",
    log:
        "logs/report/{patient}.log",
    params:
        exe=HEARTSTEER,
        results=subpath(output.html, parent=True),
        format=patient_format,
    conda:
        "../envs/heartsteer.yaml"
    shell:
        "{params.exe} report --results {params.results} --images {input.images:q} --image-format {params.format} "
        "--config {input.config} > {log} 2>&1"
