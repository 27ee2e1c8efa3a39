"""Stage ``dpd``: the built-in engine runs a CG model. In workflow ``dpd`` the model and the
start come from the scene (``[system]``, ``[model]``); after the estimators, the model is the
``model`` stage's and the run starts from the last mapped frame, in the MD box, at the MD k_BT."""

from __future__ import annotations

from typing import Any

from mzdpd.pipeline.stages.common import cg_start_state, load_rdf, state_point
from mzdpd.pipeline.stages.estimate import MODEL_FILE, RDF_FILE


def _summary(result) -> dict[str, Any]:
    s = result.summary
    keep = (
        "kT_kinetic",
        "pressure",
        "pressure_conservative",
        "diffusion_msd",
        "wall_time_s",
        "particle_steps_per_s",
    )
    return {k: s[k] for k in keep if k in s}


def run_scene_model(context) -> dict[str, Any]:
    from mzdpd.pipeline.dpd_scene import run_dpd_scene

    return _summary(
        run_dpd_scene(context.scene, context.folder, progress=context.progress, log=context.log)
    )


def cg_settings(context):
    """The ``[dpd]`` table with the RDF measured on the grid of the MD target RDF, and for
    ``dt = "auto"`` the time step the ``timestep`` stage chose."""
    from mzdpd.pipeline.stages.timestep import auto_dt, read_choice

    edges = load_rdf(context.input("rdf") / RDF_FILE)["edges"] if "rdf" in context.inputs else None
    dpd = context.scene.dpd
    if auto_dt(context.scene):
        dpd = dpd.model_copy(update={"dt": read_choice(context.input("timestep"))["dt"]})
    if edges is None:
        return dpd
    observables = dpd.observables.model_copy(
        update={"rdf_r_max": float(edges[-1]), "rdf_bins": int(edges.size - 1)}
    )
    return dpd.model_copy(update={"observables": observables})


def run(context) -> dict[str, Any]:
    from mzdpd.model import CGModel
    from mzdpd.pipeline.dpd_scene import run_cg

    scene = context.scene
    model = CGModel.load(context.input("model") / MODEL_FILE)
    result = run_cg(
        model,
        cg_start_state(context),
        context.folder,
        kT=state_point(context)["kT"],
        dpd=cg_settings(context),
        seed=scene.scene.seed,
        name=scene.scene.name,
        provenance={"stage": "dpd", "model": model.provenance, "dpd": scene.slice("dpd")},
        progress=context.progress,
        log=context.log,
    )
    out = _summary(result)
    out["dt"] = result.summary["dt"]
    return out
