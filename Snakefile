# heartsteer workflow: index only (see workflow/rules/ and ARCHITECTURE §1, §11).
from snakemake.utils import min_version, validate

min_version("9.0")


configfile: "configs/config.yaml"


validate(config, "workflow/schemas/config.schema.yaml")


report: "workflow/report/workflow.rst"


include: "workflow/rules/common.smk"
include: "workflow/rules/config.smk"
include: "workflow/rules/segment.smk"
include: "workflow/rules/register.smk"
include: "workflow/rules/simulate.smk"
include: "workflow/rules/control.smk"
include: "workflow/rules/report.smk"
include: "workflow/rules/indices.smk"
include: "workflow/rules/study.smk"
include: "workflow/rules/demo.smk"


rule all:
    default_target: True
    input:
        all_outputs(),
