"""Scaling of the built-in DPD engine from 32 to 10⁶ particles (issues #6, #16).

The Groot–Warren fluid (ρ = 3, a = 25, γ = 4.5, k_BT = 1, r_c = 1, m = 1) at Δt = 0.04 on 2
threads, with velocity Verlet (``vv``) and Shardlow splitting, for N = 32, 100, 10³, 10⁴ by
default. The time per step at small N is the engine's per-step overhead; at large N the pair
work. The machine may be shared: each point is the best (fastest) of ``--repeats`` runs.
Each N runs in a fresh process
(``benchmarks/dpd_fluid.py --single``), so its peak resident memory is its own. A run with a
small N gives the baseline memory of the interpreter, numba and the compiled kernels; the
memory per particle is (peak − baseline) / N.

Prints one JSON row per integrator and N (μs per step, particle-steps per second, peak
memory, memory per particle, ⟨k_BT⟩) and a summary per integrator: the exponent b of time per
step ∝ N^b from a log-log fit (1 is linear) and the spread of the memory per particle.

Reproduce:
    python benchmarks/engine_scaling.py                  # 32 … 10⁴, vv and shardlow
    python benchmarks/engine_scaling.py --sizes 10000,100000,1000000 --integrators shardlow
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

FLUID = Path(__file__).resolve().parent / "dpd_fluid.py"


def run_one(
    n: int, steps: int, equilibration: int, threads: int, dt: float, integrator: str = "shardlow"
) -> dict:
    cmd = [
        sys.executable,
        str(FLUID),
        "--single",
        "--integrator",
        integrator,
        "--dt",
        str(dt),
        "--n-particles",
        str(n),
        "--steps",
        str(steps),
        "--equilibration",
        str(equilibration),
        "--threads",
        str(threads),
    ]
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(f"N = {n}: the engine run failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="32,100,1000,10000")
    parser.add_argument("--integrators", default="vv,shardlow")
    parser.add_argument("--repeats", type=int, default=3, help="best of this many runs")
    parser.add_argument("--baseline-size", type=int, default=1500)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--dt", type=float, default=0.04)
    parser.add_argument(
        "--particle-steps",
        type=float,
        default=5e6,
        help="timed particle-steps per size (steps = this / N, at least 20)",
    )
    args = parser.parse_args()
    print(
        json.dumps(
            {"benchmark": "engine_scaling", "command": " ".join([sys.executable, *sys.argv])}
        ),
        flush=True,
    )
    base = run_one(args.baseline_size, 20, 5, args.threads, args.dt)
    baseline_mb = base["peak_rss_mb"]
    for integrator in args.integrators.split(","):
        rows = []
        for n in (int(float(x)) for x in args.sizes.split(",")):
            steps = max(20, round(args.particle_steps / n))
            runs = [
                run_one(n, steps, max(5, steps // 5), args.threads, args.dt, integrator)
                for _ in range(args.repeats)
            ]
            row = max(runs, key=lambda r: r["steps_per_s"])
            per_particle = (row["peak_rss_mb"] - baseline_mb) * 1024.0**2 / n
            out = {
                "integrator": integrator,
                "n_particles": n,
                "steps": steps,
                "threads": row["threads"],
                "repeats": args.repeats,
                "us_per_step": round(1e6 / row["steps_per_s"], 2),
                "particle_steps_per_s": row["particle_steps_per_s"],
                "us_per_step_all": [round(1e6 / r["steps_per_s"], 2) for r in runs],
                "peak_rss_mb": row["peak_rss_mb"],
                "baseline_rss_mb": baseline_mb,
                "bytes_per_particle": round(per_particle),
                "kT_kinetic": row["T_kin"],
                "startup_s": row["startup_s"],
            }
            rows.append(out)
            print(json.dumps(out), flush=True)
        if len(rows) >= 2:
            xs = [math.log(r["n_particles"]) for r in rows]
            ys = [math.log(r["us_per_step"]) for r in rows]
            mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
            slope = sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sum(
                (x - mx) ** 2 for x in xs
            )
            per = [r["bytes_per_particle"] for r in rows]
            print(
                json.dumps(
                    {
                        "summary": "engine_scaling",
                        "integrator": integrator,
                        "time_per_step_exponent": round(slope, 3),
                        "bytes_per_particle_min": min(per),
                        "bytes_per_particle_max": max(per),
                    }
                ),
                flush=True,
            )


if __name__ == "__main__":
    main()
