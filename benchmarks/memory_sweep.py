"""Cost of the pairwise-memory sub-steps (issue 15) against the Markovian Shardlow engine.

The Groot–Warren fluid (ρ = 3, a = 25, γ = 4.5, k_BT = 1, r_c = 1, m = 1, Δt = 0.04) for N = 10³
and 10⁴. Measured, each the fastest of ``--repeats`` timings:

* the engine per step with ``shardlow`` (the Markovian engine) and with ``nve`` (its conservative
  part alone); their difference is the cost of the Shardlow pair sweep;
* the memory sub-steps of one :meth:`mzdpd.dpd.memory.PairMemory.step` for K = 1, 2, 3 modes
  (parallel only, like the Markovian model; ``--transverse`` adds a⊥): the forward coupling
  sweep, the reverse sweep fused with the OU update, the sorted pair keys (cell lists) and the
  carry-over of ζ.

The memory engine per step is estimated as nve + memory sub-steps (the conservative part is the
same), with the pair keys from the engine's own traversal (``engine_ratio_keys_from_traversal``,
not yet measurable: the keys would be emitted by the force loop) or from
:func:`~mzdpd.kernels.memory.sorted_pair_keys` (``engine_ratio_with_own_keys``); the ratio to
the Shardlow engine is the brief's target (≤ 2). All pieces are timed in turn in each round, so
they see the same machine load. Prints one JSON row per N and per (N, K).

Reproduce:
    NUMBA_NUM_THREADS=1 python benchmarks/memory_sweep.py [--spatial-order] [--transverse]
    python benchmarks/memory_sweep.py --sizes 1000 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import time

import numba
import numpy as np

from mzdpd.dpd.engine import DPDEngine, State
from mzdpd.dpd.memory import MemoryKernelTables, PairMemory
from mzdpd.kernels.memory import sorted_pair_keys
from mzdpd.model import CGModel, GrootWarrenForce, PairInteraction, WeightFriction

RC = 1.0
DT = 0.04


def gw_model(friction: bool = True) -> CGModel:
    friction_parallel = WeightFriction(4.5) if friction else None
    return CGModel(
        ("A",),
        (1.0,),
        (PairInteraction("A", "A", RC, GrootWarrenForce(25.0), friction_parallel, None),),
    )


def memory_tables(n_modes: int, transverse: bool, n_points: int = 2001) -> MemoryKernelTables:
    """K modes whose Σ a∥ τ is the Groot–Warren γ w(r)², γ = 4.5, split evenly over the modes;
    with ``transverse`` also a⊥ = a∥/2 (the Markovian model it is timed against has none)."""
    tau = 0.05 * 4.0 ** np.arange(n_modes)
    r = np.linspace(0.0, RC, n_points)
    weight = np.concatenate([(1.0 - r / RC) ** 2, [0.0]])
    a = (4.5 / n_modes) / tau
    par = a[None, :, None] * weight[None, None, :]
    perp = 0.5 * par if transverse else None
    return MemoryKernelTables(tau, par, perp, np.zeros((1, 1), np.int64), np.array([RC]))


def spatially_ordered(state: State) -> np.ndarray:
    """A numbering of the beads cell by cell (ids are arbitrary in a one-type fluid): the pairs
    of one bead then touch nearby memory, as the engine's cell-ordered sweep does."""
    n_cells = np.maximum(1, np.floor(state.box / RC)).astype(np.int64)
    cell = np.floor(np.mod(state.positions, state.box) / (state.box / n_cells)).astype(int)
    return np.lexsort((cell[:, 2], cell[:, 1], cell[:, 0]))


