"""The state point an MD or map stage hands on (``state_point.json``) and the name of its CG
trajectory: a module of its own, importing nothing of the later layers, so that the md and map
stages' code hash (docs/design.md §8) does not cover the estimators, engine or validation that
read it (an edit there reran a 12-minute MD)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mzdpd.io.atomic import atomic_write_json, finite_or_none

STATE_POINT = "state_point.json"
CG_TRAJECTORY = "cg.h5md"


def write_state_point(folder: Path, **values: Any) -> None:
    """``state_point.json`` of an MD or map stage: kT (kJ/mol), box (nm), bead types and masses
    (amu), bead counts, the CG frame spacing (ps), the MD pressure (kJ mol⁻¹ nm⁻³) and
    temperature (K) with errors, the simulated time (ps) and the MD CPU seconds."""
    atomic_write_json(Path(folder) / STATE_POINT, finite_or_none(values))


def state_point(context, *names: str) -> dict[str, Any]:
    """The state point of the MD (or map) stage among the context's inputs."""
    return json.loads((context.input(*(names or ("md", "map"))) / STATE_POINT).read_text())
