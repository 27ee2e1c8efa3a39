"""md → (map on the fly) → rdf → bi / fm / ibi → friction → model → dpd → validate → report."""

from mzdpd.workflows import _stages as s

from mzdpd.pipeline.graph import Workflow

WORKFLOW = Workflow(
    name="mzdpd",
    description="OpenMM MD mapped on the fly, estimators, the CG model, DPD and validation",
    tables=("md", "mapping", "estimate", "dpd"),
    optional_tables=("validate",),
    stages=(s.md(), *s.estimators("md"), s.model("md"), *s.dynamics("md")),
    default_outputs=("report",),
)
