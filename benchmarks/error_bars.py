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
    args = parser.parse_args(argv)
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
