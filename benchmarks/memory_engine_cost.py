"""Cost per step of the DPD engine with K = 1, 2 pairwise memory modes against the Markovian
engine (issue 15, target ≤ 2×), for the Groot–Warren fluid (density 3, r_c = 1 nm, shardlow,
Δt = 0.02 ps) at N = 10³ and 10⁴. The machine is shared: the variants are timed in alternating
rounds in one process and the ratio of each round's times is quoted (median over rounds).

    python benchmarks/memory_engine_cost.py [--rounds 5] [--steps 40]

Before (2026-12-17, load ≈ 3.5, 5 rounds of 40 steps; the memory path then ran one compiled
step per call with the coupling sweeps (serial) and the pair keys around it, from Python):
N = 10³ K = 1 1.96 (1.85–2.32), K = 2 2.08 (1.93–2.28); N = 10⁴ K = 1 2.68 (2.38–8.62),
K = 2 2.43 (2.22–9.68); N = 10⁵ not measured.

After (2026-12-18, memory sub-steps inside the compiled loop, their serial builds; machine
load 3.3–6 from other sessions, so single rounds scatter widely), median ratio (range):
N = 10³ (serial loop) K = 1 1.90 (1.72–6.37), K = 2 3.31 (1.18–6.90);
N = 10⁴ (2 threads) K = 1 1.71 (1.63–3.78), K = 2 1.72 (1.70–3.81);
N = 10⁵ (2 threads, 3 rounds of 10 steps, load 6.5) K = 1 3.12 (2.78–3.36), K = 2 3.68
(2.90–5.35). The serial memory sub-steps do not scale with the threads: the ≤ 2× target is met
at 10⁴, at 10³ for K = 1 only (K = 2 scattered too widely to say), not at 10⁵.
Under load the threaded Markovian step pays for its thread barriers, which flatters the ratio
of the (serial) memory part: on one thread at N = 10⁴ (load 3.6) the memory step cost 2.34×
the Markovian one (60 against 25.7 ms; one coupling half-step 9.6–12.6 ms, the pair list and
carry-over 8 ms for 6·10⁴ pairs).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from cg_models import RC, gw_model

from mzdpd.dpd.engine import DPDEngine, State
from mzdpd.model import MemoryModes, PairMemoryModes


def memory(n_modes: int) -> MemoryModes:
    tau = np.array([0.05, 0.5][:n_modes])
    r = np.linspace(0.0, RC, 21)
    profile = (1.0 - r / RC) ** 2
    a = np.outer([40.0, 4.0][:n_modes], profile)
    return MemoryModes(tau, (PairMemoryModes("A", "A", r, a, 0.5 * a),))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000])
    args = parser.parse_args()
    for n in args.sizes:
        box = (n / 3.0) ** (1.0 / 3.0)
        state = State.random(gw_model(), [n], box, 1.0, 1)
        engines = {"markov": DPDEngine(gw_model(), dt=0.02, kT=1.0, seed=2)}
        for k in (1, 2):
            model = replace(gw_model(), memory=memory(k))
            engines[f"K={k}"] = DPDEngine(model, dt=0.02, kT=1.0, seed=2)
        starts = {}
        for name, engine in engines.items():  # compile and equilibrate a little
            starts[name] = engine.run(state, 20).state
        times: dict[str, list[float]] = {name: [] for name in engines}
        for _ in range(args.rounds):
            for name, engine in engines.items():
                t0 = time.perf_counter()
                engine.run(starts[name], args.steps)
                times[name].append((time.perf_counter() - t0) / args.steps * 1e6)
        base = times["markov"]
        line = [f"N = {n}: markov {statistics.median(base):.0f} us/step"]
        for name in ("K=1", "K=2"):
            ratios = [t / b for t, b in zip(times[name], base, strict=True)]
            line.append(
                f"{name} {statistics.median(times[name]):.0f} us/step, ratio median "
                f"{statistics.median(ratios):.2f} (range {min(ratios):.2f}-{max(ratios):.2f})"
            )
        load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
        print("; ".join(line) + f" [load {load}]", flush=True)


if __name__ == "__main__":
    main()
