# Stage 3: the pilot, one heartbeat of the patient-adapted heart, and its ParaView series.


rule simulate:
    input:
        mesh="results/{patient}/register/mesh_ed.vtu",
        config="results/{patient}/config.yaml",
        tuned="results/{patient}/register/pilot.yaml",
    output:
        pilot="results/{patient}/simulate/pilot.h5",
        pvd="results/{patient}/simulate/pilot.pvd",
        frames=directory("results/{patient}/simulate/pilot"),
    log:
        "logs/simulate/{patient}.log",
    params:
        exe=HEARTSTEER,
        vtkdir=subpath(output.pvd, parent=True),
    conda:
        "../envs/heartsteer.yaml"
    shell:
        "{params.exe} simulate --mesh {input.mesh} --config {input.config} --config {input.tuned} "
        "--out {output.pilot} --vtk {params.vtkdir} > {log} 2>&1"
