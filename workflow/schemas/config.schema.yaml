$schema: "https://json-schema.org/draft/2020-12/schema"
description: >
  Configuration of the heartsteer workflow (configs/config.yaml, and a study's
  configs/studies/<study>.yaml given with --configfile). validate() in the Snakefile fills
  the defaults below. The stage settings (settings:, study.runs) are checked in full by
  `heartsteer config` against the stages' own schemas when each run's config file is made.
type: object
additionalProperties: false
$defs:
  stage_settings:
    type: object
    description: >
      A stage config (what `heartsteer <stage> --config FILE` reads): simulation keys
      (heartsteer.config.SCHEMA) and the segment:, register:, control: and report:
      sections. The workflow chooses the scene (the patient heart), so scene is not a key.
    additionalProperties: false
    default: {}
    properties:
      mesh:
        type: object
        description: Geometry keys of the generic heart (e.g. resolution, layers) that register fits.
        default: {}
      material:
        type: object
        description: Mass and spring parameters (density, youngs_modulus, damping_ratio, ...).
        default: {}
      simulation:
        type: object
        description: Time stepping of the pilot and controlled runs (dt, integrator, output_dt, ...).
        default: {}
      anchors:
        type: object
        description: Springs tying the heart's base ring to its rest position.
        default: {}
      heartbeat:
        type: object
        description: Active strain of the myocardium in the pilot (period, systole, fibre, ...).
        default: {}
      solver:
        type: object
        description: CG tolerances and divergence detection.
        default: {}
      segment:
        type: object
        description: Segmentation method (opencv, labels, guidepoints) and the options of heartsteer.imaging.segment.SEGMENT_SCHEMA.
        default: {}
      register:
        type: object
        description: Registration and target options (heartsteer.registration.REGISTER_SCHEMA).
        default: {}
      control:
        type: object
        description: Locally optimal control options (heartsteer.control.options.CONTROL_SCHEMA), e.g. gamma, seek_angle.max_deg, spread.radius.
        default: {}
      report:
        type: object
        description: Options of `heartsteer report` (heartsteer.report.options.REPORT_SCHEMA).
        default: {}
properties:
  heartsteer:
    type: string
    description: The heartsteer executable that every rule calls.
    default: heartsteer
  patients:
    type: string
    description: >
      Tab-separated table of patients (columns patient, path, format; see
      workflow/schemas/patients.schema.yaml). Paths are relative to the working directory
      or absolute.
    default: configs/patients.tsv
  settings:
    $ref: "#/$defs/stage_settings"
    description: >
      Stage settings of every patient run (results/<patient>/config.yaml). Empty: the
      stages' built-in defaults.
    default: {}
  study:
    type: object
    description: >
      A study: the same patients run under several settings, compared on one page. With no
      name (the default) the workflow runs the patients; a study config file
      (configs/studies/<study>.yaml, given with --configfile) sets one.
    additionalProperties: false
    default: {}
    properties:
      name:
        type: string
        pattern: "^([A-Za-z0-9][A-Za-z0-9_-]*)?$"
        description: Study name; its results go to results/study/<name>/. Empty (the default) means no study.
        default: ""
      description:
        type: string
        description: One line about what the study compares (for people reading the config).
        default: ""
      patients:
        type: array
        description: Patient ids of the patients table to run (empty, the default, runs all of them).
        items:
          type: string
        uniqueItems: true
        default: []
      runs:
        type: object
        description: >
          Named runs. Each maps to stage settings deep-merged over the top-level settings:
          (an empty mapping is the baseline). Every run is a complete patient run under
          results/study/<name>/<run>/<patient>/, so any stage's keys may be swept.
        propertyNames:
          pattern: "^[A-Za-z0-9][A-Za-z0-9_.-]*$"
        additionalProperties:
          $ref: "#/$defs/stage_settings"
        default: {}
    if:
      required: [name]
      properties:
        name:
          minLength: 1
    then:
      properties:
        runs:
          minProperties: 1
  demo_scenes:
    type: array
    description: Engine demo scenes simulated and exported to results/demo/<scene>/ by the demo_scenes target.
    items:
      enum: [thin_shell, skirt, heart]
    uniqueItems: true
    default: [thin_shell, skirt, heart]
