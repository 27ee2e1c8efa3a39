"""Counter-based random numbers for pair noise (numba kernels).

The random number of pair (i, j) at force evaluation ``step`` is a pure function
ξ = hash(seed, step, min(i, j), max(i, j), component), so it does not depend on thread count,
loop order or which particle of the pair computes it, and ξ_ij = ξ_ji by construction (the
antisymmetry ξ_ij = −ξ_ji of docs/design.md §6 is carried by e_ij = −e_ji).

The mixer is the SplitMix64 finaliser (Steele, Lea & Flood 2014), a bijection on 64-bit words
with full avalanche; it is chained over (seed, step) once per step and over the pair key once per
pair. Every quantity stays ``uint64``: mixing it with a signed integer would make numba promote
to float64 and silently lose bits.
"""

from __future__ import annotations

import numba as nb
import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MUL1 = np.uint64(0xBF58476D1CE4E5B9)
_MUL2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S32 = np.uint64(32)
_S11 = np.uint64(11)
_TWO_M53 = 1.0 / 9007199254740992.0  # 2**-53
_SQRT3 = 1.7320508075688772


@nb.njit(cache=True, inline="always")
def mix64(z: np.uint64) -> np.uint64:
    """SplitMix64 finaliser of ``z + golden``: a well-mixed bijection of 64-bit words."""
    z = z + _GOLDEN
    z = (z ^ (z >> _S30)) * _MUL1
    z = (z ^ (z >> _S27)) * _MUL2
    return z ^ (z >> _S31)


@nb.njit(cache=True)
def step_key(seed: np.uint64, step: np.int64) -> np.uint64:
    """Key of one force evaluation: hash(seed, step)."""
    return mix64(mix64(np.uint64(seed)) ^ np.uint64(step))


@nb.njit(cache=True, inline="always")
def pair_key(key: np.uint64, i: np.int64, j: np.int64) -> np.uint64:
    """Key of pair {i, j} at one step: symmetric in i and j (indices below 2**32)."""
    lo = np.uint64(min(i, j))
    hi = np.uint64(max(i, j))
    return mix64(key ^ ((lo << _S32) | hi))


@nb.njit(cache=True, inline="always")
def uniform_unit_variance(key: np.uint64, component: np.uint64) -> float:
    """Uniform deviate on [−√3, √3): zero mean, unit variance (Groot & Warren 1997)."""
    h = mix64(key + component * _GOLDEN)
    u = np.float64(h >> _S11) * _TWO_M53
    return _SQRT3 * (2.0 * u - 1.0)


@nb.njit(cache=True, inline="always")
def unit_uniform(key: np.uint64) -> float:
    """Uniform deviate on [−√3, √3) from the bits of ``key`` itself (a pair key is already the
    output of the SplitMix64 finaliser): the one random number of a pair, no second hash."""
    u = np.float64(key >> _S11) * _TWO_M53
    return _SQRT3 * (2.0 * u - 1.0)
