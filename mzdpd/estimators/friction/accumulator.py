"""Green–Kubo friction of CG bead pairs: the pair-force correlation accumulator (docs/design.md §5).

Friction (Hijón, Español, Vanden-Eijnden & Delgado-Buscalioni, Faraday Discuss. 144, 301,
2010). From a series of CG pair forces F_IJ (pairs I < J within r_c, frames every Δt_s) and the
bead positions of the same frames::

    δF_IJ = F_IJ − ⟨F_IJ | r_IJ⟩            ⟨F_IJ | r⟩ = m(r) e_IJ, the radial mean force
    γ∥(r) = β   ∫₀^τ ⟨δF∥(t) δF∥(0)⟩ dt
    γ⊥(r) = β/2 ∫₀^τ ⟨δF⊥(t)·δF⊥(0)⟩ dt       binned by r = r_IJ(0)

with e_IJ = R_IJ/|R_IJ|, R_IJ = R_I − R_J (minimum image), δF∥ = e·δF, δF⊥ = δF − (e·δF) e and
β = 1/k_BT. Estimator conventions:

* **Conditional mean.** m(r) is the mean of e·F_IJ in fine distance bins (``mean_force_bins``,
  4 per friction bin by default), placed at the mean distance of each bin's samples and
  interpolated linearly (held beyond the outermost occupied bins), estimated from the same data
  (all frames accumulated), or given.
  Since a mean over a bin would leave the slope of the conservative force inside the bin as a
  fake fluctuation, the fine bins and the interpolation matter for steep forces.
* **Projection.** ``projection="initial"`` (default): both δF(t) and δF(0) are projected on the
  pair's e(0), i.e. the tensor ⟨δF(t) ⊗ δF(0)⟩ of Hijón et al. is resolved in the frame of the
  configuration it is conditioned on (for constrained dynamics e(t) = e(0)). With
  ``"instantaneous"``, δF(t) is projected on its own e(t) and δF(0) on e(0). The two agree to
  O((τ/τ_rot)²) for a correlation time τ short against the pair's rotation time.
* **Pair trajectories.** A pair contributes the products δF(s + k)·δF(s) for every time origin s
  and lag k ≤ ``max_lag`` while it stays within r_c in every frame from s to s + k; a pair that
  leaves the cutoff ends its trajectory (when it comes back it starts a new one). The sum at lag
  k is divided by the number of origins N_k (pairs in the bin at frames s for which frame s + k
  exists), whether or not they survived: a departed pair counts as δF = 0 after it left. This is
  exact for a model whose pair force vanishes beyond r_c (DPD) and biases γ low where pairs
  leave within the correlation time (bins next to r_c, long plateaus; the force they still feel
  beyond r_c is not recorded). ``survival`` (products/N_k) shows the size of the effect.
* **Discrete Green–Kubo sum.** The running integral at lag K is
  I(K) = β Δt_s [C_0/2 + Σ_{k=1}^{K} C_k] (× ½ for γ⊥): the trapezoid rule to K Δt_s plus the
  end correction C_K/2, which makes I(K) the one-sided half of the two-sided sum
  Σ_{k=−K}^{K} C_k. For a delta-correlated (white) force this is exact already at K = 0: a random
  force F^R = σ ξ_n/√Δt per step (⟨ξ²⟩ = 1) has C_0 = σ²/Δt and C_k = 0 for k ≥ 1, so
  I(0) = β Δt C_0/2 = β σ²/2, and with σ² = 2 k_BT γ (fluctuation–dissipation) I(0) = γ: the
  "half of the delta function" of the continuous integral. (The plain trapezoid gives 0 at
  K = 0 and (C_0 + C_1)/2 at K = 1; the rectangle rule Δt Σ_{k=0}^{K} C_k gives 2γ.) For the
  transverse noise √(2k_BTγ⊥)(1 − ee)·ξ/√Δt, C⊥_0 = ⟨|δF⊥|²⟩ = 2 · 2k_BTγ⊥/Δt (two components)
  and (β/2) Δt C⊥_0/2 = γ⊥.
* **Plateau.** The lag K* at which the running integral is read, by one of the rules of
  :mod:`mzdpd.estimators.friction.plateau` (``plateau="first_flat"`` by default).
* **Errors.** Block averaging over time origins: the origins are grouped into ``n_blocks``
  contiguous blocks of frames (from at most 64 sub-blocks, merged pairwise as the run grows),
  each block gives its own running integral, and the error of I(K) is
  std(blocks, ddof=1)/√n_blocks (``running_*_error``); the error of γ is that of I at τ and
  leaves out the choice of τ. Calibration on synthetic AR(1) pair forces with a known integral
  (48 estimates, 16 blocks): (γ − γ_true)/error had mean −0.1 and spread 1.16 (1.07 is the
  Student-t value for 15 degrees of freedom); with 8 blocks and γ = I(K*) it was −0.5 and 1.4,
  hence the defaults.
* **Fit.** The γ(r) points that reached their plateau are fitted by
  :func:`~mzdpd.estimators.friction.fit.fit_friction`; both fits vanish at r_c.

What the DPD engine gives back (the closed loop of the tests). With ``integrator="vv"`` and
pair forces recorded every step (Δt_s = Δt), δF = F^R + F^D (+ the tiny residue of the
conservative force in a bin). F^R gives exactly γ at K = 0 (above). The dissipative force adds
γ² ⟨(e·ṽ_IJ)²⟩ = 2 k_BT γ²/m to C_0, i.e. a relative +γΔt/m to I(0), and, since the kick
Δv_IJ = 2Δt F^R/m of step n enters F^D of step n + 1, C_1 ≈ −4k_BTγ²/m + 2k_BTγ²/m and the
later C_k ≈ −2k_BTγ²/m φ(k) (φ(k) the memory of the pair's relative velocity of that kick).
So the running integral is largest at K = 0, γ(1 + γΔt/m), and then decays, by O(γ²τ_rel/m)
over the relaxation time τ_rel of the relative velocity (≈ 25 % by lag 11 at r = 0.26 nm in the
test): the plateau problem in its purest form. ``first_flat`` picks K* = 0 and τ = 0 (or a
lag or two later where the noise beats the decay); the relative bias +γ(r)Δt/m is 4.5 % at
r = 0 for γ₀ = 4.5, Δt = 0.01 ps, m = 1 amu and falls as (1 − r/r_c)².

Units: nm, ps, amu, kJ/mol; γ in amu ps⁻¹ (= kJ mol⁻¹ ps nm⁻²), forces kJ mol⁻¹ nm⁻¹.
"""

