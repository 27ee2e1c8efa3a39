"""The isothermal compressibility κ_T of a one-component fluid from its low-q structure factor
(docs/design.md §7.1).

For the centres of mass of a one-component (molecular) fluid the compressibility equation is

    S(q → 0) = ρ k_BT κ_T,     S(q) = ⟨|ρ_q|²⟩ / N,   ρ_q = Σ_j exp(−i q·r_j)

(ρ = N/V in nm⁻³, k_BT in kJ/mol, κ_T in nm³ mol kJ⁻¹, the inverse of a pressure in
kJ mol⁻¹ nm⁻³). One canonical (NVT or NVE) trajectory in a fixed periodic box gives S(q)
exactly on the box's wavevectors q = 2π (n_x/L_x, n_y/L_y, n_z/L_z), n ≠ 0; fixing N removes
only the q = 0 term. The estimate is S₀ from the weighted least-squares fit
1/S(q) = 1/S₀ + B q² over the shells of |q| ≤ ``q_fit_max`` (1/S = 1 − ρ ĉ(q), ĉ the transform
of the short-ranged direct correlation function, even and smooth in q), and κ_T = S₀ / (ρ k_BT).
Beside it, the finite-box value S(q_min)/(ρ k_BT) at the box's smallest wavevector, and a flag
(``extrapolated``) saying whether the box is large enough to trust the extrapolation.

Why this route in a box of 32–100 beads (the star melts): the number variance of a sub-volume
of the periodic box is exactly Σ_{q≠0} |θ_q|² N S(q), θ_q the sub-volume's Fourier
coefficients, so the sub-volume fluctuations (Román et al.; Heidari et al. 2018) carry no more
than the S(q) of these same wavevectors, blurred over them, and their extrapolation in the
sub-volume size has one or two usable sizes in such a box. The Kirkwood–Buff route
S₀ = 1 + ρ G needs G = ∫ h dV to a part in 10³ where S₀ ~ 10⁻² (a dense melt), with the g(r)
of a few dozen beads cut at L/2: hopeless, even with the Krüger and Ganguly–van der Vegt
corrections. S(q) at the box's smallest wavevectors is measured directly, is positive, and is
the same in the MD and the CG box, so the two are compared like for like even where the q²
extrapolation is rough.

The error is the block error: the frames go into contiguous blocks, each block's shell means
are fitted with the same (fixed) weights, and the standard error of the block estimates of S₀
is the error of S₀. Blocks must be longer than the density relaxation time at the smallest q
(a sound period or a collective-diffusion time, picoseconds for the systems here).

No numba kernel: per frame the cost is N × K complex exponentials (K wavevectors), a few numpy
array operations on a chunk of frames.

* :func:`box_wavevectors` — the wavevectors of a box up to q_max, one of each ± pair, in shells;
* :class:`StructureFactor` → :class:`StructureFactorResult` — S(q) accumulated frame by frame;
* :func:`isothermal_compressibility` → :class:`CompressibilityResult` — S₀ and κ_T with errors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mzdpd.analysis._arrays import read_only
from mzdpd.analysis.statistics import MAX_SUB_BLOCKS, ContiguousBlocks, block_error

__all__ = [
    "MAX_EXTRAPOLATION",
    "CompressibilityResult",
    "StructureFactor",
    "StructureFactorResult",
    "box_wavevectors",
    "isothermal_compressibility",
]

#: Two wavevector lengths closer than this (relative) are one shell.
_SHELL_TOLERANCE = 1e-9
#: Complex numbers held per chunk of frames (N × K × frames), bounds the memory (16 B each).
_CHUNK_ELEMENTS = 2_000_000


def box_wavevectors(
    box: np.ndarray, q_max: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The wavevectors q = 2π (n_x/L_x, n_y/L_y, n_z/L_z) of an orthorhombic box with
    0 < |q| ≤ ``q_max`` (nm⁻¹), one of each pair ±q (S(q) = S(−q) for real positions), grouped
    in shells of equal |q|.

    Returns ``(vectors (K, 3) nm⁻¹, shell (K,) int index of each vector's shell, shell_q (M,)
    nm⁻¹ ascending, n_vectors (M,) vectors per shell)``.
    """
    box = np.asarray(box, dtype=np.float64)
    if box.shape != (3,) or not np.all(np.isfinite(box)) or np.any(box <= 0):
        raise ValueError(f"box must be 3 positive edges (nm), got {box}")
    q_max = float(q_max)
    if not (math.isfinite(q_max) and q_max > 0):
        raise ValueError(f"q_max must be positive and finite, got {q_max} nm^-1")
    unit = 2.0 * np.pi / box
    n_max = np.floor(q_max / unit + 1e-12).astype(int)
    axes = [np.arange(-m, m + 1) for m in n_max]
    n = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    # one of ±n: the first nonzero component positive (n = 0 is dropped by this too)
    first = np.where(n[:, 0] != 0, n[:, 0], np.where(n[:, 1] != 0, n[:, 1], n[:, 2]))
    vectors = n[first > 0] * unit
    length = np.linalg.norm(vectors, axis=1)
    keep = length <= q_max * (1.0 + 1e-12)
    vectors, length = vectors[keep], length[keep]
    if not vectors.size:
        raise ValueError(
            f"q_max = {q_max:g} nm^-1 is below the box's smallest wavevector "
            f"2π/L = {unit.min():.4g} nm^-1; raise q_max"
        )
    order = np.argsort(length, kind="stable")
    vectors, length = vectors[order], length[order]
    new_shell = np.concatenate([[True], np.diff(length) > _SHELL_TOLERANCE * length[1:]])
    shell = np.cumsum(new_shell) - 1
    shell_q = np.array([length[shell == k].mean() for k in range(shell[-1] + 1)])
    n_vectors = np.bincount(shell)
    return vectors, shell, shell_q, n_vectors


