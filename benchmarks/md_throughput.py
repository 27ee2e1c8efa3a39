"""MD throughput of the star-melt production run, with and without on-the-fly mapping (issue #3).

The production scene's melt (100 stars, f = 12, n = 5: 6100 beads, ρσ³ = 0.85, WCA + FENE,
Δt = 0.005 τ) on the OpenMM CPU platform with 2 threads, velocity-Verlet NVE. Three runs of the
same length from the same state, repeated and interleaved (the fastest of each is kept):
plain MD; MD with the CG mapping reporter (bead positions,
velocities, forces) every ``cg_interval`` steps; and MD with the mapping and the bead pair
forces F_IJ (DESIGN §4). Prints one JSON object per run and the mapping overhead,
(t_mapped − t_plain) / t_plain; the target is below 15 % at the default cg_interval (10).

Reproduce:
    python benchmarks/md_throughput.py                      # 6100 beads, 4000 steps
    python benchmarks/md_throughput.py --n-stars 27 --steps 1000
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-stars", type=int, default=100)
    parser.add_argument("--arms", type=int, default=12)
    parser.add_argument("--beads-per-arm", type=int, default=5)
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--cg-interval", type=int, default=10)
    parser.add_argument("--cg-cutoff", type=float, default=7.0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="interleaved repeats of the three runs; the fastest of each is reported (this "
        "machine's timings vary by tens of percent from one run to the next)",
    )
    parser.add_argument(
        "--mapper-threads",
        type=int,
        default=1,
        help="numba threads of the mapper (OpenMM's idle CPU threads still spin for a while "
        "after each step, so a second mapper thread competes with them)",
    )
    parser.add_argument(
        "--integrator",
        choices=("stage", "custom_vv"),
        default="stage",
        help="stage: the MD stage's NVE integrator (leapfrog VerletIntegrator with on-step "
        "velocities for unconstrained systems); custom_vv: the velocity-Verlet CustomIntegrator",
    )
    parser.add_argument(
        "--mapper",
        choices=("background", "inline"),
        default="background",
        help="background: map in a worker thread while OpenMM steps (what the MD stage does); "
        "inline: map in the reporter call",
    )
    args = parser.parse_args()

    import numba
    import numpy as np
    import openmm
    from openmm import app, unit

    from mzdpd.io.h5md import H5MDWriter
    from mzdpd.mapping import Mapper, MappingScheme
    from mzdpd.md.reporters import CGMappingReporter
    from mzdpd.md.run import (
        MDSettings,
        half_kick,
        make_platform,
        production_integrator,
        velocity_verlet_integrator,
    )
    from mzdpd.md.systems import build_star_melt

    numba.set_num_threads(min(args.mapper_threads, numba.config.NUMBA_NUM_THREADS))
    print(
        json.dumps({"benchmark": "md_throughput", "command": " ".join([sys.executable, *sys.argv])})
    )
    melt = build_star_melt(
        n_stars=args.n_stars, arms=args.arms, beads_per_arm=args.beads_per_arm, seed=1
    )
    n_atoms = melt.n_atoms
    platform, properties = make_platform("CPU", args.threads, "mixed")

    # a short Langevin equilibration gives all three runs the same, relaxed start
    integrator = openmm.LangevinMiddleIntegrator(melt.temperature * unit.kelvin, 1.0, 0.005)
    integrator.setRandomNumberSeed(7)
    context = openmm.Context(melt.system, integrator, platform, properties)
    context.setPositions(melt.positions)
    openmm.LocalEnergyMinimizer.minimize(context, 10.0)
    context.setVelocitiesToTemperature(melt.temperature, 7)
    integrator.step(1000)
    start = context.getState(getPositions=True, getVelocities=True)
    del context, integrator

    settings = MDSettings(dt=0.005, equilibration_steps=0, production_steps=args.steps)
    scheme = MappingScheme.per_molecule(melt.molecule_of_atom, melt.masses)
    configurations = (("plain", None), ("mapped", False), ("mapped+pair_forces", True))
    best: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for repeat in range(args.repeats):
            for label, pair_forces in configurations:
                if args.integrator == "custom_vv":
                    integrator, leapfrog = velocity_verlet_integrator(0.005), False
                else:  # what the MD stage runs
                    integrator, leapfrog = production_integrator(melt.system, settings, 1.0)
                kick = half_kick(melt.system, 0.005) if leapfrog else None
                simulation = app.Simulation(
                    melt.topology, melt.system, integrator, platform, properties
                )
                simulation.context.setState(start)
                writer = None
                if pair_forces is not None:
                    mapper = Mapper(scheme, melt.nonbonded if pair_forces else None, args.cg_cutoff)
                    writer = H5MDWriter(
                        Path(tmp) / f"{label}-{repeat}.h5md",
                        n_particles=scheme.n_beads,
                        box=melt.box,
                        group="trajectory",
                        masses=np.asarray(scheme.bead_masses),
                    )
                    mapper.map_frame(melt.positions, melt.box)  # compile before timing
                    reporter = CGMappingReporter(
                        mapper,
                        args.cg_interval,
                        lambda _s, w=writer: w,
                        0.005,
                        kick,
                        background=args.mapper == "background",
                    )
                    simulation.reporters.append(reporter)
                simulation.step(100)  # warm-up (kernels, neighbour lists)
                started = time.perf_counter()
                simulation.step(args.steps)
                if writer is not None:
                    reporter.close()  # the last frames are mapped and written
                wall = time.perf_counter() - started
                if writer is not None:
                    writer.close()
                best[label] = min(best.get(label, float("inf")), wall)
    rows = []
    for label, pair_forces in configurations:
        wall = best[label]
        rows.append(
            {
                "run": label,
                "n_atoms": n_atoms,
                "n_beads": scheme.n_beads,
                "steps": args.steps,
                "cg_interval": args.cg_interval if pair_forces is not None else None,
                "integrator": args.integrator,
                "mapper": args.mapper,
                "threads": args.threads,
                "mapper_threads": args.mapper_threads,
                "repeats": args.repeats,
                "wall_s": round(wall, 3),
                "atom_steps_per_s": round(n_atoms * args.steps / wall),
            }
        )
    plain = rows[0]["wall_s"]
    for row in rows:
        row["overhead_vs_plain"] = round((row["wall_s"] - plain) / plain, 4)
        print(json.dumps(row))


if __name__ == "__main__":
    main()
