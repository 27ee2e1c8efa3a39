"""Force matching (multiscale coarse-graining, MS-CG) of mapped bead forces (docs/design.md §5).

The mapped force on bead I, F_I = Σ_{i∈I} f_i (kJ mol⁻¹ nm⁻¹), is fitted in the least-squares
sense by a sum of central pair forces::

    F̂_I = Σ_{J ≠ I, r_IJ < r_c} f_{t_I t_J}(r_IJ) e_IJ,    e_IJ = r_IJ / r_IJ,  r_IJ = R_I − R_J

(minimum image, f > 0 repulsive) with one cubic B-spline expansion per bead-type pair,
f_p(r) = Σ_k c_{p,k} B_k(r), on the clamped knot vector with ``n_knots`` equally spaced knots on
[r_min, r_c] (``n_knots + degree − 1`` functions per pair; the same basis as
``scipy.interpolate.BSpline.design_matrix``). With A the design matrix of all 3N force
components of all frames and b the mapped forces, the estimate minimises

    χ²(c) = |A c − b|² + λ |L c|²,   λ = smoothing · tr(AᵀA) / n_coefficients

(L: second differences of each pair's adjacent coefficients; ``smoothing = 0``: plain least
squares). Only the normal-equation blocks AᵀA, Aᵀb and bᵀb are kept, frame by frame (kernel
:func:`mzdpd.kernels.fm.fm_frame_normal_equations`, cell lists), summed over at most 64
contiguous sub-blocks of frames: memory does not grow with the trajectory length. The solve
factorises AᵀA = SᵀS (eigen-decomposition, after Jacobi scaling) and solves the stacked system
[S; √λ L] c = [S⁻ᵀAᵀb; 0] by least squares (SVD), which copes with near-singular bases.

Rank deficiency. A basis function no pair distance reached has a zero diagonal element of AᵀA
(relative to its pair's largest, below 1e-12); it is dropped (coefficient 0) and the rest is
solved. The force is trusted on [valid_from, r_c]: valid_from is the lower edge of the longest
run of distance-histogram bins (4 per knot interval) ending at r_c in which every bin holds at
least ``min_samples`` pairs (over all frames). When not even the bin next to r_c holds
``min_samples`` pairs (too many knots for the data, or every distance in one narrow range), no
range of r is determined: :meth:`ForceMatching.solve` raises :class:`EstimatorError` naming the
counts and a number of knots that would do; with ``smoothing > 0`` it returns the regularised
fit from the closest sampled distance instead, with a warning. Below valid_from, the force
is the repulsive core of :func:`mzdpd.estimators.boltzmann.repulsive_core`:
f = f₀ + s (r₀ − r), with f₀ the spline force at r₀ = valid_from and
s_fit = (f(r₀) − f(r₀ + h))/h over one knot interval h, clamped to keep f non-decreasing
towards r = 0. A warning names that range when basis functions were
dropped.

Errors. With at least ``n_blocks`` frames the errors are block-jackknife errors over
``n_blocks`` contiguous blocks of frames: the problem is re-solved with each block left out and
σ_f(r)² = (B − 1)/B Σ_b (f_(b)(r) − f̄(r))² (same for U); this includes the correlations of
forces within a frame and between neighbouring frames. With fewer frames the errors come from
the residual variance, Cov(c) = σ² (AᵀA)⁺, σ² = χ²/(n_rows − n_coefficients), which assumes
independent force components and underestimates the error (a warning says so).

The potential is U(r) = ∫_r^{r_c} f(s) ds (exact antiderivative of the spline), so U(r_c) = 0.
Units: r nm, f kJ mol⁻¹ nm⁻¹, U kJ/mol.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.interpolate import BSpline

from mzdpd.analysis.statistics import MAX_SUB_BLOCKS, ContiguousBlocks
from mzdpd.estimators.boltzmann import PotentialTable, repulsive_core
from mzdpd.estimators.rdf import (
    EstimatorError,
    EstimatorWarning,
    _open_cg,
    _warn,
)
from mzdpd.kernels.cells import assign_cells, cell_grid, cell_neighbor_table
from mzdpd.kernels.fm import (
    MAX_CHUNKS,
    SERIAL_BELOW,
    fm_frame_normal_equations,
    fm_frame_normal_equations_serial,
)

__all__ = [
    "FMPairResult",
    "ForceMatching",
    "ForceMatchingResult",
    "force_matching_from_h5md",
]

#: Histogram bins of pair distances per knot interval (for ``valid_from``).
HIST_PER_INTERVAL = 4
#: A basis function is empty when its AᵀA diagonal is below this fraction of its pair's largest.
EMPTY_BASIS = 1e-12


def _read_only(a: Any, dtype: Any = np.float64) -> np.ndarray:
    a = np.array(a, dtype=dtype)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class FMPairResult:
    """The force-matched interaction of one bead-type pair.

    Attributes
    ----------
    type_a, type_b : bead-type names.
    table : :class:`~mzdpd.estimators.boltzmann.PotentialTable` (method ``"force_matching"``):
        r from 0 to r_c (nm), force f(r) and ``force_error`` (kJ mol⁻¹ nm⁻¹), potential
        U(r) = ∫_r^{r_c} f ds and ``potential_error`` (kJ/mol), ``valid_from`` (nm).
    sampled_range : (smallest, largest) pair distance seen, nm; (0, 0) if none.
    n_samples : unordered pairs within r_c, summed over frames.
    coefficients : (n_basis,) spline coefficients, kJ mol⁻¹ nm⁻¹ (0 for dropped functions).
    kept_basis : (n_basis,) bool, the basis functions that had data.
    warnings : messages about this pair (also in the result's ``warnings``).
    """

    type_a: str
    type_b: str
    table: PotentialTable
    sampled_range: tuple[float, float]
    n_samples: int
    coefficients: np.ndarray
    kept_basis: np.ndarray
    warnings: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class ForceMatchingResult:
    """What :meth:`ForceMatching.solve` returns.

    Attributes
    ----------
    bead_types : bead-type names.
    cutoff : r_c, nm.
    knots : the full clamped knot vector, nm.
    degree : spline degree.
    smoothing : the relative Tikhonov strength used (λ = smoothing · tr(AᵀA)/n_coefficients).
    pairs : one :class:`FMPairResult` per unordered type pair (a <= b by type index).
    n_frames : frames accumulated.
    n_rows : force components fitted (3N per frame).
    force_rms : √(bᵀb / n_rows), kJ mol⁻¹ nm⁻¹, the rms mapped force component.
    residual_rms : √(|A c − b|² / n_rows), kJ mol⁻¹ nm⁻¹ (noise, many-body and missing terms).
    error_method : ``"jackknife"`` (over ``n_blocks`` contiguous blocks of frames) or
        ``"residual"`` (residual variance × (AᵀA)⁺, independent rows assumed).
    n_blocks : blocks behind a jackknife error; 0 for ``"residual"``.
    warnings : every warning issued, also as :class:`~mzdpd.estimators.EstimatorWarning`.
    """

    bead_types: tuple[str, ...]
    cutoff: float
    knots: np.ndarray
    degree: int
    smoothing: float
    pairs: tuple[FMPairResult, ...]
    n_frames: int
    n_rows: int
    force_rms: float
    residual_rms: float
    error_method: str
    n_blocks: int
    warnings: tuple[str, ...]

    def pair(self, a: str, b: str) -> FMPairResult:
        """The result of bead types ``a`` and ``b`` (either order)."""
        for p in self.pairs:
            if {p.type_a, p.type_b} == {a, b}:
                return p
        raise EstimatorError(f"no bead-type pair {a}-{b} in the fit (types: {self.bead_types})")

    def table(self, a: str, b: str) -> PotentialTable:
        """The :class:`PotentialTable` of bead types ``a`` and ``b``."""
        return self.pair(a, b).table


class ForceMatching:
    """Accumulate the MS-CG normal equations frame by frame, then :meth:`solve`.

    Parameters
    ----------
    bead_types : bead-type names; ``types`` passed to :meth:`accumulate` index them.
    cutoff : r_c, nm; must stay below half the smallest box edge.
    n_knots : knots (including both ends) on [r_min, r_c], >= 2.
    r_min : start of the spline range, nm; pair distances below it are evaluated at r_min (and
        counted in a warning).
    smoothing : relative Tikhonov (second-difference) strength, >= 0 (module docstring).
    degree : B-spline degree (3: cubic).
    molecule : (N,) int molecule ids; pairs within one molecule are left out of the fit (their
        bonded forces stay in the residual). ``None``: every pair counts.
    """

    def __init__(
        self,
        bead_types: Sequence[str],
        cutoff: float,
        n_knots: int,
        r_min: float = 0.0,
        smoothing: float = 0.0,
        degree: int = 3,
        *,
        molecule: np.ndarray | None = None,
    ) -> None:
        self.bead_types = tuple(str(t) for t in bead_types)
        if not self.bead_types or len(set(self.bead_types)) != len(self.bead_types):
            raise EstimatorError(f"ForceMatching: bead_types {bead_types!r} must be distinct names")
        self.cutoff = float(cutoff)
        self.r_min = float(r_min)
        if not (math.isfinite(self.cutoff) and 0.0 <= self.r_min < self.cutoff):
            raise EstimatorError(
                f"ForceMatching: need 0 <= r_min < cutoff, got r_min = {r_min} nm, "
                f"cutoff = {cutoff} nm"
            )
        self.degree = int(degree)
        if not 1 <= self.degree <= 5:
            raise EstimatorError(f"ForceMatching: degree = {degree}, must lie in [1, 5]")
        self.n_knots = int(n_knots)
        if self.n_knots < 2:
            raise EstimatorError(f"ForceMatching: n_knots = {n_knots}, need >= 2")
        self.smoothing = float(smoothing)
        if not (math.isfinite(self.smoothing) and self.smoothing >= 0.0):
            raise EstimatorError(f"ForceMatching: smoothing = {smoothing}, must be >= 0")
        inner = np.linspace(self.r_min, self.cutoff, self.n_knots)
        self.knots = _read_only(
            np.concatenate([[self.r_min] * self.degree, inner, [self.cutoff] * self.degree])
        )
        self.knot_spacing = (self.cutoff - self.r_min) / (self.n_knots - 1)
        self.n_basis = self.n_knots + self.degree - 1
        n_types = len(self.bead_types)
        self.type_pairs = tuple((a, b) for a in range(n_types) for b in range(a, n_types))
        self.pair_index = np.empty((n_types, n_types), dtype=np.int64)
        for p, (a, b) in enumerate(self.type_pairs):
            self.pair_index[a, b] = self.pair_index[b, a] = p
        self.n_coefficients = len(self.type_pairs) * self.n_basis
        self.n_hist = HIST_PER_INTERVAL * (self.n_knots - 1)
        if molecule is not None:
            molecule = np.asarray(molecule)
            if molecule.ndim != 1 or not np.issubdtype(molecule.dtype, np.integer):
                raise EstimatorError("ForceMatching: molecule must be a 1-d array of integer ids")
            molecule = np.ascontiguousarray(molecule, dtype=np.int64)
        self.molecule = molecule
        m = self.n_coefficients
        self._blocks = ContiguousBlocks(m * m + m + 2)
        self._hist = np.zeros((len(self.type_pairs), self.n_hist), dtype=np.int64)
        self._r_lo = np.full(len(self.type_pairs), np.inf)
        self._r_hi = np.full(len(self.type_pairs), -np.inf)
        self._n_below = 0
        self._neighbor_tables: dict[tuple[int, ...], tuple[np.ndarray, np.ndarray]] = {}

    @property
    def n_frames(self) -> int:
        """Frames accumulated so far."""
        return self._blocks.n_frames

    def accumulate(
        self, positions: np.ndarray, box: np.ndarray, types: np.ndarray, forces: np.ndarray
    ) -> None:
        """Add one frame.

        Parameters
        ----------
        positions : (N, 3) bead positions, nm, any periodic image.
        box : (3,) orthorhombic box edges, nm.
        types : (N,) int bead-type index into ``bead_types``.
        forces : (N, 3) mapped total bead forces F_I, kJ mol⁻¹ nm⁻¹.
        """
        pos = np.ascontiguousarray(positions, dtype=np.float64)
        n = pos.shape[0]
        if pos.shape != (n, 3) or n < 2:
            raise EstimatorError(
                f"ForceMatching: positions must be (N, 3), N >= 2; got {pos.shape}"
            )
        frc = np.ascontiguousarray(forces, dtype=np.float64)
        if frc.shape != (n, 3):
            raise EstimatorError(f"ForceMatching: forces must be ({n}, 3), got {frc.shape}")
        box = np.ascontiguousarray(np.broadcast_to(box, (3,)), dtype=np.float64)
        types = np.asarray(types)
        if types.shape != (n,) or not np.issubdtype(types.dtype, np.integer):
            raise EstimatorError(f"ForceMatching: types must be ({n},) integers")
        types = np.ascontiguousarray(types, dtype=np.int64)
        if types.min() < 0 or types.max() >= len(self.bead_types):
            raise EstimatorError(
                f"ForceMatching: type indices must lie in [0, {len(self.bead_types)}) for "
                f"bead types {self.bead_types}"
            )
        if self.molecule is not None and self.molecule.shape != (n,):
            raise EstimatorError(
                f"ForceMatching: molecule has {self.molecule.shape[0]} ids, the frame {n} beads"
            )
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(frc))):
            raise EstimatorError("ForceMatching: positions or forces hold NaN or inf")
        if not (np.all(np.isfinite(box)) and np.all(box > 0.0)):
            raise EstimatorError(f"ForceMatching: box edges must be finite and > 0, got {box}")
        if not self.cutoff < 0.5 * box.min():
            raise EstimatorError(
                f"ForceMatching: cutoff {self.cutoff:g} nm is not below half the smallest box "
                f"edge ({0.5 * box.min():g} nm); use a larger box or a shorter cutoff"
            )
        n_cells = cell_grid(box, self.cutoff)
        key = tuple(int(c) for c in n_cells)
        if key not in self._neighbor_tables:
            self._neighbor_tables[key] = cell_neighbor_table(n_cells)
        neighbors, n_neighbors = self._neighbor_tables[key]
        _, cell_start, order = assign_cells(pos, box, n_cells)
        n_chunks = int(min(cell_start.shape[0] - 1, MAX_CHUNKS))
        # the same chunks and sums either way; threads only pay off for large frames
        kernel = fm_frame_normal_equations_serial if n < SERIAL_BELOW else fm_frame_normal_equations
        ata, atb, btb, hist, r_lo, r_hi, n_below = kernel(
            pos[order],
            frc[order],
            types[order],
            None if self.molecule is None else self.molecule[order],
            box,
            cell_start,
            neighbors,
            n_neighbors,
            self.pair_index,
            len(self.type_pairs),
            np.asarray(self.knots),
            self.degree,
            self.cutoff,
            self.r_min,
            self.n_hist,
            n_chunks,
        )
        self._blocks.add(np.concatenate([ata.ravel(), atb, [btb, 3.0 * n]]))
        self._hist += hist
        np.minimum(self._r_lo, r_lo, out=self._r_lo)
        np.maximum(self._r_hi, r_hi, out=self._r_hi)
        self._n_below += int(n_below)

    # ---- solving ---------------------------------------------------------------------------
    def _unpack(self, vec: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
        m = self.n_coefficients
        return vec[: m * m].reshape(m, m), vec[m * m : m * m + m], vec[-2], vec[-1]

    def _second_differences(self, kept: np.ndarray) -> np.ndarray:
        """Rows of (c_{k−1} − 2c_k + c_{k+1}) over each pair's adjacent kept coefficients, in
        the columns of the kept coefficients."""
        col = -np.ones(self.n_coefficients, dtype=np.int64)
        col[kept] = np.arange(int(kept.sum()))
        rows = []
        for p in range(len(self.type_pairs)):
            for k in range(1, self.n_basis - 1):
                m = p * self.n_basis + k
                if kept[m - 1] and kept[m] and kept[m + 1]:
                    row = np.zeros(int(kept.sum()))
                    row[col[m - 1]], row[col[m]], row[col[m + 1]] = 1.0, -2.0, 1.0
                    rows.append(row)
        return np.array(rows).reshape(-1, int(kept.sum()))

    def _solve_coefficients(
        self, ata: np.ndarray, atb: np.ndarray, kept: np.ndarray, diff: np.ndarray
    ) -> np.ndarray:
        """min |A c − b|² + λ |L c|² over the kept coefficients (module docstring)."""
        idx = np.flatnonzero(kept)
        c = np.zeros(self.n_coefficients)
        if idx.size == 0:
            return c
        g = ata[np.ix_(idx, idx)]
        h = atb[idx]
        d = np.diag(g).copy()
        d[d <= 0.0] = 1.0
        scale = 1.0 / np.sqrt(d)
        gs = g * scale[:, None] * scale[None, :]
        w, v = np.linalg.eigh(0.5 * (gs + gs.T))
        good = w > max(float(w.max()), 0.0) * 1e-14
        root = np.sqrt(w[good])
        matrix = [root[:, None] * v[:, good].T]
        rhs = [(v[:, good].T @ (h * scale)) / root]
        lam = self.smoothing * float(np.trace(g)) / idx.size
        if lam > 0.0 and diff.shape[0]:
            matrix.append(math.sqrt(lam) * diff * scale[None, :])
            rhs.append(np.zeros(diff.shape[0]))
        x = np.linalg.lstsq(np.vstack(matrix), np.concatenate(rhs), rcond=None)[0]
        c[idx] = x * scale
        return c

    def _valid_from(self, p: int, min_samples: int) -> float | None:
        """Lower edge of the run of histogram bins with >= min_samples pairs ending at r_c."""
        hist = self._hist[p]
        if hist[-1] < min_samples:
            return None
        k = hist.size - 1
        while k > 0 and hist[k - 1] >= min_samples:
            k -= 1
        return self.r_min + k * (self.cutoff - self.r_min) / self.n_hist

    def _undersampled_advice(self, p: int, min_samples: int) -> str:
        """What to change when no bin next to r_c of pair ``p`` holds ``min_samples`` pairs:
        the most knots whose (coarser) histogram bins, re-counted from this one, hold 1.5 ×
        ``min_samples`` pairs each from the middle of the sampled range up to r_c."""
        hist = self._hist[p]
        edges = np.linspace(self.r_min, self.cutoff, hist.size + 1)
        cumulative = np.concatenate([[0.0], np.cumsum(hist, dtype=np.float64)])
        r_lo = max(self.r_min, float(self._r_lo[p])) if hist.sum() else self.r_min
        r_half = 0.5 * (r_lo + self.cutoff)
        for n_knots in range(self.n_knots - 1, 1, -1):
            coarse = np.linspace(self.r_min, self.cutoff, HIST_PER_INTERVAL * (n_knots - 1) + 1)
            counts = np.diff(np.interp(coarse, edges, cumulative))  # pairs spread evenly in a bin
            needed = coarse[1:] > r_half
            if np.all(counts[needed] >= 1.5 * min_samples):
                return (
                    f"use at most n_knots = {n_knots} (now {self.n_knots}) to determine f from "
                    f"about {r_half:.3g} nm, or accumulate more frames"
                )
        return (
            "accumulate more frames (or frames of other configurations: even n_knots = 2 has "
            "too few pairs near the cutoff)"
        )

    def _pair_curves(
        self, coef: np.ndarray, r: np.ndarray, r0: float
    ) -> tuple[np.ndarray, np.ndarray, float, str | None]:
        """f and U on the grid ``r`` from one pair's coefficients, core below r₀."""
        spline = BSpline(np.asarray(self.knots), coef, self.degree, extrapolate=True)
        anti = spline.antiderivative()
        rc = self.cutoff
        above = r >= r0
        f = np.zeros_like(r)
        u = np.zeros_like(r)
        f[above] = spline(r[above])
        u[above] = float(anti(rc)) - anti(r[above])
        s = 0.0
        message = None
        if np.any(~above):
            h = min(self.knot_spacing, rc - r0)
            f0 = float(spline(r0))
            slope = (f0 - float(spline(r0 + h))) / h
            u0 = float(anti(rc) - anti(r0))
            u[~above], f[~above], s, message = repulsive_core(r[~above], r0, u0, f0, slope)
        return f, u, s, message

    def solve(
        self, n_blocks: int = 5, *, min_samples: int = 20, n_points: int | None = None
    ) -> ForceMatchingResult:
        """Solve the accumulated normal equations.

        Parameters
        ----------
        n_blocks : contiguous blocks of frames for the jackknife errors (2 … 32); with fewer
            frames the residual-variance errors are used.
        min_samples : pairs per distance-histogram bin for the force to count as sampled there
            (``valid_from``).
        n_points : output grid points on [0, r_c] (plus valid_from); default
            ``max(201, 10 (n_knots − 1) + 1)``.
        """
        if self.n_frames == 0:
            raise EstimatorError("ForceMatching.solve: no frames accumulated; call accumulate()")
        n_blocks = int(n_blocks)
        if not 2 <= n_blocks <= MAX_SUB_BLOCKS // 2:
            raise EstimatorError(
                f"ForceMatching.solve: n_blocks = {n_blocks}, must lie in "
                f"[2, {MAX_SUB_BLOCKS // 2}]"
            )
        n_points = max(201, 10 * (self.n_knots - 1) + 1) if n_points is None else int(n_points)
        messages: list[str] = []
        ata, atb, btb, n_rows = self._unpack(self._blocks.total)
        nb_ = self.n_basis
        diag = np.diag(ata)
        kept = np.zeros(self.n_coefficients, dtype=bool)
        for p in range(len(self.type_pairs)):
            block = diag[p * nb_ : (p + 1) * nb_]
            top = float(block.max())
            if top > 0.0:
                kept[p * nb_ : (p + 1) * nb_] = block > EMPTY_BASIS * top
        diff = self._second_differences(kept)
        coef = self._solve_coefficients(ata, atb, kept, diff)
        chi2 = max(float(btb - 2.0 * coef @ atb + coef @ ata @ coef), 0.0)
        residual_rms = math.sqrt(chi2 / n_rows)
        force_rms = math.sqrt(btb / n_rows)
        if self._n_below:
            _warn(
                messages,
                f"force matching: {self._n_below} pair distances below r_min = {self.r_min:g} nm "
                "were evaluated at r_min; lower r_min to cover them",
            )

        # jackknife replicates (or the residual covariance)
        sums = self._blocks.block_sums(n_blocks)
        replicate_coefs: list[np.ndarray] = []
        cov = None
        if sums is not None:
            error_method = "jackknife"
            for s in sums:
                ata_b, atb_b, _, _ = self._unpack(self._blocks.total - s)
                replicate_coefs.append(self._solve_coefficients(ata_b, atb_b, kept, diff))
        else:
            error_method = "residual"
            dof = max(n_rows - int(kept.sum()), 1.0)
            idx = np.flatnonzero(kept)
            cov = np.zeros((self.n_coefficients, self.n_coefficients))
            cov[np.ix_(idx, idx)] = chi2 / dof * np.linalg.pinv(ata[np.ix_(idx, idx)], rcond=1e-13)
            _warn(
                messages,
                f"force matching: {self.n_frames} frames for {n_blocks} jackknife blocks; "
                "errors come from the residual variance, which assumes independent forces and "
                "underestimates them; accumulate more frames or use fewer blocks",
            )
            n_blocks = 0

        pairs = []
        for p, (a, b) in enumerate(self.type_pairs):
            name = f"{self.bead_types[a]}-{self.bead_types[b]}"
            sl = slice(p * nb_, (p + 1) * nb_)
            pair_messages: list[str] = []
            notes: list[str] = []
            n_samples = int(self._hist[p].sum())
            sampled = (float(self._r_lo[p]), float(self._r_hi[p])) if n_samples else (0.0, 0.0)
            if not kept[sl].any():
                _warn(
                    pair_messages,
                    f"force matching pair {name}: no pair within the cutoff {self.cutoff:g} nm "
                    "in any frame; its force is set to zero (sample more or drop the pair)",
                )
                r = np.linspace(0.0, self.cutoff, n_points)
                zeros = np.zeros_like(r)
                table = PotentialTable(
                    r=r,
                    potential=zeros,
                    force=zeros,
                    valid_from=self.cutoff,
                    cutoff=self.cutoff,
                    method="force_matching",
                    notes=("no samples: zero force",),
                    warnings=tuple(pair_messages),
                    potential_error=zeros,
                    force_error=zeros,
                )
                pairs.append(
                    FMPairResult(
                        type_a=self.bead_types[a],
                        type_b=self.bead_types[b],
                        table=table,
                        sampled_range=sampled,
                        n_samples=0,
                        coefficients=_read_only(coef[sl]),
                        kept_basis=_read_only(kept[sl], bool),
                        warnings=tuple(pair_messages),
                    )
                )
                messages.extend(pair_messages)
                continue
            r0 = self._valid_from(p, int(min_samples))
            if r0 is None:
                advice = self._undersampled_advice(p, int(min_samples))
                text = (
                    f"force matching pair {name}: fewer than {min_samples} pairs in the "
                    f"distance bin next to the cutoff {self.cutoff:g} nm "
                    f"({int(self._hist[p, -1])}; {n_samples} pairs over {self.n_frames} frames, "
                    f"seen at r = {sampled[0]:.4g} to {sampled[1]:.4g} nm), so no range of r "
                    "is sampled well enough to determine f(r)"
                )
                if self.smoothing <= 0.0:
                    raise EstimatorError(
                        f"{text}; {advice}, or give smoothing > 0 for a regularised fit"
                    )
                r0 = max(self.r_min, sampled[0])
                _warn(
                    pair_messages,
                    f"{text}: the force from {r0:.4g} nm (the closest sampled distance) is set "
                    f"as much by the smoothing ({self.smoothing:g}) as by the data; {advice}",
                )
            r = np.union1d(np.linspace(0.0, self.cutoff, n_points), [r0])
            f, u, s_used, core_warning = self._pair_curves(coef[sl], r, r0)
            if core_warning is not None:
                _warn(pair_messages, f"force matching pair {name}: {core_warning}")
            dropped = np.flatnonzero(~kept[sl])
            if dropped.size:
                lo = float(self.knots[dropped.min()])
                hi = float(self.knots[dropped.max() + self.degree + 1])
                _warn(
                    pair_messages,
                    f"force matching pair {name}: {dropped.size} basis functions on "
                    f"[{lo:.4g}, {hi:.4g}] nm had no samples and were dropped; the force on "
                    f"[0, {r0:.4g}) nm is the extrapolated repulsive core (closest sampled "
                    f"distance {sampled[0]:.4g} nm)",
                )
            if r0 > 0.0:
                notes.append(
                    f"sampled (>= {min_samples} pairs per bin) from {r0:.4g} nm; repulsive core "
                    f"below: f = f0 + s (r0 - r), s = {s_used:.4g} kJ/mol/nm^2"
                )
            if replicate_coefs:
                curves = [self._pair_curves(c[sl], r, r0)[:2] for c in replicate_coefs]
                fs = np.array([c[0] for c in curves])
                us = np.array([c[1] for c in curves])
                k = len(curves)
                f_err = np.sqrt((k - 1) / k * np.sum((fs - fs.mean(0)) ** 2, axis=0))
                u_err = np.sqrt((k - 1) / k * np.sum((us - us.mean(0)) ** 2, axis=0))
                notes.append(f"errors: block jackknife over {k} contiguous blocks of frames")
            else:
                assert cov is not None
                f_err, u_err = self._linear_errors(cov[sl, sl], r, r0)
                notes.append("errors: residual variance x (A^T A)^+ (independent rows assumed)")
            table = PotentialTable(
                r=r,
                potential=u,
                force=f,
                valid_from=r0,
                cutoff=self.cutoff,
                method="force_matching",
                notes=tuple(notes),
                warnings=tuple(pair_messages),
                potential_error=u_err,
                force_error=f_err,
            )
            pairs.append(
                FMPairResult(
                    type_a=self.bead_types[a],
                    type_b=self.bead_types[b],
                    table=table,
                    sampled_range=sampled,
                    n_samples=n_samples,
                    coefficients=_read_only(coef[sl]),
                    kept_basis=_read_only(kept[sl], bool),
                    warnings=tuple(pair_messages),
                )
            )
            messages.extend(pair_messages)
        return ForceMatchingResult(
            bead_types=self.bead_types,
            cutoff=self.cutoff,
            knots=self.knots,
            degree=self.degree,
            smoothing=self.smoothing,
            pairs=tuple(pairs),
            n_frames=self.n_frames,
            n_rows=int(n_rows),
            force_rms=force_rms,
            residual_rms=residual_rms,
            error_method=error_method,
            n_blocks=n_blocks,
            warnings=tuple(messages),
        )

    def _linear_errors(
        self, cov: np.ndarray, r: np.ndarray, r0: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """σ_f and σ_U from Cov(c) on [r₀, r_c]; held at their r₀ values in the core."""
        rr = np.maximum(r, r0)
        phi = BSpline.design_matrix(rr, np.asarray(self.knots), self.degree).toarray()
        psi = np.empty_like(phi)
        for k in range(self.n_basis):
            e = np.zeros(self.n_basis)
            e[k] = 1.0
            anti = BSpline(np.asarray(self.knots), e, self.degree).antiderivative()
            psi[:, k] = anti(self.cutoff) - anti(rr)
        f_var = np.einsum("ik,kl,il->i", phi, cov, phi)
        u_var = np.einsum("ik,kl,il->i", psi, cov, psi)
        return np.sqrt(np.clip(f_var, 0.0, None)), np.sqrt(np.clip(u_var, 0.0, None))


def force_matching_from_h5md(
    path: str | os.PathLike[str],
    cutoff: float,
    n_knots: int,
    *,
    r_min: float = 0.0,
    smoothing: float = 0.0,
    degree: int = 3,
    frames: Any = None,
    n_blocks: int = 5,
    min_samples: int = 20,
    exclude_same_molecule: bool = True,
    molecule: np.ndarray | None = None,
    group: str | None = None,
) -> ForceMatchingResult:
    """Force-match the mapped bead forces of a CG H5MD file (:class:`ForceMatching`).

    The file must hold ``particles/<group>/force`` (kJ mol⁻¹ nm⁻¹): the mapped forces
    F_I = Σ_{i∈I} f_i. Bead types come from ``species`` (and its ``names``); with
    ``exclude_same_molecule``, pairs of one molecule (ids from ``molecule``, else the file's
    ``mapping/molecule_of_bead``) are left out. Other parameters as in :class:`ForceMatching`
    and :meth:`ForceMatching.solve`.

    Raises
    ------
    EstimatorError
        For a file without forces (force matching needs the mapped forces), a cutoff of half
        the box or more, or a malformed file.
    """
    cg = _open_cg(path, group, frames)
    if not cg.has_force:
        raise EstimatorError(
            f"{cg.path}: has no particles/{cg.group}/force, and force matching needs the mapped "
            "bead forces; map an MD trajectory that stores forces (or use Boltzmann inversion)"
        )
    half = 0.5 * float(cg.box.min())
    if not float(cutoff) < half:
        raise EstimatorError(
            f"{cg.path}: cutoff = {float(cutoff):g} nm is not below half the smallest box edge "
            f"({half:g} nm); choose a cutoff < {half:g} nm"
        )
    mol = None
    if exclude_same_molecule:
        mol = cg.molecule if molecule is None else np.asarray(molecule)
        if mol is not None and np.unique(mol).size == mol.size:
            mol = None
    fm = ForceMatching(cg.type_names, cutoff, n_knots, r_min, smoothing, degree, molecule=mol)
    for position, box, force in cg.iter_frames(force=True):
        assert force is not None
        fm.accumulate(position, box, cg.types, force)
    result = fm.solve(n_blocks, min_samples=min_samples)
    if mol is not None:
        note = (
            f"{cg.path}: pairs within one molecule were left out; their (bonded) forces stay in "
            "the mapped forces and bias the non-bonded fit near bonded distances; fit bonded "
            "terms separately"
        )
        warnings.warn(note, EstimatorWarning, stacklevel=2)
        result = replace(result, warnings=(*result.warnings, note))
    return result