@dataclass(frozen=True)
class StructureFactorResult:
    """The static structure factor on the box's wavevectors, by shell of |q|.

    Attributes
    ----------
    q : (M,) shell wavenumbers |q|, nm⁻¹, ascending.
    S : (M,) S(q) = ⟨|ρ_q|²⟩/N averaged over the shell's vectors and the frames, dimensionless.
    S_error : (M,) block standard error of ``S`` (NaN without blocks).
    n_vectors : (M,) independent wavevectors per shell (one of each ±q).
    block_S : (n_blocks, M) the shell means of each contiguous block of frames, or None.
    n_frames, n_blocks : frames accumulated; blocks behind the errors (0: none).
    n_particles : N.
    box : (3,) the box edges, nm.
    """

    q: np.ndarray
    S: np.ndarray
    S_error: np.ndarray
    n_vectors: np.ndarray
    block_S: np.ndarray | None
    n_frames: int
    n_blocks: int
    n_particles: int
    box: np.ndarray

    @property
    def density(self) -> float:
        """ρ = N/V, nm⁻³."""
        return self.n_particles / float(np.prod(self.box))


class StructureFactor:
    """S(q) = ⟨|Σ_j exp(−i q·r_j)|²⟩ / N of N particles in a fixed orthorhombic box, on the
    box's wavevectors 0 < |q| ≤ ``q_max`` (:func:`box_wavevectors`), averaged by shell and
    accumulated frame by frame, in bounded memory (contiguous sub-blocks for the block errors,
    :class:`~mzdpd.analysis.statistics.ContiguousBlocks`).

    Parameters
    ----------
    box : (3,) box edges, nm; fixed (canonical or microcanonical runs).
    q_max : the largest |q| kept, nm⁻¹.

    Positions may be in any periodic image: exp(−i q·r) is periodic on the box.
    """

    def __init__(self, box: np.ndarray, q_max: float):
        self.box = read_only(np.asarray(box, dtype=np.float64))
        self.q_max = float(q_max)
        self.vectors, self.shell, self.shell_q, self.n_vectors = box_wavevectors(self.box, q_max)
        self.n_particles: int | None = None
        self._blocks = ContiguousBlocks(self.shell_q.size)

    @property
    def n_frames(self) -> int:
        """Frames accumulated so far."""
        return self._blocks.n_frames

    def accumulate(self, positions: np.ndarray, box: np.ndarray | None = None) -> None:
        """Add one frame, (N, 3) nm, or a stack of frames, (F, N, 3). ``box``: the frames' box
        edges ((3,) or (F, 3), nm), checked against the structure factor's when given."""
        x = np.asarray(positions, dtype=np.float64)
        if x.ndim == 2:
            x = x[None]
        if x.ndim != 3 or x.shape[2] != 3 or x.shape[1] == 0:
            raise ValueError(f"positions must be (N, 3) or (frames, N, 3), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("positions hold NaN or infinite values")
        if self.n_particles is None:
            self.n_particles = int(x.shape[1])
        elif x.shape[1] != self.n_particles:
            raise ValueError(
                f"frames of {x.shape[1]} particles after frames of {self.n_particles}: the "
                "structure factor needs a fixed N"
            )
        if box is not None:
            b = np.broadcast_to(np.asarray(box, dtype=np.float64), (x.shape[0], 3))
            if not np.allclose(b, self.box, rtol=1e-9, atol=0.0):
                raise ValueError(
                    "the box changes between frames: the structure factor's compressibility "
                    "needs a fixed box (NVT or NVE), not NPT"
                )
        n, k = x.shape[1], self.vectors.shape[0]
        chunk = max(1, _CHUNK_ELEMENTS // (n * k))
        counts = self.n_vectors.astype(np.float64)
        for start in range(0, x.shape[0], chunk):
            phase = x[start : start + chunk] @ self.vectors.T  # (F, N, K)
            rho_q = np.exp(-1j * phase).sum(axis=1)  # (F, K)
            s = (rho_q.real**2 + rho_q.imag**2) / n
            for frame in s:
                self._blocks.add(np.bincount(self.shell, weights=frame) / counts)

    def result(self, n_blocks: int = 10) -> StructureFactorResult:
        """The frame-averaged S(q) by shell, with block errors over ``n_blocks`` contiguous
        blocks of frames (2 … 32; none when there are fewer frames)."""
        n_blocks = int(n_blocks)
        if not 2 <= n_blocks <= MAX_SUB_BLOCKS // 2:
            raise ValueError(f"n_blocks must lie in [2, {MAX_SUB_BLOCKS // 2}], got {n_blocks}")
        if self.n_frames == 0:
            raise ValueError("no frames accumulated: call accumulate() first")
        block_S = self._blocks.block_means(n_blocks)
        if block_S is None:
            error = np.full(self.shell_q.size, np.nan)
            used = 0
        else:
            error = block_error(block_S)
            used = n_blocks
        return StructureFactorResult(
            q=read_only(self.shell_q),
            S=read_only(self._blocks.mean()),
            S_error=read_only(error),
            n_vectors=read_only(self.n_vectors),
            block_S=None if block_S is None else read_only(block_S),
            n_frames=self.n_frames,
            n_blocks=used,
            n_particles=int(self.n_particles or 0),
            box=self.box,
        )


@dataclass(frozen=True)
class CompressibilityResult:
    """κ_T from S(q → 0) of one trajectory, and the finite-box value at the smallest q.

    Attributes
    ----------
    kappa_T : isothermal compressibility S₀/(ρ k_BT), nm³ mol kJ⁻¹ (1/(kJ mol⁻¹ nm⁻³)), S₀
        the q → 0 extrapolation (NaN where the fit's intercept is not positive).
    kappa_T_error : its block standard error (NaN without blocks).
    S0, S0_error : the extrapolated S(q → 0) and its block standard error, dimensionless.
    q_min : the box's smallest wavenumber, nm⁻¹.
    S_q_min, S_q_min_error : S at ``q_min`` and its block standard error.
    kappa_q_min, kappa_q_min_error : the finite-box compressibility S(q_min)/(ρ k_BT) and its
        error, nm³ mol kJ⁻¹: an upper bound on κ_T where S(q) rises monotonically from 0 to its
        main peak (a dense fluid away from a critical point or demixing).
    extrapolated : True when the extrapolation is trusted: S₀ > 0, at least two shells, and
        S(q_min)/S₀ ≤ :data:`MAX_EXTRAPOLATION` (the q² term changes S by less than that
        factor at the first shell); False when the box is too small to reach q → 0.
    q_fit_max : the largest |q| fitted, nm⁻¹.
    n_shells : shells fitted (one shell: S₀ = S(q_min), not extrapolated).
    density : ρ = N/V, nm⁻³.
    kT : k_BT, kJ/mol.
    n_frames, n_blocks : frames behind the estimate; blocks behind the errors.
    """

    kappa_T: float
    kappa_T_error: float
    S0: float
    S0_error: float
    q_min: float
    S_q_min: float
    S_q_min_error: float
    kappa_q_min: float
    kappa_q_min_error: float
    extrapolated: bool
    q_fit_max: float
    n_shells: int
    density: float
    kT: float
    n_frames: int
    n_blocks: int

    def as_dict(self) -> dict[str, float | int | bool]:
        return {
            "kappa_T": self.kappa_T,
            "kappa_T_error": self.kappa_T_error,
            "S0": self.S0,
            "S0_error": self.S0_error,
            "q_min_nm": self.q_min,
            "S_q_min": self.S_q_min,
            "S_q_min_error": self.S_q_min_error,
            "kappa_q_min": self.kappa_q_min,
            "kappa_q_min_error": self.kappa_q_min_error,
            "extrapolated": self.extrapolated,
            "q_fit_max_nm": self.q_fit_max,
            "n_shells": self.n_shells,
            "density_nm3": self.density,
            "kT": self.kT,
            "n_frames": self.n_frames,
            "n_blocks": self.n_blocks,
        }


#: The largest S(q_min)/S₀ for which the q → 0 extrapolation is trusted.
MAX_EXTRAPOLATION = 1.5


def _fit_operator(q: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The first row of the weighted least-squares solution of y = A + B q²: the (M,) vector a
    with A = a · y."""
    design = np.stack([np.ones_like(q), q**2], axis=1)
    w = np.sqrt(weights)[:, None]
    return (np.linalg.pinv(design * w) * w.T)[0]


def isothermal_compressibility(
    sq: StructureFactorResult, kT: float, q_fit_max: float
) -> CompressibilityResult:
    """κ_T = S₀/(ρ k_BT), ρ = N/V of ``sq`` and ``kT`` in kJ/mol, with S₀ from the fit
    1/S(q) = 1/S₀ + B q² over the shells |q| ≤ ``q_fit_max`` (nm⁻¹) of ``sq``.

    The fit is of 1/S(q) = 1 − ρ ĉ(q), ĉ the Fourier transform of the direct correlation
    function: c(r) is as short-ranged as the pair interaction while h(r) extends over several
    shells, so ĉ is smoother at small q than S and the q² expansion holds further out (it is
    also how the compressibility equation reads in c: 1/S₀ = 1 − ρ ĉ(0)). The weights
    n_vectors · S² are the inverse variances of 1/S (|ρ_q|²/N is exponentially distributed
    about S(q): var S ∝ S²/n_vectors), taken from the mean S and the same for every block, so
    the error of S₀ is the block standard error of the blocks' intercepts. With one shell below
    ``q_fit_max`` S₀ = S(q_min) and ``extrapolated`` is False. The finite-box value
    S(q_min)/(ρ k_BT) is returned beside it (``kappa_q_min``).
    """
    kT = float(kT)
    if not (math.isfinite(kT) and kT > 0):
        raise ValueError(f"kT must be positive and finite, got {kT} kJ/mol")
    use = sq.q <= float(q_fit_max) * (1.0 + 1e-12)
    if not np.any(use):
        raise ValueError(
            f"q_fit_max = {q_fit_max:g} nm^-1 is below the smallest wavevector "
            f"{sq.q[0]:.4g} nm^-1 of the box; raise it"
        )
    if np.any(sq.S[use] <= 0):
        raise ValueError("S(q) is not positive on the fitted shells: no frames of particles?")
    q, S = sq.q[use], sq.S[use]
    blocks = sq.block_S[:, use] if sq.block_S is not None else None
    if q.size == 1:
        S0 = float(S[0])
        block_S0 = None if blocks is None else blocks[:, 0]
    else:
        a = _fit_operator(q, sq.n_vectors[use] * S**2)
        inverse = float(a @ (1.0 / S))
        S0 = 1.0 / inverse if inverse > 0 else math.nan
        block_S0 = None
        if blocks is not None and np.all(blocks > 0):
            block_inverse = (1.0 / blocks) @ a
            block_S0 = np.where(block_inverse > 0, 1.0 / np.abs(block_inverse), np.nan)
    S0_error = math.nan
    if block_S0 is not None and math.isfinite(S0):
        S0_error = float(block_error(block_S0))
    S_min, S_min_error = float(sq.S[0]), float(sq.S_error[0])
    extrapolated = bool(q.size >= 2 and S0 > 0 and S_min / S0 <= MAX_EXTRAPOLATION)
    rho_kT = sq.density * kT
    return CompressibilityResult(
        kappa_T=S0 / rho_kT,
        kappa_T_error=S0_error / rho_kT,
        S0=S0,
        S0_error=S0_error,
        q_min=float(sq.q[0]),
        S_q_min=S_min,
        S_q_min_error=S_min_error,
        kappa_q_min=S_min / rho_kT,
        kappa_q_min_error=S_min_error / rho_kT,
        extrapolated=extrapolated,
        q_fit_max=float(q[-1]),
        n_shells=int(q.size),
        density=sq.density,
        kT=kT,
        n_frames=sq.n_frames,
        n_blocks=sq.n_blocks,
    )
