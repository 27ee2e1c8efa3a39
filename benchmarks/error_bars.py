"""Benchmark: do the MD's stated error bars cover an independent run? (issue 18, item 4)

Runs the ``md`` stage (MD with the on-the-fly mapping) of one scene for N seeds, each in its own
run folder, niced, one after another, and measures on each mapped trajectory what the
validation measures:

* D_MD, the Einstein D of the beads over the CG side's lags (``dpd.observables``:
  (correlation_lags − 1) × correlation_interval × dpd.dt), fit over 20–80 % of them; its error
  as the validation now states it (the larger of the time-block scatter with the Student-t
  factor and the particle-subset error, :func:`mzdpd.analysis.diffusion_time_blocks`) and, for
  comparison, the particle-subset error alone (what the validation stated before);
* P_MD from ``md_summary.json`` (blocking error, :func:`mzdpd.analysis.blocking_average`) and,
  for comparison, the 10-fixed-block error of :func:`mzdpd.analysis.block_average` on the same
  series (``md_thermo.h5``).

For each quantity and error it prints every run's value ± error, χ² = Σ (x_i − x̄_w)² / σ_i²
about the weighted mean (expected N − 1 when the errors describe the spread), and the largest
pairwise separation in combined errors |x_i − x_j| / √(σ_i² + σ_j²) (expected below ~2; 2.4
was seen for D with the subset errors). "covered" means χ²/(N − 1) < 2 and no pair beyond 2.5.

Independent runs: each seed gives other starting velocities, so the runs are independent
trajectories of the same state point (same-seed runs are, too: the OpenMM CPU MD is not
bit-reproducible from one process to the next).

Reproduce (3 seeds of star_melt_small with a 50 ps equilibration; ~3 min per seed on a loaded
2-core machine)::

    nice python benchmarks/error_bars.py configs/star_melt_small.toml --seeds 1 2 3 \\
        --equilibration-steps 10000 --out benchmarks/out/error_bars

Measured 2026-12-17 (5 seeds of star_melt_small, 50 ps equilibration, 200 ps NVE; loaded
2-core machine, ~3 min per seed):

* D_MD = 0.00373 ± 0.00034, 0.00308 ± 0.00057, 0.00299 ± 0.00070, 0.00362 ± 0.00023,
  0.00387 ± 0.00073 nm²/ps (3 time blocks of 63.9 ps; the fit over 8–32 ps): χ² = 1.89 for
  4 dof, worst pair 0.98 σ, covered. With the particle-subset errors (± 0.00015–0.00023):
  χ² = 20.2 for 4 dof, worst pair 3.8 σ, not covered.
* P_MD = 4.839 ± 0.019, 4.843 ± 0.021, 4.889 ± 0.022, 4.875 ± 0.022, 4.836 ± 0.022 kJ mol⁻¹
  nm⁻³ (blocking: the 1 ps samples are uncorrelated): χ² = 4.90 for 4 dof, worst pair 1.7 σ,
  covered (10 fixed blocks: χ² = 3.96).
* T_NVE = 119.85, 119.43, 119.63, 120.27, 119.59 K (± 0.15 each; nominal 120.27 K); the NVE
  start's E* has an error of 8–9 kJ/mol (≈ 0.4 K) from the 25 ps of equilibration it averages.

The scene is copied with the seed (and any step override) into each run folder; runs already
finished there are reused (the pipeline's stage cache), so a rerun only measures.

``--cg-seeds``: do the CG side's error bars cover an independent CG run? One MD (``--run-dir``,
the folder of a ``mzdpd run`` of the scene that has finished at least its ``model`` stage, e.g.
``mzdpd run configs/star_melt_small.toml --until model``, a few minutes; the quick start's
``runs/star_melt_small`` does), then one CG engine run of that run's model per seed (the ``dpd``
stage's settings, start and length; only the seed differs), each measured as the validate
stage measures the ``dpd`` stage's run (:func:`mzdpd.pipeline.stages.validate.measure_cg_run`):
D_CG (the larger of the time-block and particle-subset errors), P_CG conservative (10 fixed
blocks), the RDF error and the VACF error against the one MD, each with its stated error, and
χ²/dof of the seeds about their weighted mean. The RDF and VACF errors' stated errors hold the
MD reference's noise too, which all seeds share, so for them χ²/dof < 1 is expected.

Besides χ²/dof and the worst pair, the CG mode prints scatter / rms(error), the seeds' standard
deviation over the root-mean-square stated error: 1 when the errors describe the scatter,
± 1/√(2(N − 1)). (Errors estimated from few blocks scatter themselves, which raises the weighted
χ²: with ν-dof variance estimates E[χ²/dof] ≈ ν/(ν − 2), 1.7 for 6 blocks, less the Student-t
factor's 1.23; and with N = 16 seeds, 120 pairs, a worst pair beyond 2.5 σ is expected.)

Reproduce (5 CG seeds on a quick-start run; ~20 s per seed of 400 ps on a loaded 2-core
machine)::

    nice mzdpd run configs/star_melt_small.toml --out runs/star_melt_small --until model
    nice python benchmarks/error_bars.py configs/star_melt_small.toml \\
        --run-dir runs/star_melt_small --cg-seeds 1 2 3 4 5 --out benchmarks/out/cg_seeds

Measured 2026-12-17 (star_melt_small, one MD: D_MD = 0.00405 ± 0.00104 nm²/ps, 3 time blocks
of 61.5 ps; 16 CG seeds of 400 ps, 6 time blocks of 64 ps each; scatter / rms(error) ± 0.18):

* D_CG = 0.00365–0.00459 nm²/ps, weighted mean 0.00393: χ²/dof = 1.50 (15 dof), scatter /
  rms(error) = 1.15; with the particle-subset errors alone 2.35 and 1.34. Seeds 1–5 alone:
  χ²/dof 2.18, ratio 1.69 ± 0.35 (seed 2, 0.00459 ± 0.00027, is the outlier).
* P_CG conservative = 4.857–4.867 kJ mol⁻¹ nm⁻³: with 10 fixed blocks of 40 ps (before)
  χ²/dof = 2.53, ratio 1.48 (the pressure's autocorrelation is 0.2 at 10 ps, 0.09 at 20 ps);
  with the larger of that and the D time blocks' error (now) 1.77 and 1.17.
* RDF error = 0.053–0.080 ± 0.009–0.010: χ²/dof 0.62, ratio 0.79 (the stated error holds the
  MD reference's noise, which the seeds share).
* VACF error = 0.079–0.095: with the MD curve's error only (before, ± 0.004) χ²/dof 1.39,
  ratio 1.20; with the CG VACF's time-block error too (now, ± 0.005–0.006) 0.86 and 0.91.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import h5py
import numpy as np


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(value)


def _write_toml(data: dict, path: Path) -> None:
    """A TOML file of nested tables of scalars and lists (what a scene holds)."""
    lines: list[str] = []

    def table(prefix: str, d: dict) -> None:
        scalars = {k: v for k, v in d.items() if not isinstance(v, dict)}
        if prefix:
            lines.append(f"[{prefix}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in scalars.items())
        lines.append("")
        for k, v in d.items():
            if isinstance(v, dict):
                table(f"{prefix}.{k}" if prefix else k, v)

    table("", data)
    path.write_text("\n".join(lines))


def scene_copy(scene: Path, seed: int, folder: Path, overrides: dict[str, int]) -> Path:
    """The scene with ``scene.seed`` and the ``[md]`` overrides, written into ``folder``;
    relative file paths of the scene are made absolute."""
    data = tomllib.loads(scene.read_text())
    data["scene"]["seed"] = seed
    data.setdefault("md", {}).update(overrides)
    mapping = data.get("mapping", {})
    if "scheme" in mapping and mapping["scheme"].endswith(".json"):
        mapping["scheme"] = str((scene.parent / mapping["scheme"]).resolve())
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / "scene.toml"
    _write_toml(data, out)
    return out


def run_md_stage(scene: Path, run_dir: Path, threads: int) -> None:
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads), OPENMM_CPU_THREADS=str(threads))
    cmd = ["nice", "-n", "10", sys.executable, "-m", "mzdpd.cli", "run", str(scene)]
    cmd += ["--out", str(run_dir), "--until", "md", "--quiet"]
    subprocess.run(cmd, check=True, env=env)


def md_lag_ps(scene: Path) -> float:
    """The longest lag of the CG MSD the validation compares with (ps)."""
    from mzdpd.config import load_scene

    dpd = load_scene(scene).dpd
    obs = dpd.observables
    return (obs.correlation_lags - 1) * obs.correlation_interval * dpd.dt


def measure(run_dir: Path, max_lag_ps: float, skip_ps: float) -> dict:
    """D_MD and P_MD of one run folder, each with the new and the old error."""
    from mzdpd.analysis import (
        block_average,
        diffusion_coefficient,
        diffusion_time_blocks,
        msd_vacf_from_trajectory,
    )
    from mzdpd.io.h5md import read_h5md

    md = run_dir / "md"
    point = json.loads((md / "state_point.json").read_text())
    dt = point["cg_sample_dt"]
    cg = read_h5md(md / "cg.h5md", group="trajectory", frames=slice(math.ceil(skip_ps / dt), None))
    max_lag = max(4, min(cg.n_frames // 4, round(max_lag_ps / dt)))
    msd, _ = msd_vacf_from_trajectory(cg.position, None, dt, max_lag, box=cg.box[0])
    fit = diffusion_coefficient(msd)
    blocks = diffusion_time_blocks(cg.position, dt, fit.fit_range, box=cg.box[0])
    summary = json.loads((md / "md_summary.json").read_text())
    with h5py.File(md / "md_thermo.h5", "r") as f:
        p_series = f["pressure"][()]
    _, p_fixed = block_average(p_series)
    return {
        "run": str(run_dir),
        "D": fit.D,
        "D_error_new": max(blocks.error, fit.D_error)
        if math.isfinite(blocks.error)
        else fit.D_error,
        "D_error_subsets": fit.D_error,
        "D_blocks": blocks.D_blocks.tolist(),
        "D_block_ps": blocks.block_ps,
        "D_fit_range": list(fit.fit_range),
        "P": summary["pressure"]["mean"],
        "P_error_new": summary["pressure"]["error"],
        "P_error_fixed_blocks": p_fixed,
        "P_block_samples": summary["pressure"].get("block_samples"),
        "T": summary["temperature"]["mean"],
        "T_error": summary["temperature"]["error"],
        "nve_start": summary.get("nve_start", {}).get("energy"),
    }


def spread(values: np.ndarray, errors: np.ndarray) -> dict:
    """χ² about the weighted mean, its dof, and the largest pairwise separation in combined
    errors."""
    w = 1.0 / errors**2
    mean = float((w * values).sum() / w.sum())
    chi2 = float(((values - mean) ** 2 * w).sum())
    worst = max(
        abs(values[i] - values[j]) / math.hypot(errors[i], errors[j])
        for i in range(values.size)
        for j in range(i + 1, values.size)
    )
    dof = values.size - 1
    return {
        "weighted_mean": mean,
        "chi2": chi2,
        "dof": dof,
        "max_pair_sigma": float(worst),
        "covered": bool(chi2 / dof < 2.0 and worst < 2.5),
    }


class _RunContext:
    """The validate stage's view of a finished run folder: its scene, its stage folders as
    inputs and their manifests (what :mod:`mzdpd.pipeline.stages.common` reads)."""

    def __init__(self, scene, run_dir: Path, folder: Path) -> None:
        from mzdpd.pipeline.runner import read_manifest

        self.scene, self.run_dir, self.folder = scene, run_dir, folder
        self.inputs = {
            d.name: d for d in run_dir.iterdir() if d.is_dir() and read_manifest(d) is not None
        }
        self.manifests = {name: read_manifest(d) for name, d in self.inputs.items()}
        self.progress = False

    def input(self, *names: str) -> Path:
        for name in names:
            if name in self.inputs:
                return self.inputs[name]
        raise SystemExit(
            f"{self.run_dir}: has no finished {' or '.join(names)} stage; make it with "
            f"mzdpd run SCENE --out {self.run_dir} --until model"
        )

    def input_summary(self, name: str) -> dict:
        return self.manifests[name].get("summary", {})

    def log(self, message: str) -> None:
        print(message, file=sys.stderr, flush=True)


def cg_seed_runs(scene_path: Path, run_dir: Path, seeds: list[int], out: Path) -> list[dict]:
    """One CG run of ``run_dir``'s model per seed, measured against its one MD."""
    from mzdpd.analysis import multiple_tau_lags
    from mzdpd.config import load_scene
    from mzdpd.model import CGModel
    from mzdpd.pipeline.dpd_scene import run_cg
    from mzdpd.pipeline.stages.common import (
        cg_start_state,
        load_rdf,
        md_dynamics,
        skipped_frames,
        state_point,
    )
    from mzdpd.pipeline.stages.dpd import cg_settings
    from mzdpd.pipeline.stages.estimate import MODEL_FILE, RDF_FILE
    from mzdpd.pipeline.stages.validate import measure_cg_run

    scene = load_scene(scene_path)
    context = _RunContext(scene, run_dir.resolve(), out)
    model = CGModel.load(context.input("model") / MODEL_FILE)
    sp = state_point(context)
    dpd = cg_settings(context)
    obs = dpd.observables
    # the longest lag of the CG MSD (its multiple-tau grid), as the validate stage takes it
    lags, _ = multiple_tau_lags(obs.correlation_lags, obs.correlation_linear_lags)
    md_lag_ps = float(lags[-1]) * obs.correlation_interval * dpd.dt
    md = md_dynamics(context, skipped_frames(context), max_lag_ps=md_lag_ps)
    target = load_rdf(context.input("rdf") / RDF_FILE)
    p_md = sp.get("pressure") or {"mean": math.nan, "error": math.nan}
    print(
        json.dumps(
            {
                "row": "md",
                "run_dir": str(run_dir),
                "D_MD": md["D"].value,
                "D_MD_error": md["D"].error,
                "D_MD_error_method": md["D"].error_method,
                "P_MD": p_md["mean"],
                "P_MD_error": p_md["error"],
            }
        ),
        flush=True,
    )
    rows = []
    for seed in seeds:
        folder = out / f"cg_seed{seed}"
        if not (folder / "summary.json").is_file():
            run_cg(
                model,
                cg_start_state(context),
                folder,
                kT=sp["kT"],
                dpd=dpd,
                seed=seed,
                name=f"{scene.scene.name} (CG seed {seed})",
                provenance={"benchmark": "error_bars --cg-seeds", "seed": seed},
                progress=False,
                log=context.log,
            )
        m = measure_cg_run(folder, md, target, scene.estimate.cutoff, p_md)
        d = m["D_cg"]
        row = {
            "seed": seed,
            "D_CG": d["D"],
            "D_CG_error": d["error"],
            "D_CG_error_method": d.get("error_method"),
            "D_CG_subset_error": d.get("subset_error"),
            "D_CG_blocks": d.get("time_blocks", {}).get("D"),
            "P_CG_cons": m["p_cons"]["mean"],
            "P_CG_cons_error": m["p_cons"]["error"],
            "RDF_error": float(m["rdf"].value),
            "RDF_error_error": float(m["rdf"].error),
            "VACF_error": float(m["vacf"].value) if m["vacf"] is not None else math.nan,
            "VACF_error_error": float(m["vacf"].error) if m["vacf"] is not None else math.nan,
            "D_rel": float(m["D_rel"].value),
            "D_rel_error": float(m["D_rel"].error),
        }
        rows.append(row)
        print(json.dumps({"row": "cg_run", **row}), flush=True)
    return rows


