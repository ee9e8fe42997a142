# Running on a SLURM cluster (snakemake-executor-plugin-slurm):
#   snakemake --profile workflow/profiles/slurm
# Each stage of each patient becomes one job; the run's config files are written on the
# submitting machine (localrules). Set slurm_partition / slurm_account for your site,
# here or with --default-resources.
executor: slurm
jobs: 50
latency-wait: 60
printshellcmds: true
keep-going: true
rerun-incomplete: true
retries: 1
set-threads:
  segment: 1
  register: 1
  simulate: 1
  control: 1
  patient_report: 1
  study_report: 1
  study_segment: 1
  study_register: 1
  study_simulate: 1
  study_control: 1
  study_patient_report: 1
# runtime in minutes, mem_mb in MB.
default-resources:
  mem_mb: 2000
  runtime: 30
  cpus_per_task: 1
set-resources:
  segment:
    runtime: 15
  register:
    runtime: 30
  simulate:
    runtime: 20
  control:
    mem_mb: 4000
    runtime: 240
  study_control:
    mem_mb: 4000
    runtime: 240
  patient_report:
    runtime: 20
  study_patient_report:
    runtime: 20
