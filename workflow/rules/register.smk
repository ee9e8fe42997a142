# Stage 2: fit the generic heart to the end-diastolic contours; per-frame in-plane targets.


rule register:
    input:
        guidepoints="results/{patient}/segment/guidepoints",
        times="results/{patient}/segment/segment.json",
        config="results/{patient}/config.yaml",
    output:
        mesh="results/{patient}/register/mesh_ed.vtu",
        targets="results/{patient}/register/targets.h5",
        summary="results/{patient}/register/registration.json",
        tuned="results/{patient}/register/pilot.yaml",
    log:
        "logs/register/{patient}.log",
    params:
        exe=HEARTSTEER,
        outdir=subpath(output.summary, parent=True),
    conda:
        "../envs/heartsteer.yaml"
    shell:
        "{params.exe} register --contours {input.guidepoints} --times {input.times} --config {input.config} "
        "--out {params.outdir} > {log} 2>&1"
