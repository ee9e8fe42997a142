# Demo scenes of the deformable engine: simulate, then write a ParaView series.


rule simulate_scene:
    input:
        config=scene_config,
    output:
        "results/demo/{scene}/{scene}.h5",
    log:
        "logs/simulate/{scene}.log",
    params:
        exe=HEARTSTEER,
    wildcard_constraints:
        scene="thin_shell|skirt|heart",
    conda:
        "../envs/heartsteer.yaml"
    shell:
        "{params.exe} simulate --scene {wildcards.scene} --config {input.config} "
        "--out {output} 2> {log}"


rule export_scene:
    input:
        "results/demo/{scene}/{scene}.h5",
    output:
        "results/demo/{scene}/{scene}.pvd",
    log:
        "logs/export/{scene}.log",
    params:
        exe=HEARTSTEER,
        outdir=subpath(output[0], parent=True),
    conda:
        "../envs/heartsteer.yaml"
    shell:
        "{params.exe} export {input} --out {params.outdir} 2> {log}"
