"""Stage ``timestep`` (run for ``dpd.dt = "auto"``): the largest safe time step of the model.

A short engine sweep (:func:`~mzdpd.validation.sweep.engine_sweep`) of the model stage's model,
from the last mapped frame, with ``dpd.integrator`` at each candidate Δt (``validate.sweep_dt``,
default :data:`DEFAULT_AUTO_DT`) for ``validate.sweep_ps`` each (default ``dpd.steps`` × the
smallest candidate), measured against the MD target g(r); then
:func:`~mzdpd.validation.sweep.recommend_dt` picks the cheapest Δt whose errors stay within the
noise (:data:`~mzdpd.validation.sweep.DT_RULE`). Writes ``timestep.json`` (the choice, its rule
and checks, the sweep rows), which the ``dpd`` stage reads; the graph stays one-way
(model → timestep → dpd).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mzdpd.io.atomic import atomic_write_json, finite_or_none
from mzdpd.pipeline.stages.common import cg_start_state, load_rdf, state_point
from mzdpd.pipeline.stages.estimate import MODEL_FILE, RDF_FILE

TIMESTEP_FILE = "timestep.json"

#: Candidate time steps (ps) of ``dpd.dt = "auto"`` without ``validate.sweep_dt``: doublings
#: from 0.005 ps (the star melt's MD step) to 0.16 ps.
DEFAULT_AUTO_DT = (0.005, 0.01, 0.02, 0.04, 0.08, 0.16)


def auto_dt(scene) -> bool:
    """Whether the scene asks the pipeline to choose the time step (``dpd.dt = "auto"``)."""
    return scene.dpd is not None and scene.dpd.dt == "auto"


def candidates(scene) -> tuple[float, ...]:
    """The time steps (ps) the choice is made among, in increasing order."""
    val = scene.validate_
    given = tuple(val.sweep_dt) if val is not None and val.sweep_dt else DEFAULT_AUTO_DT
    return tuple(sorted({float(dt) for dt in given}))


def read_choice(folder: Path) -> dict[str, Any]:
    """The choice the stage wrote in ``folder`` (``timestep.json``'s ``choice``)."""
    return json.loads((Path(folder) / TIMESTEP_FILE).read_text())["choice"]


def run(context) -> dict[str, Any]:
    from mzdpd.config.errors import ConfigError
    from mzdpd.model import CGModel
    from mzdpd.validation.sweep import SWEEP_UNITS, engine_sweep, recommend_dt

    scene, sp = context.scene, state_point(context)
    dpd, val = scene.dpd, scene.validate_
    dts = candidates(scene)
    duration = (val.sweep_ps if val is not None else None) or dpd.steps * dts[0]
    target = load_rdf(context.input("rdf") / RDF_FILE)
    model = CGModel.load(context.input("model") / MODEL_FILE)
    context.log(
        f'dpd.dt = "auto": sweeping {dpd.integrator} at dt = {", ".join(f"{x:g}" for x in dts)} '
        f"ps, {duration:g} ps each"
    )
    sweep = engine_sweep(
        model,
        cg_start_state(context),
        sp["kT"],
        [(dpd.integrator, dt) for dt in dts],
        duration,
        seed=scene.scene.seed,
        reference_rdf=(target["r"], target["g"], target["g_error"]),
        equilibration_ps=dpd.equilibration_steps * dts[0],
        rdf_r_max=float(target["edges"][-1]),
        lambda_=dpd.lambda_,
        conservative_substeps=dpd.conservative_substeps,
        max_temperature_ratio=dpd.max_temperature_ratio,
    )
    choice = recommend_dt(sweep.rows, dpd.integrator)
    atomic_write_json(
        context.folder / TIMESTEP_FILE,
        finite_or_none(
            {
                "choice": choice.as_dict(),
                "candidates": list(dts),
                "sweep_ps": duration,
                "rows": sweep.rows,
                "units": dict(SWEEP_UNITS),
            }
        ),
    )
    if choice.dt is None:
        raise ConfigError(
            f'{scene.source}: dpd.dt = "auto": no swept time step meets the rule ({choice.reason}'
            "); give smaller validate.sweep_dt or dpd.dt in ps"
        )
    context.log(f'dpd.dt = "auto": {choice.reason}')
    return {"dt": choice.dt, "integrator": choice.integrator, "reason": choice.reason}
