"""The memory model on three MD seeds: Markovian limit, first-principles memory and the
iteratively corrected memory (issue 15; docs/design.md §11.6).

For each run of ``star_melt_small`` with ``md.cg_interval = 2``, ``estimate.friction.method =
"memory"`` and ``[estimate.memory_correction] iterations = k`` (the model stage's
``model/memory_correction.json``), prints per seed and as a mean over seeds:

* |D_CG/D_MD − 1| ± σ and the VACF error (the validation's metric) of the Markovian limit (the
  Green–Kubo friction), of the first-principles memory (iteration 0) and of the corrected
  memory (the iteration the model keeps), all from CG runs of the same length, seed, Δt and
  start against the same MD;
* D_MD and its own relative error σ(D_MD)/D_MD (time blocks or particle subsets, the larger):
  where it exceeds 0.05/2 the MD is too short to show a 5 % agreement.

``--seeds 1 2 3`` makes the runs (``mzdpd run --until model``, in ``--out``; cached stages are
reused), from ``configs/star_melt_small.toml`` with ``scene.seed``, ``md.cg_interval = 2``,
``potential = "fm"``, ``method = "memory"``, ``fit_max_lag_ps = 0.15`` and the given
``--iterations``; ``--run-dir`` reads runs made otherwise. Run it niced: each seed's MD takes
1–2 minutes on an idle core, its memory-kernel fit about one more, the correction
(k + 2 CG runs of ``--correction-ps``) a few.

Reproduce:
    nice -n 10 env NUMBA_NUM_THREADS=1 OPENMM_CPU_THREADS=1 \\
        python benchmarks/memory_correction.py --seeds 1 2 3 --out runs/memory_correction
    python benchmarks/memory_correction.py --run-dir runs/memory_correction/seed1 ...
"""

from __future__ import annotations

import argparse
import json
import math
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "configs" / "star_melt_small.toml"


def scene_text(seed: int, iterations: int, correction_ps: float) -> str:
    """The quick start with the memory route, the finer CG sampling it needs and a seed."""
    text = SCENE.read_text()
    replacements = [
        (r"(?m)^seed = \d+", f"seed = {seed}"),
        (r"(?m)^cg_interval = 10 ", "cg_interval = 2  "),
        (r"(?m)^threads = 0 ", "threads = 1 "),
        (r'(?m)^potential = "best" ', 'potential = "fm"   '),
        (r'(?m)^method = "green_kubo"', 'method = "memory"\nfit_max_lag_ps = 0.15'),
    ]
    for pattern, new in replacements:
        text, n = re.subn(pattern, new, text)
        if n != 1:
            raise SystemExit(f"{SCENE}: no unique match for {pattern!r}")
    return text + (
        f"\n[estimate.memory_correction]\niterations = {iterations}\nps = {correction_ps:g}\n"
    )


def make_runs(seeds: list[int], out: Path, iterations: int, correction_ps: float) -> list[Path]:
    from mzdpd.cli import main

    out.mkdir(parents=True, exist_ok=True)
    runs = []
    for seed in seeds:
        scene = out / f"seed{seed}.toml"
        scene.write_text(scene_text(seed, iterations, correction_ps))
        run = out / f"seed{seed}"
        if main(["run", str(scene), "--out", str(run), "--until", "model", "--quiet"]) != 0:
            raise SystemExit(f"seed {seed}: the run failed (see {run / 'mzdpd.log'})")
        runs.append(run)
    return runs


def rows_of(run: Path) -> dict:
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


def table(rows: list[dict]) -> str:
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
        vals = [abs(r[name]["D_rel_error"]) for r in rows]
        errs = [r[name]["D_rel_error_err"] for r in rows]
        vac = [r[name]["vacf_error"] for r in rows]
        n = len(rows)
        lines.append(
            f"| mean of {n} | {name} | mean abs {sum(vals) / n:.3f} ± "
            f"{math.sqrt(sum(e * e for e in errs)) / n:.3f} | {sum(vac) / n:.3f} | | |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run-dir", type=Path, nargs="*", default=[])
    parser.add_argument("--seeds", type=int, nargs="*", default=[])
    parser.add_argument("--out", type=Path, default=Path("runs/memory_correction"))
    parser.add_argument("--iterations", type=int, default=4)
    parser.add_argument("--correction-ps", type=float, default=200.0)
    parser.add_argument("--json", type=Path, default=None, help="write the rows here")
    args = parser.parse_args()
    runs = list(args.run_dir)
    if args.seeds:
        runs += make_runs(args.seeds, args.out, args.iterations, args.correction_ps)
    if not runs:
        raise SystemExit("give --run-dir RUN ... or --seeds 1 2 3")
    rows = [rows_of(run) for run in runs]
    for r in rows:
        print(
            f"{r['run']}: {r['status']}, iteration {r['chosen_iteration']} of "
            f"{r['iterations_run']} kept, sum a tau x{r['friction_ratio']:.3g}; history "
            "(iteration, D_CG/D_MD - 1, sigma, VACF error, sum a tau ratio):"
        )
        for h in r["history"]:
            print("   ", "  ".join(f"{x:.3g}" if isinstance(x, float) else str(x) for x in h))
    print(table(rows))
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