def report_cg_seeds(rows: list[dict]) -> None:
    for name, label in (
        ("D_CG", "D_CG (nm^2/ps)"),
        ("D_CG_subset", "D_CG, particle-subset errors only"),
        ("P_CG_cons", "P_CG conservative (kJ/mol/nm^3)"),
        ("RDF_error", "RDF error"),
        ("VACF_error", "VACF error"),
    ):
        value_key = "D_CG" if name == "D_CG_subset" else name
        values = np.array([r[value_key] for r in rows], dtype=float)
        errors = np.array([r[f"{name}_error"] for r in rows], dtype=float)
        if not np.all(np.isfinite(values)) or not np.all(np.isfinite(errors) & (errors > 0)):
            print(f"{label}: not measured in every run")
            continue
        result = spread(values, errors)
        # the seeds' scatter against the typical stated error: 1 when the errors describe it,
        # within about 1/sqrt(2 (N - 1)) (the scatter is itself estimated from N runs)
        result["scatter_over_rms_error"] = float(
            values.std(ddof=1) / math.sqrt(float(np.mean(errors**2)))
        )
        result["scatter_over_rms_error_uncertainty"] = 1.0 / math.sqrt(2.0 * (values.size - 1))
        print(json.dumps({"row": "spread", "quantity": name, **result}), flush=True)
        text = ", ".join(f"{v:.4g} ± {e:.2g}" for v, e in zip(values, errors, strict=True))
        print(
            f"{label}: {text}; weighted mean {result['weighted_mean']:.4g}; chi2/dof = "
            f"{result['chi2'] / result['dof']:.2f} ({result['chi2']:.2f} for {result['dof']} "
            f"dof), worst pair {result['max_pair_sigma']:.2f} sigma, scatter / rms(error) = "
            f"{result['scatter_over_rms_error']:.2f} ± "
            f"{result['scatter_over_rms_error_uncertainty']:.2f}: "
            f"{'covered' if result['covered'] else 'NOT covered'}"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Run the md stage of a scene for several seeds and check whether the "
        "stated errors of D_MD and P_MD cover the spread between the runs."
    )
    parser.add_argument("scene", type=Path, help="scene TOML (e.g. configs/star_melt_small.toml)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/error_bars"))
    parser.add_argument("--equilibration-steps", type=int, help="override md.equilibration_steps")
    parser.add_argument("--production-steps", type=int, help="override md.production_steps")
    parser.add_argument("--threads", type=int, default=1, help="OpenMM and numba threads")
    parser.add_argument(
        "--measure-only", action="store_true", help="measure the run folders already in --out"
    )
    parser.add_argument(
        "--cg-seeds",
        type=int,
        nargs="*",
        help="CG mode: one CG engine run of --run-dir's model per seed (at least 3; default "
        "1 2 3 4 5 when given without values), against --run-dir's one MD",
    )
    parser.add_argument(
        "--run-dir",
        type=Path,
        help="CG mode: a mzdpd run folder of the scene with its md .. model stages finished "
        "(make one with: mzdpd run SCENE --out DIR --until model)",
    )
    args = parser.parse_args(argv)
    if args.cg_seeds is not None:
        seeds = args.cg_seeds or [1, 2, 3, 4, 5]
        if len(seeds) < 3:
            parser.error("--cg-seeds: give at least 3 seeds")
        if args.run_dir is None or not args.run_dir.is_dir():
            parser.error(
                "--cg-seeds needs --run-dir, a finished mzdpd run folder of the scene (make one "
                f"with: mzdpd run {args.scene} --out runs/{args.scene.stem} --until model)"
            )
        import numba

        numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
        rows = cg_seed_runs(args.scene, args.run_dir, seeds, args.out)
        report_cg_seeds(rows)
        cmd = " ".join(["python", "benchmarks/error_bars.py", *(argv or sys.argv[1:])])
        print(f"reproduce: nice {cmd}")
        return 0
    if len(args.seeds) < 2:
        parser.error("--seeds: give at least 2 seeds")
    overrides = {"threads": args.threads}
    if args.equilibration_steps is not None:
        overrides["equilibration_steps"] = args.equilibration_steps
    if args.production_steps is not None:
        overrides["production_steps"] = args.production_steps
    rows = []
    for seed in args.seeds:
        folder = args.out / f"seed{seed}"
        scene = scene_copy(args.scene, seed, folder, overrides)
        if not args.measure_only:
            run_md_stage(scene, folder / "run", args.threads)
        skip = tomllib.loads(scene.read_text()).get("estimate", {}).get("skip_ps", 0.0)
        row = measure(folder / "run", md_lag_ps(scene), skip)
        row["seed"] = seed
        rows.append(row)
        print(json.dumps({"row": "run", **row}), flush=True)
    for quantity, errors in (("D", ("new", "subsets")), ("P", ("new", "fixed_blocks"))):
        values = np.array([r[quantity] for r in rows])
        for which in errors:
            err = np.array([r[f"{quantity}_error_{which}"] for r in rows])
            text = ", ".join(f"{v:.5g} ± {e:.2g}" for v, e in zip(values, err, strict=True))
            result = spread(values, err)
            print(
                json.dumps({"row": "spread", "quantity": quantity, "error": which, **result}),
                flush=True,
            )
            print(
                f"{quantity}_MD ({which} errors): {text}; chi2 = {result['chi2']:.2f} for "
                f"{result['dof']} dof, worst pair {result['max_pair_sigma']:.2f} sigma: "
                f"{'covered' if result['covered'] else 'NOT covered'}"
            )
    cmd = " ".join(["python", "benchmarks/error_bars.py", *(argv or sys.argv[1:])])
    print(f"reproduce: nice {cmd}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
