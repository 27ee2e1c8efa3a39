"""IBI checkpoints: one ``.npz`` per finished iteration (docs/design.md §5).

Checkpoints. With ``checkpoint_dir``, each finished iteration k is written atomically
(:func:`mzdpd.io.atomic.atomic_output`) to ``iteration_{k:03d}.npz``: its record (every pair),
the next potentials U_{k+1}^p and the final engine state. :meth:`IterativeBoltzmannInversion.run`
with the same directory loads the existing files and continues with iteration k + 1 from that
state (the ``initial_state`` argument is then only used if there is no checkpoint). Files of the
single-type format written before multi-type IBI are read as well.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mzdpd.dpd.engine import State
from mzdpd.estimators.ibi.records import IBIIteration, IBIPairRecord
from mzdpd.estimators.rdf import EstimatorError
from mzdpd.io.atomic import atomic_output

__all__ = ["CHECKPOINT_FORMAT", "load_iterations", "save_iteration"]

#: Layout version of the files (1: the single-type format, unprefixed keys).
CHECKPOINT_FORMAT = 2


def save_iteration(
    path: Path, it: IBIIteration, u_next: Sequence[np.ndarray], state: State
) -> None:
    """Write iteration ``it``, the next potentials and the engine state atomically to ``path``."""
    arrays: dict[str, Any] = {
        "format": CHECKPOINT_FORMAT,
        "index": it.index,
        "n_pairs": len(it.pairs),
        "pair_names": np.array([[p.type_a, p.type_b] for p in it.pairs], dtype=str),
        "error": it.error,
        "error_noise": it.error_noise,
        "pressure": it.pressure,
        "pressure_error": it.pressure_error,
        "pressure_shift": it.pressure_shift,
        "production_steps": it.production_steps,
        "equilibration_steps": it.equilibration_steps,
        "wall_s": it.wall_s,
        "cpu_s": it.cpu_s,
        "positions": state.positions,
        "velocities": state.velocities,
        "box": state.box,
        "types": state.types,
        "step": state.step,
        "time": state.time,
    }
    for i, (p, u) in enumerate(zip(it.pairs, u_next, strict=True)):
        for name in ("r", "potential", "force", "rdf_g", "rdf_error"):
            arrays[f"p{i}_{name}"] = getattr(p, name)
        arrays[f"p{i}_error"] = p.error
        arrays[f"p{i}_error_noise"] = p.error_noise
        arrays[f"p{i}_n_updated"] = p.n_updated
        arrays[f"p{i}_next_potential"] = u
    with atomic_output(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


def load_iterations(
    directory: Path, pairs: Sequence[tuple[str, str, np.ndarray]], single_type: str
) -> tuple[list[IBIIteration], list[np.ndarray], State] | None:
    """The iterations checkpointed in ``directory`` (None if there are none), the potentials
    for the next one and the last engine state; ``pairs`` (type_a, type_b, grid) of this run
    must match the files (``single_type``: the type of a single-type file)."""
    files = sorted(directory.glob("iteration_[0-9][0-9][0-9].npz"))
    if not files:
        return None
    records: list[IBIIteration] = []
    u_next: list[np.ndarray] = []
    for i, f in enumerate(files):
        with np.load(f) as d:
            if int(d["index"]) != i:
                raise EstimatorError(
                    f"IBI checkpoint {f} does not belong to this run (index {int(d['index'])}"
                    f", expected {i}); use an empty checkpoint_dir"
                )
            records_p, u_next = _read_pairs(d, f, pairs, single_type)
            records.append(
                IBIIteration(
                    index=i,
                    pairs=tuple(records_p),
                    error=float(d["error"]),
                    error_noise=float(d["error_noise"]),
                    pressure=float(d["pressure"]),
                    pressure_error=float(d["pressure_error"]),
                    pressure_shift=float(d["pressure_shift"]),
                    production_steps=int(d["production_steps"]) if "production_steps" in d else 0,
                    equilibration_steps=(
                        int(d["equilibration_steps"]) if "equilibration_steps" in d else 0
                    ),
                    wall_s=float(d["wall_s"]) if "wall_s" in d else 0.0,
                    cpu_s=float(d["cpu_s"]) if "cpu_s" in d else 0.0,
                )
            )
            if i == len(files) - 1:
                state = State(
                    d["positions"],
                    d["velocities"],
                    d["box"],
                    d["types"],
                    step=int(d["step"]),
                    time=float(d["time"]),
                )
    return records, u_next, state


def _read_pairs(
    d: Any, f: Path, pairs: Sequence[tuple[str, str, np.ndarray]], single_type: str
) -> tuple[list[IBIPairRecord], list[np.ndarray]]:
    if "n_pairs" in d:
        keys = [f"p{i}_" for i in range(int(d["n_pairs"]))]
        names = [tuple(str(s) for s in row) for row in d["pair_names"]]
    else:  # the single-type format: one pair, unprefixed keys
        keys, names = [""], [(single_type, single_type)]
    expected = [(a, b) for a, b, _ in pairs]
    if names != expected:
        raise EstimatorError(
            f"IBI checkpoint {f} holds pairs {names}, this run {expected}; use an empty "
            "checkpoint_dir"
        )
    records, nexts = [], []
    for key, (type_a, type_b, grid) in zip(keys, pairs, strict=True):
        r = d[f"{key}r"]
        if r.shape != grid.shape or not np.allclose(r, grid):
            raise EstimatorError(
                f"IBI checkpoint {f} does not belong to this run (the grid of pair "
                f"{type_a}-{type_b} differs); use an empty checkpoint_dir"
            )
        records.append(
            IBIPairRecord(
                type_a=type_a,
                type_b=type_b,
                r=r,
                potential=d[f"{key}potential"],
                force=d[f"{key}force"],
                rdf_g=d[f"{key}rdf_g"],
                rdf_error=d[f"{key}rdf_error"],
                error=float(d[f"{key}error"]),
                error_noise=float(d[f"{key}error_noise"]),
                n_updated=int(d[f"{key}n_updated"]),
            )
        )
        nexts.append(np.array(d[f"{key}next_potential"]))
    return records, nexts
