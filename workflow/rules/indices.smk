# The clinical indices (ARCHITECTURE §12) of every patient, gathered into one table.


rule indices:
    input:
        patient_indices,
    output:
        report(
            "results/indices.csv",
            caption="../report/indices.rst",
            category="Clinical indices",
        ),
    log:
        "logs/indices/indices.log",
    params:
        exe=HEARTSTEER,
    conda:
        "../envs/heartsteer.yaml"
    shell:
        "{params.exe} indices {input} --out {output} > {log} 2>&1"
