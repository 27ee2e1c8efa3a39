"""Time-scale separation of the Markovian friction: τ_F of the force vs τ_v (docs/design.md §5).

:func:`timescale_separation` compares the correlation time τ_F of the
fluctuating bead force (the total minus the mean-force field Σ_J m(r_IJ) e_IJ) with the
momentum relaxation time τ_v from the velocity autocorrelation. The
Markovian DPD friction replaces the memory kernel by γ δ(t); this is justified when the force
decorrelates long before the momentum does. The ratio τ_F/τ_v measures the error: the running
integral reaches its plateau after ~τ_F and starts to decay after ~τ_v, so the plateau is
contaminated at a relative level ~τ_F/τ_v, and the memory neglected in the equation of motion
is of the same order. Above 0.1 (a 10 % systematic error in γ, as large as the statistical
target) the report must say that the Markovian model is not justified.

Units: nm, ps, amu, kJ/mol; γ in amu ps⁻¹ (= kJ mol⁻¹ ps nm⁻²), forces kJ mol⁻¹ nm⁻¹.
"""

from __future__ import annotations

import math
import os
import warnings as _warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from mzdpd.analysis.correlation import summed_autocorrelation
from mzdpd.estimators.friction.common import GreenKuboWarning, read_only
from mzdpd.estimators.rdf import EstimatorError
from mzdpd.io.h5md import read_h5md

__all__ = ["SEPARATION_THRESHOLD", "TimescaleResult", "timescale_separation"]

#: Default ratio τ_F/τ_v above which the time-scale separation is poor (see module doc).
SEPARATION_THRESHOLD = 0.1


@dataclass(frozen=True, eq=False)
class TimescaleResult:
    """Single-bead time scales (see :func:`timescale_separation`).

    ``lag_time`` (L,) ps; ``force_acf``, ``velocity_acf`` the normalised autocorrelations
    ⟨F_I(t)·F_I(0)⟩/⟨F_I²⟩ and ⟨V_I(t)·V_I(0)⟩/⟨V_I²⟩ (averaged over beads and origins);
    ``tau_force`` τ_F and ``tau_velocity`` τ_v (ps), ``ratio`` τ_F/τ_v, ``separated`` =
    ratio ≤ ``threshold``; ``force_resolved`` is False when the force ACF falls below the
    criterion within one sample interval (then τ_F and the ratio are upper bounds).
    """

    lag_time: np.ndarray
    force_acf: np.ndarray
    velocity_acf: np.ndarray
    tau_force: float
    tau_velocity: float
    ratio: float
    threshold: float
    separated: bool
    force_resolved: bool
    method: str
    sample_dt: float
    warnings: tuple[str, ...]


def _correlation_time(acf: np.ndarray, dt: float, method: str) -> tuple[float, bool, bool]:
    """(τ, decayed within the lags, resolved beyond the first interval) of a normalised ACF."""
    target = 0.0 if method == "integral" else math.exp(-1.0)
    below = np.flatnonzero(acf <= target)
    if below.size == 0:
        if method == "integral":
            tau = dt * float(np.sum(acf) - 0.5 * acf[0] - 0.5 * acf[-1])
            return tau, False, True
        return math.nan, False, True
    k = int(below[0])  # first lag at or below the target; acf[k − 1] above it
    frac = (acf[k - 1] - target) / (acf[k - 1] - acf[k])
    t_cross = (k - 1 + frac) * dt
    if method == "integral":
        # trapezoid to lag k − 1, then the linear piece down to the zero
        tau = dt * float(np.sum(acf[:k]) - 0.5 * acf[0] - 0.5 * acf[k - 1])
        tau += 0.5 * acf[k - 1] * frac * dt
    else:
        tau = t_cross
    return tau, True, k > 1


