"""What the Green–Kubo modules share: their warning class and small helpers."""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

from mzdpd.estimators.rdf import EstimatorWarning

__all__ = [
    "LEGACY_FRICTION_NAMES",
    "GreenKuboWarning",
    "bin_ranges",
    "friction_dataset",
    "read_only",
]


class GreenKuboWarning(EstimatorWarning):
    """A Green–Kubo estimate is unreliable (no plateau, too short, poor time-scale separation)."""


#: HDF5 dataset names of the Green–Kubo γ∥, γ⊥ (amu/ps) in files written before the project
#: settled on friction_parallel / friction_perpendicular; read, never written
LEGACY_FRICTION_NAMES = {
    "friction_parallel": "gamma_parallel",
    "friction_parallel_error": "gamma_parallel_error",
    "friction_perpendicular": "gamma_perpendicular",
    "friction_perpendicular_error": "gamma_perpendicular_error",
}


def friction_dataset(group: Any, name: str) -> np.ndarray:
    """Dataset ``name`` of an open h5py group, or its old name (:data:`LEGACY_FRICTION_NAMES`)
    in a file written before the rename."""
    if name not in group and LEGACY_FRICTION_NAMES.get(name, name) in group:
        name = LEGACY_FRICTION_NAMES[name]
    return group[name][()]


def read_only(a: Any) -> np.ndarray:
    a = np.array(a)
    a.flags.writeable = False
    return a


def bin_ranges(mask: np.ndarray, edges: np.ndarray) -> str:
    """'0.10–0.30, 0.90–1.00 nm (bins 1–2, 9)' for the True runs of ``mask``."""
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return "none"
    runs, start = [], idx[0]
    for a, b in itertools.pairwise(idx):
        if b != a + 1:
            runs.append((start, a))
            start = b
    runs.append((start, idx[-1]))
    r_text = ", ".join(f"{edges[a]:.3g}–{edges[b + 1]:.3g}" for a, b in runs)
    b_text = ", ".join(f"{a}" if a == b else f"{a}–{b}" for a, b in runs)
    return f"r = {r_text} nm (bins {b_text})"
