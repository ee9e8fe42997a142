$schema: "https://json-schema.org/draft/2020-12/schema"
description: >
  One row of the patients table (configs/patients.tsv, tab-separated, with a header line).
  Each patient becomes results/<patient>/.
type: object
additionalProperties: false
required: [patient, path, format]
properties:
  patient:
    type: string
    pattern: "^[A-Za-z0-9][A-Za-z0-9_-]*$"
    not:
      enum: [study, demo]
    description: >
      Patient id: the results folder's name and the only identifier written to any output
      (DICOM header fields never are). Letters, digits, '_' and '-'; 'study' and 'demo'
      are reserved for results/study/ and results/demo/.
    default: patient
  path:
    type: string
    minLength: 1
    description: >
      The patient's image folder (DICOM series, ACDC-style NIfTI, or PNG + JSON), relative
      to the working directory or absolute.
    default: sample_data/phantom01/nifti
  format:
    enum: [dicom, nifti, png]
    description: Image format of the folder (heartsteer segment --format).
    default: nifti