def measure(
    n: int, modes: list[int], steps: int, repeats: int, spatial_order: bool, transverse: bool
) -> list:
    """Per-step times (s) of every timed piece, the fastest of ``repeats`` rounds; the pieces
    are timed in turn within each round, so all of them see the same machine load."""
    box = (n / 3.0) ** (1.0 / 3.0)
    model = gw_model()
    state = State.random(model, [n], box, 1.0, 1)
    shardlow = DPDEngine(model, integrator="shardlow", dt=DT, kT=1.0, seed=2)
    state = shardlow.run(state, 200, thermo_interval=200).state  # equilibrated positions
    nve = DPDEngine(gw_model(friction=False), integrator="nve", dt=DT, kT=1.0, seed=2)
    order = spatially_ordered(state) if spatial_order else np.arange(n)
    positions = state.positions[order].copy()
    velocities = state.velocities[order].copy()
    masses = np.ones(n)
    types = np.zeros(n, dtype=np.int64)
    keys = sorted_pair_keys(positions, state.box, RC)
    half = 0.5 * DT
    pieces = {
        "shardlow": lambda: shardlow.run(state, steps, thermo_interval=steps),
        "nve": lambda: nve.run(state, steps, thermo_interval=steps),
        "keys": lambda: [sorted_pair_keys(positions, state.box, RC) for _ in range(steps)],
    }
    for k in modes:
        memory = PairMemory(memory_tables(k, transverse), n, 1.0, DT, seed=3)
        memory.set_pairs(keys, 0)

        def forward(m: PairMemory = memory) -> None:
            for _ in range(steps):
                m.couple(positions, velocities, masses, types, state.box, half)

        def reverse_ou(m: PairMemory = memory) -> None:
            for s in range(steps):
                m.couple(positions, velocities, masses, types, state.box, half, True, s, DT)

        def carry(m: PairMemory = memory) -> None:
            for s in range(steps):
                m.set_pairs(keys, s)

        pieces[f"forward_{k}"] = forward
        pieces[f"reverse_ou_{k}"] = reverse_ou
        pieces[f"carry_{k}"] = carry
    for fn in pieces.values():
        fn()  # compile
    best = dict.fromkeys(pieces, np.inf)
    for _ in range(repeats):
        for name, fn in pieces.items():
            start = time.perf_counter()
            fn()
            best[name] = min(best[name], (time.perf_counter() - start) / steps)
    p = keys.shape[0]
    sweep = best["shardlow"] - best["nve"]
    rows = [
        {
            "N": n,
            "pairs": p,
            "shardlow_step_ms": 1e3 * best["shardlow"],
            "nve_step_ms": 1e3 * best["nve"],
            "shardlow_sweep_ns_per_pair": 1e9 * sweep / p,
            "keys_ns_per_pair": 1e9 * best["keys"] / p,
        }
    ]
    for k in modes:
        parts = best[f"forward_{k}"] + best[f"reverse_ou_{k}"] + best[f"carry_{k}"]
        with_keys = parts + best["keys"]
        rows.append(
            {
                "N": n,
                "modes": k,
                "spatial_order": spatial_order,
                "transverse": transverse,
                "forward_ns_per_pair": 1e9 * best[f"forward_{k}"] / p,
                "reverse_ou_ns_per_pair": 1e9 * best[f"reverse_ou_{k}"] / p,
                "carry_ns_per_pair": 1e9 * best[f"carry_{k}"] / p,
                "sweeps_vs_shardlow_sweep": parts / sweep,
                "engine_ratio_keys_from_traversal": (best["nve"] + parts) / best["shardlow"],
                "engine_ratio_with_own_keys": (best["nve"] + with_keys) / best["shardlow"],
            }
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="1000,10000")
    parser.add_argument("--modes", default="1,2,3")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--spatial-order", action="store_true", help="number the beads cell by cell first"
    )
    parser.add_argument(
        "--transverse", action="store_true", help="transverse memory modes too (a⊥ = a∥/2)"
    )
    args = parser.parse_args()
    print(json.dumps({"numba_threads": numba.get_num_threads()}))
    modes = [int(x) for x in args.modes.split(",")]
    for n in (int(x) for x in args.sizes.split(",")):
        for row in measure(n, modes, args.steps, args.repeats, args.spatial_order, args.transverse):
            print(json.dumps({key: round(v, 3) for key, v in row.items()}), flush=True)


if __name__ == "__main__":
    main()
