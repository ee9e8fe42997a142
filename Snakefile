# heartsteer workflow: index only (see workflow/rules/).
from snakemake.utils import min_version, validate

min_version("9.0")


configfile: "configs/config.yaml"


validate(config, "workflow/schemas/config.schema.yaml")


include: "workflow/rules/common.smk"
include: "workflow/rules/demo.smk"


rule all:
    input:
        demo_outputs(),
