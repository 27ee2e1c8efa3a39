"""Do fresh draws of ζ for pairs entering the list bias k_BT or ⟨ζ²⟩? Skin 0 against skins.

A soft Groot–Warren fluid (ρ = 3, a = 25, k_BT = 1, r_c = 1, m = 1, Δt = 0.01) with two memory
modes, τ = (0.05, 0.5) ps, a∥ = (40, 4) (1 − r/r_c)², a⊥ = a∥/2 amu ps⁻² (Σ a∥τ = 4 amu/ps at
r = 0), driven by :meth:`mzdpd.dpd.memory.PairMemory.step` around velocity Verlet. The pair list
(every step, :func:`mzdpd.kernels.memory.sorted_pair_keys`) holds the pairs within r_c + skin: a
pair keeps its ζ while in the list and draws it fresh from N(0, k_BT) when it enters.

Prints one JSON row per skin: the fresh draws per step, ⟨k_BT⟩ (kinetic), ⟨ζ_k,α²⟩ per mode,
each with its block standard error, and the diffusion coefficient D from the mean squared
displacement between ¼ and the whole run (a dynamical check the statics cannot see).

Reproduce:
    python benchmarks/memory_skin.py                    # skins 0, 0.3; 125 beads; ~2 minutes
    python benchmarks/memory_skin.py --skins 0,0.2,0.5 --n 250 --steps 8000
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from mzdpd.dpd.memory import MemoryKernelTables, PairMemory
from mzdpd.kernels.memory import sorted_pair_keys

RC = 1.0
A_CONS = 25.0


def tables(n_points: int = 201) -> MemoryKernelTables:
    r = np.linspace(0.0, RC, n_points)
    profile = np.concatenate([(1.0 - r / RC) ** 2, [0.0]])
    par = np.array([40.0, 4.0])[None, :, None] * profile[None, None, :]
    tau = np.array([0.05, 0.5])
    return MemoryKernelTables(tau, par, 0.5 * par, np.zeros((1, 1), np.int64), np.array([RC]))


def pair_forces(positions: np.ndarray, box: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """Groot–Warren forces of the listed pairs within r_c."""
    n = positions.shape[0]
    i, j = np.divmod(keys, n)
    d = positions[i] - positions[j]
    d -= box * np.rint(d / box)
    r = np.sqrt((d * d).sum(1))
    w = np.where(r < RC, A_CONS * (1.0 / r - 1.0 / RC), 0.0)[:, None] * d
    force = np.zeros_like(positions)
    np.add.at(force, i, w)
    np.add.at(force, j, -w)
    return force


def block_error(x: np.ndarray, n_blocks: int = 20) -> np.ndarray:
    m = x.shape[0] // n_blocks
    blocks = x[: m * n_blocks].reshape(n_blocks, m, *x.shape[1:]).mean(1)
    return blocks.std(0, ddof=1) / np.sqrt(n_blocks)


def run(skin: float, n: int, steps: int, equilibration: int, dt: float, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    box = np.full(3, (n / 3.0) ** (1.0 / 3.0))
    positions = rng.uniform(0.0, box[0], size=(n, 3))
    velocities = rng.normal(size=(n, 3))
    velocities -= velocities.mean(0)
    masses = np.ones(n)
    types = np.zeros(n, dtype=np.int64)
    memory = PairMemory(tables(), n, 1.0, dt, seed)
    keys = sorted_pair_keys(positions, box, RC + skin)
    memory.set_pairs(keys, 0)
    force = [pair_forces(positions, box, keys)]

    def verlet(x: np.ndarray, v: np.ndarray) -> np.ndarray:
        v += 0.5 * dt * force[0]
        x += dt * v
        new_keys = sorted_pair_keys(x, box, RC + skin)
        force[0] = pair_forces(x, box, new_keys)
        v += 0.5 * dt * force[0]
        return new_keys

    kT = np.empty(steps)
    moments = np.empty((steps, 2))
    fresh = 0
    start = None
    msd = np.empty(steps)
    for s in range(equilibration + steps):
        turnover = memory.step(positions, velocities, masses, types, box, s + 1, verlet)
        if s == equilibration - 1:
            start = positions.copy()
        if s >= equilibration:
            k = s - equilibration
            fresh += turnover.fresh
            kT[k] = (velocities**2).sum() / (3 * n - 3)
            moments[k] = memory.second_moments()
            msd[k] = ((positions - start) ** 2).sum(1).mean()
    t = dt * np.arange(1, steps + 1)
    late = slice(steps // 4, None)
    diffusion = np.polyfit(t[late], msd[late], 1)[0] / 6.0
    return {
        "skin": skin,
        "pairs": int(memory.keys.shape[0]),
        "fresh_per_step": fresh / steps,
        "kT": float(kT.mean()),
        "kT_error": float(block_error(kT)),
        "zeta2": [float(x) for x in moments.mean(0)],
        "zeta2_error": [float(x) for x in block_error(moments)],
        "D_nm2_per_ps": float(diffusion),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skins", default="0,0.3")
    parser.add_argument("--n", type=int, default=125)
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--equilibration", type=int, default=300)
    parser.add_argument("--dt", type=float, default=0.01)
    parser.add_argument("--seed", type=int, default=5)
    args = parser.parse_args()
    for skin in (float(x) for x in args.skins.split(",")):
        row = run(skin, args.n, args.steps, args.equilibration, args.dt, args.seed)
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
