# Profile of the cluster-generic executor test: jobs go through submit.sh / status.sh as
# they would through sbatch / squeue (every job a separate snakemake process).
executor: cluster-generic
cluster-generic-submit-cmd: "sh tests/workflow/cluster/submit.sh {rule}"
cluster-generic-status-cmd: "sh tests/workflow/cluster/status.sh"
jobs: 2
latency-wait: 10
max-status-checks-per-second: 2
# The stand-in queue answers at once; snakemake's default of 10 s between status checks
# would add up to 10 s of waiting to every job (and at shutdown) for nothing.
seconds-between-status-checks: 1
printshellcmds: true
default-resources:
  mem_mb: 1000
