"""dpd: the built-in engine on the model and start the scene gives."""

from mzdpd.workflows import _stages as s

from mzdpd.pipeline.graph import Stage, Workflow

WORKFLOW = Workflow(
    name="dpd",
    description="the DPD engine on a given CG model",
    tables=("system", "model", "dpd"),
    stages=(
        Stage(
            "dpd",
            "mzdpd.pipeline.stages.dpd:run_scene_model",
            config=("scene.seed", "system", "model", "dpd"),
            libraries=s.NUMERIC,
        ),
        s.run_report("dpd"),
    ),
    default_outputs=("report",),
)
