"""md: the OpenMM run mapped on the fly, alone."""

from mzdpd.workflows import _stages as s

from mzdpd.pipeline.graph import Workflow

WORKFLOW = Workflow(
    name="md",
    description="OpenMM MD mapped on the fly",
    tables=("md", "mapping"),
    stages=(s.md(), s.run_report("md")),
    default_outputs=("report",),
)
