# Stage 4: the controlled run, steered through the image targets, and its ParaView series.


rule control:
    input:
        pilot="results/{patient}/simulate/pilot.h5",
        targets="results/{patient}/register/targets.h5",
        config="results/{patient}/config.yaml",
    output:
        controlled="results/{patient}/control/controlled.h5",
        pvd="results/{patient}/control/controlled.pvd",
        frames=directory("results/{patient}/control/controlled"),
    log:
        "logs/control/{patient}.log",
    params:
        exe=HEARTSTEER,
        vtkdir=subpath(output.pvd, parent=True),
    conda:
        "../envs/heartsteer.yaml"
    shell:
        "{params.exe} control --pilot {input.pilot} --targets {input.targets} --config {input.config} "
        "--out {output.controlled} --vtk {params.vtkdir} > {log} 2>&1"
