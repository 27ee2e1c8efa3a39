"""Where a star model's time step breaks, and what the Δt rule picks (issue #16, item 4).

For a finished run folder (its ``md`` .. ``model`` stages; the ``dpd`` stage's settings), the
validation's engine sweep (:func:`mzdpd.validation.sweep.engine_sweep`) of the run's model, from
the run's CG start, against its one MD: for each integrator, Δt and CG seed the kinetic and
configurational temperatures, the pressure, the RDF error, D (the error the larger of time
blocks and particle subsets, Student-t, as the ``dpd`` stage states it) and the VACF error, each
with its stated error; then :func:`~mzdpd.validation.sweep.recommend_dt` per (integrator, seed),
per (integrator, Δt) the seeds' scatter against the rule's stated errors (scatter /
rms(error): 1 when the errors describe a second run, ± 1/√(2(n − 1))), and with ≥ 3 seeds the
rule on the seeds pooled (:func:`pooled_seed_rows`).

Rows are printed as JSON lines (``row`` = ``sweep``, ``choice``, ``seeds``) and a table.

Reproduce (the quick start's model; ~1 CPU-min per seed at 32 beads)::

    nice -n 19 mzdpd run configs/star_melt_small.toml --out /work/v3runs/qs --until model
    nice -n 10 env NUMBA_NUM_THREADS=1 python benchmarks/dt_limits.py \\
        configs/star_melt_small.toml --run-dir /work/v3runs/qs --seeds 1 2 3 \\
        --dt 0.02 0.04 0.08 0.16 0.32 0.64 --integrators shardlow vv
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from error_bars import _RunContext  # the benchmarks' shared run-folder view

#: (column, its error column) of the rows compared across seeds
COMPARED = (
    ("kT_mean", "kT_mean_err"),
    ("kT_configurational", "kT_configurational_err"),
    ("pressure", "pressure_err"),
    ("rdf_error", "rdf_error_err"),
    ("diffusion", "diffusion_err"),
    ("vacf_error", "vacf_error_err"),
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scene", type=Path, help="the run's scene file")
    parser.add_argument("--run-dir", type=Path, required=True)
    parser.add_argument("--dt", type=float, nargs="+", required=True, help="time steps, ps")
    parser.add_argument("--integrators", nargs="+", default=["shardlow"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--ps", type=float, default=None, help="ps per run (default the dpd's)")
    parser.add_argument("--out", type=Path, default=None, help="write the rows here (JSON)")
    args = parser.parse_args(argv)

    from mzdpd.analysis import multiple_tau_lags
    from mzdpd.config import load_scene
    from mzdpd.model import CGModel
    from mzdpd.pipeline.stages.common import (
        cg_start_state,
        load_rdf,
        md_dynamics,
        skipped_frames,
        state_point,
        subset_error,
    )
    from mzdpd.pipeline.stages.dpd import cg_settings
    from mzdpd.pipeline.stages.estimate import MODEL_FILE, RDF_FILE
    from mzdpd.validation.sweep import recommend_dt

    scene = load_scene(args.scene)
    context = _RunContext(scene, args.run_dir.resolve(), args.run_dir)
    model = CGModel.load(context.input("model") / MODEL_FILE)
    sp = state_point(context)
    dpd = cg_settings(context)
    obs = dpd.observables
    lags, _ = multiple_tau_lags(obs.correlation_lags, obs.correlation_linear_lags)
    md_lag_ps = float(lags[-1]) * obs.correlation_interval * dpd.dt
    md = md_dynamics(context, skipped_frames(context), max_lag_ps=md_lag_ps)
    target = load_rdf(context.input("rdf") / RDF_FILE)
    vacf = md["vacf"]
    reference_vacf = None
    if vacf is not None:
        reference_vacf = (
            np.asarray(vacf.lag_time),
            np.asarray(vacf.vacf),
            subset_error(vacf.subset_vacf, vacf.subset_size),
        )
    ps = args.ps or dpd.steps * dpd.dt
    print(
        json.dumps(
            {
                "row": "md",
                "D_MD": md["D"].value,
                "D_MD_error": md["D"].error,
                "fit_range_ps": list(md["D"].fit_range),
                "cg_ps": ps,
                "kT": sp["kT"],
            }
        ),
        flush=True,
    )
    rows = []
    for seed in args.seeds:
        sweep = _sweep(
            model,
            cg_start_state(context),
            sp,
            dpd,
            [(i, dt) for i in args.integrators for dt in args.dt],
            ps,
            seed,
            target,
            md,
            md_lag_ps,
            reference_vacf,
        )
        for row in sweep.rows:
            row = {"row": "sweep", "seed": seed, **row}
            rows.append(row)
            print(json.dumps(row, default=float), flush=True)
        for integrator in args.integrators:
            choice = recommend_dt(sweep.rows, integrator)
            print(json.dumps({"row": "choice", "seed": seed, **choice.as_dict()}), flush=True)
    seeds_rows = _seed_scatter(rows, args.integrators, args.dt)
    for row in seeds_rows:
        print(json.dumps(row), flush=True)
    if len(args.seeds) >= 3:
        pooled = pooled_seed_rows(rows)
        for integrator in args.integrators:
            choice = recommend_dt(pooled, integrator)
            print(json.dumps({"row": "choice_pooled_seeds", **choice.as_dict()}), flush=True)
    _table(rows, args.integrators, args.dt)
    if args.out is not None:
        args.out.write_text(json.dumps({"rows": rows, "seeds": seeds_rows}, default=float))
    print("reproduce: python benchmarks/dt_limits.py " + " ".join(argv or sys.argv[1:]))
    return 0


def _sweep(model, start, sp, dpd, variants, ps, seed, target, md, md_lag_ps, reference_vacf):
    from mzdpd.validation.sweep import engine_sweep

    return engine_sweep(
        model,
        start,
        sp["kT"],
        variants,
        ps,
        seed=seed,
        reference_rdf=(target["r"], target["g"][0, 0], target["g_error"][0, 0]),
        reference_diffusion=(md["D"].value, md["D"].error),
        reference_vacf=reference_vacf,
        equilibration_ps=dpd.equilibration_steps * dpd.dt,
        rdf_r_max=float(target["edges"][-1]),
        max_lag_ps=md_lag_ps,
        fit_range=tuple(md["D"].fit_range),
    )


def pooled_seed_rows(rows: list[dict]) -> list[dict]:
    """One row per (integrator, Δt) from the seeds' rows: each compared entry the seeds' mean,
    its error the larger of the seeds' standard error (Student-t) and the rms stated error/√n;
    unstable if any seed was."""
    from mzdpd.analysis import student_t_factor

    out = []
    keys = sorted({(r["integrator"], r["dt"]) for r in rows})
    for integrator, dt in keys:
        mine = [r for r in rows if r["integrator"] == integrator and r["dt"] == dt]
        row = {"integrator": integrator, "dt": dt, "status": "ok"}
        if any(r["status"] != "ok" for r in mine):
            out.append({**row, "status": "unstable"})
            continue
        n = len(mine)
        for key, err in (*COMPARED, ("kT_error", "kT_error_err")):
            x = np.array([r[key] for r in mine], dtype=float)
            e = np.array([r[err] for r in mine], dtype=float)
            if not np.all(np.isfinite(x)):
                continue
            seed_se = float(x.std(ddof=1) / math.sqrt(n)) * student_t_factor(n)
            stated = float(np.sqrt(np.mean(e**2)) / math.sqrt(n)) if np.all(np.isfinite(e)) else 0
            row[key], row[err] = float(x.mean()), max(seed_se, stated)
        out.append(row)
    return out


def _seed_scatter(rows, integrators, dts) -> list[dict]:
    """Per (integrator, Δt): each compared quantity's mean over the seeds, the seeds' standard
    deviation, the rms stated error and their ratio."""
    out = []
    for integrator in integrators:
        for dt in dts:
            mine = [
                r
                for r in rows
                if r["integrator"] == integrator and r["dt"] == dt and r["status"] == "ok"
            ]
            if len(mine) < 2:
                continue
            entry = {"row": "seeds", "integrator": integrator, "dt": dt, "n": len(mine)}
            for key, err in COMPARED:
                x = np.array([r[key] for r in mine], dtype=float)
                e = np.array([r[err] for r in mine], dtype=float)
                if not np.all(np.isfinite(x)):
                    continue
                sd = float(x.std(ddof=1))
                rms = float(np.sqrt(np.mean(e**2))) if np.all(np.isfinite(e)) else math.nan
                entry[key] = {
                    "mean": float(x.mean()),
                    "seed_sd": sd,
                    "rms_error": rms,
                    "scatter_over_error": sd / rms if rms > 0 else math.nan,
                }
            out.append(entry)
    return out


def _table(rows, integrators, dts) -> None:
    print(
        "integrator dt | status(seeds) | kT_kin | kT_conf | P | RDF err | D (1e-3 nm2/ps) | "
        "VACF err | us/step"
    )
    for integrator in integrators:
        for dt in dts:
            mine = [r for r in rows if r["integrator"] == integrator and r["dt"] == dt]
            ok = [r for r in mine if r["status"] == "ok"]
            cells = [f"{integrator} {dt:g}", f"{len(ok)}/{len(mine)} ok"]
            for key, err, scale in (
                ("kT_mean", "kT_mean_err", 1.0),
                ("kT_configurational", "kT_configurational_err", 1.0),
                ("pressure", "pressure_err", 1.0),
                ("rdf_error", "rdf_error_err", 1.0),
                ("diffusion", "diffusion_err", 1e3),
                ("vacf_error", "vacf_error_err", 1.0),
            ):
                x = np.array([r[key] for r in ok], dtype=float) * scale
                e = np.array([r[err] for r in ok], dtype=float) * scale
                if x.size == 0 or not np.all(np.isfinite(x)):
                    cells.append("-")
                    continue
                sd = f" sd {x.std(ddof=1):.3g}" if x.size > 1 else ""
                cells.append(f"{x.mean():.4g} ± {np.sqrt(np.mean(e**2)):.2g}{sd}")
            us = [1e6 * r["wall_s"] / r["steps"] for r in ok if r["steps"]]
            cells.append(f"{np.mean(us):.3g}" if us else "-")
            print(" | ".join(cells), flush=True)


if __name__ == "__main__":
    raise SystemExit(main())
