# A study of the control stage's main knobs, one at a time around the defaults:
#   snakemake --cores 2 --configfile configs/studies/control_sweep.yaml
# writes results/study/control_sweep/<run>/<patient>/ (a complete patient run each) and
# the comparison page results/study/control_sweep/report.html.
# Each run's settings are deep-merged over the settings: of configs/config.yaml; key
# names are those of heartsteer.control.options.CONTROL_SCHEMA.
study:
  name: control_sweep
  description: effort weight gamma, widest seek angle theta_max and spread radius of the control forces
  # Patient ids of configs/patients.tsv; empty runs all of them.
  patients: []
  runs:
    # The defaults: gamma from gamma_relative 0.05, theta_max 180 degrees, spread radius
    # three structural spring lengths.
    baseline: {}
    # gamma weighs the control effort |u|^2 against the distance to the target: lower
    # reaches the contours harder, higher keeps the forces (and the deviation) smaller.
    gamma_low:
      control: {gamma_relative: 0.01}
    gamma_high:
      control: {gamma_relative: 0.25}
    # theta_max bounds how far a node may turn away from the pilot's direction per window.
    theta_max_60:
      control: {seek_angle: {max_deg: 60.0}}
    # Spread radius (mm, geodesic): how far each control force is shared with neighbours.
    spread_3mm:
      control: {spread: {radius: 3.0}}
    spread_10mm:
      control: {spread: {radius: 10.0}}