from __future__ import annotations

import itertools
import math
import warnings as _warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mzdpd.analysis.statistics import block_error
from mzdpd.estimators.friction.common import GreenKuboWarning, bin_ranges, read_only
from mzdpd.estimators.friction.fit import FIT_METHODS, FrictionFit, fit_friction
from mzdpd.estimators.friction.plateau import PLATEAU_RULES, plateau_lags
from mzdpd.io.h5md import PairForceSeries
from mzdpd.kernels.correlate_pairs import pair_force_lag_sums
from mzdpd.model.cgmodel import TabulatedFriction, WeightFriction

__all__ = ["FrictionResult", "GreenKuboFriction"]

#: Most time-origin sub-blocks kept for the block errors (merged pairwise when full).
MAX_SUB_BLOCKS = 64
#: A recorded pair distance may differ from the one of the positions by this much (nm, plus the
#: same relative amount): float32 positions of a 10 nm box round at ~1e-6 nm.
DISTANCE_TOLERANCE = 1e-4
#: Sub-bins per distance bin of the histogram of origin distances, over which the fit averages
#: its model (a bin is not a point: (1 − r/r_c)² varies by a factor ~1.4 across the last bin).
SUB_BINS = 16

PROJECTIONS = ("initial", "instantaneous")
MeanForce = tuple[np.ndarray, np.ndarray] | Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True, eq=False)
class FrictionResult:
    """Green–Kubo pair friction by distance bin (conventions in the module doc).

    Per bin (n_bins,): ``r`` centres, ``r_mean`` mean r_IJ(0) of the origins (NaN if empty),
    ``n_origins`` lag-0 samples, ``friction_parallel``/``friction_perpendicular`` (amu/ps; NaN where
    the plateau was not reached) with block errors, ``plateau_time_*`` τ (ps; NaN where not
    reached) and ``reached_plateau_*``. Per lag and bin ((max_lag + 1, n_bins)):
    ``running_parallel``/``running_perpendicular`` the running integrals I(K) (NaN where a lag
    has no data) with block errors, ``survival`` the fraction of origins still within r_c at
    that lag; ``lag_time`` (max_lag + 1,) ps; ``distance_histogram`` (n_bins, SUB_BINS) counts
    of the origin distances in equal sub-bins of each bin (the fit averages over them);
    ``mean_force_r``/``mean_force`` the conditional
    mean radial force m(r) that was subtracted (kJ mol⁻¹ nm⁻¹). ``fit_parallel`` and
    ``fit_perpendicular`` (or None when too few points reached their plateau); ``warnings``
    every problem found, also issued as :class:`GreenKuboWarning`.
    """

    r: np.ndarray
    edges: np.ndarray
    r_mean: np.ndarray
    n_origins: np.ndarray
    friction_parallel: np.ndarray
    friction_parallel_error: np.ndarray
    friction_perpendicular: np.ndarray
    friction_perpendicular_error: np.ndarray
    plateau_time_parallel: np.ndarray
    plateau_time_perpendicular: np.ndarray
    reached_plateau_parallel: np.ndarray
    reached_plateau_perpendicular: np.ndarray
    lag_time: np.ndarray
    running_parallel: np.ndarray
    running_parallel_error: np.ndarray
    running_perpendicular: np.ndarray
    running_perpendicular_error: np.ndarray
    survival: np.ndarray
    distance_histogram: np.ndarray
    mean_force_r: np.ndarray
    mean_force: np.ndarray
    fit_parallel: FrictionFit | None
    fit_perpendicular: FrictionFit | None
    warnings: tuple[str, ...]
    cutoff: float
    kT: float
    sample_dt: float
    n_frames: int
    n_blocks: int
    projection: str
    plateau: str
    window: int

    @property
    def reached_plateau(self) -> np.ndarray:
        """Bins where both components reached their plateau."""
        return self.reached_plateau_parallel & self.reached_plateau_perpendicular

    @property
    def term_parallel(self) -> WeightFriction | TabulatedFriction | None:
        """The model term of ``fit_parallel`` (None without a fit)."""
        return None if self.fit_parallel is None else self.fit_parallel.term

    @property
    def term_perpendicular(self) -> WeightFriction | TabulatedFriction | None:
        """The model term of ``fit_perpendicular`` (None without a fit)."""
        return None if self.fit_perpendicular is None else self.fit_perpendicular.term


