"""Cost of the pairwise-memory sub-steps (issue 15) against the Markovian Shardlow engine.

The Groot–Warren fluid (ρ = 3, a = 25, γ = 4.5, k_BT = 1, r_c = 1, m = 1, Δt = 0.04) for N = 10³
and 10⁴. Measured, each the fastest of ``--repeats`` timings:

* the engine per step with ``shardlow`` (the Markovian engine) and with ``nve`` (its conservative
  part alone); their difference is the cost of the Shardlow pair sweep;
* the memory sub-steps of one :meth:`mzdpd.dpd.memory.PairMemory.step` for K = 1, 2, 3 modes
  (parallel and transverse): the forward coupling sweep, the reverse sweep fused with the OU
  update, the sorted pair keys (cell lists) and the carry-over of ζ.

The memory engine per step is estimated as nve + memory sub-steps (the conservative part is the
same); the ratio to the Shardlow engine is the brief's target (≤ 2). Prints one JSON row per
(N, K) and per N for the engine.

Reproduce:
    NUMBA_NUM_THREADS=1 python benchmarks/memory_sweep.py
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
    gamma = WeightFriction(4.5) if friction else None
    return CGModel(
        ("A",), (1.0,), (PairInteraction("A", "A", RC, GrootWarrenForce(25.0), gamma, None),)
    )


def memory_tables(n_modes: int, n_points: int = 2001) -> MemoryKernelTables:
    """K modes whose Σ a τ is the Groot–Warren γ w(r)², γ = 4.5, split evenly over the modes."""
    tau = 0.05 * 4.0 ** np.arange(n_modes)
    r = np.linspace(0.0, RC, n_points)
    weight = np.concatenate([(1.0 - r / RC) ** 2, [0.0]])
    a = (4.5 / n_modes) / tau
    par = a[None, :, None] * weight[None, None, :]
    return MemoryKernelTables(tau, par, 0.5 * par, np.zeros((1, 1), np.int64), np.array([RC]))


def best_time(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def engine_rows(n: int, steps: int, repeats: int) -> tuple[dict, State]:
    box = (n / 3.0) ** (1.0 / 3.0)
    model = gw_model()
    state = State.random(model, [n], box, 1.0, 1)
    shardlow = DPDEngine(model, integrator="shardlow", dt=DT, kT=1.0, seed=2)
    state = shardlow.run(state, 200, thermo_interval=200).state  # equilibrated positions
    nve = DPDEngine(gw_model(friction=False), integrator="nve", dt=DT, kT=1.0, seed=2)
    per_step = {}
    for name, engine in (("shardlow", shardlow), ("nve", nve)):
        engine.run(state, 2, thermo_interval=2)  # compile
        per_step[name] = (
            best_time(lambda e=engine: e.run(state, steps, thermo_interval=steps), repeats) / steps
        )
    n_pairs = int(sorted_pair_keys(state.positions, state.box, RC).shape[0])
    row = {
        "N": n,
        "pairs": n_pairs,
        "shardlow_step_ms": 1e3 * per_step["shardlow"],
        "nve_step_ms": 1e3 * per_step["nve"],
        "shardlow_sweep_ns_per_pair": 1e9 * (per_step["shardlow"] - per_step["nve"]) / n_pairs,
    }
    return row, state


def memory_row(state: State, n_modes: int, steps: int, repeats: int, engine: dict) -> dict:
    n = state.positions.shape[0]
    positions = state.positions.copy()
    velocities = state.velocities.copy()
    masses = np.ones(n)
    types = np.zeros(n, dtype=np.int64)
    box = state.box
    memory = PairMemory(memory_tables(n_modes), n, 1.0, DT, seed=3)
    memory.set_pairs(sorted_pair_keys(positions, box, RC), 0)
    half = 0.5 * DT

    def forward() -> None:
        for _ in range(steps):
            memory.couple(positions, velocities, masses, types, box, half)

    def reverse_ou() -> None:
        for s in range(steps):
            memory.couple(positions, velocities, masses, types, box, half, True, s, DT)

    def keys() -> None:
        for _ in range(steps):
            sorted_pair_keys(positions, box, RC)

    new_keys = sorted_pair_keys(positions, box, RC)

    def carry() -> None:
        for s in range(steps):
            memory.set_pairs(new_keys, s)

    forward()
    reverse_ou()
    keys()
    carry()  # compile
    t = {
        name: best_time(fn, repeats) / steps
        for name, fn in (
            ("forward", forward),
            ("reverse_ou", reverse_ou),
            ("keys", keys),
            ("carry", carry),
        )
    }
    total = sum(t.values())
    p = memory.keys.shape[0]
    memory_engine = engine["nve_step_ms"] * 1e-3 + total
    return {
        "N": n,
        "modes": n_modes,
        "pairs": p,
        "forward_ns_per_pair": 1e9 * t["forward"] / p,
        "reverse_ou_ns_per_pair": 1e9 * t["reverse_ou"] / p,
        "keys_ns_per_pair": 1e9 * t["keys"] / p,
        "carry_ns_per_pair": 1e9 * t["carry"] / p,
        "memory_substeps_ns_per_pair": 1e9 * total / p,
        "vs_shardlow_sweep": 1e9 * total / p / engine["shardlow_sweep_ns_per_pair"],
        "memory_engine_step_ms": 1e3 * memory_engine,
        "vs_shardlow_engine": 1e3 * memory_engine / engine["shardlow_step_ms"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="1000,10000")
    parser.add_argument("--modes", default="1,2,3")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(json.dumps({"numba_threads": numba.get_num_threads()}))
    for n in (int(x) for x in args.sizes.split(",")):
        engine, state = engine_rows(n, args.steps, args.repeats)
        print(json.dumps(engine))
        for k in (int(x) for x in args.modes.split(",")):
            row = memory_row(state, k, args.steps, args.repeats, engine)
            print(json.dumps({key: round(v, 3) for key, v in row.items()}))


if __name__ == "__main__":
    main()
