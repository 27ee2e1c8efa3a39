"""The Groot–Warren fluid on our engine and on LAMMPS, side by side in one run (issue #16).

The standard fluid (ρ = 3, a = 25, γ = 4.5, k_BT = 1, r_c = 1, m = 1; σ = √(2γk_BT) = 3),
N = 24000 (L = 20), Δt = 0.04, on the same 2 cores:

* ``vv``: our Groot–Warren velocity Verlet (``benchmarks/dpd_fluid.py --single``) against
  LAMMPS's ``pair_style dpd`` with ``fix nve`` (velocity Verlet);
* ``shardlow``: our Shardlow splitting against LAMMPS's ``pair_style dpd/fdt`` with
  ``fix shardlow`` + ``fix nve`` (DPD-REACT).

LAMMPS gets its best on the two cores: 2 OpenMP threads (``-sf omp -pk omp 2``: ``pair dpd/omp``;
``dpd/fdt`` and ``fix shardlow`` have no OpenMP version, so its shardlow runs on one thread
there) and 2 MPI ranks (``mpirun -np 2``, the same library through its Python module); each
ratio is taken against the faster of the two in the same round. LAMMPS uses its default
neighbour settings for ``units lj``: skin 0.3 σ, ``bin``, ``neigh_modify every 1 delay 0 check
yes`` (rebuilt when a particle moved more than half the skin); ``comm_modify vel yes`` as DPD
requires. Both engines' OpenMP threads get the same ``OMP_WAIT_POLICY`` (``--omp-wait-policy``,
default PASSIVE as mzdpd sets it; MPI ranks poll as mpich does). Our engine has no skin: it
sorts particles into cells of edge ≥ r_c every step.

Both sides start from random positions, run the same equilibration and timed steps, and record
thermo every ``--thermo-interval`` steps (the virial is evaluated only on those steps, on both
sides). Equal physics: ⟨k_BT⟩ and ⟨P⟩ over the timed records, with the standard error of the
mean of the records (records ``--thermo-interval`` · Δt apart, about independent for these
observables). For Shardlow the pressure compared is the conservative one (LAMMPS's dpd/fdt
tallies only the conservative virial; the sweep's impulses are not in its pressure).

Every run is a fresh process (each engine's start-up and compilation outside the timed
steps; our numba cache warm). The engines alternate (ours, LAMMPS omp, LAMMPS mpi, per
integrator, ``--rounds`` rounds), so load changes hit both; the ratio is reported per round,
with its median and spread (min, max). Timing is the wall time of the timed steps: ours from
the engine's run, LAMMPS's its "Loop time". The machine load (``os.getloadavg``) is printed
beside each round.

Reproduce (about 2 minutes per round on an idle machine):
    LD_LIBRARY_PATH=/work/venv/lib python benchmarks/gw_vs_lammps.py --rounds 3
    LD_LIBRARY_PATH=/work/venv/lib python benchmarks/gw_vs_lammps.py --n-particles 3000 \\
        --steps 200 --equilibration 100 --rounds 1        # a quick look
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

FLUID = Path(__file__).resolve().parent / "dpd_fluid.py"

GW = {"rho": 3.0, "a": 25.0, "gamma": 4.5, "kT": 1.0, "rc": 1.0}


def lammps_input(integrator: str, n: int, dt: float, equilibration: int, steps: int, every: int):
    """The LAMMPS commands of one run (a list of lines)."""
    box = (n / GW["rho"]) ** (1.0 / 3.0)
    sigma = math.sqrt(2.0 * GW["gamma"] * GW["kT"])
    seed = 4242
    lines = [
        "units lj",
        "atom_style atomic",
        "comm_modify vel yes",
        f"region box block 0 {box:.10g} 0 {box:.10g} 0 {box:.10g}",
        "create_box 1 box",
        f"create_atoms 1 random {n} {seed} box",
        "mass 1 1.0",
    ]
    if integrator == "vv":
        lines += [
            f"pair_style dpd {GW['kT']} {GW['rc']} {seed}",
            f"pair_coeff 1 1 {GW['a']} {GW['gamma']} {GW['rc']}",
        ]
    else:
        lines += [
            f"pair_style dpd/fdt {GW['kT']} {GW['rc']} {seed}",
            f"pair_coeff 1 1 {GW['a']} {sigma:.10g} {GW['rc']}",
        ]
    lines += [
        # LAMMPS's defaults for units lj, written out
        "neighbor 0.3 bin",
        "neigh_modify every 1 delay 0 check yes",
        f"velocity all create {GW['kT']} {seed} dist gaussian mom yes",
    ]
    if integrator == "shardlow":
        lines.append("fix sweep all shardlow")
    lines += [
        "fix nve all nve",
        f"timestep {dt}",
        "thermo_style custom step temp press",
        "thermo_modify norm no flush yes",
        f"thermo {every}",
        f"run {equilibration}",
        f"run {steps}",
    ]
    return lines


def lammps_single(args: argparse.Namespace) -> None:
    """One LAMMPS run in this process (under mpirun: every rank); rank 0 prints a JSON row."""
    from lammps import lammps

    log = Path(args.log)
    cmdargs = ["-log", str(log), "-screen", "none", "-nocite"]
    if args.parallel == "omp":
        cmdargs += ["-sf", "omp", "-pk", "omp", str(args.threads)]
    lmp = lammps(cmdargs=cmdargs)
    rank = lmp.extract_setting("world_rank")
    ranks = lmp.extract_setting("world_size")
    for line in lammps_input(
        args.integrator,
        args.n_particles,
        args.dt,
        args.equilibration,
        args.steps,
        args.thermo_interval,
    ):
        lmp.command(line)
    lmp.close()
    if rank != 0:
        return
    text = log.read_text()
    loops = re.findall(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps", text)
    loop_s, procs, done = float(loops[-1][0]), int(loops[-1][1]), int(loops[-1][2])
    threads = re.findall(r"using (\d+) OpenMP thread", text)
    # the thermo rows of the timed run: the last block of "step temp press" rows
    blocks = re.split(r"\n\s*Step\s+Temp\s+Press\s*\n", text)
    rows = []
    for line in blocks[-1].splitlines():
        parts = line.split()
        if len(parts) != 3 or not parts[0].isdigit():
            break
        rows.append((int(parts[0]), float(parts[1]), float(parts[2])))
    first = rows[0][0]
    timed = [r for r in rows if r[0] > first]
    print(
        json.dumps(
            {
                "engine": "lammps",
                "parallel": args.parallel,
                "integrator": args.integrator,
                "mpi_ranks": ranks,
                "procs": procs,
                "omp_threads": int(threads[-1]) if threads else 1,
                "steps": done,
                "steps_per_s": done / loop_s,
                "kT_kinetic_series": [r[1] for r in timed],
                "pressure_series": [r[2] for r in timed],
            }
        ),
        flush=True,
    )


def find_mpirun() -> str:
    """mpirun on the PATH, else the one of the environment the lammps wheel is installed in
    (the mpich wheel puts it in that environment's bin/)."""
    found = shutil.which("mpirun")
    if found:
        return found
    import importlib.util

    spec = importlib.util.find_spec("lammps")
    if spec is not None and spec.origin is not None:
        # <env>/lib/python3.X/site-packages/lammps/__init__.py
        candidate = Path(spec.origin).resolve().parents[4] / "bin" / "mpirun"
        if candidate.exists():
            return str(candidate)
    return "mpirun"


def mean_error(values: list[float]) -> tuple[float, float]:
    """Mean and standard error of the mean of (about independent) records."""
    m = statistics.fmean(values)
    if len(values) < 2:
        return m, math.nan
    return m, statistics.stdev(values) / math.sqrt(len(values))


def run_ours(args: argparse.Namespace, integrator: str) -> dict:
    cmd = [
        sys.executable,
        str(FLUID),
        "--single",
        "--series",
        "--integrator",
        integrator,
        "--dt",
        str(args.dt),
        "--n-particles",
        str(args.n_particles),
        "--steps",
        str(args.steps),
        "--equilibration",
        str(args.equilibration),
        "--threads",
        str(args.threads),
        "--thermo-interval",
        str(args.thermo_interval),
    ]
    env = dict(os.environ, OMP_WAIT_POLICY=args.omp_wait_policy)
    out = subprocess.run(cmd, capture_output=True, text=True, check=False, env=env)
    if out.returncode != 0:
        raise SystemExit(f"our {integrator} run failed:\n{out.stderr[-2000:]}")
    row = json.loads(out.stdout.strip().splitlines()[-1])
    row["engine"] = "mzdpd"
    return row


def run_lammps(args: argparse.Namespace, integrator: str, parallel: str) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        inner = [
            sys.executable,
            __file__,
            "--lammps-single",
            "--parallel",
            parallel,
            "--integrator",
            integrator,
            "--log",
            str(Path(tmp) / "log.lammps"),
            "--n-particles",
            str(args.n_particles),
            "--dt",
            str(args.dt),
            "--steps",
            str(args.steps),
            "--equilibration",
            str(args.equilibration),
            "--thermo-interval",
            str(args.thermo_interval),
            "--threads",
            str(args.threads),
        ]
        env = dict(os.environ)
        env["OMP_WAIT_POLICY"] = args.omp_wait_policy
        if parallel == "omp":
            env["OMP_NUM_THREADS"] = str(args.threads)
            cmd = inner
        else:
            env["OMP_NUM_THREADS"] = "1"
            cmd = [args.mpirun, "-np", str(args.threads), *inner]
        out = subprocess.run(cmd, capture_output=True, text=True, check=False, env=env, cwd=tmp)
        if out.returncode != 0:
            return {"engine": "lammps", "parallel": parallel, "error": out.stderr[-1500:]}
        return json.loads(out.stdout.strip().splitlines()[-1])


def summarized(row: dict, conservative: bool) -> dict:
    """The row without its series, with the means and their errors."""
    out = {k: v for k, v in row.items() if not k.endswith("_series")}
    if "kT_kinetic_series" in row:
        out["kT"], out["kT_error"] = mean_error(row["kT_kinetic_series"])
        key = "pressure_series"
        if conservative and "pressure_conservative_series" in row:
            key = "pressure_conservative_series"
        out["P"], out["P_error"] = mean_error(row[key])
        out["P_kind"] = "conservative" if conservative else "total"
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-particles", type=int, default=24000)
    parser.add_argument("--dt", type=float, default=0.04)
    parser.add_argument("--steps", type=int, default=1000, help="timed steps")
    parser.add_argument("--equilibration", type=int, default=250)
    parser.add_argument("--thermo-interval", type=int, default=100)
    parser.add_argument("--threads", type=int, default=2, help="threads, or MPI ranks")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--integrators", default="vv,shardlow")
    parser.add_argument("--lammps-parallel", default="omp,mpi", help="omp, mpi or both")
    parser.add_argument(
        "--omp-wait-policy",
        default="PASSIVE",
        help="OMP_WAIT_POLICY of both engines' OpenMP threads (mzdpd's default: PASSIVE)",
    )
    parser.add_argument(
        "--shardlow-omp",
        action="store_true",
        help="also run LAMMPS's shardlow with -sf omp (it has no OpenMP styles: one thread)",
    )
    parser.add_argument("--mpirun", default=None, help="default: on PATH, or beside lammps's venv")
    parser.add_argument("--lammps-single", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--parallel", default="omp", help=argparse.SUPPRESS)
    parser.add_argument("--integrator", default="vv", help=argparse.SUPPRESS)
    parser.add_argument("--log", default="log.lammps", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.lammps_single:
        lammps_single(args)
        return

    print(
        json.dumps({"benchmark": "gw_vs_lammps", "command": " ".join([sys.executable, *sys.argv])}),
        flush=True,
    )
    kinds = args.lammps_parallel.split(",")
    if args.mpirun is None:
        args.mpirun = find_mpirun()
    ratios: dict[str, list[float]] = {}
    for round_ in range(args.rounds):
        for integrator in args.integrators.split(","):
            conservative = integrator == "shardlow"
            load = os.getloadavg()[0]
            ours = summarized(run_ours(args, integrator), conservative)
            ours.update(round=round_, load_before=round(load, 2))
            print(json.dumps(ours), flush=True)
            theirs = []
            # dpd/fdt and fix shardlow have no OpenMP styles: with -sf omp they run on one thread
            skip = integrator == "shardlow" and not args.shardlow_omp
            for parallel in [k for k in kinds if not (skip and k == "omp")]:
                load = os.getloadavg()[0]
                row = summarized(run_lammps(args, integrator, parallel), conservative)
                row.update(round=round_, load_before=round(load, 2))
                print(json.dumps(row), flush=True)
                if "steps_per_s" in row:
                    theirs.append(row)
            if not theirs:
                continue
            best = max(theirs, key=lambda r: r["steps_per_s"])
            ratio = ours["steps_per_s"] / best["steps_per_s"]
            ratios.setdefault(integrator, []).append(ratio)
            print(
                json.dumps(
                    {
                        "round": round_,
                        "integrator": integrator,
                        "ours_steps_per_s": round(ours["steps_per_s"], 3),
                        "lammps_best": best["parallel"],
                        "lammps_steps_per_s": round(best["steps_per_s"], 3),
                        "ratio": round(ratio, 3),
                        "kT": [round(ours["kT"], 5), round(best["kT"], 5)],
                        "kT_error": [round(ours["kT_error"], 5), round(best["kT_error"], 5)],
                        "P": [round(ours["P"], 4), round(best["P"], 4)],
                        "P_error": [round(ours["P_error"], 4), round(best["P_error"], 4)],
                        "load_after": round(os.getloadavg()[0], 2),
                    }
                ),
                flush=True,
            )
    for integrator, values in ratios.items():
        print(
            json.dumps(
                {
                    "summary": "gw_vs_lammps",
                    "integrator": integrator,
                    "rounds": len(values),
                    "ratio_median": round(statistics.median(values), 3),
                    "ratio_min": round(min(values), 3),
                    "ratio_max": round(max(values), 3),
                    "ratios": [round(v, 3) for v in values],
                }
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
