"""The mean-force field's part of the bead forces, so that time-scale diagnostics see the
fluctuating force only (docs/design.md §5).

The bead force of the mapping is F_I = Σ_J F_IJ. Its conservative, mean-force part is
Σ_J m(r_IJ) e_IJ, m(r) = ⟨e·F_IJ | r⟩ the radial mean pair force (kJ mol⁻¹ nm⁻¹), estimated
from the file's own pair forces exactly as the Green–Kubo estimator does
(:meth:`~mzdpd.estimators.friction.GreenKuboFriction.mean_force_table`: fine bins placed at
their samples' mean distance, linear interpolation). F_I − Σ_J m(r_IJ) e_IJ is the fluctuating
bead force δF_I = Σ_J δF_IJ (plus whatever the recorded pairs do not cover: bonded forces
between beads, pairs beyond the mapping's pair cutoff). Its correlation time is τ_F of the
Markovian friction; the total force also carries the mean force, which decorrelates with the
structure, slowly.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mzdpd.estimators.rdf import EstimatorError
from mzdpd.io.h5md import read_pair_forces

__all__ = ["mean_force_field"]

#: Distance bins of the mean force m(r) on [0, largest recorded pair distance].
MEAN_FORCE_BINS = 200
#: Pair-force frames read at a time.
CHUNK_FRAMES = 500


def mean_force_field(
    path: str | os.PathLike[str], steps: np.ndarray, positions: np.ndarray, box: np.ndarray
) -> np.ndarray | None:
    """Σ_J m(r_IJ) e_IJ on every bead (T, N, 3) kJ mol⁻¹ nm⁻¹ for the particle frames of
    ``steps`` (T,) with ``positions`` (T, N, 3) and ``box`` (T, 3) nm, from the ``pair_forces/``
    of the H5MD file ``path``; None when the file has no pair forces. An
    :class:`~mzdpd.estimators.rdf.EstimatorError` names the steps without pair forces."""
    import h5py

    from mzdpd.estimators.friction import GreenKuboFriction

    p = Path(path)
    with h5py.File(p, "r") as f:
        if "pair_forces" not in f:
            return None
        pf_steps = f["pair_forces/step"][()].astype(np.int64)
        dist = f["pair_forces/distance"]
        r_max = float(np.max(dist[()])) if dist.shape[0] else 0.0
    where = {int(s): k for k, s in enumerate(pf_steps)}
    missing = [int(s) for s in steps if int(s) not in where]
    if missing:
        raise EstimatorError(
            f"{p}: no pair forces at {len(missing)} particle steps (first {missing[:5]}); the "
            "fluctuating bead force needs pair forces at every frame (map with pair forces at "
            "every CG frame, or select frames that have them)"
        )
    out = np.zeros(positions.shape)
    if r_max <= 0.0:
        return out
    index = np.array([where[int(s)] for s in steps], dtype=np.int64)
    chunks = [slice(a, a + CHUNK_FRAMES) for a in range(0, len(index), CHUNK_FRAMES)]
    # kT and max_lag do not enter the mean force
    gk = GreenKuboFriction(r_max * (1.0 + 1e-9) + 1e-12, MEAN_FORCE_BINS // 4, 1.0, 1)
    for c in chunks:
        gk.accumulate_mean_force(read_pair_forces(p, frames=index[c]), positions[c], box[c])
    r_tab, m_tab = gk.mean_force_table()
    for c in chunks:
        pf = read_pair_forces(p, frames=index[c])
        frame = np.repeat(np.arange(pf.n_frames), np.diff(pf.offset)) + c.start
        i, j = pf.pairs[:, 0], pf.pairs[:, 1]
        d = positions[frame, i] - positions[frame, j]
        b = box[frame]
        d -= b * np.rint(d / b)
        r = np.linalg.norm(d, axis=1)
        ok = r > 0.0
        push = np.zeros_like(d)
        push[ok] = (np.interp(r[ok], r_tab, m_tab) / r[ok])[:, None] * d[ok]  # m(r) e
        np.add.at(out, (frame, i), push)
        np.add.at(out, (frame, j), -push)
    return out
