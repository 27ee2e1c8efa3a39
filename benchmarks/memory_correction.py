"""The memory model on three MD seeds: Markovian limit, first-principles memory and the
iteratively corrected memory (issue 15; docs/design.md §11.6).

Two scenes:

* the quick start, ``configs/star_melt_small.toml`` (default ``--scene``), turned into the memory
  route: ``md.cg_interval = 2``, ``potential = "fm"``, ``method = "memory"``,
  ``fit_max_lag_ps = 0.15``; 200 ps of MD, too short for a 5 % D statement;
* ``configs/star_melt_small_long.toml``, the same scene with 2 ns of MD and 2 ns CG runs, which
  has those settings already (``--scene configs/star_melt_small_long.toml``).

For each seed (``scene.seed``) it runs, in ``--out``, (cached stages are reused):

* with ``--validate``, the whole pipeline in ``seedN/``: the validation's memory model (first
  principles) and its Markovian limit (the Green–Kubo friction), both CG runs of ``dpd.steps``,
  same seed, Δt and start, against the same MD (``validate/validation.json``,
  ``metrics.memory``);
* with ``--iterations k > 0``, the iterative correction in ``seedN_correction/`` (the MD and
  estimator stages hard-linked from ``seedN/``, so not rerun): ``[estimate.memory_correction]
  iterations = k``, ``ps = --correction-ps`` (``mzdpd run --until model``), whose record
  ``model/memory_correction.json`` has the Markovian limit (``baseline``), iteration 0 (first
  principles) and every iteration, each a CG run of ``--correction-ps``.

It prints per seed and as a mean over seeds:

* D_MD ± σ (time blocks or particle subsets, the larger, as the validation): where σ/D_MD
  exceeds 0.05/2 the MD is too short to show a 5 % agreement; beside it the same error from
  every 64-ps block of the MD (not 8 of them) as a check of the error itself;
* D_CG/D_MD − 1 ± σ of the first-principles memory and of the Markovian limit (``--validate``)
  and of the corrected memory (``--iterations``);
* the VACF error over the whole decay (ε_C of :func:`mzdpd.validation.metrics.vacf_error` up to
  ``--vacf-t-max`` ps, 2 ps = 12 τ_v) against twice the MD's own noise (the noise floor of ε_C
  from the MD VACF's time-block errors alone, 8 blocks), and the validation's ε_C (the initial
  decay, to C/C(0) = 0.05);
* the RDF error (with its noise floor) and the pressure error of both models;
* the cost: MD CPU-s and wall-s, the CG frames' disk use, every stage's wall time.

Reproduce (the long scene; each seed's MD takes ~20 wall-min at nice 19 on two loaded cores):
    nice -n 19 env NUMBA_NUM_THREADS=1 OPENMM_CPU_THREADS=1 \\
        python benchmarks/memory_correction.py --scene configs/star_melt_small_long.toml \\
        --seeds 1 2 3 --validate --iterations 8 --correction-ps 1000 --out runs/memory_long \\
        --json runs/memory_long/table.json
the quick start (1–2 minutes of MD per seed):
    nice -n 10 env NUMBA_NUM_THREADS=1 OPENMM_CPU_THREADS=1 \\
        python benchmarks/memory_correction.py --seeds 1 2 3 --iterations 12 \\
        --out runs/memory_correction
``--run-dir RUN ...`` reads runs made otherwise (``RUN`` the ``seedN`` folder; a
``RUN_correction`` beside it is read too).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "configs" / "star_melt_small.toml"
#: the stages a correction folder takes from its seed's folder instead of rerunning them
SHARED_STAGES = ("md", "rdf", "bi", "fm", "friction")
#: the memory route's settings (docs/design.md §11.4): (pattern, replacement, setting it makes)
MEMORY_ROUTE = [
    (r"(?m)^cg_interval = 10 ", "cg_interval = 2  "),
    (r"(?m)^threads = 0 ", "threads = 1 "),
    (r'(?m)^potential = "best" ', 'potential = "fm"   '),
    (r'(?m)^method = "green_kubo"', 'method = "memory"\nfit_max_lag_ps = 0.15'),
]


def scene_text(scene: Path, seed: int, iterations: int = 0, correction_ps: float = 200.0) -> str:
    """``scene`` with ``scene.seed``, the memory route (where the scene has not got it yet) and,
    for ``iterations`` > 0, the ``[estimate.memory_correction]`` table."""
    text = scene.read_text()
    text, n = re.subn(r"(?m)^seed = \d+", f"seed = {seed}", text)
    if n != 1:
        raise SystemExit(f"{scene}: no unique 'seed = ' line")
    for pattern, new in MEMORY_ROUTE:
        text = re.sub(pattern, new, text)
    data = tomllib.loads(text)
    fr = data["estimate"]["friction"]
    if data["md"].get("cg_interval") != 2 or fr.get("method") != "memory":
        raise SystemExit(f"{scene}: could not set md.cg_interval = 2 and the memory route")
    if iterations:
        text += (
            f"\n[estimate.memory_correction]\niterations = {iterations}\nps = {correction_ps:g}\n"
        )
    return text


def mzdpd(*args: str) -> None:
    """The CLI in a child process (its numba threads and caches as the environment says)."""
    cmd = [str(Path(sys.executable).with_name("mzdpd")), *args, "--quiet"]
    if subprocess.run(cmd, check=False).returncode != 0:
        raise SystemExit(f"failed: {' '.join(cmd)}")


def make_runs(
    seeds: list[int],
    out: Path,
    scene: Path,
    iterations: int,
    correction_ps: float,
    validate: bool,
) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    runs = []
    for seed in seeds:
        run = out / f"seed{seed}"
        toml = out / f"seed{seed}.toml"
        toml.write_text(scene_text(scene, seed))
        mzdpd("run", str(toml), "--out", str(run), *(() if validate else ("--until", "friction")))
        if iterations:
            corr = out / f"seed{seed}_correction"
            corr.mkdir(exist_ok=True)
            for stage in SHARED_STAGES:
                if (run / stage).is_dir() and not (corr / stage).exists():
                    shutil.copytree(run / stage, corr / stage, copy_function=os.link)
            ctoml = out / f"seed{seed}_correction.toml"
            ctoml.write_text(scene_text(scene, seed, iterations, correction_ps))
            mzdpd("run", str(ctoml), "--out", str(corr), "--until", "model")
        runs.append(run)
    return runs


# ---- measurements ------------------------------------------------------------------------


def _rel(d: dict) -> dict:
    return {"value": d["value"], "error": d["error"]}


def md_checks(run: Path, vacf_t_max: float, n_blocks: int = 8) -> dict:
    """From the MD's CG trajectory: D_MD's error from every block of twice the fit's largest
    lag (beside the validation's 8 blocks), and the MD VACF (to ``vacf_t_max``) with its
    time-block error (``n_blocks`` blocks)."""
    from mzdpd.analysis import diffusion_time_blocks, msd_vacf_from_trajectory
    from mzdpd.io.h5md import read_h5md

    val = json.loads((run / "validate" / "validation.json").read_text())["metrics"]
    sp = json.loads((run / "md" / "state_point.json").read_text())
    dt = float(sp["cg_sample_dt"])
    cg = read_h5md(run / "md" / "cg.h5md", group="trajectory")
    fit_range = tuple(val["diffusion_md"].get("fit_range") or (8.0, 32.0))
    every = diffusion_time_blocks(
        cg.position, dt, fit_range, box=cg.box[0], max_blocks=10**6, block_factor=2.0
    )
    lags = round(vacf_t_max / dt)
    _, vacf = msd_vacf_from_trajectory(cg.position, cg.velocity, dt, lags, box=cg.box[0])
    size = cg.n_frames // n_blocks
    blocks = []
    for b in range(n_blocks):
        part = slice(b * size, (b + 1) * size)
        _, v = msd_vacf_from_trajectory(cg.position[part], cg.velocity[part], dt, lags)
        blocks.append(np.asarray(v.vacf).reshape(-1, lags + 1)[0])
    c = np.asarray(vacf.vacf).reshape(-1, lags + 1)[0]
    c_err = np.std(blocks, axis=0, ddof=1) / math.sqrt(n_blocks)
    return {
        "D_blocks_all": {
            "n_blocks": int(every.n_blocks),
            "block_ps": float(every.block_ps),
            "error": float(every.error),
        },
        "vacf": (np.asarray(vacf.lag_time), c, c_err),
        "n_frames": int(cg.n_frames),
    }


def whole_decay_vacf(md_vacf, folder: Path, t_max: float) -> dict:
    """ε_C of the CG run in ``folder`` (its observables.h5) against the MD VACF up to
    ``t_max``, and the floor from the MD's own block noise (CG curve taken as exact)."""
    import h5py

    from mzdpd.validation.metrics import vacf_error

    t, c_md, c_md_err = md_vacf
    with h5py.File(folder / "observables.h5", "r") as f:
        t_cg = f["vacf/lag_time"][()]
        c_cg = np.asarray(f["vacf/vacf"][()]).reshape(-1, t_cg.size)[0]
    both = vacf_error(t, c_cg, c_md, t_max, t_cg=t_cg, c_md_err=c_md_err)
    return {"value": both.value, "error": both.error, "md_noise_floor": both.noise_floor}


def stage_seconds(run: Path) -> dict[str, float]:
    """The last wall time of each stage in the run's log."""
    out: dict[str, float] = {}
    log = run / "mzdpd.log"
    if log.is_file():
        for m in re.finditer(r"\[(\w+)\] finished in ([\d.]+) s", log.read_text()):
            out[m.group(1)] = float(m.group(2))
    return out


def validation_row(run: Path, vacf_t_max: float) -> dict:
    val = json.loads((run / "validate" / "validation.json").read_text())["metrics"]
    summary = json.loads((run / "md" / "md_summary.json").read_text())
    d_md = val["diffusion_md"]
    checks = md_checks(run, vacf_t_max)
    mem = val["memory"]
    row = {
        "run": str(run),
        "D_MD": d_md["value"],
        "D_MD_error": d_md["error"],
        "D_MD_error_method": d_md.get("error_method"),
        "D_MD_rel_error": d_md["error"] / d_md["value"],
        "D_MD_rel_error_all_blocks": checks["D_blocks_all"]["error"] / d_md["value"],
        "D_MD_all_blocks": checks["D_blocks_all"],
        "P_MD": val["pressure_md"],
        "md_cpu_s": summary.get("production_cpu_seconds"),
        "md_wall_s": summary.get("production_wall_seconds"),
        "md_ps": summary.get("production_steps", 0) * summary.get("dt_ps", 0.0),
        "cg_h5md_GB": (run / "md" / "cg.h5md").stat().st_size / 1e9,
        "stage_s": stage_seconds(run),
        "n_modes": mem.get("n_modes"),
        "relaxation_times_ps": mem.get("relaxation_times_ps"),
    }
    folders = {"first_principles": run / "dpd", "markovian": run / "validate" / "markovian"}
    for name, key in (("first_principles", "memory"), ("markovian", "markovian")):
        h = mem[key]
        row[name] = {
            # signed: the validation's diffusion_rel_error is |D_CG/D_MD - 1|
            "D_rel_error": h["diffusion_cg"]["value"] / d_md["value"] - 1.0,
            "D_rel_error_err": h["diffusion_rel_error"]["error"],
            "D_CG": _rel(h["diffusion_cg"]),
            "vacf_error": h["vacf_error"]["value"] if h.get("vacf_error") else math.nan,
            "vacf_whole": whole_decay_vacf(checks["vacf"], folders[name], vacf_t_max),
            "rdf_error": h["rdf_error"]["value"],
            "rdf_error_err": h["rdf_error"]["error"],
            "pressure_rel_error": (h.get("pressure_rel_error") or {}).get("value", math.nan),
        }
    row["rdf_noise_floor"] = val.get("rdf_noise_floor")
    row["vacf_noise_floor_validation"] = val.get("vacf_noise_floor")
    return row


def correction_row(run: Path) -> dict:
    record = json.loads((run / "model" / "memory_correction.json").read_text())
    its = record["iterations"]
    chosen = its[record["chosen_iteration"]]
    d_md = record["diffusion_md"]
    out = {
        "run": str(run),
        "D_MD": d_md["value"],
        "D_MD_rel_error": d_md["error"] / d_md["value"],
        "status": record["status"],
        "chosen_iteration": record["chosen_iteration"],
        "iterations_run": len(its) - 1,
        "friction_ratio": chosen["friction_ratio"],
        "model_s": stage_seconds(run).get("model"),
    }
    for name, row in (
        ("markovian", record["baseline"]),
        ("first_principles", its[0]),
        ("corrected", chosen),
    ):
        out[name] = {
            "D_rel_error": row["diffusion_rel_error"],
            "D_rel_error_err": row["diffusion_rel_error_err"],
            "vacf_error": row["vacf_error"],
        }
    out["history"] = [
        (
            row["iteration"],
            row["diffusion_rel_error"],
            row["diffusion_rel_error_err"],
            row["vacf_error"],
            row["friction_ratio"],
        )
        for row in its
    ]
    return out


# ---- tables --------------------------------------------------------------------------------


def _mean_abs(vals: list[float], errs: list[float]) -> str:
    n = len(vals)
    return f"{sum(abs(v) for v in vals) / n:.3f} ± {math.sqrt(sum(e * e for e in errs)) / n:.3f}"


def validation_table(rows: list[dict]) -> str:
    lines = [
        "| seed | D_MD (nm²/ps) ± σ (σ/D) [all blocks] | model | D_CG/D_MD − 1 ± σ | "
        "VACF ε, whole decay (≤ 2 × MD noise?) | VACF ε, initial decay | RDF ε (floor) | "
        "P rel. error |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        for name in ("first_principles", "markovian"):
            m = r[name]
            w = m["vacf_whole"]
            ok = "yes" if w["value"] <= 2 * w["md_noise_floor"] else "no"
            lines.append(
                f"| {Path(r['run']).name} | {r['D_MD']:.4g} ± {r['D_MD_error']:.2g} "
                f"({r['D_MD_rel_error']:.3f}) [{r['D_MD_rel_error_all_blocks']:.3f}] | {name} | "
                f"{m['D_rel_error']:+.3f} ± {m['D_rel_error_err']:.3f} | {w['value']:.3f} "
                f"(2 × {w['md_noise_floor']:.3f}: {ok}) | {m['vacf_error']:.3f} | "
                f"{m['rdf_error']:.3f} ({r['rdf_noise_floor']:.3f}) | "
                f"{m['pressure_rel_error']:+.3f} |"
            )
    for name in ("first_principles", "markovian"):
        lines.append(
            f"| mean of {len(rows)} | | {name} | mean abs "
            f"{_mean_abs([r[name]['D_rel_error'] for r in rows], [r[name]['D_rel_error_err'] for r in rows])}"  # noqa: E501
            f" | {np.mean([r[name]['vacf_whole']['value'] for r in rows]):.3f} | "
            f"{np.mean([r[name]['vacf_error'] for r in rows]):.3f} | "
            f"{np.mean([r[name]['rdf_error'] for r in rows]):.3f} | |"
        )
    signed = [r["first_principles"]["D_rel_error"] for r in rows]
    errs = [r["first_principles"]["D_rel_error_err"] for r in rows]
    lines.append(
        f"\nfirst principles, signed mean D_CG/D_MD − 1 = {np.mean(signed):+.3f} ± "
        f"{math.sqrt(sum(e * e for e in errs)) / len(rows):.3f} (propagated), scatter over seeds "
        f"{np.std(signed, ddof=1) / math.sqrt(len(rows)) if len(rows) > 1 else math.nan:.3f}"
    )
    return "\n".join(lines)


def correction_table(rows: list[dict]) -> str:
    lines = [
        "| seed run | model | D_CG/D_MD − 1 | VACF error | D_MD (nm²/ps) | σ(D_MD)/D_MD |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        for name in ("markovian", "first_principles", "corrected"):
            m = r[name]
            label = name
            if name == "corrected":
                label = f"corrected (iteration {r['chosen_iteration']})"
            lines.append(
                f"| {Path(r['run']).name} | {label} | {m['D_rel_error']:+.3f} ± "
                f"{m['D_rel_error_err']:.3f} | {m['vacf_error']:.3f} | {r['D_MD']:.4g} | "
                f"{r['D_MD_rel_error']:.3f} |"
            )
    for name in ("markovian", "first_principles", "corrected"):
        vals = [r[name]["D_rel_error"] for r in rows]
        errs = [r[name]["D_rel_error_err"] for r in rows]
        vac = [r[name]["vacf_error"] for r in rows]
        lines.append(
            f"| mean of {len(rows)} | {name} | mean abs {_mean_abs(vals, errs)} | "
            f"{sum(vac) / len(rows):.3f} | | |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run-dir", type=Path, nargs="*", default=[])
    parser.add_argument("--seeds", type=int, nargs="*", default=[])
    parser.add_argument("--scene", type=Path, default=SCENE)
    parser.add_argument("--out", type=Path, default=Path("runs/memory_correction"))
    parser.add_argument("--validate", action="store_true", help="run and read the validation")
    parser.add_argument("--iterations", type=int, default=4)
    parser.add_argument("--correction-ps", type=float, default=200.0)
    parser.add_argument("--vacf-t-max", type=float, default=2.0, help="ps, the whole decay")
    parser.add_argument("--json", type=Path, default=None, help="write the rows here")
    args = parser.parse_args()
    runs = list(args.run_dir)
    if args.seeds:
        runs += make_runs(
            args.seeds, args.out, args.scene, args.iterations, args.correction_ps, args.validate
        )
    if not runs:
        raise SystemExit("give --run-dir RUN ... or --seeds 1 2 3")
    out: dict[str, list[dict]] = {"validation": [], "correction": []}
    for run in runs:
        if (run / "validate" / "validation.json").is_file():
            out["validation"].append(validation_row(run, args.vacf_t_max))
        for corr in (run.with_name(run.name + "_correction"), run):
            if (corr / "model" / "memory_correction.json").is_file():
                out["correction"].append(correction_row(corr))
                break
    if out["validation"]:
        for r in out["validation"]:
            print(
                f"{r['run']}: {r['md_ps']:.0f} ps of MD, {r['md_cpu_s']:.0f} CPU-s "
                f"({r['md_wall_s']:.0f} wall-s), cg.h5md {r['cg_h5md_GB']:.2f} GB; D_MD error "
                f"{r['D_MD_error_method']}, all {r['D_MD_all_blocks']['n_blocks']} blocks of "
                f"{r['D_MD_all_blocks']['block_ps']:.3g} ps: {r['D_MD_rel_error_all_blocks']:.3f}; "
                f"{r['n_modes']} modes, tau {r['relaxation_times_ps']} ps; stages (wall-s) "
                + ", ".join(f"{k} {v:.0f}" for k, v in r["stage_s"].items())
            )
        print(validation_table(out["validation"]))
    if out["correction"]:
        for r in out["correction"]:
            print(
                f"{r['run']}: {r['status']}, iteration {r['chosen_iteration']} of "
                f"{r['iterations_run']} kept, sum a tau x{r['friction_ratio']:.3g}; history "
                "(iteration, D_CG/D_MD - 1, sigma, VACF error, sum a tau ratio):"
            )
            for h in r["history"]:
                print("   ", "  ".join(f"{x:.3g}" if isinstance(x, float) else str(x) for x in h))
        print(correction_table(out["correction"]))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1, default=float))


if __name__ == "__main__":
    main()
