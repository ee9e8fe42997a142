# Running on one machine: snakemake --profile workflow/profiles/local
# (make demo uses it). Threads and resources live here, not in configs/config.yaml.
cores: 2
printshellcmds: true
keep-going: true
rerun-incomplete: true
show-failed-logs: true
# The stages are single-threaded numba/numpy loops: one core each, run side by side.
set-threads:
  segment: 1
  register: 1
  simulate: 1
  control: 1
  patient_report: 1
  study_segment: 1
  study_register: 1
  study_simulate: 1
  study_control: 1
  study_patient_report: 1
  study_report: 1
# mem_mb in MB; with --resources mem_mb=N snakemake keeps the running jobs under N.
default-resources:
  mem_mb: 2000
set-resources:
  control:
    mem_mb: 4000
  study_control:
    mem_mb: 4000