@dataclass
class _Rows:
    """Pair rows of a run of consecutive frames: key I·N + J, frame index, r, e, F or δF."""

    key: np.ndarray
    frame: np.ndarray
    r: np.ndarray
    e: np.ndarray
    force: np.ndarray
    n_frames: int
    continues: bool  # continues the previous run (same segment)


@dataclass
class _Tail:
    """The last ``max_lag`` frames of the current segment: prepared rows (frames relabelled
    0 … n − 1), their global frame indices and origin histograms."""

    key: np.ndarray
    frame: np.ndarray
    bin_index: np.ndarray
    e: np.ndarray
    df: np.ndarray
    global_frame: np.ndarray
    hist: np.ndarray


@dataclass
class _Sums:
    par: np.ndarray
    perp: np.ndarray
    products: np.ndarray
    origins: np.ndarray
    sub_len: int = 1
    n_frames: int = 0
    r_sum: np.ndarray = field(default_factory=lambda: np.zeros(0))
    r_count: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    r_hist: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


class GreenKuboFriction:
    """Green–Kubo pair friction γ∥(r), γ⊥(r) from CG pair forces (conventions in the module doc).

    Parameters
    ----------
    cutoff : CG pair cutoff r_c (nm); pairs at r ≥ r_c are ignored.
    n_bins : number of distance bins on [0, r_c].
    kT : k_BT (kJ/mol).
    max_lag : largest correlation lag, in sample intervals (the max correlation time is
        ``max_lag × Δt_s``).
    sample_dt : Δt_s (ps); default from the pair-force times (checked against them if given).
    mean_force : the conditional mean radial force m(r): None (estimated from the same data;
        then :meth:`accumulate` keeps the data until :meth:`compute`), a table ``(r, f)`` or a
        callable ``f(r)``. Given, the data are correlated as they come and not kept.
    mean_force_bins : fine bins for the estimated m(r) (default 4 × n_bins).
    projection : ``"initial"`` or ``"instantaneous"`` (see the module doc).
    plateau : one of ``PLATEAU_RULES``, ``"first_flat"``, ``"maximum"`` or ``"knee"`` (see
        :mod:`mzdpd.estimators.friction.plateau`).
    window : lags over which the plateau must hold (≥ 1).
    n_sigma : a running-integral increase below n_sigma block errors counts as flat.
    n_blocks : error blocks over time origins (2 … 32; the run must hold n_blocks × (K* +
        window) frames).

    Feed consecutive frames with :meth:`accumulate` (any number of calls; a gap in the steps
    starts a new segment, across which nothing is correlated), then call :meth:`compute`.
    """

    def __init__(
        self,
        cutoff: float,
        n_bins: int,
        kT: float,
        max_lag: int,
        *,
        sample_dt: float | None = None,
        mean_force: MeanForce | None = None,
        mean_force_bins: int | None = None,
        projection: str = "initial",
        plateau: str = "first_flat",
        window: int = 5,
        n_sigma: float = 1.0,
        n_blocks: int = 16,
    ) -> None:
        if not (math.isfinite(cutoff) and cutoff > 0.0):
            raise ValueError(f"cutoff = {cutoff} nm: must be finite and > 0")
        if int(n_bins) < 1:
            raise ValueError(f"n_bins = {n_bins}: must be >= 1")
        if not (math.isfinite(kT) and kT > 0.0):
            raise ValueError(f"kT = {kT} kJ/mol: must be finite and > 0")
        if int(max_lag) < 1:
            raise ValueError(f"max_lag = {max_lag}: must be >= 1 sample interval")
        if sample_dt is not None and not (math.isfinite(sample_dt) and sample_dt > 0.0):
            raise ValueError(f"sample_dt = {sample_dt} ps: must be finite and > 0")
        if projection not in PROJECTIONS:
            raise ValueError(f"projection {projection!r}: must be one of {PROJECTIONS}")
        if plateau not in PLATEAU_RULES:
            raise ValueError(f"plateau {plateau!r}: must be one of {PLATEAU_RULES}")
        if int(window) < 1:
            raise ValueError(f"window = {window}: must be >= 1 lag")
        if not (math.isfinite(n_sigma) and n_sigma >= 0.0):
            raise ValueError(f"n_sigma = {n_sigma}: must be finite and >= 0")
        if not 2 <= int(n_blocks) <= MAX_SUB_BLOCKS // 2:
            raise ValueError(f"n_blocks = {n_blocks}: must lie in [2, {MAX_SUB_BLOCKS // 2}]")
        self.cutoff = float(cutoff)
        self.n_bins = int(n_bins)
        self.kT = float(kT)
        self.max_lag = int(max_lag)
        self.sample_dt = None if sample_dt is None else float(sample_dt)
        self.projection = projection
        self.plateau = plateau
        self.window = int(window)
        self.n_sigma = float(n_sigma)
        self.n_blocks = int(n_blocks)
        self.edges = np.linspace(0.0, self.cutoff, self.n_bins + 1)
        self.mean_force_bins = 4 * self.n_bins if mean_force_bins is None else int(mean_force_bins)
        if self.mean_force_bins < 1:
            raise ValueError(f"mean_force_bins = {mean_force_bins}: must be >= 1")
        self._mean_sum = np.zeros(self.mean_force_bins)
        self._mean_r_sum = np.zeros(self.mean_force_bins)
        self._mean_count = np.zeros(self.mean_force_bins, dtype=np.int64)
        self._mean_given = mean_force is not None
        self._mean_fn = None if mean_force is None else _mean_function(mean_force)
        self._stored: list[_Rows] = []
        self._n_particles: int | None = None
        self._step_interval: int | None = None
        self._last_step: int | None = None
        self._last_time: float | None = None
        self._frames_seen = 0
        self._reset_sums()

    # ---- input -----------------------------------------------------------------------------
    def _reset_sums(self) -> None:
        shape = (MAX_SUB_BLOCKS, self.max_lag + 1, self.n_bins)
        self._sums = _Sums(
            par=np.zeros(shape),
            perp=np.zeros(shape),
            products=np.zeros(shape, dtype=np.int64),
            origins=np.zeros(shape, dtype=np.int64),
            r_sum=np.zeros(self.n_bins),
            r_count=np.zeros(self.n_bins, dtype=np.int64),
            r_hist=np.zeros(self.n_bins * SUB_BINS, dtype=np.int64),
        )
        self._tail: _Tail | None = None

    @property
    def n_frames(self) -> int:
        """Frames accumulated so far."""
        return self._frames_seen

    def accumulate(
        self, pair_forces: PairForceSeries, positions: np.ndarray, box: np.ndarray
    ) -> None:
        """Add T consecutive frames: the pair-force series (:class:`~mzdpd.io.h5md.
        PairForceSeries`, e.g. from :func:`~mzdpd.io.h5md.read_pair_forces`) and the bead
        ``positions`` (T, N, 3) nm and ``box`` (T, 3) or (3,) nm of the same frames.

        Frames must come in increasing step, evenly spaced; a larger step gap starts a new
        segment. Raises ``ValueError`` for inconsistent input (shapes, irregular sampling,
        pair distances that do not match the positions).
        """
        rows_list = self._rows(pair_forces, positions, box)
        for rows in rows_list:
            self._add_mean(rows)
            if self._mean_given:
                self._process(rows, self._mean_fn)
            else:
                self._stored.append(rows)

    def accumulate_mean_force(
        self, pair_forces: PairForceSeries, positions: np.ndarray, box: np.ndarray
    ) -> None:
        """Add frames to the estimate of the conditional mean force only (a first pass over
        data too large to keep, see :func:`friction_from_h5md`); read it with
        :meth:`mean_force_table`. The frames are not correlated."""
        saved = (self._step_interval, self._last_step, self._last_time, self._frames_seen)
        self._last_step = self._last_time = None  # chunks may come in any order here
        try:
            for rows in self._rows(pair_forces, positions, box):
                self._add_mean(rows)
        finally:
            self._step_interval, self._last_step, self._last_time, self._frames_seen = saved

    def mean_force_table(self) -> tuple[np.ndarray, np.ndarray]:
        """(r, m(r)) of the occupied fine bins: the radial mean force estimated from the frames
        accumulated so far (kJ mol⁻¹ nm⁻¹), placed at the mean distance of each bin's samples
        (not its centre, which would bias a partly filled bin)."""
        full = self._mean_count > 0
        if not np.any(full):
            raise ValueError("no pair within the cutoff accumulated: cannot estimate m(r)")
        count = self._mean_count[full]
        return self._mean_r_sum[full] / count, self._mean_sum[full] / count

    def _rows(self, pf: PairForceSeries, positions: Any, box: Any) -> list[_Rows]:
        positions = np.asarray(positions, dtype=np.float64)
        n_frames = pf.n_frames
        if positions.ndim != 3 or positions.shape[0] != n_frames or positions.shape[2] != 3:
            raise ValueError(
                f"positions must have shape ({n_frames}, N, 3) for the {n_frames} pair-force "
                f"frames, got {positions.shape}"
            )
        n = positions.shape[1]
        if self._n_particles is None:
            self._n_particles = n
        elif n != self._n_particles:
            raise ValueError(f"{n} particles, earlier frames had {self._n_particles}")
        box = np.asarray(box, dtype=np.float64)
        if box.shape == (3,):
            box = np.broadcast_to(box, (n_frames, 3))
        if box.shape != (n_frames, 3) or not np.all(box > 0.0):
            raise ValueError(f"box must be (3,) or ({n_frames}, 3) positive edges (nm)")
        if n_frames == 0:
            return []
        steps = np.asarray(pf.step, dtype=np.int64)
        times = np.asarray(pf.time, dtype=np.float64)
        # continuity with the previous frame of each frame
        prev_step = np.concatenate(
            [[self._last_step if self._last_step is not None else -1], steps[:-1]]
        )
        prev_time = np.concatenate(
            [[self._last_time if self._last_time is not None else 0.0], times[:-1]]
        )
        has_prev = np.ones(n_frames, dtype=bool)
        has_prev[0] = self._last_step is not None
        continues = np.zeros(n_frames, dtype=bool)
        interval, sample_dt = self._step_interval, self.sample_dt
        for t in np.flatnonzero(has_prev):
            gap = int(steps[t] - prev_step[t])
            if gap <= 0:
                raise ValueError(
                    f"pair-force steps must increase: step {steps[t]} after {prev_step[t]}"
                )
            if interval is None:
                interval = gap
            if gap % interval:
                raise ValueError(
                    f"irregular sampling: step {steps[t]} is {gap} steps after {prev_step[t]}, "
                    f"not a multiple of the sample interval {interval}"
                )
            dt = (times[t] - prev_time[t]) * interval / gap
            if sample_dt is None:
                sample_dt = float(dt)
            if not math.isclose(dt, sample_dt, rel_tol=1e-6, abs_tol=1e-12):
                raise ValueError(
                    f"sample interval {dt:g} ps at step {steps[t]} differs from "
                    f"{sample_dt:g} ps: the frames must be evenly spaced in time"
                )
            continues[t] = gap == interval

        offset = np.asarray(pf.offset, dtype=np.int64)
        pairs = np.asarray(pf.pairs, dtype=np.int64).reshape(-1, 2)
        values = np.asarray(pf.values, dtype=np.float64).reshape(-1, 3)
        dist = np.asarray(pf.distances, dtype=np.float64).reshape(-1)
        if offset.shape != (n_frames + 1,) or offset[-1] - offset[0] != pairs.shape[0]:
            raise ValueError("pair-force offset does not match its frames and pairs")
        if pairs.shape[0] and (pairs.min() < 0 or pairs.max() >= n):
            raise ValueError(f"pair indices must lie in [0, {n}) (the positions' particles)")
        frame = np.repeat(np.arange(n_frames), np.diff(offset))
        i, j = pairs[:, 0], pairs[:, 1]
        d = positions[frame, i] - positions[frame, j]
        b = box[frame]
        d -= b * np.rint(d / b)
        r_pos = np.sqrt(np.einsum("ij,ij->i", d, d))
        if r_pos.size:
            mismatch = np.abs(r_pos - dist)
            worst = int(np.argmax(mismatch))
            if mismatch[worst] > DISTANCE_TOLERANCE * (1.0 + dist[worst]):
                raise ValueError(
                    f"pair distance {dist[worst]:.6g} nm of pair {tuple(pairs[worst])} at step "
                    f"{steps[frame[worst]]} does not match the positions ({r_pos[worst]:.6g} nm):"
                    " positions and pair forces must be the same frames"
                )
        # all checks passed: commit the sampling state
        self._step_interval, self.sample_dt = interval, sample_dt
        self._last_step = int(steps[-1])
        self._last_time = float(times[-1])
        self._frames_seen += n_frames
        keep = (dist < self.cutoff) & (r_pos > 0.0)
        if not np.all(keep):
            frame, i, j, d, dist, values, r_pos = (
                a[keep] for a in (frame, i, j, d, dist, values, r_pos)
            )
        e = d / r_pos[:, None]
        lo, hi = np.minimum(i, j), np.maximum(i, j)
        sign = np.where(i < j, 1.0, -1.0)  # a pair given as (J, I): the force on I from J
        key = lo * n + hi
        force = values * sign[:, None]
        e = e * sign[:, None]
        # split at the segment breaks (a gap in the steps)
        starts = [0, *[int(t) for t in np.flatnonzero(~continues) if t > 0], n_frames]
        out = []
        for a, z in itertools.pairwise(starts):
            sel = (frame >= a) & (frame < z)
            out.append(
                _Rows(
                    key=key[sel],
                    frame=frame[sel] - a,
                    r=dist[sel],
                    e=e[sel],
                    force=force[sel],
                    n_frames=z - a,
                    continues=bool(continues[a]),
                )
            )
        return out

    def _add_mean(self, rows: _Rows) -> None:
        nb = self.mean_force_bins
        fine = np.minimum((rows.r * (nb / self.cutoff)).astype(np.int64), nb - 1)
        radial = np.einsum("ij,ij->i", rows.e, rows.force)
        self._mean_sum += np.bincount(fine, weights=radial, minlength=nb)
        self._mean_r_sum += np.bincount(fine, weights=rows.r, minlength=nb)
        self._mean_count += np.bincount(fine, minlength=nb)

    def block_lag_sums(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The lag sums of the fluctuating pair forces per error block: Σ δF∥(t)δF∥(t+τ),
        Σ δF⊥(t)·δF⊥(t+τ) ((kJ/mol/nm)²) and the origin counts, each (n_blocks, max_lag + 1,
        n_bins), the blocks of the block errors (contiguous runs of frames). Call after
        :meth:`compute`, which finalises the sums when the mean force came from the data."""
        s = self._sums
        n_used = (s.n_frames - 1) // s.sub_len + 1
        groups = [g for g in np.array_split(np.arange(n_used), self.n_blocks) if g.size]
        return (
            np.stack([s.par[g].sum(0) for g in groups]),
            np.stack([s.perp[g].sum(0) for g in groups]),
            np.stack([s.origins[g].sum(0) for g in groups]),
        )

    # ---- correlation -----------------------------------------------------------------------
    def _ensure_blocks(self, last_global_frame: int) -> None:
        s = self._sums
        while last_global_frame // s.sub_len >= MAX_SUB_BLOCKS:
            for name in ("par", "perp", "products", "origins"):
                a = getattr(s, name)
                merged = np.zeros_like(a)
                merged[: MAX_SUB_BLOCKS // 2] = a[0::2] + a[1::2]
                setattr(s, name, merged)
            s.sub_len *= 2

    def _process(self, rows: _Rows, mean_fn: Callable[[np.ndarray], np.ndarray]) -> None:
        s = self._sums
        L = self.max_lag
        nb = self.n_bins
        if not rows.continues:
            self._tail = None
        tail = self._tail
        n_new = rows.n_frames
        df_new = rows.force - mean_fn(rows.r)[:, None] * rows.e
        bin_new = np.minimum((rows.r * (nb / self.cutoff)).astype(np.int64), nb - 1)
        hist_new = np.zeros((n_new, nb), dtype=np.int64)
        np.add.at(hist_new, (rows.frame, bin_new), 1)
        global_new = s.n_frames + np.arange(n_new, dtype=np.int64)
        if tail is None:
            nt = 0
            key, frame, bins, e, df = rows.key, rows.frame, bin_new, rows.e, df_new
            global_frame, hist = global_new, hist_new
        else:
            nt = tail.global_frame.shape[0]
            key = np.concatenate([tail.key, rows.key])
            frame = np.concatenate([tail.frame, rows.frame + nt])
            bins = np.concatenate([tail.bin_index, bin_new])
            e = np.concatenate([tail.e, rows.e])
            df = np.concatenate([tail.df, df_new])
            global_frame = np.concatenate([tail.global_frame, global_new])
            hist = np.concatenate([tail.hist, hist_new])
        n_all = nt + n_new
        self._ensure_blocks(int(global_frame[-1]))
        block_of_frame = global_frame // s.sub_len
        order = np.lexsort((frame, key))
        pair_force_lag_sums(
            np.ascontiguousarray(key[order]),
            np.ascontiguousarray(frame[order]),
            np.ascontiguousarray(bins[order]),
            block_of_frame,
            np.ascontiguousarray(e[order]),
            np.ascontiguousarray(df[order]),
            nt,
            L,
            self.projection == "instantaneous",
            s.par,
            s.perp,
            s.products,
        )
        # origins at frame o whose frame o + k exists, for end frames o + k of this block
        for k in range(L + 1):
            o = np.arange(max(nt - k, 0), n_all - k)
            if o.size:
                np.add.at(s.origins[:, k, :], block_of_frame[o], hist[o])
        s.r_sum += np.bincount(bin_new, weights=rows.r, minlength=nb)
        s.r_count += np.bincount(bin_new, minlength=nb)
        n_sub = nb * SUB_BINS
        sub = np.minimum((rows.r * (n_sub / self.cutoff)).astype(np.int64), n_sub - 1)
        s.r_hist += np.bincount(sub, minlength=n_sub)
        s.n_frames += n_new
        keep_from = max(n_all - L, 0)
        sel = frame >= keep_from
        self._tail = _Tail(
            key=key[sel],
            frame=frame[sel] - keep_from,
            bin_index=bins[sel],
            e=e[sel],
            df=df[sel],
            global_frame=global_frame[keep_from:],
            hist=hist[keep_from:],
        )

    # ---- result ----------------------------------------------------------------------------
    def compute(
        self,
        fit: str | None = "weight",
        *,
        exponent: float | None = None,
        smoothing: float | None = None,
        warn: bool = True,
    ) -> FrictionResult:
        """The friction per bin, the plateau diagnostics and the fits.

        ``fit`` ``"weight"`` (γ₀ (1 − r/r_c)^s; ``exponent`` fixes s), ``"spline"``
        (``smoothing`` λ of :func:`scipy.interpolate.make_smoothing_spline`, default by
        generalised cross-validation) or None. With ``warn``, every entry of
        ``result.warnings`` is also issued as a :class:`GreenKuboWarning`.
        """
        if fit is not None and fit not in FIT_METHODS:
            raise ValueError(f"fit {fit!r}: must be one of {FIT_METHODS} or None")
        if self._frames_seen == 0:
            raise ValueError("no frames accumulated: call accumulate() first")
        if self.sample_dt is None:
            raise ValueError(
                "one frame only and no sample_dt: give sample_dt or at least two frames"
            )
        if not self._mean_given:
            mean_r, mean_f = self.mean_force_table()
            mean_fn = _mean_function((mean_r, mean_f))
            self._reset_sums()
            for rows in self._stored:
                self._process(rows, mean_fn)
        else:
            mean_r = np.linspace(0.0, self.cutoff, self.mean_force_bins + 1)
            mean_r = 0.5 * (mean_r[1:] + mean_r[:-1])
            mean_f = self._mean_fn(mean_r)
        s = self._sums
        messages: list[str] = []
        n_frames = s.n_frames
        L = self.max_lag
        dt = self.sample_dt
        beta = 1.0 / self.kT
        w = self.window
        n_used = (n_frames - 1) // s.sub_len + 1
        groups = np.array_split(np.arange(n_used), self.n_blocks)
        groups = [g for g in groups if g.size]

        origins = s.origins.sum(0)  # (L + 1, nb)
        products = s.products.sum(0)
        n_origins = origins[0].copy()
        empty = n_origins == 0
        if np.any(empty):
            messages.append(f"no pair samples in {bin_ranges(empty, self.edges)}")
        if n_frames <= L:
            messages.append(
                f"the trajectory ({n_frames} frames) is not longer than max_lag = {L}: lags "
                f"beyond {n_frames - 1} have no data"
            )
        survival = np.full(origins.shape, np.nan)
        np.divide(products, origins, out=survival, where=origins > 0)
        # last lag with data per bin
        has_data = origins > 0
        last_lag = np.where(has_data.any(0), L - np.argmax(has_data[::-1], axis=0), -1)

        results = {}
        for name, sums, pref in (
            ("parallel", s.par, beta * dt),
            ("perpendicular", s.perp, 0.5 * beta * dt),
        ):
            total = _running(sums.sum(0), origins, pref)
            blocks = np.stack([_running(sums[g].sum(0), s.origins[g].sum(0), pref) for g in groups])
            err = block_error(blocks)
            k_star, reason = plateau_lags(
                total,
                blocks,
                last_lag,
                n_frames,
                rule=self.plateau,
                window=self.window,
                n_sigma=self.n_sigma,
                n_blocks=self.n_blocks,
                max_lag=self.max_lag,
            )
            reached = reason == 0
            gamma = np.full(self.n_bins, np.nan)
            gamma_err = np.full(self.n_bins, np.nan)
            tau = np.full(self.n_bins, np.nan)
            idx = np.flatnonzero(reached)
            # the largest I in the flat window [K*, K* + w]: at K* itself on a decaying
            # integral, near the end of the window on one still rising within its noise
            k_value = k_star.copy()
            for b in idx if self.plateau != "knee" else ():
                k_value[b] = k_star[b] + int(np.argmax(total[k_star[b] : k_star[b] + w + 1, b]))
            gamma[idx] = total[k_value[idx], idx]
            gamma_err[idx] = err[k_value[idx], idx]
            tau[idx] = k_value[idx] * dt
            symbol = "γ∥" if name == "parallel" else "γ⊥"
            no_plateau = (reason == 1) & ~empty
            if np.any(no_plateau):
                messages.append(
                    f"{symbol}: no plateau within the available lags (max_lag = {L}, "
                    f"τ_max = {L * dt:g} ps) in {bin_ranges(no_plateau, self.edges)}: the "
                    "running integral is still rising; increase max_lag or check the data"
                )
            sparse = (reason == 3) & ~empty
            if np.any(sparse):
                messages.append(
                    f"{symbol}: plateau not decided, too few samples for block errors (data "
                    f"in fewer than 2 of {len(groups)} blocks) in "
                    f"{bin_ranges(sparse, self.edges)}"
                )
            short = (reason == 2) & ~empty
            if np.any(short):
                k_found = int(np.max(np.where(short, k_star, 0)))
                span = k_found + self.window
                messages.append(
                    f"{symbol}: plateau not reached, the trajectory is too short "
                    f"({n_frames} frames: the running integral flattens at lag K* = {k_found} "
                    f"(τ = {k_found * dt:.3g} ps), the plateau test spans K* + window = {span} "
                    f"lags, and {self.n_blocks} independent error blocks of that length need "
                    f"{self.n_blocks * span} frames) in {bin_ranges(short, self.edges)}: "
                    "run longer"
                )
            ran_out = (reason == 4) & ~empty
            if np.any(ran_out):
                k_last = int(np.max(np.where(ran_out, last_lag, 0)))
                need = self.n_blocks * (k_last + 1 + self.window)
                messages.append(
                    f"{symbol}: plateau not reached, the trajectory is too short: no plateau "
                    f"within the lags its {n_frames} frames hold (up to lag {k_last}, "
                    f"τ = {k_last * dt:.3g} ps), so the plateau lies beyond lag {k_last}, in "
                    f"{bin_ranges(ran_out, self.edges)}: run more than {need} "
                    f"frames ({self.n_blocks} error blocks of more than {k_last} + window "
                    f"lags), with max_lag > {k_last}"
                )
            negative = reached & (gamma <= 0.0)
            if np.any(negative):
                messages.append(
                    f"{symbol} <= 0 at the plateau in {bin_ranges(negative, self.edges)}: "
                    "a friction must be positive; these bins are left out of the fit"
                )
            if np.any(reached):
                surv = survival[k_star[idx], idx]
                leaky = np.zeros(self.n_bins, dtype=bool)
                leaky[idx] = surv < 0.5
                if np.any(leaky):
                    messages.append(
                        f"{symbol}: fewer than half of the pairs stay within r_c up to the "
                        f"plateau in {bin_ranges(leaky, self.edges)}: γ is biased low there"
                    )
            results[name] = (total, err, gamma, gamma_err, tau, reached)

        fits: dict[str, FrictionFit | None] = {"parallel": None, "perpendicular": None}
        r_mean = np.full(self.n_bins, np.nan)
        np.divide(s.r_sum, s.r_count, out=r_mean, where=s.r_count > 0)
        sub_edges = np.linspace(0.0, self.cutoff, self.n_bins * SUB_BINS + 1)
        sub_r = (0.5 * (sub_edges[1:] + sub_edges[:-1])).reshape(self.n_bins, SUB_BINS)
        sub_w = s.r_hist.reshape(self.n_bins, SUB_BINS).astype(np.float64)
        if fit is not None:
            for name in fits:
                _, _, gamma, gamma_err, _, reached = results[name]
                use = reached & np.isfinite(gamma_err) & (gamma_err > 0.0) & (gamma > 0.0)
                symbol = "γ∥" if name == "parallel" else "γ⊥"
                need = 5 if fit == "spline" else (1 if exponent is not None else 2)
                if use.sum() < need:
                    messages.append(
                        f"{symbol}: {int(use.sum())} bins reached a positive plateau, the "
                        f"{fit} fit needs {need}: no friction table"
                    )
                    continue
                fits[name] = fit_friction(
                    r_mean[use],
                    gamma[use],
                    gamma_err[use],
                    self.cutoff,
                    method=fit,
                    exponent=exponent,
                    smoothing=smoothing,
                    bin_r=sub_r[use],
                    bin_weights=sub_w[use],
                )
        if warn:
            for m in messages:
                _warnings.warn(m, GreenKuboWarning, stacklevel=2)
        par, perp = results["parallel"], results["perpendicular"]
        return FrictionResult(
            r=read_only(0.5 * (self.edges[1:] + self.edges[:-1])),
            edges=read_only(self.edges),
            r_mean=read_only(r_mean),
            n_origins=read_only(n_origins),
            friction_parallel=read_only(par[2]),
            friction_parallel_error=read_only(par[3]),
            friction_perpendicular=read_only(perp[2]),
            friction_perpendicular_error=read_only(perp[3]),
            plateau_time_parallel=read_only(par[4]),
            plateau_time_perpendicular=read_only(perp[4]),
            reached_plateau_parallel=read_only(par[5]),
            reached_plateau_perpendicular=read_only(perp[5]),
            lag_time=read_only(np.arange(L + 1) * dt),
            running_parallel=read_only(par[0]),
            running_parallel_error=read_only(par[1]),
            running_perpendicular=read_only(perp[0]),
            running_perpendicular_error=read_only(perp[1]),
            survival=read_only(survival),
            distance_histogram=read_only(s.r_hist.reshape(self.n_bins, SUB_BINS)),
            mean_force_r=read_only(mean_r),
            mean_force=read_only(mean_f),
            fit_parallel=fits["parallel"],
            fit_perpendicular=fits["perpendicular"],
            warnings=tuple(messages),
            cutoff=self.cutoff,
            kT=self.kT,
            sample_dt=float(dt),
            n_frames=int(n_frames),
            n_blocks=len(groups),
            projection=self.projection,
            plateau=self.plateau,
            window=self.window,
        )


def _mean_function(mean_force: Any) -> Callable[[np.ndarray], np.ndarray]:
    if callable(mean_force):
        return lambda r: np.asarray(mean_force(r), dtype=np.float64) * np.ones_like(r)
    try:
        r_tab, f_tab = (np.asarray(a, dtype=np.float64) for a in mean_force)
    except (TypeError, ValueError):
        raise ValueError("mean_force must be None, a table (r, f) or a callable f(r)") from None
    if r_tab.ndim != 1 or r_tab.shape != f_tab.shape or r_tab.size < 1:
        raise ValueError("mean_force table: r and f must be 1-D of the same length >= 1")
    if np.any(np.diff(r_tab) <= 0.0) or not np.all(np.isfinite(f_tab)):
        raise ValueError("mean_force table: r must increase strictly and f be finite")
    return lambda r: np.interp(r, r_tab, f_tab)


def _running(sums: np.ndarray, origins: np.ndarray, prefactor: float) -> np.ndarray:
    """I(K) = prefactor (C_0/2 + Σ_{k=1}^{K} C_k), C_k = sums/origins; NaN from the first lag
    without origins on."""
    c = np.full(sums.shape, np.nan)
    np.divide(sums, origins, out=c, where=origins > 0)
    running = prefactor * (np.cumsum(c, axis=0) - 0.5 * c[0])
    return running
