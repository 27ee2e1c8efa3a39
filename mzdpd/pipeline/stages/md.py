"""Stage ``md``: build the OpenMM system, run the MD protocol and map it on the fly
(docs/design.md §3, §4); resumes from its checkpoints."""

from __future__ import annotations

from typing import Any

from mzdpd.pipeline.stages.state_point import write_state_point


def run(context) -> dict[str, Any]:
    from mzdpd.pipeline.md_scene import run_md_into

    summary = run_md_into(context.scene, context.folder, progress=context.progress, log=context.log)
    point = summary.pop("state_point")
    point["md_cpu_seconds"] = summary["production_cpu_seconds"]
    point["md_wall_seconds"] = summary["production_wall_seconds"]
    # the production dynamics alone (no mapping, pressure or writing): the speed-up's MD side
    point["md_plain_stepping"] = summary.get("plain_stepping")
    point["md_dt"] = summary["dt_ps"]
    write_state_point(context.folder, **point)
    for warning in summary.get("warnings", []):
        context.log(f"warning: {warning}")
    return {
        "temperature_K": summary["temperature"],
        "kT": point["kT"],  # of every later stage: the measured one after an NVE production
        "kT_md_measured": point["kT_md_measured"],
        "pressure": summary["pressure"],
        "energy_drift_kT_per_atom_per_ns": summary.get("energy_drift_kT_per_atom_per_ns"),
        "cg_frames": summary["cg_frames"],
        "production_cpu_seconds": summary["production_cpu_seconds"],
        "plain_stepping": summary.get("plain_stepping"),
    }
