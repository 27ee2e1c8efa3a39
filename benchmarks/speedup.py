"""The honest speed-up of a finished run's CG model (issue #16): plain MD production stepping
CPU-s/ps against the CG engine's stepping CPU-s/ps at chosen time steps, compilation excluded.

MD side: ``md/md_summary.json``'s ``plain_stepping`` (the production dynamics alone, timed by
the ``md`` stage after its production, no reporters, no mapping). CG side: the run's model
(``model/model.h5``) from the last mapped frame (``md/cg.h5md``), for each Δt:

* ``plain``: the engine with no sampler (:func:`mzdpd.pipeline.dpd_scene.plain_stepping_cost`);
* ``sampled``: a production of ``--ps`` ps with the ``dpd`` stage's observables (MSD/VACF every
  ``--correlation-interval`` steps over ``--lags`` lags, RDF every ``--rdf-interval`` steps),
  which the engine samples inside its compiled loop: what ``metrics.speedup`` divides by.

``--dt auto`` takes the ``timestep`` stage's choice (``timestep/timestep.json``) if the run has
one. A warm-up run loads (or compiles) the kernels first; start-up is benchmarks/cg_startup.py.
Prints one JSON row per Δt with every part and the command that made it.

Reproduce:
    nice -n 10 env NUMBA_NUM_THREADS=1 python benchmarks/speedup.py --run-dir RUN \\
        --dt 0.02 0.04 0.08 0.16
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import numba


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run-dir", type=Path, required=True, help="a finished run folder")
    parser.add_argument("--dt", nargs="+", default=["auto"], help='time steps (ps) or "auto"')
    parser.add_argument("--integrator", default="shardlow")
    parser.add_argument("--ps", type=float, default=200.0, help="sampled production length")
    parser.add_argument("--correlation-interval", type=int, default=5)
    parser.add_argument("--lags", type=int, default=400)
    parser.add_argument("--rdf-interval", type=int, default=10)
    parser.add_argument("--seed", type=int, default=2026)
    args = parser.parse_args()

    from mzdpd.analysis import (
        CorrelationSampler,
        MeanSquaredDisplacement,
        RadialDistribution,
        RDFSampler,
        VelocityAutocorrelation,
    )
    from mzdpd.dpd.engine import DPDEngine
    from mzdpd.dpd.initial_state import state_from_h5md
    from mzdpd.model import CGModel
    from mzdpd.pipeline.dpd_scene import plain_stepping_cost, stepping_cost

    run = args.run_dir
    md = json.loads((run / "md" / "md_summary.json").read_text())
    md_plain = md["plain_stepping"]
    model = CGModel.load(run / "model" / "model.h5")
    start = state_from_h5md(run / "md" / "cg.h5md", group="trajectory", wrap=True)
    kT = float(md.get("kT_target") or 1.0)
    command = "python " + " ".join(shlex.quote(a) for a in sys.argv)
    dts = []
    for value in args.dt:
        if value == "auto":
            choice_file = run / "timestep" / "timestep.json"
            if not choice_file.is_file():
                raise SystemExit(f"{run}: no timestep/timestep.json for --dt auto; give a Δt")
            dts.append(float(json.loads(choice_file.read_text())["choice"]["dt"]))
        else:
            dts.append(float(value))
    for dt in dts:
        engine = DPDEngine(model, integrator=args.integrator, dt=dt, kT=kT, seed=args.seed)
        state = engine.run(start, 200).state  # warm-up: loads the kernels, leaves the start
        plain = plain_stepping_cost(engine, state)
        n, types = state.n_particles, state.types
        sample_dt = args.correlation_interval * dt
        correlation = CorrelationSampler(
            MeanSquaredDisplacement(n, args.lags, sample_dt, types=types),
            VelocityAutocorrelation(n, args.lags, sample_dt, types=types),
            args.correlation_interval,
        )
        r_max = min(3.0 * model.max_cutoff, 0.49 * float(state.box.min()))
        rdf = RDFSampler(RadialDistribution(len(model.bead_types), r_max, 100), args.rdf_interval)
        steps = max(1, round(args.ps / dt))
        wall0 = time.perf_counter()
        production = engine.run(state, steps, thermo_interval=20, samplers=[correlation, rdf])
        sampled = stepping_cost(production, dt)
        row = {
            "run": str(run),
            "integrator": args.integrator,
            "dt_ps": dt,
            "n_atoms": md.get("n_atoms"),
            "n_beads": n,
            "numba_threads": numba.get_num_threads(),
            "md_plain_cpu_seconds_per_ps": md_plain["cpu_seconds_per_ps"],
            "md_plain_threads": md_plain.get("threads"),
            "cg_plain_cpu_seconds_per_ps": plain["cpu_seconds_per_ps"] if plain else None,
            "cg_sampled_cpu_seconds_per_ps": sampled["cpu_seconds_per_ps"],
            "cg_sampled_wall_seconds": round(time.perf_counter() - wall0, 3),
            "cg_sampled_steps": steps,
            "speedup_plain": (
                md_plain["cpu_seconds_per_ps"] / plain["cpu_seconds_per_ps"] if plain else None
            ),
            "speedup": md_plain["cpu_seconds_per_ps"] / sampled["cpu_seconds_per_ps"],
            "sampling_share": (
                sampled["cpu_seconds_per_ps"] / plain["cpu_seconds_per_ps"] - 1.0 if plain else None
            ),
            "kT_kinetic": float(production.thermo.kT_kinetic[1:].mean()),
            "command": command,
        }
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
