"""NVE energy drift of constrained TraPPE-UA neopentane against the constraint tolerance (#3).

The MD stage's neopentane (C(CH3)4 with constrained C–CH3 bonds, harmonic angles, LJ cut at
1.4 nm with the dispersion correction; mzdpd.md.systems.build_neopentane) at 260 K and
626 kg/m³: minimise, 10 ps of Langevin, then ``--ps`` of the MD stage's constrained NVE
integrator (mzdpd.md.run.velocity_verlet_integrator, Δt = 2 fs) for each constraint tolerance,
all from the same equilibrated state. The drift is the least-squares slope of the total energy
in k_BT per atom per ns with its standard error; the MD stage warns above 0.01
(md.drift_warning). One JSON row per tolerance, with the wall time per step.

Measured here (1000 atoms, 40 ps, 1 thread): tolerance 1e-5 (OpenMM's default) 0.0151 ± 0.0006,
1e-6 −0.0055 ± 0.0005, 1e-7 (md.constraint_tolerance's default) 0.0007 ± 0.0006, 1e-8
0.0010 ± 0.0005; 1e-7 costs about 10 % more per step than 1e-5.

Reproduce:
    python benchmarks/neopentane_drift.py                 # 200 molecules, 40 ps each
    python benchmarks/neopentane_drift.py --ps 10 --tolerances 1e-5 1e-7
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--molecules", type=int, default=200)
    parser.add_argument("--ps", type=float, default=40.0, help="NVE length per tolerance (ps)")
    parser.add_argument("--dt", type=float, default=0.002, help="time step (ps)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--tolerances", type=float, nargs="+", default=[1e-5, 1e-6, 1e-7, 1e-8])
    args = parser.parse_args()

    import numpy as np
    import openmm

    from mzdpd.md.run import make_platform, velocity_verlet_integrator
    from mzdpd.md.systems import build_neopentane
    from mzdpd.units import BOLTZMANN_KJ_PER_MOL_K

    print(
        json.dumps(
            {"benchmark": "neopentane_drift", "command": " ".join([sys.executable, *sys.argv])}
        )
    )
    temperature = 260.0
    neo = build_neopentane(
        n_molecules=args.molecules, temperature=temperature, density_kg_m3=626.0, seed=3
    )
    platform, properties = make_platform("CPU", args.threads, "mixed")
    langevin = openmm.LangevinMiddleIntegrator(temperature, 1.0, args.dt)
    langevin.setConstraintTolerance(1e-8)
    langevin.setRandomNumberSeed(1)
    context = openmm.Context(neo.system, langevin, platform, properties)
    context.setPositions(neo.positions)
    openmm.LocalEnergyMinimizer.minimize(context, 10.0)
    context.setVelocitiesToTemperature(temperature, 1)
    langevin.step(round(10.0 / args.dt))
    start = context.getState(getPositions=True, getVelocities=True)
    del context, langevin

    n_atoms = neo.system.getNumParticles()
    kT = BOLTZMANN_KJ_PER_MOL_K * temperature
    every = max(1, round(0.1 / args.dt))  # an energy sample every 0.1 ps
    n_samples = round(args.ps / args.dt) // every
    for tolerance in args.tolerances:
        integrator = velocity_verlet_integrator(args.dt, tolerance)
        context = openmm.Context(neo.system, integrator, platform, properties)
        context.setState(start)
        t_ps = np.empty(n_samples)
        energy = np.empty(n_samples)
        started = time.perf_counter()
        for k in range(n_samples):
            integrator.step(every)
            state = context.getState(getEnergy=True)
            t_ps[k] = (k + 1) * every * args.dt
            energy[k] = (state.getPotentialEnergy()._value + state.getKineticEnergy()._value) / (
                kT * n_atoms
            )
        wall = time.perf_counter() - started
        coef, cov = np.polyfit(t_ps / 1000.0, energy, 1, cov=True)
        print(
            json.dumps(
                {
                    "constraint_tolerance": tolerance,
                    "n_atoms": n_atoms,
                    "dt_ps": args.dt,
                    "nve_ps": round(n_samples * every * args.dt, 3),
                    "drift_kT_per_atom_per_ns": round(float(coef[0]), 5),
                    "drift_error": round(float(np.sqrt(cov[0, 0])), 5),
                    "ms_per_step": round(wall / (n_samples * every) * 1e3, 4),
                }
            )
        )
        del context, integrator


if __name__ == "__main__":
    main()
