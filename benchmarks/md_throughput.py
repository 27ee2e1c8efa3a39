"""MD throughput of the star-melt production run, with and without on-the-fly mapping (issue #3).

The production scene's melt (100 stars, f = 12, n = 5: 6100 beads, ρσ³ = 0.85, WCA + FENE,
Δt = 0.005 τ) on the OpenMM CPU platform with 2 threads, NVE with the MD stage's integrator.
Three configurations: plain MD; MD with the CG mapping reporter (bead positions, velocities,
forces) every ``cg_interval`` steps; and MD with the mapping and the bead pair forces F_IJ
(docs/design.md §4), each writing its H5MD file as the MD stage does.

How it is timed: one Simulation runs blocks of ``--block`` steps, the configuration changing
from block to block (plain, mapped, mapped + pair forces, plain, ...) for ``--rounds`` rounds,
so all three see the same machine and the same, equilibrated melt. On a shared machine a block
now and then runs 30 % slow for reasons of its own (separate runs of this benchmark differed
by more than the mapping costs); the fastest block of each configuration is the cost without
that interference, and the median is printed beside it. Each row is a JSON object with the
mapping overhead (t_config − t_plain) / t_plain of both; the target is below 15 % at the
default cg_interval (10).

Reproduce:
    python benchmarks/md_throughput.py                       # 6100 beads, 12 rounds of 400 steps
    python benchmarks/md_throughput.py --mapper inline       # map in the reporter call
    python benchmarks/md_throughput.py --n-stars 27 --rounds 4
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-stars", type=int, default=100)
    parser.add_argument("--arms", type=int, default=12)
    parser.add_argument("--beads-per-arm", type=int, default=5)
    parser.add_argument("--block", type=int, default=400, help="steps per timed block")
    parser.add_argument("--rounds", type=int, default=12, help="blocks per configuration")
    parser.add_argument("--cg-interval", type=int, default=10)
    parser.add_argument("--cg-cutoff", type=float, default=7.0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--mapper",
        choices=("auto", "background", "inline"),
        default="auto",
        help="auto: what the MD stage does (mzdpd.md.run.map_in_background: a worker thread at "
        "idle priority where the system has one); background: a worker thread; inline: map "
        "in the reporter call",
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
        map_in_background,
        production_integrator,
    )
    from mzdpd.md.systems import build_star_melt

    numba.set_num_threads(1)  # as the MD stage does while OpenMM steps
    print(
        json.dumps({"benchmark": "md_throughput", "command": " ".join([sys.executable, *sys.argv])})
    )
    melt = build_star_melt(
        n_stars=args.n_stars, arms=args.arms, beads_per_arm=args.beads_per_arm, seed=1
    )
    n_atoms = melt.n_atoms
    platform, properties = make_platform("CPU", args.threads, "mixed")
    settings = MDSettings(dt=0.005, equilibration_steps=0, production_steps=args.block)
    integrator, leapfrog = production_integrator(melt.system, settings, 1.0)
    kick = half_kick(melt.system, 0.005) if leapfrog else None
    simulation = app.Simulation(melt.topology, melt.system, integrator, platform, properties)
    context = simulation.context
    context.setPositions(melt.positions)
    openmm.LocalEnergyMinimizer.minimize(context, 10.0)
    context.setVelocitiesToTemperature(melt.temperature, 7)
    # a short Langevin equilibration relaxes the built melt before the NVE blocks
    langevin = openmm.LangevinMiddleIntegrator(melt.temperature * unit.kelvin, 1.0, 0.005)
    langevin.setRandomNumberSeed(7)
    relax = openmm.Context(melt.system, langevin, platform, properties)
    relax.setState(context.getState(getPositions=True, getVelocities=True))
    langevin.step(1000)
    context.setState(relax.getState(getPositions=True, getVelocities=True))
    del relax, langevin

    if args.mapper == "auto":
        background = map_in_background(context)
    else:
        background = args.mapper == "background"
    scheme = MappingScheme.per_molecule(melt.molecule_of_atom, melt.masses)
    box = np.asarray(melt.box, dtype=np.float64)
    box = np.diag(box).copy() if box.ndim == 2 else box
    configurations = (("plain", None), ("mapped", False), ("mapped+pair_forces", True))
    blocks: dict[str, list[float]] = {label: [] for label, _ in configurations}
    with tempfile.TemporaryDirectory() as tmp:
        reporters: dict[str, CGMappingReporter | None] = {}
        writers = []
        for label, pair_forces in configurations:
            if pair_forces is None:
                reporters[label] = None
                continue
            mapper = Mapper(scheme, melt.nonbonded if pair_forces else None, args.cg_cutoff)
            mapper.map_frame(melt.positions, box)  # compile before timing
            writer = H5MDWriter(
                Path(tmp) / f"{label}.h5md",
                n_particles=scheme.n_beads,
                box=box,
                group="trajectory",
                masses=np.asarray(scheme.bead_masses),
            )
            writers.append(writer)
            reporters[label] = CGMappingReporter(
                mapper,
                args.cg_interval,
                lambda _s, w=writer: w,
                0.005,
                kick,
                background=background,
            )
        for reporter in reporters.values():  # warm-up: kernels, neighbour lists, threads
            simulation.reporters.clear()
            if reporter is not None:
                simulation.reporters.append(reporter)
            simulation.step(100)
            if reporter is not None:
                reporter.flush()
        for _ in range(args.rounds):
            for label, reporter in reporters.items():
                simulation.reporters.clear()
                if reporter is not None:
                    simulation.reporters.append(reporter)
                started = time.perf_counter()
                simulation.step(args.block)
                if reporter is not None:
                    reporter.flush()  # the block's frames are mapped and queued for writing
                blocks[label].append(time.perf_counter() - started)
        simulation.reporters.clear()
        for reporter in reporters.values():
            if reporter is not None:
                reporter.close()
        for writer in writers:
            writer.close()

    fastest_plain = min(blocks["plain"])
    median_plain = statistics.median(blocks["plain"])
    for label, pair_forces in configurations:
        fastest = min(blocks[label])
        median = statistics.median(blocks[label])
        row = {
            "run": label,
            "n_atoms": n_atoms,
            "n_beads": scheme.n_beads,
            "block_steps": args.block,
            "rounds": args.rounds,
            "cg_interval": args.cg_interval if pair_forces is not None else None,
            "mapper": None if pair_forces is None else ("background" if background else "inline"),
            "threads": args.threads,
            "fastest_block_s": round(fastest, 4),
            "median_block_s": round(median, 4),
            "atom_steps_per_s": round(n_atoms * args.block / fastest),
            "overhead_vs_plain": round((fastest - fastest_plain) / fastest_plain, 4),
            "overhead_vs_plain_median": round((median - median_plain) / median_plain, 4),
        }
        print(json.dumps(row))


if __name__ == "__main__":
    main()
