"""What one step of a star model's CG run costs, by part (issue #16, item 3).

For a finished run folder (its ``model`` stage and ``md/cg.h5md``), the engine on the run's
model from the last mapped frame, at each Δt, timed (compilation excluded, ``--repeats``
timings each, mean ± standard deviation, μs per step) as:

* ``plain``: no sampler, thermo once per call (the longest compiled calls);
* ``thermo``: thermo records every ``--thermo-interval`` steps (each an extra conservative
  pair pass for the configurational temperature, and the energy and virial in the force pass);
* ``observables``: thermo plus the ``dpd`` stage's in-loop MSD/VACF (every
  ``--correlation-interval`` steps over ``--lags`` lags) and RDF (every ``--rdf-interval``);
* ``vv``: the plain step of the velocity-Verlet integrator (one force pass, friction in it,
  no Shardlow sweep): the difference to ``plain`` is the sweep's pass.

and the number of pair candidates and pairs within the cutoff of the start (the pair work).

Reproduce::

    nice -n 10 env NUMBA_NUM_THREADS=1 python benchmarks/step_cost.py --run-dir RUN \\
        --dt 0.08 0.32
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _time(
    engine, state, steps: int, repeats: int, thermo_interval: int, make_samplers=None
) -> tuple[float, float]:
    """μs per step of ``engine.run(state, steps, ...)``'s stepping, mean ± sd over repeats."""
    samples = []
    for _ in range(repeats):
        samplers = make_samplers() if make_samplers is not None else []
        result = engine.run(state, steps, thermo_interval=thermo_interval, samplers=samplers)
        samples.append(1e6 * result.stepping_cpu_time / steps)
    x = np.asarray(samples)
    return float(x.mean()), float(x.std(ddof=1)) if x.size > 1 else float("nan")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run-dir", type=Path, required=True)
    parser.add_argument("--dt", type=float, nargs="+", default=[0.08])
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--thermo-interval", type=int, default=20)
    parser.add_argument("--correlation-interval", type=int, default=2)
    parser.add_argument("--lags", type=int, default=250)
    parser.add_argument("--rdf-interval", type=int, default=10)
    args = parser.parse_args(argv)

    import numba

    from mzdpd.analysis import (
        CorrelationSampler,
        MeanSquaredDisplacement,
        RadialDistribution,
        RDFSampler,
        VelocityAutocorrelation,
    )
    from mzdpd.dpd.engine import DPDEngine, SimulationBlowUp
    from mzdpd.dpd.initial_state import state_from_h5md
    from mzdpd.model import CGModel

    run = args.run_dir
    model = CGModel.load(run / "model" / "model.h5")
    start = state_from_h5md(run / "md" / "cg.h5md", group="trajectory", wrap=True)
    kT = float(json.loads((run / "md" / "state_point.json").read_text())["kT"])
    box = np.asarray(start.box, dtype=float)
    n = start.n_particles
    d = start.positions[:, None, :] - start.positions[None, :, :]
    d -= box * np.rint(d / box)
    r = np.sqrt((d**2).sum(-1))[np.triu_indices(n, 1)]
    cells = np.floor(box / model.max_cutoff).astype(int)
    print(
        json.dumps(
            {
                "row": "scene",
                "run": str(run),
                "n_beads": n,
                "box_nm": box.tolist(),
                "max_cutoff_nm": model.max_cutoff,
                "cells_per_side": cells.tolist(),
                "pairs_within_cutoff": int((r < model.max_cutoff).sum()),
                "pair_candidates": n * (n - 1) // 2,
                "numba_threads": numba.get_num_threads(),
            }
        ),
        flush=True,
    )
    for dt in args.dt:
        row: dict = {"row": "step_cost", "dt_ps": dt, "unit": "us per step (CPU), mean ± sd"}
        for integrator in ("shardlow", "vv"):
            engine = DPDEngine(model, integrator=integrator, dt=dt, kT=kT, seed=1)
            try:
                state = engine.run(start, 500).state  # warm-up: loads the kernels
            except SimulationBlowUp as exc:
                row[f"{integrator}_plain"] = f"unstable: {exc}"[:120]
                continue
            steps = args.steps
            row[f"{integrator}_plain"] = _time(
                engine, state, steps, args.repeats, thermo_interval=steps
            )
            if integrator == "vv":
                continue
            row["shardlow_thermo"] = _time(
                engine, state, steps, args.repeats, thermo_interval=args.thermo_interval
            )

            def samplers(state=state, dt=dt):
                sample_dt = args.correlation_interval * dt
                correlation = CorrelationSampler(
                    MeanSquaredDisplacement(n, args.lags, sample_dt, types=state.types),
                    VelocityAutocorrelation(n, args.lags, sample_dt, types=state.types),
                    args.correlation_interval,
                )
                r_max = min(3.0 * model.max_cutoff, 0.49 * float(box.min()))
                rdf = RadialDistribution(len(model.bead_types), r_max, 100)
                return [correlation, RDFSampler(rdf, args.rdf_interval)]

            row["shardlow_observables"] = _time(
                engine,
                state,
                steps,
                args.repeats,
                thermo_interval=args.thermo_interval,
                make_samplers=samplers,
            )
        row["uptime"] = Path("/proc/loadavg").read_text().split()[:3]
        print(json.dumps(row), flush=True)
    print("reproduce: python benchmarks/step_cost.py " + " ".join(argv or sys.argv[1:]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