def timescale_separation(
    source: str | os.PathLike[str] | None = None,
    *,
    velocities: np.ndarray | None = None,
    forces: np.ndarray | None = None,
    sample_dt: float | None = None,
    mean_forces: np.ndarray | None = None,
    group: str = "trajectory",
    frames: Any = None,
    max_lag: int | None = None,
    method: str = "integral",
    threshold: float = SEPARATION_THRESHOLD,
    warn: bool = True,
) -> TimescaleResult:
    """Force correlation time τ_F against momentum relaxation time τ_v of single beads.

    From a CG H5MD file (``source``, with velocity and force of ``particles/<group>``) or from
    arrays ``velocities`` and ``forces`` (T, N, 3) every ``sample_dt`` ps. ``mean_forces``
    (T, N, 3) are subtracted from the forces first, so that only the fluctuating force enters
    τ_F (the bead total force also carries the mean force, whose correlation time is that of
    the structure); from a file they default to the mean-force field Σ_J m(r_IJ) e_IJ of its
    pair forces (:func:`~mzdpd.estimators.fluctuating_force.mean_force_field`; a warning
    when the file has none). Both ACFs are
    averaged over beads and all time origins (FFT) up to ``max_lag`` lags (default T/2) and
    normalised at t = 0. ``method`` ``"integral"``: τ = ∫₀^{t₀} C(t) dt up to the first zero t₀
    (trapezoid; to ``max_lag`` with a warning if C has not crossed zero, then τ is a lower
    bound); ``"1/e"``: the first time C(t) = 1/e (linear interpolation). The time-scale
    separation is poor when τ_F/τ_v > ``threshold`` (0.1, see the module doc): then the result
    warns that the Markovian DPD friction is not justified.
    """
    if method not in ("integral", "1/e"):
        raise ValueError(f"method {method!r}: must be 'integral' or '1/e'")
    no_pair_forces = False
    if source is not None:
        traj = read_h5md(source, group=group, frames=frames)
        if traj.velocity is None or traj.force is None:
            missing = " and ".join(
                name
                for name, a in (("velocity", traj.velocity), ("force", traj.force))
                if a is None
            )
            raise EstimatorError(
                f"{source}: particles/{group} has no {missing}; the time-scale check needs both "
                "(map a trajectory that stores velocities and forces)"
            )
        velocities, forces = traj.velocity, traj.force
        if mean_forces is None:  # τ_F of the fluctuating force, not of the mean force's
            from mzdpd.estimators.fluctuating_force import mean_force_field

            mean_forces = mean_force_field(source, traj.step, traj.position, traj.box)
            if mean_forces is None:
                no_pair_forces = True
        if traj.time.size >= 2:
            steps = np.diff(traj.time)
            if not np.allclose(steps, steps[0], rtol=1e-6):
                raise EstimatorError(f"{source}: frames are not evenly spaced in time")
            file_dt = float(steps[0])
            if sample_dt is not None and not math.isclose(sample_dt, file_dt, rel_tol=1e-6):
                raise ValueError(f"sample_dt = {sample_dt} ps, the file says {file_dt} ps")
            sample_dt = file_dt
    if velocities is None or forces is None:
        raise ValueError("give an H5MD path or both velocities and forces arrays")
    v = np.asarray(velocities, dtype=np.float64)
    f = np.asarray(forces, dtype=np.float64)
    if v.ndim != 3 or v.shape[2] != 3 or f.shape != v.shape:
        raise ValueError(f"velocities and forces must be (T, N, 3) alike: {v.shape}, {f.shape}")
    if mean_forces is not None:
        mf = np.asarray(mean_forces, dtype=np.float64)
        if mf.shape != f.shape:
            raise ValueError(f"mean_forces must have shape {f.shape}, got {mf.shape}")
        f = f - mf
    if sample_dt is None or not (math.isfinite(sample_dt) and sample_dt > 0.0):
        raise ValueError(f"sample_dt = {sample_dt} ps: give a positive sampling interval")
    n_t = v.shape[0]
    if n_t < 4:
        raise ValueError(f"{n_t} frames: need at least 4 for correlation times")
    lags = n_t // 2 if max_lag is None else min(int(max_lag), n_t - 1)
    if lags < 1:
        raise ValueError(f"max_lag = {max_lag}: must be >= 1")
    c_v = summed_autocorrelation(v, lags)
    c_f = summed_autocorrelation(f, lags)
    if c_v[0] <= 0.0 or c_f[0] <= 0.0:
        raise ValueError("velocities or forces are all zero: no correlation time")
    c_v = c_v / c_v[0]
    c_f = c_f / c_f[0]
    dt = float(sample_dt)
    tau_v, v_decayed, _ = _correlation_time(c_v, dt, method)
    tau_f, f_decayed, f_resolved = _correlation_time(c_f, dt, method)
    messages = []
    if no_pair_forces:
        messages.append(
            f"{source} has no pair_forces/: τ_F is that of the total bead force, whose mean-force "
            "part decorrelates with the structure; map with pair forces for the fluctuating force"
        )
    if not v_decayed:
        messages.append(
            f"the VACF has not decayed to {'zero' if method == 'integral' else '1/e'} within "
            f"{lags} lags ({lags * dt:g} ps): τ_v is a lower bound or undefined; use longer "
            "series or a larger max_lag"
        )
    if not f_decayed:
        messages.append(
            f"the force ACF has not decayed within {lags} lags ({lags * dt:g} ps): the force "
            "is not a fast variable"
        )
    ratio = tau_f / tau_v if tau_v > 0.0 else math.nan
    separated = bool(math.isfinite(ratio) and ratio <= threshold)
    if math.isfinite(ratio) and not separated:
        bound = "" if f_resolved else " (an upper bound: τ_F is not resolved by the sampling)"
        messages.append(
            f"poor time-scale separation: τ_F/τ_v = {ratio:.3g}{bound} > {threshold:g} "
            f"(τ_F = {tau_f:.3g} ps, τ_v = {tau_v:.3g} ps): the force does not decorrelate "
            "much faster than the momentum, so the Markovian DPD friction is not justified "
            "(expect memory effects and a plateau-dependent γ)"
        )
    if warn:
        for m in messages:
            _warnings.warn(m, GreenKuboWarning, stacklevel=2)
    return TimescaleResult(
        lag_time=read_only(np.arange(lags + 1) * dt),
        force_acf=read_only(c_f),
        velocity_acf=read_only(c_v),
        tau_force=float(tau_f),
        tau_velocity=float(tau_v),
        ratio=float(ratio),
        threshold=float(threshold),
        separated=separated,
        force_resolved=bool(f_resolved),
        method=method,
        sample_dt=dt,
        warnings=tuple(messages),
    )
