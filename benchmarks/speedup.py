"""The honest speed-up of a finished run's CG model (issue #16): plain MD production stepping
CPU-s/ps against the CG engine's stepping CPU-s/ps at chosen time steps, compilation excluded.

MD side: ``md/md_summary.json``'s ``plain_stepping`` (the production dynamics alone, timed by
the ``md`` stage after its production, no reporters, no mapping). CG side: the run's model
(``model/model.h5``) from the last mapped frame (``md/cg.h5md``), for each Δt:

* ``plain``: the engine with no sampler (:func:`mzdpd.pipeline.dpd_scene.plain_stepping_cost`);
* ``sampled``: a production of ``--ps`` ps with the ``dpd`` stage's observables (MSD/VACF every
  ``--correlation-interval`` steps over ``--lags`` lags, RDF every ``--rdf-interval`` steps),
  which the engine samples inside its compiled loop: what ``metrics.speedup`` divides by.

Before a run's ``model`` stage is done, ``--stand-in-friction γ`` builds the model from its
force-matched force (``fm/potential.h5``, one bead type) with a weight-function friction γ
(amu/ps): the engine's cost depends on the beads and pairs within the cutoff, not on the table
values, so the cost (not the physics) is the model's.

``--dt auto`` takes the ``timestep`` stage's choice (``timestep/timestep.json``) if the run has
one. A warm-up run loads (or compiles) the kernels first; start-up is benchmarks/cg_startup.py.
Prints one JSON row per Δt with every part and the command that made it.

Reproduce:
    nice -n 10 env NUMBA_NUM_THREADS=1 python benchmarks/speedup.py --run-dir RUN \\
        --dt 0.02 0.04 0.08 0.16
    nice -n 10 env NUMBA_NUM_THREADS=1 python benchmarks/speedup.py --run-dir runs/star_melt \\
        --dt 0.02 0.08 0.16 0.32 --lags 1000 --stand-in-friction 25
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import numba


def _stand_in(run: Path, gamma: float):
    """One bead type: the run's force-matched pair force and a weight friction γ."""
    import h5py

    from mzdpd.model import CGModel, PairInteraction, TabulatedForce, WeightFriction

    point = json.loads((run / "md" / "state_point.json").read_text())
    (name,), (mass,) = point["bead_types"], point["bead_type_masses"]
    with h5py.File(run / "fm" / "potential.h5", "r") as f:
        group = f[f"{name}-{name}"]
        force = TabulatedForce(group["r"][:], group["force"][:])
        cutoff = float(group.attrs["cutoff"])
    pair = PairInteraction(name, name, cutoff, force, WeightFriction(gamma))
    return CGModel((name,), (float(mass),), (pair,))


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
    parser.add_argument(
        "--stand-in-friction",
        type=float,
        default=None,
        help="no model/model.h5 yet: fm/potential.h5's force with this weight friction (amu/ps)",
    )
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
    if args.stand_in_friction is None:
        model = CGModel.load(run / "model" / "model.h5")
    else:
        model = _stand_in(run, args.stand_in_friction)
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
            "model": "model/model.h5"
            if args.stand_in_friction is None
            else f"stand-in: fm force, weight friction {args.stand_in_friction:g} amu/ps",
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
