$schema: "https://json-schema.org/draft/2020-12/schema"
description: Configuration of the heartsteer workflow (configs/config.yaml).
type: object
additionalProperties: false
properties:
  heartsteer:
    type: string
    description: The heartsteer executable that every rule calls.
    default: heartsteer
  demo_scenes:
    type: array
    description: Engine demo scenes simulated and exported to results/demo/<scene>/.
    items:
      enum: [thin_shell, skirt, heart]
    default: [thin_shell, skirt, heart]
