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

Errors from timing repeats: ``--repeats R`` (default 3) times the CG plain stepping and the
sampled production R times each, and ``--md-repeats M`` (default 3; 0 keeps the ``md`` stage's
one timing) re-times the plain MD M times with the ``md`` stage's own timer
(:func:`mzdpd.md.run.time_plain_stepping`) on the run's ``md/system.xml`` from the last stored
atomistic frame (positions and velocities), on ``--md-threads`` OpenMM CPU threads (default
the ``md`` stage's). Each cost is the mean of its repeats ± their standard deviation (what a
second timing sees on this machine), the speed-ups' errors propagate both relative errors.
Prints one JSON row per Δt with every part, a one-line headline, and the command that made it.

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
import numpy as np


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


def _mean_sd(values: list[float]) -> tuple[float, float]:
    x = np.asarray(values, dtype=float)
    return float(x.mean()), float(x.std(ddof=1)) if x.size > 1 else float("nan")


def _ratio(a: tuple[float, float], b: tuple[float, float]) -> tuple[float, float]:
    """a/b and its error from both relative errors (independent timings)."""
    value = a[0] / b[0]
    return value, value * float(np.hypot(a[1] / a[0], b[1] / b[0]))


def md_plain_repeats(run: Path, repeats: int, threads: int | None) -> list[dict]:
    """``repeats`` timings of the run's plain MD (:func:`mzdpd.md.run.time_plain_stepping`):
    ``md/system.xml`` with the last stored atomistic frame's positions, velocities and box,
    a VerletIntegrator at the MD's Δt (the NVE production's), OpenMM's CPU platform."""
    import h5py
    import openmm

    from mzdpd.md.run import time_plain_stepping

    md = json.loads((run / "md" / "md_summary.json").read_text())
    dt = float(md.get("dt_ps") or 0.005)
    system = openmm.XmlSerializer.deserialize((run / "md" / "system.xml").read_text())
    with h5py.File(run / "md" / "atoms.h5md", "r") as f:
        traj = f["particles/trajectory"]
        positions = traj["position/value"][-1]
        velocities = traj["velocity/value"][-1]
        box = traj["box/edges/value"][-1]
    platform = openmm.Platform.getPlatformByName("CPU")
    properties = {"Threads": str(threads)} if threads else {}
    integrator = openmm.VerletIntegrator(dt)
    context = openmm.Context(system, integrator, platform, properties)
    context.setPeriodicBoxVectors(*(np.diag(box) * openmm.unit.nanometer))
    context.setPositions(positions * openmm.unit.nanometer)
    context.setVelocities(velocities * openmm.unit.nanometer / openmm.unit.picosecond)
    return [time_plain_stepping(context, integrator, dt) for _ in range(repeats)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run-dir", type=Path, required=True, help="a finished run folder")
    parser.add_argument("--dt", nargs="+", default=["auto"], help='time steps (ps) or "auto"')
    parser.add_argument("--integrator", default="shardlow")
    parser.add_argument("--ps", type=float, default=200.0, help="sampled production length")
    parser.add_argument("--correlation-interval", type=int, default=5)
    parser.add_argument("--lags", type=int, default=400)
    parser.add_argument("--rdf-interval", type=int, default=10)
    parser.add_argument("--thermo-interval", type=int, default=20)
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--repeats", type=int, default=3, help="CG timing repeats per dt")
    parser.add_argument("--md-repeats", type=int, default=3, help="plain MD re-timings (0: none)")
    parser.add_argument("--md-threads", type=int, default=None, help="OpenMM CPU threads")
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
    md_cost = (md_plain["cpu_seconds_per_ps"], float("nan"))
    md_timings = [md_plain]
    if args.md_repeats > 0:
        md_timings = md_plain_repeats(run, args.md_repeats, args.md_threads or md_plain["threads"])
        md_cost = _mean_sd([t["cpu_seconds_per_ps"] for t in md_timings])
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
        plains, sampled_costs, kT_kinetic = [], [], []
        wall0 = time.perf_counter()
        steps = max(1, round(args.ps / dt))
        for _ in range(max(1, args.repeats)):
            plain = plain_stepping_cost(engine, state)
            if plain is not None:
                plains.append(plain["cpu_seconds_per_ps"])
            n, types = state.n_particles, state.types
            sample_dt = args.correlation_interval * dt
            correlation = CorrelationSampler(
                MeanSquaredDisplacement(n, args.lags, sample_dt, types=types),
                VelocityAutocorrelation(n, args.lags, sample_dt, types=types),
                args.correlation_interval,
            )
            r_max = min(3.0 * model.max_cutoff, 0.49 * float(state.box.min()))
            rdf = RDFSampler(
                RadialDistribution(len(model.bead_types), r_max, 100), args.rdf_interval
            )
            production = engine.run(
                state, steps, thermo_interval=args.thermo_interval, samplers=[correlation, rdf]
            )
            sampled_costs.append(stepping_cost(production, dt)["cpu_seconds_per_ps"])
            kT_kinetic.append(float(production.thermo.kT_kinetic[1:].mean()))
        cg_plain = _mean_sd(plains) if plains else (float("nan"), float("nan"))
        cg_sampled = _mean_sd(sampled_costs)
        speedup_plain = _ratio(md_cost, cg_plain)
        speedup = _ratio(md_cost, cg_sampled)
        row = {
            "run": str(run),
            "model": "model/model.h5"
            if args.stand_in_friction is None
            else f"stand-in: fm force, weight friction {args.stand_in_friction:g} amu/ps",
            "integrator": args.integrator,
            "dt_ps": dt,
            "n_atoms": md.get("n_atoms"),
            "n_beads": state.n_particles,
            "numba_threads": numba.get_num_threads(),
            "repeats": max(1, args.repeats),
            "md_repeats": len(md_timings),
            "md_plain_cpu_seconds_per_ps": md_cost[0],
            "md_plain_cpu_seconds_per_ps_sd": md_cost[1],
            "md_plain_threads": md_timings[0].get("threads"),
            "md_stage_plain_cpu_seconds_per_ps": md_plain["cpu_seconds_per_ps"],
            "cg_plain_cpu_seconds_per_ps": cg_plain[0],
            "cg_plain_cpu_seconds_per_ps_sd": cg_plain[1],
            "cg_plain_us_per_step": 1e6 * cg_plain[0] * dt,
            "cg_sampled_cpu_seconds_per_ps": cg_sampled[0],
            "cg_sampled_cpu_seconds_per_ps_sd": cg_sampled[1],
            "cg_sampled_us_per_step": 1e6 * cg_sampled[0] * dt,
            "cg_wall_seconds": round(time.perf_counter() - wall0, 3),
            "cg_sampled_steps": steps,
            "speedup_plain": speedup_plain[0],
            "speedup_plain_err": speedup_plain[1],
            "speedup": speedup[0],
            "speedup_err": speedup[1],
            "sampling_share": cg_sampled[0] / cg_plain[0] - 1.0,
            "kT_kinetic": float(np.mean(kT_kinetic)),
            "command": command,
        }
        print(json.dumps(row), flush=True)
        print(
            f"headline dt = {dt:g} ps: speed-up {speedup[0]:.0f} ± {speedup[1]:.0f} with the "
            f"observables ({speedup_plain[0]:.0f} ± {speedup_plain[1]:.0f} without) = plain MD "
            f"{md_cost[0]:.4g} ± {md_cost[1]:.2g} CPU-s/ps ({len(md_timings)} timings) / CG "
            f"stepping {cg_sampled[0]:.4g} ± {cg_sampled[1]:.2g} ({cg_plain[0]:.4g} ± "
            f"{cg_plain[1]:.2g} without observables) CPU-s/ps ({max(1, args.repeats)} timings),"
            " numba compilation excluded (start-up: benchmarks/cg_startup.py)",
            flush=True,
        )


if __name__ == "__main__":
    main()
