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
step ∝ N^b from a log-log fit (1 is linear), the spread of the memory per particle, and the
**per-step overhead** at the smallest N (issue #16's target: below 5 μs at N = 32):

    overhead = t(N_small) − N_small · t(N_large) / N_large

the time per step beyond the per-particle (and, at the fluid's fixed density, per-pair) work
that large N shows (N_large ≥ 10³: the run of the cheapest time per particle-step). At fixed
density the work per step is proportional to N, so this is what a step costs beyond its
particles and pairs: the compiled call's share, loop set-up, thread scheduling. It is given
from wall time (``overhead_us_per_step``) and from CPU time (``cpu_overhead_us_per_step``,
robust on a shared machine with ``--threads 1``; with more threads the CPU time of large N
counts every thread). On a loaded machine the scatter of repeats exceeds a few μs: quote the
best of several repeats.

Reproduce:
    python benchmarks/engine_scaling.py                  # 32 … 10⁵, vv and shardlow
    python benchmarks/engine_scaling.py --million        # also 10⁶
    python benchmarks/engine_scaling.py --threads 1 --repeats 2 --particle-steps 2e6   # short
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
    parser.add_argument("--sizes", default="32,100,1000,10000,100000")
    parser.add_argument("--million", action="store_true", help="also N = 10⁶")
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
        sizes = [int(float(x)) for x in args.sizes.split(",")]
        if args.million and 1_000_000 not in sizes:
            sizes.append(1_000_000)
        for n in sizes:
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
                "cpu_us_per_step": min(r.get("cpu_us_per_step", math.nan) for r in runs),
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
            summary = {
                "summary": "engine_scaling",
                "integrator": integrator,
                "threads": rows[0]["threads"],
                "time_per_step_exponent": round(slope, 3),
                "bytes_per_particle_min": min(per),
                "bytes_per_particle_max": max(per),
            }
            small = min(rows, key=lambda r: r["n_particles"])
            large = [r for r in rows if r["n_particles"] >= 1000]
            for key, label in (("us_per_step", ""), ("cpu_us_per_step", "cpu_")):
                # the cheapest work per particle-step that N >= 10³ shows
                ref = min(large, key=lambda r: r[key] / r["n_particles"], default=None)
                if ref is None or not math.isfinite(ref[key]):
                    continue
                per_particle_us = ref[key] / ref["n_particles"]
                work = small["n_particles"] * per_particle_us
                summary.update(
                    {
                        f"{label}overhead_us_per_step": round(small[key] - work, 2),
                        f"{label}work_us_per_step": round(work, 2),
                        f"{label}per_particle_ns": round(per_particle_us * 1e3, 1),
                        f"{label}per_particle_from_n": ref["n_particles"],
                    }
                )
            summary["overhead_n"] = small["n_particles"]
            print(json.dumps(summary), flush=True)


if __name__ == "__main__":
    main()
