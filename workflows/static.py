"""md → (map on the fly) → rdf → bi / fm / ibi → potential: structure only, no friction."""

from mzdpd.workflows import _stages as s

from mzdpd.pipeline.graph import Workflow

WORKFLOW = Workflow(
    name="static",
    description="OpenMM MD mapped on the fly and the potentials of mean force",
    tables=("md", "mapping", "estimate"),
    stages=(s.md(), *s.estimators("md"), s.potential("md")),
    default_outputs=("potential",),
)
