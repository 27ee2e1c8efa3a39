"""Benchmark of the built-in DPD engine on the Groot–Warren fluid (issue #2).

The standard fluid (ρ = 3, a = 25, γ = 4.5, k_BT = 1, r_c = 1, m = 1) with N = 24000 (L = 20):
for each integrator and time step, max(200, 20 ps/Δt) equilibration and 1000 timed steps on
2 threads. Each run
is a fresh process, so peak memory and start-up (imports, numba cache load or compile) are its
own. Prints one JSON object per run:

    integrator, dt, conservative_substeps, threads, n_particles, steps_per_s,
    particle_steps_per_s, T_kin, T_kin_error, T_conf, pressure, pressure_error,
    startup_s, peak_rss_mb

and, where LAMMPS numbers exist (data/reference/gw_fluid_lammps.json, velocity Verlet),
their T and P beside ours.

Reproduce:
    python benchmarks/dpd_fluid.py                       # the full set (about 5 minutes)
    python benchmarks/dpd_fluid.py --n-particles 3000 --steps 200
    python benchmarks/dpd_fluid.py --cold                # numba compiles from scratch
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REFERENCE_FILE = Path(__file__).resolve().parents[1] / "data" / "reference" / "gw_fluid_lammps.json"


def one_run(args: argparse.Namespace) -> dict:
    started = time.perf_counter()
    import numba
    import numpy as np

    from mzdpd.analysis import block_average
    from mzdpd.dpd.engine import DPDEngine, State
    from mzdpd.model import CGModel, GrootWarrenForce, PairInteraction, WeightFriction

    numba.set_num_threads(args.threads)
    box = (args.n_particles / 3.0) ** (1.0 / 3.0)
    model = CGModel(
        ("A",),
        (1.0,),
        (PairInteraction("A", "A", 1.0, GrootWarrenForce(25.0), WeightFriction(4.5)),),
    )
    engine = DPDEngine(
        model,
        integrator=args.integrator,
        dt=args.dt,
        kT=1.0,
        seed=2026,
        conservative_substeps=args.substeps,
        **({"sweep_at": args.sweep_at} if args.sweep_at != "start" else {}),
    )
    state = State.random(model, [args.n_particles], box, 1.0, 1)
    warm = engine.run(state, 1, thermo_interval=1)  # compile / load every kernel
    startup = time.perf_counter() - started
    equilibration = args.equilibration
    if equilibration is None:
        equilibration = max(200, round(20.0 / args.dt))
    warm = engine.run(warm.state, equilibration, thermo_interval=args.thermo_interval)
    cpu0 = time.process_time()
    timed = engine.run(warm.state, args.steps, thermo_interval=args.thermo_interval)
    cpu = time.process_time() - cpu0
    th = timed.thermo
    T, T_err = block_average(th.kT_kinetic[1:])
    P, P_err = block_average(th.pressure[1:])
    Tc, _ = block_average(th.kT_configurational[1:])
    row = {
        "integrator": args.integrator,
        "dt": args.dt,
        "conservative_substeps": args.substeps,
        "sweep_at": args.sweep_at,
        "threads": numba.get_num_threads(),
        "n_particles": args.n_particles,
        "steps": args.steps,
        "equilibration_steps": equilibration,
        "steps_per_s": round(timed.steps_per_second, 2),
        "particle_steps_per_s": round(timed.steps_per_second * args.n_particles),
        "cpu_us_per_step": round(cpu / max(args.steps, 1) * 1e6, 3),
        "T_kin": round(T, 5),
        "T_kin_error": round(T_err, 5),
        "T_conf": round(Tc, 5),
        "pressure": round(P, 4),
        "pressure_error": round(P_err, 4),
        "momentum_max": float(np.abs(th.momentum).max()),
        "startup_s": round(startup, 2),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
        "thermo_interval": args.thermo_interval,
    }
    if args.series:
        # the records after the timed run's start (step 0 is the equilibrated state)
        row["kT_kinetic_series"] = [float(x) for x in th.kT_kinetic[1:]]
        row["pressure_series"] = [float(x) for x in th.pressure[1:]]
        row["pressure_conservative_series"] = [float(x) for x in th.pressure_conservative[1:]]
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-particles", type=int, default=24000)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument(
        "--equilibration",
        type=int,
        default=None,
        help="equilibration steps (default: max(200, 20 ps / dt); 200 steps at dt = 0.01 leave "
        "the random start's heat in the averages)",
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--thermo-interval", type=int, default=10, help="steps between thermo records"
    )
    parser.add_argument(
        "--series", action="store_true", help="--single: also print the thermo series"
    )
    parser.add_argument("--integrators", default="vv,shardlow")
    parser.add_argument("--dts", default="0.01,0.04,0.06")
    parser.add_argument("--substeps", type=int, default=1)
    parser.add_argument(
        "--sweep-at", default="start", help="shardlow: the pair sweep at 'start' or 'middle'"
    )
    parser.add_argument(
        "--also-substeps",
        type=int,
        default=2,
        help="also run shardlow with this many conservative substeps (0: no)",
    )
    parser.add_argument("--cold", action="store_true", help="empty numba cache for every run")
    parser.add_argument("--single", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--integrator", default="vv", help=argparse.SUPPRESS)
    parser.add_argument("--dt", type=float, default=0.04, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.single:
        print(json.dumps(one_run(args)))
        return

    reference = json.loads(REFERENCE_FILE.read_text()) if REFERENCE_FILE.exists() else {}
    runs = [
        (i, float(dt), args.substeps)
        for i in args.integrators.split(",")
        for dt in args.dts.split(",")
    ]
    if args.also_substeps > 1 and "shardlow" in args.integrators:
        runs += [("shardlow", float(dt), args.also_substeps) for dt in args.dts.split(",")]
    command = " ".join([sys.executable, *sys.argv])
    print(json.dumps({"benchmark": "dpd_fluid", "command": command}))
    for integrator, dt, substeps in runs:
        env = dict(os.environ)
        cache = None
        if args.cold:
            cache = tempfile.TemporaryDirectory()
            env["NUMBA_CACHE_DIR"] = cache.name
        cmd = [
            sys.executable,
            __file__,
            "--single",
            "--integrator",
            integrator,
            "--dt",
            str(dt),
            "--substeps",
            str(substeps),
            "--n-particles",
            str(args.n_particles),
            "--steps",
            str(args.steps),
            "--threads",
            str(args.threads),
        ]
        if args.equilibration is not None:
            cmd += ["--equilibration", str(args.equilibration)]
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
        if out.returncode != 0:
            print(json.dumps({"integrator": integrator, "dt": dt, "error": out.stderr[-500:]}))
            continue
        row = json.loads(out.stdout.strip().splitlines()[-1])
        key = f"{dt:g}"
        if integrator == "vv" and key in reference:
            row["lammps_T_kin"] = reference[key]["T_kin"]
            row["lammps_pressure"] = reference[key]["pressure_total_virial"]
        print(json.dumps(row), flush=True)
        if cache is not None:
            cache.cleanup()


if __name__ == "__main__":
    main()
