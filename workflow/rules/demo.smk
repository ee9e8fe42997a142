# Demo scenes of the deformable engine (`snakemake demo_scenes`): simulate, then write a
# ParaView series to results/demo/<scene>/.


rule demo_scenes:
    input:
        demo_outputs(),


rule simulate_scene:
    input:
        config=scene_config,
    output:
        "results/demo/{scene}/{scene}.h5",
    log:
        "logs/demo/simulate/{scene}.log",
    params:
        exe=HEARTSTEER,
    wildcard_constraints:
        scene="thin_shell|skirt|heart",
    conda:
        "../envs/heartsteer.yaml"
    shell:
        "{params.exe} simulate --scene {wildcards.scene} --config {input.config} "
        "--out {output} > {log} 2>&1"


rule export_scene:
    input:
        "results/demo/{scene}/{scene}.h5",
    output:
        "results/demo/{scene}/{scene}.pvd",
    log:
        "logs/demo/export/{scene}.log",
    params:
        exe=HEARTSTEER,
        outdir=subpath(output[0], parent=True),
    conda:
        "../envs/heartsteer.yaml"
    shell:
        "{params.exe} export {input} --out {params.outdir} > {log} 2>&1"
