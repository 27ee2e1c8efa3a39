"""Time per step of the built-in DPD engine at small N, in one process (issue #16).

The Groot–Warren fluid (ρ = 3, a = 25, γ = 4.5, k_BT = 1, r_c = 1, m = 1, Δt = 0.04; the box
at least 2.01 so that r_c is below half of it), ``vv`` and ``shardlow``, for each N: 20 steps
to load the kernels, then the best (fastest) of ``repeats`` timed runs of
``particle_steps / N`` steps (thermo every 10 steps). The machine may be shared: quote the best.
Runs whichever ``mzdpd`` is importable, so an older engine can be timed with PYTHONPATH.

Reproduce:
    python benchmarks/engine_overhead.py --threads 2 --sizes 32,100,1000,10000
"""

from __future__ import annotations

import argparse
import json

import numba


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--sizes", default="32,100,1000,10000")
    parser.add_argument("--particle-steps", type=float, default=2e5)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    from mzdpd.dpd.engine import DPDEngine, State
    from mzdpd.model import CGModel, GrootWarrenForce, PairInteraction, WeightFriction

    numba.set_num_threads(args.threads)
    model = CGModel(
        ("A",),
        (1.0,),
        (PairInteraction("A", "A", 1.0, GrootWarrenForce(25.0), WeightFriction(4.5)),),
    )
    for integrator in ("vv", "shardlow"):
        for n in (int(float(x)) for x in args.sizes.split(",")):
            engine = DPDEngine(model, integrator=integrator, dt=0.04, kT=1.0, seed=1)
            box = max((n / 3.0) ** (1.0 / 3.0), 2.01)
            state = engine.run(State.random(model, [n], box, 1.0, 1), 20).state
            steps = max(10, int(args.particle_steps / n))
            times = [
                engine.run(state, steps, thermo_interval=10).wall_time / steps
                for _ in range(args.repeats)
            ]
            best = min(times)
            row = {
                "integrator": integrator,
                "n_particles": n,
                "threads": numba.get_num_threads(),
                "steps": steps,
                "us_per_step": round(best * 1e6, 2),
                "particle_steps_per_s": round(n / best),
                "us_per_step_all": [round(t * 1e6, 1) for t in times],
            }
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
