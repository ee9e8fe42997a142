# Stage 1: contours and label maps from the patient's cine images.


rule segment:
    input:
        images=patient_images,
        config="results/{patient}/config.yaml",
    output:
        guidepoints=directory("results/{patient}/segment/guidepoints"),
        labels="results/{patient}/segment/labels.nii.gz",
        overlays=report(
            directory("results/{patient}/segment/overlays"),
            patterns=["{name}.png"],
            caption="../report/overlays.rst",
            category="Segmentation",
            subcategory="{patient}",
        ),
        summary="results/{patient}/segment/segment.json",
    log:
        "logs/segment/{patient}.log",
    params:
        exe=HEARTSTEER,
        format=patient_format,
        outdir=subpath(output.summary, parent=True),
    conda:
        "../envs/heartsteer.yaml"
    shell:
        "{params.exe} segment --input {input.images:q} --format {params.format} "
        "--patient-id {wildcards.patient} --config {input.config} --out {params.outdir} > {log} 2>&1"
