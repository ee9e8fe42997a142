# heartsteer workflow configuration (`snakemake --cores N` reads this file).
# Every key is described, with its default, in workflow/schemas/config.schema.yaml;
# validate() fills in what is left out. Threads and resources are in workflow/profiles/.

# The heartsteer executable every rule calls. Change it to run another installation
# (e.g. an absolute path to a cluster-wide one).
heartsteer: heartsteer

# The patients to run: a tab-separated table with the columns patient, path, format
# (workflow/schemas/patients.schema.yaml). Each patient gets results/<patient>/.
# Point it at another table to run other patients.
patients: configs/patients.tsv

# Stage settings of every patient run: written, checked against the stages' own schemas,
# to results/<patient>/config.yaml, which every stage reads (--config). An empty section
# (or a missing one) means the stage's built-in defaults. Changing a key reruns the run.
settings:
  # Segmentation (heartsteer.imaging.segment.SEGMENT_SCHEMA). method: opencv segments the
  # images; labels takes given ACDC label maps (NIfTI only); guidepoints takes given GP files.
  # long_axis: false keeps a DICOM study's long-axis views out (default: segmented too).
  segment: {}
  # Registration and targets (heartsteer.registration.REGISTER_SCHEMA), e.g. ed_frame when
  # end-diastole is not the first frame, band for how far from a slice nodes get targets.
  register: {}
  # Simulation keys of the heart (heartsteer.config.SCHEMA): e.g. simulation: {dt: 1.0e-3},
  # heartbeat: {period: 0.8}. They apply to the pilot register simulates, to the pilot
  # and to the controlled run.
  simulation: {}
  # Localized control (heartsteer.control.options.CONTROL_SCHEMA), e.g. gamma (effort
  # weight), seek_angle: {max_deg: ...} (Θ_max), spread: {radius: ...} (mm). Sweep these
  # in a study (configs/studies/) rather than editing them here.
  control: {}
  # Options of `heartsteer report` (heartsteer.report.options.REPORT_SCHEMA).
  report: {}

# A study runs the patients under several settings and compares them on one page;
# leave it empty here and give a study with --configfile configs/studies/<study>.yaml.
study: {}

# Engine demo scenes for the `demo_scenes` target (results/demo/<scene>/). Drop a scene
# to skip it; each one's parameters are in configs/scenes/<scene>.yaml.
demo_scenes: [thin_shell, skirt, heart]
