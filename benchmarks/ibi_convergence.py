"""Benchmark (issue 17): IBI error against wall time, the old stop rule against the new one.

The target: a melt of 64 Grest–Kremer stars (f = 6 arms of n = 4 beads, ρσ³ = 0.85, k_BT = ε),
simulated with OpenMM by mzdpd's own ``md`` stage and mapped to one bead per star on the fly,
then the ``rdf`` stage (the scene is configs/star_melt_small.toml with 64 stars, written to the
run folder; ``--run-dir`` reuses a folder, so the MD runs once). ``--target-run RUN`` takes
the target of an existing pipeline run instead (RUN/md/cg.h5md, RUN/md/state_point.json,
RUN/rdf/rdf.h5, read only; r_c from its rdf manifest unless ``--cutoff``). Both IBI runs start
from the same BI potential and the same mapped MD frame, r_c = ``--cutoff`` (6 σ = 6 nm for
the 64 stars):

* ``old``: the rule before issue 17: α = 0.2, fixed 400 ps runs (20000 steps of 0.02 ps),
  stalled when the error moved by less than the target noise over two iterations;
* ``new``: the ``[estimate.ibi]`` defaults of the pipeline (mzdpd.config.schema.IbiTable):
  α = 1 with per-bin damping where the update oscillates and up to 2 α where the residual
  keeps its sign, 7-bin Savitzky–Golay smoothing blended with the raw update by its signal to
  noise, 20000-step runs that double (to 2 x) when a step is within the noise of the
  difference, a budget of 20 x 22000 engine steps, stalled only after three longest runs.

The new rule is converged only when [0, r_c) and the first shell are both within 2 x their own
noise (``check_ranges``): the first shell is [0, ``--shell``) (3.5 σ for the 64 stars, the
issue's), or with ``--target-run`` the target g's first minimum (``first_shell_end``, the
driver's default). For each rule it prints (stderr), per iteration, the cumulative wall and
CPU time, the run length and, over the first shell and over [0, r_c), ε = ∫|g_CG − g_MD| dr /
∫ g_MD dr with its noise floor measured the same way (``error_in_range``), then one JSON line
per rule and one TARGET line per measure and one for both in the same iteration: ε, noise,
ratio, wall and CPU s up to the first iteration with ε <= 2 noise, PASS when that is within
100 s of wall time, and the command. The per-iteration g_k and U_k go to
``<run-dir>/ibi_<rule>.npz``.

Measured (issue 17; 1 thread, niced, warm numba cache, other jobs on the 2 cores):
``--rules new`` with no tuning flag, converged on both ranges with seeds 2026 / 7 / 11 at
iterations 9 / 8 / 10, first shell ε/noise 1.93 / 1.92 / 1.79, [0, r_c) 1.55 / 1.39 / 1.63
(the same figures on every rerun), after 39.0 / 39.6 / 47.9 s of CPU and 44.8 / 57.9 / 98.6 s
of wall at load 8–9: PASS; during the star_melt MD (load 9–11) the same runs took 133–174 s
of wall (FAIL on wall time, 42–52 s of CPU).
``old`` stalls after 3 iterations at 6–7 x the noise. The star_melt production run (100 stars
of 12 x 5 beads, 2000 ps of MD, r_c = 7.6 nm; ``--target-run`` on its run folder; first shell
[0, 6.38 nm) to the target's first minimum, g = 0.77 there after the peak of 1.73 at 4.4 nm),
``--rules new`` on the defaults: converged on both ranges at iteration 6 with seeds 2026 / 7,
first shell ε/noise 1.71 / 1.83, [0, r_c) 1.78 / 1.74, after 67.6 / 50.6 s of wall and 33.6 /
31.9 s of CPU at load 8–9: PASS (the pipeline's old IBI stalled there at 5 x its noise).

Reproduce:
    python benchmarks/ibi_convergence.py --run-dir /tmp/ibi_bench     # full (tens of minutes)
    python benchmarks/ibi_convergence.py --run-dir /tmp/ibi_bench --rules new --seed 7
    python benchmarks/ibi_convergence.py --target-run runs/star_melt --run-dir /tmp/ibi_sm \
        --rules new                                                     # an existing run
    python benchmarks/ibi_convergence.py --smoke                        # a 2-minute smoke run
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "configs" / "star_melt_small.toml"


def parse(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--run-dir",
        type=Path,
        default=None,
        help="folder the benchmark makes its own MD run in (and reuses on a rerun); default: a "
        "new temporary folder",
    )
    p.add_argument(
        "--target-run",
        type=Path,
        default=None,
        help="an existing pipeline run folder whose md/cg.h5md, md/state_point.json and "
        "rdf/rdf.h5 are the target (read only; no MD); outputs go to --run-dir",
    )
    p.add_argument("--stars", type=int, default=64)
    p.add_argument(
        "--cutoff",
        type=float,
        default=None,
        help="IBI cutoff r_c in nm (default 6 = 6 σ; with --target-run the scene's "
        "estimate.cutoff from its manifest, else required)",
    )
    p.add_argument(
        "--shell",
        type=float,
        default=None,
        help="end of the first shell in nm (default 3.5 = 3.5 σ for the 64-star target, the "
        "issue's; with --target-run the target g(r)'s first minimum, the driver's default)",
    )
    p.add_argument("--seed", type=int, default=2026, help="seed of the IBI's CG runs")
    p.add_argument("--md-steps", type=int, default=200000, help="MD production steps")
    p.add_argument("--md-equil", type=int, default=20000, help="MD equilibration steps")
    p.add_argument(
        "--steps",
        type=int,
        default=None,
        help="IBI production steps of the first run (default: [estimate.ibi] steps)",
    )
    p.add_argument("--max-iterations", type=int, default=None)
    p.add_argument("--rules", default="old,new")
    p.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help="longest IBI production run of the new rule (default: the driver's, 8 x --steps)",
    )
    p.add_argument(
        "--growth-sigmas",
        type=float,
        default=None,
        help="new rule: double the run when the step is within this many σ_diff",
    )
    p.add_argument(
        "--smooth-window",
        type=int,
        default=None,
        help="new rule: smoothing window in bins (default: [estimate.ibi] smooth_window)",
    )
    p.add_argument(
        "--plain-smoothing",
        action="store_true",
        help="new rule: the smoothed update everywhere (not blended by its signal to noise)",
    )
    p.add_argument(
        "--no-damping", action="store_true", help="new rule: no per-bin damping of oscillations"
    )
    p.add_argument("--smoke", action="store_true", help="tiny MD and IBI runs (a check only)")
    return p.parse_args(argv)


def scene_text(args: argparse.Namespace) -> str:
    text = SCENE.read_text()
    cg_cutoff = args.cutoff + 0.1  # the 64-star box edge is 12.3 nm: below its half
    for pattern, value in (
        (r"^name = .*$", 'name = "ibi_convergence"'),
        (r"^n_stars = .*$", f"n_stars = {args.stars}"),
        (r"^cg_cutoff = .*$", f"cg_cutoff = {cg_cutoff}"),
        (r"^cutoff = .*$", f"cutoff = {args.cutoff}"),
        (r"^production_steps = .*$", f"production_steps = {args.md_steps}"),
        (r"^equilibration_steps = 20000.*$", f"equilibration_steps = {args.md_equil}"),
        (r"^checkpoint_interval = .*$", f"checkpoint_interval = {max(args.md_steps // 4, 100)}"),
        (r"^atom_interval = .*$", f"atom_interval = {max(args.md_steps // 4, 100)}"),
    ):
        text, n = re.subn(pattern, value, text, count=1, flags=re.M)
        if n != 1:
            raise SystemExit(f"{SCENE}: no line matches {pattern!r}; update the benchmark")
    return text


def target(args: argparse.Namespace, run_dir: Path):
    from mzdpd.config import load_scene
    from mzdpd.dpd.initial_state import state_from_h5md
    from mzdpd.pipeline.runner import Pipeline
    from mzdpd.pipeline.stages.common import CG_TRAJECTORY, STATE_POINT, load_rdf

    run_dir.mkdir(parents=True, exist_ok=True)
    if args.target_run is not None:  # an existing run's MD and RDF, read only
        source = args.target_run
        print(f"target: the md and rdf artifacts of {source}", file=sys.stderr)
    else:
        source = run_dir / "run"
        path = run_dir / "ibi_convergence.toml"
        done = [source / "rdf" / "rdf.h5", source / "md" / STATE_POINT]
        if all(f.exists() for f in done) and path.read_text() == scene_text(args):
            # reuse the MD and RDF of this folder as they are: through the pipeline an edit to
            # any module in the md stage's import closure (the estimators among them) reruns MD
            print(f"reusing the md and rdf artifacts in {source}", file=sys.stderr)
        else:
            path.write_text(scene_text(args))
            scene = load_scene(path)
            Pipeline(scene, source, until="rdf").run(echo=lambda m: print(m, file=sys.stderr))
    rdf = load_rdf(source / "rdf" / "rdf.h5")
    sp = json.loads((source / "md" / STATE_POINT).read_text())
    start = state_from_h5md(source / "md" / CG_TRAJECTORY, group="trajectory", wrap=True)
    return rdf, sp, start


def scene_cutoff(run: Path) -> float:
    """estimate.cutoff of the scene a pipeline run folder was made from (the rdf stage's
    manifest records it in its key), for --target-run without --cutoff."""
    manifest = json.loads((run / "rdf" / "manifest.json").read_text())
    found = [manifest.get("key_record", {}).get("config", {}).get("estimate.cutoff")]
    found = [float(x) for x in found if x is not None]
    if not found:
        raise SystemExit(f"{run}/rdf/manifest.json: no estimate.cutoff; give --cutoff")
    return found[0]


TARGET_FACTOR = 2.0  # issue 17: ε <= 2 x noise floor ...
TARGET_WALL_S = 100.0  # ... within 100 s of IBI wall time on 2 cores


def measures(args) -> dict[str, tuple[float, float]]:
    """The ranges [r_lo, r_hi) nm the target is checked over (issue 17): the first shell and the
    cutoff range (``args.shell`` and ``args.cutoff``, resolved by :func:`main`)."""
    return {
        f"first shell [0, {args.shell:.3g} nm)": (0.0, args.shell),
        f"[0, r_c = {args.cutoff:g} nm)": (0.0, args.cutoff),
    }


def run_rule(rule: str, args, rdf, sp, start) -> dict:
    from mzdpd.config.schema import IbiTable
    from mzdpd.estimators import IterativeBoltzmannInversion
    from mzdpd.model import WeightFriction

    table = IbiTable()  # the pipeline's defaults of [estimate.ibi]
    steps = table.steps if args.steps is None else args.steps
    options = {
        "old": dict(
            alpha=0.2,
            stop_rule="target_noise",
            damp_oscillations=False,
            smooth_window=0,
            check_ranges=[],
        ),
        "new": dict(
            alpha=table.alpha,
            smooth_window=table.smooth_window if args.smooth_window is None else args.smooth_window,
            damp_oscillations=not args.no_damping,
            noise_weighted_smoothing=not args.plain_smoothing,
            max_production_steps=table.max_steps if args.max_steps is None else args.max_steps,
            max_total_steps=table.max_total_steps,
        ),
    }[rule]
    if rule == "new":  # the same first shell as the measure (the driver's default: its minimum)
        options["check_ranges"] = [(0.0, args.shell)]
    if rule == "new" and args.growth_sigmas is not None:
        options["growth_sigmas"] = args.growth_sigmas
    ibi = IterativeBoltzmannInversion(
        rdf["r"],
        rdf["g"][0, 0],
        rdf["g_error"][0, 0],
        sp["kT"],
        args.cutoff,
        bead_type=rdf["type_names"][0],
        mass=sp["bead_type_masses"][0],
        friction=WeightFriction(table.friction_parallel),
        max_iterations=table.max_iterations if args.max_iterations is None else args.max_iterations,
        dt=table.dt,
        equilibration_steps=table.equilibration_steps if args.steps is None else steps // 10,
        production_steps=steps,
        seed=args.seed,
        **options,
    )
    t0, c0 = time.perf_counter(), time.process_time()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = ibi.run(start)
    wall_total, cpu_total = time.perf_counter() - t0, time.process_time() - c0
    ranges = measures(args)
    rows, wall, cpu = [], 0.0, 0.0
    for it in result.iterations:
        wall += it.wall_s
        cpu += it.cpu_s
        row = {
            "iteration": it.index,
            "wall_s": round(wall, 2),
            "cpu_s": round(cpu, 2),
            "production_steps": it.production_steps,
            "error": round(it.error, 5),
            "noise": round(it.error_noise, 5),
        }
        for name, (lo, hi) in ranges.items():
            e = ibi.error_in_range(it.rdf_g, it.rdf_error, lo, hi)
            row[name] = {"error": round(e.error, 5), "noise": round(e.noise, 5),
                         "ratio": round(e.ratio, 3)}  # fmt: skip
        rows.append(row)
        print(f"{rule:>4} {json.dumps(row, ensure_ascii=False)}", file=sys.stderr)
    np.savez(
        args.run_dir_used / f"ibi_{rule}.npz",
        r=ibi.r,
        g_target=ibi.g_target,
        g_target_error=ibi.pairs[0].g_target_error,
        rdf_g=np.stack([it.rdf_g for it in result.iterations]),
        rdf_error=np.stack([it.rdf_error for it in result.iterations]),
        potential=np.stack([it.potential for it in result.iterations]),
        grid=ibi.grid,
    )
    best = result.best
    return {
        "rule": rule,
        "status": result.status,
        "iterations": len(result.iterations),
        "wall_s": round(wall_total, 2),
        "cpu_s": round(cpu_total, 2),
        "best_iteration": result.best_index,
        "best_error": best.error,
        "noise": best.error_noise,
        "warnings": [str(w.message) for w in caught],
        "trace": rows,
    }


def target_check(summary: dict, args, command: str) -> list[str]:
    """One line per measure, and one for both in the same iteration: the first iteration with
    ε <= 2 noise (else the one of smallest ε/noise) with its ε, noise, ratio and the cumulative
    IBI wall and CPU seconds up to it; PASS when it is reached within TARGET_WALL_S of wall
    time, and the same verdict on CPU seconds (what a run alone on an idle core would take)."""
    lines = []
    names = list(measures(args))
    trace = summary["trace"]
    for name in [*names, None]:  # each measure, then both in the same iteration
        group = names if name is None else [name]

        def worst(r, group=group):
            return max(r[n]["ratio"] for n in group)

        hit = [r for r in trace if worst(r) <= TARGET_FACTOR]
        row = hit[0] if hit else min(trace, key=worst)
        ok = bool(hit) and row["wall_s"] <= TARGET_WALL_S
        ok_cpu = bool(hit) and row["cpu_s"] <= TARGET_WALL_S  # the time alone on a core
        figures = "; ".join(
            f"ε = {row[n]['error']:.4f}, noise = {row[n]['noise']:.4f}, "
            f"ε/noise = {row[n]['ratio']:.2f}"
            for n in group
        )
        lines.append(
            f"TARGET {summary['rule']} {name or 'both ranges'}: {figures} (<= "
            f"{TARGET_FACTOR:g}), iteration {row['iteration']}, wall {row['wall_s']:.1f} s, CPU "
            f"{row['cpu_s']:.1f} s (<= {TARGET_WALL_S:g} s wall): {'PASS' if ok else 'FAIL'} "
            f"(on CPU s: {'PASS' if ok_cpu else 'FAIL'}); "
            f"stop {summary['status']} after {summary['iterations']} iterations "
            f"({summary['wall_s']:.1f} s wall, {summary['cpu_s']:.1f} s CPU in all); load "
            f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; reproduce: {command}"
        )
    return lines


def main(argv=None) -> int:
    args = parse(argv)
    if args.smoke:
        args.md_steps, args.md_equil, args.steps, args.max_iterations = 4000, 2000, 500, 3
    run_dir = args.run_dir or Path(tempfile.mkdtemp(prefix="ibi_convergence_"))
    args.run_dir_used = run_dir
    if args.cutoff is None:
        args.cutoff = 6.0 if args.target_run is None else scene_cutoff(args.target_run)
    if args.shell is None and args.target_run is None:
        args.shell = 3.5  # the first shell of the 64-star melt, [0, 3.5 σ]
    rdf, sp, start = target(args, run_dir)
    if args.shell is None:  # the target's first minimum (the driver's default first shell)
        from mzdpd.estimators.ibi.stopping import first_shell_end

        args.shell = first_shell_end(rdf["r"], rdf["g"][0, 0], args.cutoff) or args.cutoff
        print(f"first shell: [0, {args.shell:.3g} nm), to the target's first minimum",
              file=sys.stderr)  # fmt: skip
    command = " ".join(
        ["NUMBA_NUM_THREADS=1 OPENMM_CPU_THREADS=1 python benchmarks/ibi_convergence.py"]
        + [a for a in (argv if argv is not None else sys.argv[1:])]
        + ([] if args.run_dir else ["--run-dir", str(run_dir)])
    )
    summaries = []
    for rule in args.rules.split(","):
        summaries.append(run_rule(rule.strip(), args, rdf, sp, start))
        print(json.dumps(summaries[-1], ensure_ascii=False))
    for summary in summaries:
        for line in target_check(summary, args, command):
            print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
