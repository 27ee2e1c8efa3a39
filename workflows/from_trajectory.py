"""map (an existing trajectory) → rdf → bi / fm / ibi → friction → model → dpd → validate
→ report. No stage imports OpenMM (the map stage does only to read a System XML)."""

from mzdpd.workflows import _stages as s

from mzdpd.pipeline.graph import Workflow

WORKFLOW = Workflow(
    name="from_trajectory",
    description="an existing trajectory mapped, estimators, the CG model, DPD and validation",
    tables=("trajectory", "estimate", "dpd"),
    optional_tables=("validate",),
    stages=(s.map_(), *s.estimators("map"), s.model("map"), *s.dynamics("map")),
    default_outputs=("report",),
)
