# Demo scenes of the deformable engine: simulate, then write a ParaView series.


rule simulate_scene:
    input:
        config=scene_config,
    output:
        "results/demo/{scene}/{scene}.h5",
    log:
        "logs/simulate/{scene}.log",
    wildcard_constraints:
        scene="thin_shell|skirt|heart",
    shell:
        "{HEARTSTEER} simulate --scene {wildcards.scene} --config {input.config} "
        "--out {output} 2> {log}"


rule export_scene:
    input:
        "results/demo/{scene}/{scene}.h5",
    output:
        "results/demo/{scene}/{scene}.pvd",
    log:
        "logs/export/{scene}.log",
    shell:
        "{HEARTSTEER} export {input} --out results/demo/{wildcards.scene} 2> {log}"
