"""Green–Kubo friction from a CG H5MD file, in bounded memory (docs/design.md §5).

Two passes over the pair forces in chunks: the conditional mean force first, then the
correlations (:class:`~mzdpd.estimators.friction.GreenKuboFriction`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from mzdpd.estimators.friction.accumulator import FrictionResult, GreenKuboFriction
from mzdpd.io.h5md import PairForceSeries, read_h5md, read_pair_forces

__all__ = ["friction_from_h5md"]


def _position_steps(path: Path, group: str) -> np.ndarray:
    import h5py  # only the step list: read_h5md would read every frame's positions

    with h5py.File(path, "r") as f:
        key = f"particles/{group}/position/step"
        if key not in f:
            raise ValueError(f"{path}: no {key}; pass group= the CG particle group")
        return f[key][()].astype(np.int64)


def friction_from_h5md(
    path: str | os.PathLike[str],
    cutoff: float,
    kT: float,
    *,
    n_bins: int = 20,
    max_lag: int = 50,
    group: str = "trajectory",
    frames: Any = None,
    chunk_frames: int = 500,
    fit: str | None = "weight",
    exponent: float | None = None,
    smoothing: float | None = None,
    warn: bool = True,
    **options: Any,
) -> FrictionResult:
    """Green–Kubo friction from a CG H5MD file with ``pair_forces/`` and the positions of the
    same steps in ``particles/<group>``.

    Two passes over the file in chunks of ``chunk_frames`` pair-force frames, so memory stays
    bounded: the conditional mean force first, then the correlations. ``frames`` selects
    pair-force frames like a NumPy index; ``options`` go to :class:`GreenKuboFriction`
    (``projection``, ``plateau``, ``window``, ``n_sigma``, ``n_blocks``, ``mean_force_bins``,
    ``sample_dt``), the fit arguments to :meth:`GreenKuboFriction.compute`.
    """
    import h5py  # the step lists only: the readers would load every frame

    p = Path(path)
    read_pair_forces(p, frames=slice(0, 0))  # a clear error for a file without pair forces

    with h5py.File(p, "r") as f:
        pf_steps = f["pair_forces/step"][()].astype(np.int64)
    selected = np.atleast_1d(np.arange(pf_steps.size)[slice(None) if frames is None else frames])
    if selected.size == 0:
        raise ValueError(f"{p}: no pair-force frames selected")
    pos_steps = _position_steps(p, group)
    where = {int(s): k for k, s in enumerate(pos_steps)}
    missing = [int(pf_steps[t]) for t in selected if int(pf_steps[t]) not in where]
    if missing:
        raise ValueError(
            f"{p}: no positions at {len(missing)} pair-force steps (first {missing[:5]}): "
            f"store particles/{group}/position at every pair-force step"
        )
    chunks = [selected[a : a + chunk_frames] for a in range(0, selected.size, chunk_frames)]

    def read(chunk: np.ndarray) -> tuple[PairForceSeries, np.ndarray, np.ndarray]:
        pf = read_pair_forces(p, frames=chunk)
        traj = read_h5md(p, group=group, frames=[where[int(s)] for s in pf.step])
        return pf, traj.position, traj.box

    probe = GreenKuboFriction(cutoff, n_bins, kT, max_lag, **options)
    for chunk in chunks:
        probe.accumulate_mean_force(*read(chunk))
    gk = GreenKuboFriction(
        cutoff, n_bins, kT, max_lag, mean_force=probe.mean_force_table(), **options
    )
    for chunk in chunks:
        gk.accumulate(*read(chunk))
    return gk.compute(fit=fit, exponent=exponent, smoothing=smoothing, warn=warn)
